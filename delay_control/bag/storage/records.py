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
from typing import TYPE_CHECKING

import numpy as np
from mcap.opcode import Opcode

from ..errors import CorruptBagError

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence

REC = struct.Struct('<BQ')  # opcode, record length
MSG_HEADER = 31  # opcode(1) length(8) channel(2) sequence(4) log_time(8) publish_time(8)
_HDR_COLS = np.arange(MSG_HEADER, dtype=np.int64)


@dataclass
class Payloads:
    """Serialised messages as arrays; ``data[offsets[i]:offsets[i] + lengths[i]]`` is the CDR of message ``i``.

    Attributes:
        log_time: Receive times, int64 ns.
        publish_time: Send times, int64 ns (equal to log time if the writer had none).
        data: Concatenated payloads.
        offsets: Start of each payload in ``data``.
        lengths: Length of each payload.
    """

    log_time: np.ndarray
    publish_time: np.ndarray
    data: np.ndarray
    offsets: np.ndarray
    lengths: np.ndarray

    def __len__(self) -> int:
        """Number of messages."""
        return int(self.log_time.size)

    def payload(self, i: int) -> bytes:
        """CDR bytes of message ``i``."""
        start = int(self.offsets[i])
        return self.data[start : start + int(self.lengths[i])].tobytes()

    def payloads(self) -> Iterator[bytes]:
        """Iterate over the CDR bytes of all messages."""
        for i in range(len(self)):
            yield self.payload(i)


@dataclass(kw_only=True)
class MessageBatch(Payloads):
    """Messages of one block (a chunk, or top-level records), channels interleaved as in the file."""

    channel: np.ndarray
    sequence: np.ndarray


@dataclass(kw_only=True)
class RawMessages(Payloads):
    """All messages of one topic, sorted by log time (stable), not decoded."""

    topic: str
    msgtype: str

    @classmethod
    def concat(cls, topic: str, msgtype: str, batches: Sequence[Payloads]) -> RawMessages:
        """Join per-block batches (already filtered to this topic) and sort by log time."""
        if not batches:
            empty = np.zeros(0, dtype=np.int64)
            return cls(log_time=empty, publish_time=empty.copy(), data=np.zeros(0, dtype=np.uint8),
                       offsets=empty.copy(), lengths=empty.copy(), topic=topic, msgtype=msgtype)
        sizes = [b.data.size for b in batches]
        bases = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
        data = batches[0].data if len(batches) == 1 else np.concatenate([b.data for b in batches])
        offsets = np.concatenate([b.offsets + base for b, base in zip(batches, bases)])
        log_time = np.concatenate([b.log_time for b in batches])
        publish_time = np.concatenate([b.publish_time for b in batches])
        lengths = np.concatenate([b.lengths for b in batches])
        if log_time.size > 1 and (np.diff(log_time) < 0).any():
            order = np.argsort(log_time, kind='stable')
            log_time, publish_time = log_time[order], publish_time[order]
            offsets, lengths = offsets[order], lengths[order]
        return cls(log_time=log_time, publish_time=publish_time, data=data, offsets=offsets, lengths=lengths,
                   topic=topic, msgtype=msgtype)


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
        return MessageBatch(log_time=empty, publish_time=empty, data=nothing, offsets=empty, lengths=empty,
                            channel=empty.astype(np.uint16), sequence=empty.astype(np.uint32))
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
