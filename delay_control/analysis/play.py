"""``delay-control play``: publish a bag's serialised messages back into ROS with their timing.

What ``ros2 bag play`` does (not in a pip-only install): each message's CDR bytes are published at
the monotonic deadline ``start + (t - t_first) / rate`` (absolute: sleeping never accumulates
error), ``t`` being the log time or the stamp (``--timing``; ``auto``: stamps for a lockstep bag of
``run``, whose log times lag the steps).  A thread reads and decompresses chunks ahead of the loop;
``--clock`` publishes ``/clock`` (leaving out a recorded one).  Each topic's publisher uses the QoS
recorded for it.  The only module of the package that imports rclpy (lazily, inside :func:`play`).
"""

from __future__ import annotations

import os
import queue
import signal
import struct
import sys
import threading
import time
from collections.abc import Iterator, Sequence
from types import FrameType
from typing import Any

import numpy as np

from delay_control import topics
from delay_control.bag import Bag, Qos, open_bag
from delay_control.core.errors import ConfigError
from delay_control.nodes import messages
from delay_control.progress import Progress

from .errors import PlayError

NODE_NAME = 'delay_control_player'
CLOCK_TOPIC = topics.CLOCK.name
TIMINGS = ('auto', 'log', 'stamp')
#: Chunks decoded ahead of the publishing loop.
READ_AHEAD = 4
#: The interpreter's thread switch interval while playing, s.
GIL_SWITCH_S = 0.0002
_TIME_FIRST = ('std_msgs/msg/Header', 'builtin_interfaces/msg/Time')
_STAMP = struct.Struct('<iI')


def message_class(msgtype: str, topic: str = '') -> type:
    """Resolve ``pkg/msg/Name`` to the installed Python message class.

    Raises:
        PlayError: Malformed name, or the type is not installed.
    """
    try:
        return messages.message_class(msgtype)
    except ConfigError as err:
        where = f' (topic {topic})' if topic else ''
        raise PlayError(f'{err}{where}; leave the topic out with --topics') from None


def _qos(profiles: Sequence[Qos]) -> Any:
    # rclpy is loaded only when playing
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: PLC0415 -- see above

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


def stamped_topics(bag: Bag, topics: Sequence[str]) -> set[str]:
    """The topics whose messages begin with a header or a time (a stamp right after the CDR header)."""
    out = set()
    for t in topics:
        fields = bag.typestore.fielddefs.get(bag.topics[t].msgtype, ((), ()))[1]
        if fields and fields[0][1][1] in _TIME_FIRST:
            out.add(t)
    return out


def resolve_timing(bag: Bag, timing: str) -> str:
    """``log`` or ``stamp`` for ``timing`` (``auto``: stamps for a lockstep bag of ``run``)."""
    if timing not in TIMINGS:
        raise PlayError(f'--timing must be one of {", ".join(TIMINGS)}, got {timing!r}')
    if timing != 'auto':
        return timing
    from .configured import configured  # noqa: PLC0415 -- only --timing auto needs the configuration

    return 'stamp' if configured(bag.config).clock == 'lockstep' else 'log'


def _blocks(bag: Bag, topics: Sequence[str], by_stamp: set[str]) -> Iterator[list[tuple[int, str, bytes]]]:
    """Per chunk, ``(t_ns, topic, cdr)`` sorted by ``t`` (stable); chunks in file order."""
    for fi, mf in enumerate(bag.files):
        owner = {cid: t for t in topics for f, cid in bag.topics[t].channels if f == fi}
        if not owner:
            continue
        wanted = np.array(sorted(owner), dtype=np.uint16)
        for batch in mf.all_messages():
            rows = np.flatnonzero(np.isin(batch.channel, wanted))
            if rows.size == 0:
                continue
            block = []
            for i in rows.tolist():
                topic, data = owner[int(batch.channel[i])], batch.payload(i)
                if topic in by_stamp and len(data) >= 12:
                    sec, nsec = _STAMP.unpack_from(data, 4)
                    t = sec * 1_000_000_000 + nsec
                else:
                    t = int(batch.log_time[i])
                block.append((t, topic, data))
            block.sort(key=lambda m: m[0])
            yield block


