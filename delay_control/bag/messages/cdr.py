"""Vectorised CDR decoding: one layout per group of alike messages, numpy for the rest.

Messages of one topic (XCDR1, little endian) with the same length and structural bytes (string lengths and
contents, sequence counts) share a layout: every numeric field at the same offset.  :func:`walk` computes it
once from a template; :func:`group_layouts` splits a topic into such groups with whole-array comparisons, and
each numeric field of a group is read with one strided copy.  What the walker does not handle (big-endian
data, ``wstring``, damaged bytes) the callers leave to rosbags, with identical results.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np
from rosbags.interfaces import Nodetype

if TYPE_CHECKING:
    from collections.abc import Iterator

    from rosbags.typesys.store import Typestore

_CODES = {
    'bool': '?', 'byte': 'u1', 'char': 'u1', 'int8': 'i1', 'uint8': 'u1', 'int16': '<i2', 'uint16': '<u2',
    'int32': '<i4', 'uint32': '<u4', 'int64': '<i8', 'uint64': '<u8', 'float32': '<f4', 'float64': '<f8',
}  # fmt: skip
_PRIMITIVES: dict[str, tuple[str, int]] = {name: (code, np.dtype(code).itemsize) for name, code in _CODES.items()}
_U32 = struct.Struct('<I')
_MAX_TRAILING = 3  # rosbags accepts up to 3 bytes of end padding; so do we.


class LayoutError(Exception):
    """The template cannot be walked here; callers fall back to rosbags."""


@dataclass(frozen=True)
class Field:
    """A numeric leaf: ``count`` values of ``dtype`` at byte ``offset`` of the message."""

    offset: int
    dtype: str
    count: int
    scalar: bool


@dataclass
class Layout:
    """Where everything is in messages shaped like one template.

    Attributes:
        length: Message length in bytes (including the encapsulation header).
        fields: Numeric leaves by path (``'header.stamp.sec'``, ``'points[0].positions'``).
        strings: String values by path.
        string_seqs: String sequences/arrays by path (``'name'``).
        seq_counts: Element counts of every sequence by path.
        key: Byte ranges ``(start, stop)`` whose values fix the layout (compared across messages).
    """

    length: int
    fields: dict[str, Field] = field(default_factory=dict)
    strings: dict[str, str] = field(default_factory=dict)
    string_seqs: dict[str, list[str]] = field(default_factory=dict)
    seq_counts: dict[str, int] = field(default_factory=dict)
    key: list[tuple[int, int]] = field(default_factory=list)
    _windows: list[tuple[int, np.uint64]] | None = field(default=None, repr=False)

    def matches(self, rows: np.ndarray, template: np.ndarray) -> np.ndarray:
        """Which rows of the message matrix ``(n, length)`` have the template's structural bytes."""
        if self.length < 8:
            cols = np.concatenate([np.arange(a, b) for a, b in self.key])
            return (rows[:, cols] == template[cols]).all(axis=1)
        # Compare 8 key bytes at a time as masked uint64 words (unaligned column views,
        # no copies): several times faster than gathering the key bytes.
        if self._windows is None:
            self._windows = _windows(self.key, self.length)
        diff = np.zeros(rows.shape[0], dtype=np.uint64)
        for start, mask in self._windows:
            word = rows[:, start : start + 8].view('<u8')[:, 0]
            diff |= (word ^ template[start : start + 8].view('<u8')[0]) & mask
        return diff == 0

    def values(self, rows: np.ndarray, path: str) -> np.ndarray:
        """Values of a numeric leaf for the message matrix ``rows`` (n, length).

        Returns:
            ``(n,)`` for scalars, ``(n, count)`` for arrays.
        """
        leaf = self.fields[path]
        dtype = np.dtype(leaf.dtype)
        cols = rows[:, leaf.offset : leaf.offset + leaf.count * dtype.itemsize]
        if leaf.dtype == '?':
            out = cols != 0  # any non-zero byte is True, as in struct's '?'
        else:
            out = np.ascontiguousarray(cols).view(dtype).reshape(rows.shape[0], leaf.count)
        return out[:, 0] if leaf.scalar else out


def _windows(key: list[tuple[int, int]], length: int) -> list[tuple[int, np.uint64]]:
    # Cover the key bytes with 8-byte windows inside the message; mask = key bytes of each window.
    positions = [i for a, b in key for i in range(a, b)]
    out: list[tuple[int, np.uint64]] = []
    i = 0
    while i < len(positions):
        start = min(positions[i], length - 8)
        mask = 0
        while i < len(positions) and positions[i] < start + 8:
            mask |= 0xFF << (8 * (positions[i] - start))
            i += 1
        out.append((start, np.uint64(mask)))
    return out


