"""rclpy's floor: minimal nodes wired as the loop is, doing nothing but the ROS work.

Each role has the real node's subscriptions, publications, timer rate, QoS and executor
(``EventsExecutor``), and the same real-time settings, but no law, no physics, no
bookkeeping: what it costs per tick is what rclpy and DDS cost.  ``--api plain`` builds
message objects (as a minimal example node would); ``--api raw`` publishes and takes
serialized bytes (as the project's nodes do).

    python bench/floor_nodes.py ROLE [ROLE ...] [--api plain|raw] [--controller timer|arrival]
                                [--relay-delay S] [--realtime PRIO] [--report FILE]

ROLE: plant, relay, controller, generator, recorder; several roles share one process and one executor,
as ``run --processes one`` composes the loop's nodes.  Runs until SIGINT/SIGTERM; with ``--report``, it
then writes how late each role's ticks ran, ``{role: {...}}`` (the nodes' Pacer rule: late by more than
a period is missed), and when the missed ones ran.  The controller steps on each joint state as it
arrives (``--controller arrival``, the real node's default ``trigger``), missing a deadline when the
state is more than a period old, as the real node counts; ``--controller timer`` gives it a timer of
its own.  The relay forwards at once; with ``--relay-delay S`` it holds each message S seconds and
releases it with ``delay_relay``'s own release (:mod:`delay_control.nodes.release`; its report: each
release's lateness), to tell what the release itself costs the loop.  ``--work ROLE=US,...`` gives a
role's callback that many microseconds of busy Python (wall time) before its publication, as the
real nodes' own Python takes, to tell what the loop's share of the executor thread costs it
(``bench/bench_floor_work.py``).
"""

from __future__ import annotations

import argparse
import json
import math
import struct
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.serialization import serialize_message
from rclpy.signals import SignalHandlerOptions
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

import numpy as np

from delay_control import realtime
from delay_control.nodes import release
from delay_control.nodes.gate import CountedPublisher
from delay_control.nodes.process import make_threads, make_executor, spin, stop_on_signals
from delay_control.nodes.pacing import Pacer
from delay_control.nodes.qos import QOS_PUB, QOS_SUB
from delay_control.nodes.scheduling import go_realtime
from delay_control.run.recorder import DEPTH

NAMES = ['joint1', 'joint2']
_STAMP = struct.Struct('<iI')
TOPICS = {'/joint_states': JointState, '/reference': JointTrajectory, '/effort_command': Float64MultiArray,
          '/effort_controller/commands': Float64MultiArray}


def _joint_state() -> JointState:
    return JointState(name=NAMES, position=[0.1, 0.2], velocity=[0.3, 0.4], effort=[0.5, 0.6])


def _reference() -> JointTrajectory:
    return JointTrajectory(joint_names=NAMES, points=[JointTrajectoryPoint(
        positions=[0.1, 0.2], velocities=[0.3, 0.4], accelerations=[0.5, 0.6], effort=[0.0, 0.0])])


