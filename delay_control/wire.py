"""The loop's messages as CDR bytes, without rclpy message objects (no rclpy import).

At 1 kHz, building and converting rclpy message objects costs more than the law itself, so the
nodes publish and subscribe serialized.  XCDR1 little endian as rmw_fastrtps writes it (a 4-byte
encapsulation header, primitives aligned to their size, ``uint32``-counted strings and sequences,
zero padding).  Encoders precompute every byte that does not change and write the numbers in
place; decoders check every length and raise :class:`WireError` for anything malformed.
"""

from __future__ import annotations

import operator
import struct
from collections.abc import Sequence
from typing import NamedTuple

HEADER = b'\x00\x01\x00\x00'  # CDR, little endian
_U32 = struct.Struct('<I')
_STAMP = struct.Struct('<iI')
_NS = 1_000_000_000


class WireError(ValueError):
    """Bytes that are not a well-formed little-endian CDR message of the expected type."""


class JointStateMsg(NamedTuple):
    """A decoded ``sensor_msgs/JointState``."""

    stamp_ns: int
    name: tuple[str, ...]
    position: tuple[float, ...]
    velocity: tuple[float, ...]
    effort: tuple[float, ...]


class TrajectoryMsg(NamedTuple):
    """A decoded ``trajectory_msgs/JointTrajectory``: its first point only, and how many there were."""

    stamp_ns: int
    joint_names: tuple[str, ...]
    points: int
    positions: tuple[float, ...]
    velocities: tuple[float, ...]


# --- decoding ---------------------------------------------------------------------------


def _check_header(buf: bytes) -> None:
    if len(buf) < 4 or buf[0] != 0 or buf[1] != 1:
        raise WireError('not little-endian CDR (encapsulation header)')


def _u32(buf: bytes, off: int) -> tuple[int, int]:
    off += -(off - 4) % 4
    if off + 4 > len(buf):
        raise WireError('message cut short')
    return _U32.unpack_from(buf, off)[0], off + 4


def _string(buf: bytes, off: int) -> tuple[str, int]:
    n, off = _u32(buf, off)
    if n == 0 or off + n > len(buf) or buf[off + n - 1] != 0:
        raise WireError('bad string')
    return buf[off:off + n - 1].decode('utf-8', 'replace'), off + n


def _strings(buf: bytes, off: int) -> tuple[tuple[str, ...], int]:
    n, off = _u32(buf, off)
    if n > len(buf):
        raise WireError('bad sequence length')
    out = []
    for _ in range(n):
        s, off = _string(buf, off)
        out.append(s)
    return tuple(out), off


def _doubles(buf: bytes, off: int) -> tuple[tuple[float, ...], int]:
    n, off = _u32(buf, off)
    if n == 0:
        return (), off
    off += -(off - 4) % 8
    end = off + 8 * n
    if end > len(buf):
        raise WireError('message cut short')
    return struct.unpack_from(f'<{n}d', buf, off), end


def _stamp(buf: bytes) -> tuple[int, int]:
    if len(buf) < 12:
        raise WireError('message cut short')
    sec, nsec = _STAMP.unpack_from(buf, 4)
    return sec * _NS + nsec, 12


def decode_stamp(buf: bytes) -> int:
    """The leading ``builtin_interfaces/Time`` of a message, ns: a ``rosgraph_msgs/Clock``, or a Header's stamp.

    Raises:
        WireError: Not little-endian CDR, or cut short.
    """
    _check_header(buf)
    return _stamp(buf)[0]


def decode_joint_state(buf: bytes) -> JointStateMsg:
    """Decode a serialized ``sensor_msgs/JointState``.

    Raises:
        WireError: Malformed or not little endian.

    """
    _check_header(buf)
    stamp, off = _stamp(buf)
    _, off = _string(buf, off)  # frame_id
    names, off = _strings(buf, off)
    pos, off = _doubles(buf, off)
    vel, off = _doubles(buf, off)
    eff, off = _doubles(buf, off)
    return JointStateMsg(stamp, names, pos, vel, eff)