class _ReadAhead:
    """Iterates over :func:`_blocks` filled by a thread, :data:`READ_AHEAD` chunks ahead."""

    _END = object()

    def __init__(self, blocks: Iterator[list[tuple[int, str, bytes]]]) -> None:
        self._q: queue.Queue[Any] = queue.Queue(maxsize=READ_AHEAD)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._fill, args=(blocks,), name='play-reader', daemon=True)
        self._thread.start()

    def fill(self, timeout_s: float = 10.0) -> None:
        """Wait until the reader is :data:`READ_AHEAD` chunks ahead (or done): it then competes less at the start."""
        end = time.monotonic() + timeout_s
        while not self._q.full() and self._thread.is_alive() and time.monotonic() < end:
            time.sleep(0.005)

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._q.put(item, timeout=0.1)
                return True
            except queue.Full:
                continue
        return False

    def _fill(self, blocks: Iterator[list[tuple[int, str, bytes]]]) -> None:
        try:
            for block in blocks:
                if not self._put(block):
                    return
        except BaseException as err:  # noqa: BLE001 - handed to the publishing thread
            self._put(err)
            return
        self._put(self._END)

    def __iter__(self) -> Iterator[list[tuple[int, str, bytes]]]:
        while True:
            item = self._q.get()
            if item is self._END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item

    def close(self) -> None:
        """Stop the reader (it ends within 0.1 s)."""
        self._stop.set()


class _Count:
    """Messages published so far and how late the latest was at most (kept across loops, read on Ctrl-C)."""

    __slots__ = ('n', 'late_max', 'late_1ms')

    def __init__(self) -> None:
        self.n = 0
        self.late_max = 0.0
        self.late_1ms = 0

    def sent(self, late_s: float, bar: Progress) -> None:
        """Count one message published ``late_s`` after its deadline; show it on ``bar``."""
        self.n += 1
        if late_s > self.late_max:
            self.late_max = late_s
        if late_s > 1e-3:
            self.late_1ms += 1
        bar.set(self.n, late=f'max {self.late_max * 1e3:.2f} ms, {self.late_1ms} over 1 ms')


def _sleep_until(deadline: float) -> None:
    remaining = deadline - time.monotonic()
    if remaining > 0:
        time.sleep(remaining)


