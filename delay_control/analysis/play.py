"""``delay-control play``: publish a bag's serialised messages back into ROS with their timing.

What ``ros2 bag play`` does (not available in a pip-only install): every
message of the chosen topics is published as recorded (its CDR bytes, through
an rclpy publisher of its type, ``publisher.publish(raw_bytes)``), at the wall
time ``start + (log_time - first log time) / rate``.  Times are absolute
deadlines, so sleeping never accumulates error; a late message is published at
once and the next deadlines are unchanged.  ``--clock`` publishes ``/clock``
(``rosgraph_msgs/Clock``) with the playback time at a fixed rate (ros2 bag's
``--clock`` default: 40 Hz), and leaves out a ``/clock`` topic recorded in the
bag (it would contradict the generated one).  Each topic's publisher uses the
QoS profile recorded for it.

The bag is read chunk by chunk as it plays: memory stays at one chunk.
This is the only module of the package that imports rclpy (lazily, inside :func:`play`).
"""

from __future__ import annotations

import importlib
import os
import signal
import sys
import time
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import Any

import numpy as np

from delay_control.bag import Bag, Qos, open_bag

from .errors import PlayError

NODE_NAME = 'delay_control_player'
CLOCK_TOPIC = '/clock'


def message_class(msgtype: str, topic: str = '') -> type:
    """Resolve ``pkg/msg/Name`` to the installed Python message class.

    Raises:
        PlayError: Malformed name, or the type is not installed.
    """
    parts = msgtype.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    where = f' of topic {topic}' if topic else ''
    if len(parts) != 3 or not all(parts):
        raise PlayError(f'message type {msgtype!r}{where} is not of the form pkg/msg/Name')
    try:
        return getattr(importlib.import_module(f'{parts[0]}.{parts[1]}'), parts[2])  # type: ignore[no-any-return]
    except (ImportError, AttributeError) as err:
        raise PlayError(f'message type {msgtype}{where} is not installed ({err}); '
                        'leave the topic out with --topics') from None


def _qos(profiles: Sequence[Qos]) -> Any:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    q = profiles[0] if profiles else Qos()
    return QoSProfile(
        history=HistoryPolicy.KEEP_ALL if q.history == 'keep_all' else HistoryPolicy.KEEP_LAST,
        depth=max(int(q.depth), 10),
        reliability=ReliabilityPolicy.BEST_EFFORT if q.reliability == 'best_effort' else ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if q.durability == 'transient_local' else DurabilityPolicy.VOLATILE,
    )


def select_topics(bag: Bag, topics: Sequence[str] | None, clock: bool) -> tuple[list[str], list[str]]:
    """The topics to play and notes on what was left out.

    Raises:
        PlayError: A requested topic is not in the bag.
    """
    notes: list[str] = []
    if topics:
        # 'joint_states' also names '/joint_states' (and the other way round)
        named = [next((c for c in (t, '/' + t.lstrip('/'), t.lstrip('/')) if c in bag.topics), t) for t in topics]
        missing = [t for t in named if t not in bag.topics]
        if missing:
            raise PlayError(f'topic(s) {", ".join(missing)} not in bag {bag.path}; it has: '
                            f'{", ".join(sorted(bag.topics)) or "none"}')
        chosen = list(dict.fromkeys(named))
    else:
        chosen = [t for t in sorted(bag.topics) if bag.topics[t].message_count]
    if clock and CLOCK_TOPIC in chosen:
        chosen.remove(CLOCK_TOPIC)
        notes.append(f'the recorded {CLOCK_TOPIC} is not played: --clock publishes it from the log times')
    if not chosen:
        raise PlayError(f'bag {bag.path}: no messages to play')
    return chosen, notes


def _messages(bag: Bag, topics: Sequence[str]) -> Iterator[tuple[str, int, bytes]]:
    """``(topic, log_ns, cdr)`` in log-time order within each chunk, chunks in file order."""
    for fi, mf in enumerate(bag.files):
        owner = {cid: t for t in topics for f, cid in bag.topics[t].channels if f == fi}
        if not owner:
            continue
        wanted = np.array(sorted(owner), dtype=np.uint16)
        for batch in mf.all_messages():
            rows = np.flatnonzero(np.isin(batch.channel, wanted))
            if rows.size == 0:
                continue
            rows = rows[np.argsort(batch.log_time[rows], kind='stable')]
            for i in rows.tolist():
                yield owner[int(batch.channel[i])], int(batch.log_time[i]), batch.payload(i)