class _ArraysLayout:
    """Where a stream's consecutive ``float64[]`` fields sit, learnt from one message: the decoders' fast path.

    A publisher sends the same names and array lengths every time, so every number sits at the same
    offset: a message whose length, bytes before the numbers and counts are this layout's has its
    arrays read in one unpack (each count ``I``, its numbers ``d``, CDR's padding between).
    """

    __slots__ = ('_arrays', '_counts', 'counts', 'length', 'prefix', 'start', 'struct')

    def __init__(self, buf: bytes, off: int, counts: tuple[int, ...]) -> None:
        off += -(off - 4) % 4  # the first count
        self.start, fmt = off, '<'
        at, i = [], 0  # where each count and each array sits among the unpacked values
        for n in counts:
            off += -(off - 4) % 4
            fmt += 'I'
            off += 4
            if n:
                pad = -(off - 4) % 8
                fmt += f'{pad}x{n}d' if pad else f'{n}d'
                off += pad + 8 * n
            at.append((i, slice(i + 1, i + 1 + n)))
            i += n + 1
        self.struct = struct.Struct(fmt)
        self.counts, self.length, self.prefix = counts, len(buf), bytes(buf[12:self.start])
        if len(counts) < 2:
            raise ValueError('a layout of two or more arrays')  # so that each getter returns a tuple
        # C-level getters, one call each (a decode runs for every message at 1 kHz)
        self._counts = operator.itemgetter(*(c for c, _ in at))
        self._arrays = operator.itemgetter(*(a for _, a in at))

    def arrays(self, buf: bytes) -> tuple[tuple[float, ...], ...] | None:
        """Each array of ``buf``, or None when ``buf`` is not laid out so."""
        if len(buf) != self.length or buf[12:self.start] != self.prefix:
            return None
        v = self.struct.unpack_from(buf, self.start)
        return self._arrays(v) if self._counts(v) == self.counts else None


class JointStateDecoder:
    """:func:`decode_joint_state` for a stream of alike messages: the layout is learnt once.

    A message that differs from the last layout (frame, names, counts) is decoded in full and its
    layout learnt (:class:`_ArraysLayout`).
    """

    def __init__(self) -> None:
        self._layout: _ArraysLayout | None = None
        self._names: tuple[str, ...] = ()

    def decode(self, buf: bytes) -> JointStateMsg:
        """Decode ``buf`` (raises :class:`WireError` as :func:`decode_joint_state`)."""
        lay = self._layout
        if lay is not None and (arrays := lay.arrays(buf)) is not None:
            sec, nsec = _STAMP.unpack_from(buf, 4)
            return JointStateMsg(sec * _NS + nsec, self._names, *arrays)
        msg = decode_joint_state(buf)
        _, off = _string(buf, 12)
        _, off = _strings(buf, off)
        self._layout = _ArraysLayout(buf, off, (len(msg.position), len(msg.velocity), len(msg.effort)))
        self._names = msg.name
        return msg


def decode_trajectory(buf: bytes) -> TrajectoryMsg:
    """Decode a serialized ``trajectory_msgs/JointTrajectory`` (its first point).

    Raises:
        WireError: Malformed or not little endian.

    """
    _check_header(buf)
    stamp, off = _stamp(buf)
    _, off = _string(buf, off)
    names, off = _strings(buf, off)
    points, off = _u32(buf, off)
    pos: tuple[float, ...] = ()
    vel: tuple[float, ...] = ()
    if points:
        pos, off = _doubles(buf, off)
        vel, off = _doubles(buf, off)
    return TrajectoryMsg(stamp, names, points, pos, vel)


class TrajectoryDecoder:
    """:func:`decode_trajectory` for a stream of alike messages, as :class:`JointStateDecoder`.

    The generator sends the same names and one point of the same lengths every period: the bytes
    before the first point's positions (frame, names, the point count) and the two counts are checked
    against the last layout, and both arrays are read in one unpack.
    """

    def __init__(self) -> None:
        self._layout: _ArraysLayout | None = None
        self._names: tuple[str, ...] = ()
        self._points = 0

    def decode(self, buf: bytes) -> TrajectoryMsg:
        """Decode ``buf`` (raises :class:`WireError` as :func:`decode_trajectory`)."""
        lay = self._layout
        if lay is not None and (arrays := lay.arrays(buf)) is not None:
            sec, nsec = _STAMP.unpack_from(buf, 4)
            return TrajectoryMsg(sec * _NS + nsec, self._names, self._points, *arrays)
        msg = decode_trajectory(buf)
        if msg.points:
            _, off = _string(buf, 12)
            _, off = _strings(buf, off)
            _, off = _u32(buf, off)  # the point count
            self._layout = _ArraysLayout(buf, off, (len(msg.positions), len(msg.velocities)))
            self._names, self._points = msg.joint_names, msg.points
        return msg


def decode_float64_array(buf: bytes) -> tuple[float, ...]:
    """Decode a serialized ``std_msgs/Float64MultiArray``'s ``data``.

    Raises:
        WireError: Malformed or not little endian.

    """
    _check_header(buf)
    dims, off = _u32(buf, 4)
    if dims > len(buf):
        raise WireError('bad sequence length')
    for _ in range(dims):
        _, off = _string(buf, off)
        off += -(off - 4) % 4 + 8  # size, stride
    _, off = _u32(buf, off)  # data_offset
    data, _ = _doubles(buf, off)
    return data


# --- encoding ---------------------------------------------------------------------------


class _Builder:
    """Lays out a message once: fixed bytes, and where each number goes."""

    def __init__(self) -> None:
        self.buf = bytearray(HEADER)

    def pad(self, size: int) -> None:
        self.buf += bytes(-(len(self.buf) - 4) % size)

    def u32(self, value: int) -> None:
        self.pad(4)
        self.buf += _U32.pack(value)

    def string(self, text: str) -> None:
        data = text.encode('utf-8') + b'\x00'
        self.u32(len(data))
        self.buf += data

    def stamp(self) -> int:
        off = len(self.buf)
        self.buf += bytes(8)
        return off

    def doubles(self, n: int) -> int:
        """Room for ``n`` doubles; returns their offset."""
        self.u32(n)
        if n:
            self.pad(8)
        off = len(self.buf)
        self.buf += bytes(8 * n)
        return off