class Floor(Node):
    """One role of the loop, minimal."""

    def __init__(self, role: str, raw: bool, arrival: bool = True, delay_s: float = 0.0, work_us: float = 0.0) -> None:
        super().__init__(f'floor_{role}')
        self._work_ns = round(work_us * 1000)
        self.raw = raw
        pub = {'plant': ('/joint_states', _joint_state), 'generator': ('/reference', _reference),
               'controller': ('/effort_command', lambda: Float64MultiArray(data=[1.0, 2.0]))}
        subs = {'plant': ['/effort_controller/commands'], 'controller': ['/joint_states', '/reference'],
                'relay': ['/effort_command']}
        arrival = arrival and role == 'controller'
        if role in pub:
            topic, make = pub[role]
            self._pub = self.create_publisher(TOPICS[topic], topic, QOS_PUB)
            self._make = make
            self._bytes = bytearray(serialize_message(make()))
            self._stamped = hasattr(make(), 'header')
            if not arrival:
                self._timer = self.create_timer(0.001, self._tick)
        self.pacer = Pacer(1000.0)
        self.lateness_ns = np.zeros(1 << 20, dtype=np.int64)  # 17 min of ticks; later ones are not kept
        self.at_ns = np.zeros(1 << 20, dtype=np.int64)  # each tick's wall-clock time
        self.ticks = 0
        # the start of every loop callback (timer tick, state arrival, relay input), monotonic: the
        # period the real nodes' LoopStats measures (nodes/pacing.py), for every role alike
        self.called_ns = np.zeros(1 << 20, dtype=np.int64)
        self.calls = 0
        for topic in subs.get(role, []):
            on_state = arrival and topic == '/joint_states'
            self.create_subscription(TOPICS[topic], topic, self._arrived if on_state else self._take, QOS_SUB,
                                     raw=raw or on_state)
        self._release: release.Release | None = None
        if role == 'relay':
            self._pub = self.create_publisher(Float64MultiArray, '/effort_controller/commands', QOS_PUB)
            if delay_s > 0:
                self._delay_ns, self._last_due = round(delay_s * 1e9), 0
                self._release = release.make(CountedPublisher(self._pub))
                self.create_timer(0.5, self._collect)
            self.create_subscription(Float64MultiArray, '/effort_command',
                                     self._hold if self._release else self._forward, QOS_SUB, raw=True)
        if role == 'recorder':
            qos = QoSProfile(depth=DEPTH, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
            for topic, cls in TOPICS.items():
                self.create_subscription(cls, topic, self._take, qos, raw=True)

    def _called(self) -> None:
        if self.calls < self.called_ns.size:
            self.called_ns[self.calls] = time.monotonic_ns()
        self.calls += 1

    def _tick(self) -> None:
        self._called()
        # as the nodes pace (nodes/base.py): the timer's clock, sample 0 on the timer's schedule; a
        # message per due sample, stamped with its sample time, as plant_sim stamps its states (the
        # controller's deadline counts from that stamp, so the plant's lateness is in it, as in the loop)
        now = time.time_ns()
        for k in self.pacer.due(now, self._timer.time_until_next_call() if self.pacer.t0_ns is None else None):
            if self.ticks < self.lateness_ns.size:
                self.lateness_ns[self.ticks] = now - self.pacer.time_ns(k)
                self.at_ns[self.ticks] = now
            self.ticks += 1
            self._send(self.pacer.time_ns(k))

    def _work(self) -> None:
        if self._work_ns:
            end = time.perf_counter_ns() + self._work_ns
            while time.perf_counter_ns() < end:
                pass

    def _send(self, stamp_ns: int) -> None:
        self._work()
        sec, nsec = divmod(stamp_ns, 1_000_000_000)
        if self.raw:
            if self._stamped:
                _STAMP.pack_into(self._bytes, 4, sec, nsec)
            self._pub.publish(bytes(self._bytes))
            return
        msg = self._make()
        if hasattr(msg, 'header'):
            msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec
        self._pub.publish(msg)

    def _take(self, msg: object) -> None:
        pass

    def _arrived(self, data: bytes) -> None:
        # the real controller's trigger: a step per joint state; late when the state is a period old
        self._called()
        now = time.time_ns()
        sec, nsec = _STAMP.unpack_from(data, 4)
        if self.ticks < self.lateness_ns.size:
            self.lateness_ns[self.ticks] = now - (sec * 1_000_000_000 + nsec)
            self.at_ns[self.ticks] = now
        self.ticks += 1
        self._work()
        if self.raw:
            self._pub.publish(bytes(self._bytes))
        else:
            self._pub.publish(self._make())

    def _forward(self, data: bytes) -> None:
        self._called()
        self._work()
        self._pub.publish(data)

    def _hold(self, data: bytes) -> None:
        # as delay_relay holds: due at arrival plus the delay, never before the one before
        self._called()
        now = time.time_ns()
        self._last_due = max(now + self._delay_ns, self._last_due)
        self._release.put(self._last_due, now, self._delay_ns, data, capacity=1 << 20)

    def _collect(self) -> None:
        """The releases' lateness (hold time minus delay) as the relay's ticks."""
        if self._release is None:
            return
        for late in self._release.collect().errors:
            if self.ticks < self.lateness_ns.size:
                self.lateness_ns[self.ticks] = late
                self.at_ns[self.ticks] = time.time_ns()  # collected, not released, then: a release's time is not kept
            self.ticks += 1

    def destroy_node(self) -> None:
        if self._release is not None:
            self._release.close()
            self._release = None
        super().destroy_node()

    def timing(self, warmup_s: float) -> dict[str, float]:
        """After the first ``warmup_s`` (discovery): ticks, missed, lateness p99 / max; the period.

        Beside the whole run's p99, the worst 1 s window's (1000 samples) lateness p99.  The period
        is the time between two starts of a loop callback, for every role (a timer's tick, a state's
        arrival at the controller, a command's at the relay), and its p99 in the worst 1 s window of
        the wall clock: what the real nodes' diagnostics report (a window a second, nodes/pacing.py).
        """
        self._collect()
        out: dict[str, float] = {'samples': 0, **self._period(warmup_s)}
        kept = slice(int(warmup_s * 1000), min(self.ticks, self.lateness_ns.size))
        late, at = self.lateness_ns[kept], self.at_ns[kept] * 1e-9
        if not late.size:
            return out
        window = 1000
        worst_late = max(np.percentile(late[i:i + window], 99) for i in range(0, late.size, window))
        out.update({'samples': int(late.size), 'missed': int((late > self.pacer.period_ns).sum()),
                    'lateness_p50_ms': float(np.percentile(late, 50)) / 1e6,
                    'lateness_p99_ms': float(np.percentile(late, 99)) / 1e6, 'lateness_max_ms': float(late.max()) / 1e6,
                    'lateness_p99_worst_window_ms': float(worst_late) / 1e6,
                    # when, on the wall clock (s): to set beside what else the machine did then
                    'span_s': [float(at[0]), float(at[-1])],
                    'missed_at_s': at[late > self.pacer.period_ns].tolist()})
        return out

    def _period(self, warmup_s: float) -> dict[str, float]:
        """The callbacks' period p99 in the worst whole 1 s window after ``warmup_s`` from the first call."""
        called = self.called_ns[:min(self.calls, self.called_ns.size)]
        called = called[called >= called[0] + round(warmup_s * 1e9)] if called.size else called
        if called.size < 2:
            return {}
        periods, window = np.diff(called), (called[1:] - called[0]) // 1_000_000_000
        edges = np.searchsorted(window, np.arange(1, int(window[-1]) + 1))
        worst = [np.percentile(w, 99) for w in np.split(periods, edges)[:-1] if w.size]  # the last: not whole
        return {'calls': int(called.size),
                'period_p99_worst_window_ms': float(max(worst)) / 1e6 if worst else math.nan}


def main() -> int:
    """Run one role until a signal."""
    p = argparse.ArgumentParser()
    p.add_argument('role', nargs='+', choices=('plant', 'relay', 'controller', 'generator', 'recorder'))
    p.add_argument('--api', choices=('plain', 'raw'), default='plain')
    p.add_argument('--controller', choices=('timer', 'arrival'), default='arrival')
    p.add_argument('--realtime', type=int, default=0, metavar='PRIO', help='SCHED_FIFO priority (0: none)')
    p.add_argument('--report', type=Path, help='on exit, write the timer\'s lateness here (JSON)')
    p.add_argument('--relay-delay', type=float, default=0.0, metavar='S',
                   help='the relay holds each message S seconds, released from a thread (0: forwards at once)')
    p.add_argument('--warmup', type=float, default=4.0, help='seconds of ticks the report leaves out')
    p.add_argument('--work', default='', metavar='ROLE=US,...', help='busy Python per callback, us, by role')
    args = p.parse_args()
    work = {r: float(us) for r, _, us in (kv.partition('=') for kv in args.work.split(',') if kv)}
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    realtime.die_with_parent(stop.set)
    nodes = [Floor(role, args.api == 'raw', args.controller == 'arrival', args.relay_delay, work.get(role, 0.0))
             for role in args.role]
    executor = make_executor()
    for node in nodes:
        executor.add_node(node)
    node = nodes[0]
    # at the default scheduler as the real processes are: the loop's thread the only one that preempts
    batch = 'all' if args.role == ['recorder'] else 'others'
    settings = (realtime.Settings(policy='fifo', priority=args.realtime, lock_memory=True, gc='freeze', cpu_latency=0,
                                  batch=batch) if args.realtime else realtime.Settings(batch=batch))
    make_threads(executor)
    go_realtime(settings, node.get_logger())
    try:
        spin(executor, stop=stop)
        if args.report:
            args.report.write_text(json.dumps({role: n.timing(args.warmup) for role, n in zip(args.role, nodes)
                                               if n.calls}))
    finally:
        executor.shutdown()
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