def _raise_interrupt(signum: int, frame: FrameType | None) -> None:  # noqa: ARG001 -- the signature signal.signal calls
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
    timing: str = 'auto',
    quiet: bool = False,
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
        timing: ``log``, ``stamp`` or ``auto`` (see module doc).
        quiet: No progress line on stderr (messages sent of all, rate, lateness so far).

    Raises:
        PlayError: Unknown topic, type not installed, rclpy not available.
    """
    if not rate > 0:
        raise PlayError(f'--rate must be positive, got {rate}')
    bag = open_bag(path)
    chosen, notes = select_topics(bag, topics, clock_hz is not None)
    timing = resolve_timing(bag, timing)
    by_stamp = stamped_topics(bag, chosen) if timing == 'stamp' else set()
    classes = {t: message_class(bag.topics[t].msgtype, t) for t in chosen}
    try:
        import rclpy  # noqa: PLC0415 -- rclpy is optional: a clear error without it
        from rclpy.signals import SignalHandlerOptions  # noqa: PLC0415 -- rclpy is optional: a clear error without it
    except ImportError as err:
        raise PlayError(f'play needs rclpy (ROS 2 Python): {err}') from None

    args = ['--ros-args', *ros_args] if ros_args else None
    # rclpy's own SIGINT handler would shut the context down under our feet: Ctrl-C is a
    # KeyboardInterrupt here, SIGTERM too, and the node is then destroyed in order.
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    previous = signal.signal(signal.SIGTERM, _raise_interrupt)
    node = None
    sent = _Count()
    try:
        node = rclpy.create_node(NODE_NAME)
        pubs = {t: node.create_publisher(classes[t], t, _qos(bag.topics[t].qos)) for t in chosen}
        clock_pub = None
        clock_msg: Any = None
        if clock_hz is not None:
            from rosgraph_msgs.msg import Clock  # noqa: PLC0415 -- a ROS message: loaded only when playing

            clock_pub = node.create_publisher(Clock, CLOCK_TOPIC, 10)
            clock_msg = Clock()
        for note in notes:
            print(f'play: {note}', file=sys.stderr)
        if wait_s > 0:
            _wait_for_subscribers(pubs, clock_pub, wait_s)
        total = sum(bag.topics[t].message_count for t in chosen)
        print(f'play: {bag.path}: {total} messages on {len(chosen)} topic(s) ({", ".join(chosen)}), '
              f'{bag.duration_ns * 1e-9:.3f} s at rate {rate:g}, timed by '
              + ('stamps' if timing == 'stamp' else 'log times')
              + (f', /clock at {clock_hz:g} Hz' if clock_hz else ''), flush=True)
        with Progress('play', total=None if loop else total, unit='msgs', quiet=quiet) as bar:
            while True:
                if delay_s > 0:
                    time.sleep(delay_s)
                _play_once(bag, chosen, by_stamp, pubs, clock_pub, clock_msg, rate, clock_hz, sent, bar)
                if not loop:
                    break
        _drain(list(pubs.values()) + ([clock_pub] if clock_pub is not None else []))
        print(f'play: done, {sent.n} messages published', flush=True)
        return 0
    except KeyboardInterrupt:
        print(f'play: interrupted after {sent.n} messages', file=sys.stderr, flush=True)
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
    from rclpy.duration import Duration  # noqa: PLC0415 -- rclpy is loaded only when playing

    end = time.monotonic() + timeout_s
    for pub in pubs:
        left = max(end - time.monotonic(), 0.0)
        pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))


def _set_clock(msg: Any, ns: int) -> None:
    msg.clock.sec, msg.clock.nanosec = divmod(max(int(ns), 0), 1_000_000_000)


def _play_once(
    bag: Bag, topics: Sequence[str], by_stamp: set[str], pubs: dict[str, Any], clock_pub: Any, clock_msg: Any,
    rate: float, clock_hz: float | None, sent: _Count, bar: Progress,
) -> None:
    reader = _ReadAhead(_blocks(bag, topics, by_stamp))
    switch = sys.getswitchinterval()
    # the reader thread holds the GIL for up to this long when the loop wakes (default 5 ms)
    sys.setswitchinterval(GIL_SWITCH_S)
    try:
        reader.fill()
        blocks = iter(reader)
        block = next(blocks, None)
        if block is None:
            return
        # log times count from the bag's start (as ros2 bag play); stamps from the first one
        first = min(m[0] for m in block) if by_stamp else bag.start_ns
        wall0 = time.monotonic()
        tick = 1.0 / clock_hz if clock_hz else 0.0
        next_clock = wall0
        scale = 1e-9 / rate

        def clocks_until(deadline: float) -> None:
            nonlocal next_clock
            while next_clock <= deadline:
                _sleep_until(next_clock)
                _set_clock(clock_msg, first + round((next_clock - wall0) * rate * 1e9))
                clock_pub.publish(clock_msg)
                next_clock += tick

        while block is not None:
            for t, topic, data in block:
                deadline = wall0 + (t - first) * scale
                if clock_pub is not None:
                    clocks_until(deadline)
                _sleep_until(deadline)
                pubs[topic].publish(data)
                sent.sent(time.monotonic() - deadline, bar)
            block = next(blocks, None)
        if clock_pub is not None:
            # the end of the bag as the last clock value
            _set_clock(clock_msg, bag.end_ns)
            clock_pub.publish(clock_msg)
    finally:
        reader.close()
        sys.setswitchinterval(switch)
