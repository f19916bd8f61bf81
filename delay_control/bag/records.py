"""MCAP records inside a chunk: walk them, and pull out messages as arrays.

A Message record is ``opcode(1) length(8) channel(2) sequence(4) log_time(8)
publish_time(8) data``; :func:`extract` reads those fields for many records at
once with numpy (strided views when records are evenly spaced, as topics
published in lockstep are, else one gather) instead of one Python object per
message.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass

import numpy as np
from mcap.opcode import Opcode

from .errors import CorruptBagError

REC = struct.Struct('<BQ')  # opcode, record length
MSG_HEADER = 31  # opcode(1) length(8) channel(2) sequence(4) log_time(8) publish_time(8)
_HDR_COLS = np.arange(MSG_HEADER, dtype=np.int64)


@dataclass
class MessageBatch:
    """Messages of one block, as arrays.

    ``data[offsets[i]:offsets[i] + lengths[i]]`` is the CDR payload of message ``i``.
    """

    channel: np.ndarray
    sequence: np.ndarray
    log_time: np.ndarray
    publish_time: np.ndarray
    data: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        """Number of messages."""
        return int(self.channel.size)

    def payload(self, i: int) -> bytes:
        """CDR bytes of message ``i``."""
        start = int(self.offsets[i])
        return self.data[start : start + int(self.lengths[i])].tobytes()


def scan_records(data: bytes | memoryview) -> tuple[list[int], list[tuple[int, int, int]], int]:
    """Walk the records of a chunk (or region) in order.

    Returns:
        Offsets of message records, ``(opcode, offset, length)`` of the other
        records, and the offset where the walk stopped (``len(data)`` if intact).
    """
    unpack = REC.unpack_from
    messages: list[int] = []
    others: list[tuple[int, int, int]] = []
    pos, size = 0, len(data)
    append = messages.append
    while pos + 9 <= size:
        op, length = unpack(data, pos)
        end = pos + 9 + length
        if end > size:
            break
        if op == Opcode.MESSAGE:
            append(pos)
        else:
            others.append((op, pos, length))
        pos = end
    return messages, others, pos


def gather_uint(buf: np.ndarray, offs: np.ndarray, width: int, dtype: str) -> np.ndarray:
    # Gather a little-endian integer at each offset.
    cols = offs[:, None] + np.arange(width, dtype=np.int64)
    return np.ascontiguousarray(buf[cols]).view(dtype).ravel()


def extract(buf: np.ndarray, offs: np.ndarray) -> MessageBatch:
    """Build a :class:`MessageBatch` from message records at ``offs`` in ``buf``.

    Raises:
        CorruptBagError: A record runs past the end of its chunk.
    """
    offs = np.asarray(offs, dtype=np.int64)
    n = offs.size
    if n == 0:
        empty = np.zeros(0, dtype=np.int64)
        nothing = np.zeros(0, dtype=np.uint8)
        return MessageBatch(empty.astype(np.uint16), empty.astype(np.uint32), empty, empty, nothing, empty, empty)
    if int(offs.max()) + MSG_HEADER > buf.size:
        msg = 'message record header runs past the end of its chunk'
        raise CorruptBagError(msg)
    step = np.diff(offs)
    even = n > 1 and (step == step[0]).all() and step[0] >= MSG_HEADER
    if even:
        # Evenly interleaved topics (common: topics published in lockstep): strided views, no gather.
        hdr = np.lib.stride_tricks.as_strided(buf[int(offs[0]) :], shape=(n, MSG_HEADER), strides=(int(step[0]), 1))
    else:
        hdr = buf[offs[:, None] + _HDR_COLS]
    rec_len = np.ascontiguousarray(hdr[:, 1:9]).view('<u8').ravel().astype(np.int64)
    lengths = rec_len - 22
    starts = offs + MSG_HEADER
    if (lengths < 0).any() or int((starts + lengths).max()) > buf.size:
        msg = 'message record runs past the end of its chunk'
        raise CorruptBagError(msg)
    first = int(lengths[0])
    if (lengths == first).all():
        if even and step[0] >= first:
            view = np.lib.stride_tricks.as_strided(buf[int(starts[0]) :], shape=(n, first), strides=(int(step[0]), 1))
            data = view.copy().ravel()
        else:
            data = buf[starts[:, None] + np.arange(first, dtype=np.int64)].ravel()
        offsets = np.arange(n, dtype=np.int64) * first
    else:
        mem = memoryview(buf)
        data = np.frombuffer(
            b''.join([mem[s : s + k] for s, k in zip(starts.tolist(), lengths.tolist())]), dtype=np.uint8
        )
        offsets = np.zeros(n, dtype=np.int64)
        np.cumsum(lengths[:-1], out=offsets[1:])
    return MessageBatch(
        channel=np.ascontiguousarray(hdr[:, 9:11]).view('<u2').ravel().copy(),
        sequence=np.ascontiguousarray(hdr[:, 11:15]).view('<u4').ravel().copy(),
        log_time=np.ascontiguousarray(hdr[:, 15:23]).view('<i8').ravel().copy(),
        publish_time=np.ascontiguousarray(hdr[:, 23:31]).view('<i8').ravel().copy(),
        data=data,
        offsets=offsets,
        lengths=lengths,
    )
