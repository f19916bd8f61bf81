"""A topic of a bag as numpy arrays, decoded chunk by chunk in one pass over the files.

The MCAP file is read once, and the serialised bytes of a topic are turned into arrays every
:data:`DECODE_BYTES` bytes, so memory holds the decoded arrays (what is kept), not the whole file.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from delay_control.bag import Bag, EmptyBagError, RawMessages
from delay_control.bag.messages.decoders import (
    JOINT_STATE,
    MULTI_ARRAY,
    TRAJECTORY,
    decode_joint_states,
    decode_joint_trajectory,
    decode_multi_array,
)

#: Serialised bytes of one topic gathered before they are decoded (bounds the raw memory).
DECODE_BYTES = 16 << 20


@dataclass
class JointSeries:
    """A joint-indexed topic; arrays ``(N, J)`` by joint name, rows in log-time order.

    Attributes:
        topic: Topic name in the bag.
        joints: Column names.
        stamp: ``header.stamp``, int64 ns.
        log_time: Log (receive) time, int64 ns.
        position: Positions, rad (NaN where a message lacks the joint).
        velocity: Velocities, rad/s.
        extra: ``effort`` (JointState, N m); ``None`` for the reference (not needed, not kept).
    """

    topic: str
    joints: list[str]
    stamp: np.ndarray
    log_time: np.ndarray
    position: np.ndarray
    velocity: np.ndarray
    extra: np.ndarray | None

    def __len__(self) -> int:
        """Number of messages."""
        return int(self.stamp.size)

    def select(self, joints: Sequence[str]) -> JointSeries:
        """The same series with columns ``joints`` (which must all be present); no copy if nothing changes."""
        if list(joints) == self.joints:
            return self
        idx = [self.joints.index(j) for j in joints]
        extra = self.extra[:, idx] if self.extra is not None else None
        return JointSeries(self.topic, list(joints), self.stamp, self.log_time, self.position[:, idx],
                           self.velocity[:, idx], extra)


@dataclass
class CommandSeries:
    """A Float64MultiArray topic: ``data`` ``(N, K)`` (NaN-padded), rows in log-time order.

    An empty message (the lockstep relay's placeholder before its first real
    command) is a row of NaN; the plant applies zero torque for it.
    """

    topic: str
    log_time: np.ndarray
    data: np.ndarray

    def __len__(self) -> int:
        """Number of messages."""
        return int(self.log_time.size)


@dataclass
class _Part:
    names: list[str]
    stamp: np.ndarray
    log_time: np.ndarray
    arrays: tuple[np.ndarray, ...]


def _js_part(raw: RawMessages, bag: Bag) -> _Part:
    a = decode_joint_states(raw, bag.typestore)
    return _Part(a.joints, a.stamp, a.log_time, (a.position, a.velocity, a.effort))


def _jt_part(raw: RawMessages, bag: Bag) -> _Part:
    a = decode_joint_trajectory(raw, bag.typestore)
    return _Part(a.joints, a.stamp, a.log_time, (a.positions, a.velocities))


def _ma_part(raw: RawMessages, bag: Bag) -> _Part:
    a = decode_multi_array(raw, bag.typestore)
    return _Part([], a.log_time, a.log_time, (a.data,))


_DECODE: dict[str, Callable[[RawMessages, Bag], _Part]] = {JOINT_STATE: _js_part, TRAJECTORY: _jt_part,
                                                            MULTI_ARRAY: _ma_part}


class _Accumulator:
    """Gathers one topic's batches and decodes them every DECODE_BYTES bytes."""

    def __init__(self, bag: Bag, topic: str) -> None:
        self.bag, self.topic = bag, topic
        self.msgtype = bag.topics[topic].msgtype
        self.decode = _DECODE[self.msgtype]
        self.batches: list[Any] = []
        self.pending = 0
        self.parts: list[_Part] = []

    def add(self, batch: Any) -> None:
        self.batches.append(batch)
        self.pending += int(batch.data.size)
        if self.pending >= DECODE_BYTES:
            self.flush()

    def flush(self) -> None:
        if self.batches:
            raw = RawMessages.concat(self.topic, self.msgtype, self.batches)
            self.batches, self.pending = [], 0
            self.parts.append(self.decode(raw, self.bag))