def _header(b: _Builder) -> int:
    stamp = b.stamp()
    b.string('')  # frame_id
    return stamp


class JointStateEncoder:
    """Serializes ``sensor_msgs/JointState`` for fixed joint names (and an effort, or none)."""

    def __init__(self, names: Sequence[str], *, effort: bool = True) -> None:
        b = _Builder()
        self._stamp = _header(b)
        b.u32(len(names))
        for n in names:
            b.string(n)
        n = len(names)
        self._pos, self._vel = b.doubles(n), b.doubles(n)
        self._eff = b.doubles(n if effort else 0)
        self._buf = b.buf
        self._vec = struct.Struct(f'<{n}d')
        self._effort = effort

    def encode(self, stamp_ns: int, position: Sequence[float], velocity: Sequence[float],
               effort: Sequence[float] = ()) -> bytes:
        """Return the message's bytes."""
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, *divmod(stamp_ns, _NS))
        self._vec.pack_into(buf, self._pos, *position)
        self._vec.pack_into(buf, self._vel, *velocity)
        if self._effort:
            self._vec.pack_into(buf, self._eff, *effort)
        return bytes(buf)


class TrajectoryEncoder:
    """Serializes a one-point ``trajectory_msgs/JointTrajectory`` for fixed joint names.

    Effort is written as zeros, not left empty: Fast CDR pads an empty float64 sequence at
    the end of a message, which some readers refuse.
    """

    def __init__(self, names: Sequence[str]) -> None:
        b = _Builder()
        self._stamp = _header(b)
        b.u32(len(names))
        for n in names:
            b.string(n)
        b.u32(1)
        n = len(names)
        self._pos, self._vel, self._acc = b.doubles(n), b.doubles(n), b.doubles(n)
        b.doubles(n)  # effort: zeros
        b.pad(4)
        b.buf += bytes(8)  # time_from_start = 0
        self._buf = b.buf
        self._vec = struct.Struct(f'<{n}d')

    def encode(self, stamp_ns: int, positions: Sequence[float], velocities: Sequence[float],
               accelerations: Sequence[float]) -> bytes:
        """Return the message's bytes."""
        buf = self._buf
        _STAMP.pack_into(buf, self._stamp, *divmod(stamp_ns, _NS))
        self._vec.pack_into(buf, self._pos, *positions)
        self._vec.pack_into(buf, self._vel, *velocities)
        self._vec.pack_into(buf, self._acc, *accelerations)
        return bytes(buf)


def encode_clock(stamp_ns: int) -> bytes:
    """Serialize a ``rosgraph_msgs/Clock`` (what :func:`decode_stamp` reads)."""
    return HEADER + _STAMP.pack(*divmod(stamp_ns, _NS))


class Float64ArrayEncoder:
    """Serializes ``std_msgs/Float64MultiArray`` with an empty layout and ``n`` data values."""

    def __init__(self, n: int) -> None:
        b = _Builder()
        b.u32(0)  # layout.dim
        b.u32(0)  # layout.data_offset
        self._data = b.doubles(n)
        self._buf = b.buf
        self._vec = struct.Struct(f'<{n}d')

    def encode(self, data: Sequence[float]) -> bytes:
        """Return the message's bytes."""
        self._vec.pack_into(self._buf, self._data, *data)
        return bytes(self._buf)


class KeyValue(NamedTuple):
    """One ``diagnostic_msgs/KeyValue``."""

    key: str
    value: str


class DiagnosticStatusMsg(NamedTuple):
    """One ``diagnostic_msgs/DiagnosticStatus`` (``level``: 0 OK, 1 WARN, 2 ERROR, 3 STALE)."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: tuple[KeyValue, ...]


def encode_diagnostics(stamp_ns: int, statuses: Sequence[DiagnosticStatusMsg]) -> bytes:
    """Serialize a ``diagnostic_msgs/DiagnosticArray`` (empty ``frame_id``).

    Once a period per node, in the loop's thread: rclpy's message objects and their conversion cost
    more than the statistics they carry.
    """
    b = _Builder()
    _STAMP.pack_into(b.buf, _header(b), *divmod(stamp_ns, _NS))
    b.u32(len(statuses))
    for st in statuses:
        if not 0 <= st.level <= 255:
            raise ValueError(f'diagnostic level {st.level} is not a byte')
        b.buf.append(st.level)
        for text in (st.name, st.message, st.hardware_id):
            b.string(text)
        b.u32(len(st.values))
        for key, value in st.values:
            b.string(key)
            b.string(value)
    return bytes(b.buf)