def _sleep_until(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001
    raise KeyboardInterrupt


def play(
    path: str | os.PathLike[str],
    *,
    rate: float = 1.0,
    topics: Sequence[str] | None = None,
    loop: bool = False,
    clock_hz: float | None = None,
    delay_s: float = 0.0,
    wait_s: float = 0.0,
    ros_args: Sequence[str] = (),
) -> int:
    """Play a bag (see module doc); return the exit code (0 done, 130 interrupted).

    Args:
        path: The bag.
        rate: Speed factor (2: twice as fast).
        topics: Only these topics (default: all with messages).
        loop: Start again at the end, until interrupted.
        clock_hz: Publish ``/clock`` at this rate (``None``: not at all).
        delay_s: Wait this long before playing (each loop).
        wait_s: Wait up to this long until every topic has a subscriber.
        ros_args: Extra ``--ros-args`` for rclpy (remaps, ...).

    Raises:
        PlayError: Unknown topic, type not installed, rclpy not available.
    """
    if not rate > 0:
        raise PlayError(f'--rate must be positive, got {rate}')
    bag = open_bag(path)
    chosen, notes = select_topics(bag, topics, clock_hz is not None)
    classes = {t: message_class(bag.topics[t].msgtype, t) for t in chosen}
    try:
        import rclpy
        from rclpy.signals import SignalHandlerOptions
    except ImportError as err:
        raise PlayError(f'play needs rclpy (ROS 2 Python): {err}') from None

    args = ['--ros-args', *ros_args] if ros_args else None
    # rclpy's own SIGINT handler would shut the context down under our feet: Ctrl-C is a
    # KeyboardInterrupt here, SIGTERM too, and the node is then destroyed in order.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    published = 0
    try:
        node = rclpy.create_node(NODE_NAME)
        pubs = {t: node.create_publisher(classes[t], t, _qos(bag.topics[t].qos)) for t in chosen}
        clock_pub = None
        clock_msg: Any = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock

            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
            clock_msg = Clock()
        for note in notes:
            print(f'play: {note}', file=sys.stderr)
        if wait_s > 0:
            _wait_for_subscribers(pubs, clock_pub, wait_s)
        total = sum(bag.topics[t].message_count for t in chosen)
        print(f'play: {bag.path}: {total} messages on {len(chosen)} topic(s) ({", ".join(chosen)}), '
              f'{bag.duration_ns * 1e-9:.3f} s at rate {rate:g}' + (f', /clock at {clock_hz:g} Hz' if clock_hz else ''),
              flush=True)
        while True:
            if delay_s > 0:
                time.sleep(delay_s)
            published += _play_once(bag, chosen, pubs, clock_pub, clock_msg, rate, clock_hz)
            if not loop:
                break
        _drain(list(pubs.values()) + ([clock_pub] if clock_pub is not None else []))
        print(f'play: done, {published} messages published', flush=True)
        return 0
    except KeyboardInterrupt:
        print(f'play: interrupted after {published} messages', file=sys.stderr, flush=True)
        return 130
    finally:
        signal.signal(signal.SIGTERM, previous)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _wait_for_subscribers(pubs: dict[str, Any], clock_pub: Any, wait_s: float) -> None:
    end = time.monotonic() + wait_s
    every = dict(pubs, **({CLOCK_TOPIC: clock_pub} if clock_pub is not None else {}))
    while True:
        lacking = [t for t, p in every.items() if p.get_subscription_count() == 0]
        if not lacking:
            return
        if time.monotonic() > end:
            print(f'play: no subscriber after {wait_s:g} s on {", ".join(lacking)}; playing anyway', file=sys.stderr)
            return
        time.sleep(0.02)


def _drain(pubs: Sequence[Any], timeout_s: float = 0.5) -> None:
    """Give reliable subscribers a moment to acknowledge everything (else the last messages die with the node).

    Usually done in milliseconds; a writer may also learn of the acks only at its next
    heartbeat (seconds), hence the short overall bound.
    """
    from rclpy.duration import Duration

    end = time.monotonic() + timeout_s
    for pub in pubs:
        left = max(end - time.monotonic(), 0.0)
        pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def _set_clock(msg: Any, ns: int) -> None:
    msg.clock.sec, msg.clock.nanosec = divmod(max(int(ns), 0), 1_000_000_000)


def _play_once(
    bag: Bag, topics: Sequence[str], pubs: dict[str, Any], clock_pub: Any, clock_msg: Any, rate: float,
    clock_hz: float | None,
) -> int:
    first = bag.start_ns
    wall0 = time.monotonic()
    tick = 1.0 / clock_hz if clock_hz else 0.0
    next_clock = wall0
    count = 0

    def clocks_until(deadline: float) -> None:
        nonlocal next_clock
        while next_clock <= deadline:
            _sleep_until(next_clock)
            _set_clock(clock_msg, first + round((next_clock - wall0) * rate * 1e9))
            clock_pub.publish(clock_msg)
            next_clock += tick

    for topic, log_ns, data in _messages(bag, topics):
        deadline = wall0 + (log_ns - first) * 1e-9 / rate
        if clock_pub is not None:
            clocks_until(deadline)
        _sleep_until(deadline)
        pubs[topic].publish(data)
        count += 1
    if clock_pub is not None:
        # the end of the bag as the last clock value
        _set_clock(clock_msg, bag.end_ns)
        clock_pub.publish(clock_msg)
    return count