def _merge_joint(parts: list[_Part], topic: str) -> JointSeries:
    # Filled into preallocated arrays, each part dropped once copied: the peak is the result
    # plus one part, not twice the topic.
    names = list(dict.fromkeys(n for p in parts for n in p.names))
    total = sum(p.stamp.size for p in parts)
    width = len(parts[0].arrays) if parts else 2
    stamp = np.empty(total, dtype=np.int64)
    log_time = np.empty(total, dtype=np.int64)
    same = all(p.names == names for p in parts)
    shape = (total, len(names))
    arrays = [np.empty(shape) if same else np.full(shape, np.nan) for _ in range(width)]
    row = 0
    while parts:
        p = parts.pop(0)
        n = p.stamp.size
        stamp[row : row + n], log_time[row : row + n] = p.stamp, p.log_time
        cols = [names.index(x) for x in p.names]  # a part may list other joints (one appearing later)
        for k in range(width):
            values = p.arrays[k]
            if cols == list(range(len(names))) and values.shape[1] == len(names):
                arrays[k][row : row + n] = values
            elif values.shape[1]:
                arrays[k][row : row + n, cols[: values.shape[1]]] = values[:, : len(cols)]
        row += n
    extra = arrays[2] if width > 2 else None
    return _sorted(JointSeries(topic, names, stamp, log_time, arrays[0], arrays[1], extra))


def _sorted(series: JointSeries) -> JointSeries:
    # Chunks come in file order; a foreign writer may interleave log times across chunks.
    lt = series.log_time
    if lt.size > 1 and (np.diff(lt) < 0).any():
        o = np.argsort(lt, kind='stable')
        extra = series.extra[o] if series.extra is not None else None
        return JointSeries(series.topic, series.joints, series.stamp[o], lt[o], series.position[o],
                           series.velocity[o], extra)
    return series


def _merge_commands(parts: list[_Part], topic: str) -> CommandSeries:
    width = max((p.arrays[0].shape[1] for p in parts), default=0)
    log_time = np.concatenate([p.log_time for p in parts]) if parts else np.zeros(0, dtype=np.int64)
    data = np.full((log_time.size, width), np.nan)
    row = 0
    while parts:
        p = parts.pop(0)
        n, k = p.arrays[0].shape
        data[row : row + n, :k] = p.arrays[0]
        row += n
    if log_time.size > 1 and (np.diff(log_time) < 0).any():
        o = np.argsort(log_time, kind='stable')
        log_time, data = log_time[o], data[o]
    return CommandSeries(topic, log_time, data)


def read_topics(bag: Bag, topics: Sequence[str],
                progress: Callable[[int], None] | None = None) -> dict[str, JointSeries | CommandSeries]:
    """Decode several topics of ``bag`` in one pass over its files.

    ``progress(n)`` is called after each batch of ``n`` messages is read.

    Raises:
        EmptyBagError: The bag holds no messages.
        DecodeError: A message does not deserialise.
    """
    if bag.message_count == 0:
        why = '; '.join(r.reason for r in bag.reports if r.truncated)
        raise EmptyBagError(f'bag {bag.path} holds no messages' + (f' (truncated: {why})' if why else ''))
    accs = {t: _Accumulator(bag, t) for t in topics}
    for fi, mf in enumerate(bag.files):
        owner = {cid: t for t in topics for f, cid in bag.topics[t].channels if f == fi}
        if owner:
            for cid, batch in mf.batches(owner):
                accs[owner[cid]].add(batch)
                if progress is not None:
                    progress(len(batch))
    out: dict[str, JointSeries | CommandSeries] = {}
    for t, acc in accs.items():
        acc.flush()
        if acc.msgtype == MULTI_ARRAY:
            out[t] = _merge_commands(acc.parts, t)
        else:
            out[t] = _merge_joint(acc.parts, t)
    return out
