"""Serialised messages of one topic, gathered from a bag without decoding them."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence

    from .records import MessageBatch


@dataclass
class RawMessages:
    """All messages of one topic as arrays, sorted by log time (stable).

    ``data[offsets[i]:offsets[i] + lengths[i]]`` holds the CDR bytes of message ``i``.

    Attributes:
        topic: Topic name.
        msgtype: Message type name.
        log_time: Receive times, int64 ns.
        publish_time: Send times, int64 ns (equal to log time if the writer had none).
        data: Concatenated payloads.
        offsets: Start of each payload in ``data``.
        lengths: Length of each payload.
    """

    topic: str
    msgtype: str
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

    @classmethod
    def concat(cls, topic: str, msgtype: str, batches: Sequence[MessageBatch]) -> RawMessages:
        """Join per-chunk batches (already filtered to this topic) and sort by log time."""
        if not batches:
            empty = np.zeros(0, dtype=np.int64)
            return cls(topic, msgtype, empty, empty.copy(), np.zeros(0, dtype=np.uint8), empty.copy(), empty.copy())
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
        return cls(topic, msgtype, log_time, publish_time, data, offsets, lengths)