class _Walker:
    def __init__(self, buf: bytes, typestore: Typestore) -> None:
        self.buf = buf
        self.size = len(buf)
        self.pos = 4
        self.defs = typestore.fielddefs
        self.layout = Layout(self.size)
        self.key: list[tuple[int, int]] = [(0, 2)]

    def align(self, size: int) -> None:
        self.pos += -(self.pos - 4) % size

    def u32(self) -> int:
        self.align(4)
        pos = self.pos
        if pos + 4 > self.size:
            raise LayoutError
        self.key.append((pos, pos + 4))
        self.pos = pos + 4
        return _U32.unpack_from(self.buf, pos)[0]

    def string(self) -> str:
        length = self.u32()
        pos = self.pos
        if length < 1 or pos + length > self.size or self.buf[pos + length - 1] != 0:
            raise LayoutError
        self.key.append((pos, pos + length))
        self.pos = pos + length
        try:
            return self.buf[pos : pos + length - 1].decode()
        except UnicodeDecodeError:
            raise LayoutError from None

    def primitives(self, path: str, name: str, count: int, *, scalar: bool) -> None:
        dtype, size = _PRIMITIVES[name]
        if count:
            self.align(size)
        end = self.pos + size * count
        if end > self.size:
            raise LayoutError
        self.layout.fields[path] = Field(self.pos, dtype, count, scalar)
        self.pos = end

    def value(self, path: str, desc: tuple[Any, Any]) -> None:
        kind, detail = desc
        if kind == Nodetype.BASE:
            name = detail[0]
            if name == 'string':
                self.layout.strings[path] = self.string()
            elif name in _PRIMITIVES:
                self.primitives(path, name, 1, scalar=True)
            else:
                raise LayoutError(name)
        elif kind == Nodetype.NAME:
            self.struct(path, detail)
        elif kind == Nodetype.ARRAY:
            self.many(path, detail[0], detail[1])
        elif kind == Nodetype.SEQUENCE:
            count = self.u32()
            # Bound the count by the bytes left, so damaged data cannot make us loop long.
            if count > self.size - self.pos:
                raise LayoutError
            self.layout.seq_counts[path] = count
            self.many(path, detail[0], count)
        else:
            raise LayoutError(kind)

    def many(self, path: str, sub: tuple[Any, Any], count: int) -> None:
        kind, detail = sub
        if kind == Nodetype.BASE and detail[0] in _PRIMITIVES:
            self.primitives(path, detail[0], count, scalar=False)
        elif kind == Nodetype.BASE and detail[0] == 'string':
            self.layout.string_seqs[path] = [self.string() for _ in range(count)]
        else:
            for i in range(count):
                self.value(f'{path}[{i}]', sub)

    def struct(self, path: str, typename: str) -> None:
        if typename not in self.defs:
            raise LayoutError(typename)
        for name, desc in self.defs[typename][1]:
            self.value(f'{path}.{name}' if path else name, desc)


def walk(buf: bytes, msgtype: str, typestore: Typestore) -> Layout:
    """Compute the layout of one little-endian CDR message.

    Raises:
        LayoutError: Not little-endian CDR, unsupported field type, or damaged bytes.
    """
    if len(buf) < 4 or buf[0] != 0 or buf[1] != 1:
        raise LayoutError('not little-endian CDR')
    walker = _Walker(buf, typestore)
    walker.struct('', msgtype)
    if walker.size - walker.pos > _MAX_TRAILING:
        raise LayoutError('trailing bytes')
    layout = walker.layout
    merged: list[tuple[int, int]] = []
    for start, stop in walker.key:
        if merged and merged[-1][1] == start:
            merged[-1] = (merged[-1][0], stop)
        else:
            merged.append((start, stop))
    layout.key = merged
    return layout


@dataclass
class Group:
    """Messages (rows of the topic) that share one layout; ``layout`` is ``None`` for fallback rows."""

    rows: np.ndarray
    matrix: np.ndarray | None
    layout: Layout | None


def group_layouts(
    data: np.ndarray,
    offsets: np.ndarray,
    lengths: np.ndarray,
    msgtype: str,
    typestore: Typestore,
    *,
    max_layouts: int = 64,
) -> Iterator[Group]:
    """Split messages into groups of one layout each.

    Args:
        data: Concatenated payloads (uint8).
        offsets: Start of each message in ``data``.
        lengths: Length of each message.
        msgtype: Message type of all messages.
        typestore: Typestore with the type's definition.
        max_layouts: Layouts tried per message length before the remaining
            messages go to the per-message fallback (keeps pathological
            topics, where every message differs, linear).

    Yields:
        :class:`Group` objects; rows of groups without layout must be decoded
        one by one (rosbags).
    """
    if lengths.size == 0:
        return
    sizes, inverse = np.unique(lengths, return_inverse=True)
    for gi, size in enumerate(sizes.tolist()):
        rows = np.flatnonzero(inverse == gi) if sizes.size > 1 else np.arange(lengths.size)
        matrix = _matrix(data, offsets[rows], size)
        remaining = np.arange(rows.size)
        tried = 0
        while remaining.size:
            if tried >= max_layouts:
                yield Group(rows[remaining], None, None)
                break
            tried += 1
            first = int(remaining[0])
            try:
                layout = walk(matrix[first].tobytes(), msgtype, typestore)
            except LayoutError:
                yield Group(rows[[first]], None, None)
                remaining = remaining[1:]
                continue
            sub = matrix if remaining.size == rows.size else matrix[remaining]
            same = layout.matches(sub, matrix[first])
            if same.all():
                yield Group(rows[remaining], sub, layout)
                break
            yield Group(rows[remaining[same]], sub[same], layout)
            remaining = remaining[~same]


def _matrix(data: np.ndarray, offsets: np.ndarray, size: int) -> np.ndarray:
    # Messages of equal size stored back to back are already a matrix (no copy).
    n = offsets.size
    if n and int(offsets[0]) + n * size <= data.size and (n == 1 or (np.diff(offsets) == size).all()):
        start = int(offsets[0])
        return data[start : start + n * size].reshape(n, size)
    return data[offsets[:, None] + np.arange(size, dtype=np.int64)]
