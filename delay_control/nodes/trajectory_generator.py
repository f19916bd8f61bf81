"""The desired trajectory as a ROS node: ``reference`` (trajectory_msgs/JointTrajectory).

Each message has one point (positions, velocities, accelerations from the core's
``SineProfile``, the paper's by default) for ``joint_names``; ``effort`` is zeros (no
feed-forward; an empty array would be serialized with a padding rosbags cannot read);
``header.stamp`` is the time the point is for, ``time_from_start`` is zero.

clock_mode=wall
    A paced timer at ``rate_hz`` (exact long-run rate): sample ``k`` is stamped
    ``t0 + k / rate_hz`` - at most one period before the time it is published - and
    evaluated at ``k / rate_hz``; ``t = 0`` is the first tick.
clock_mode=lockstep
    One reference per ``/clock`` message, stamped with that clock time and evaluated at
    ``t = clock - first clock`` (the first /clock message is ``t = 0``).  Reliable,
    keep_last 1000, so none is lost.

Orchestrated runs (:class:`~delay_control.nodes._common.RunGate`): with ``start_paused``
nothing is published before ``~/start`` (wall: the first tick after it is ``t = 0``);
``~/stop`` ends publishing and replies with the exact counts.

A change of the profile parameters applies from the next sample (time is not reset).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rclpy.node import Node
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from delay_control import params as schema
from delay_control.core.errors import ConfigError
from delay_control.diagnostic_names import TASKS
from delay_control.nodes._common import (
    OK,
    QOS_LOCKSTEP,
    QOS_PUB,
    WARN,
    Diagnostics,
    LoopStats,
    Pacer,
    RunGate,
    SchemaParams,
    now_ns,
    run,
    stamp_ns,
)
from delay_control.wire import TrajectoryEncoder

_PROFILE = {'profile', 'amplitude', 'omega', 'ramp', 'offset', 'phase'}
#: Wall mode evaluates the trajectory this many samples at a time (one vectorised call).
CHUNK = 1000


def _validate(values: dict[str, Any]) -> str | None:
    try:
        schema.trajectory(values)
    except ConfigError as err:
        return f'trajectory_generator: {err}'
    return None


class TrajectoryGenerator(Node):
    """Publishes the reference trajectory."""

    def __init__(self, node_name: str = 'trajectory_generator', **kwargs: Any) -> None:
        super().__init__(node_name, **kwargs)
        self.params = SchemaParams(self, 'trajectory_generator', validate=_validate, on_change=self._on_params)
        v = self.params.values
        self.joint_names = list(v['joint_names'])
        self.rate_hz = float(v['rate_hz'])
        self.lockstep = v['clock_mode'] == 'lockstep'
        self.profile = schema.trajectory(v)
        self.t0_ns: int | None = None
        self.published = 0
        self._encoder = TrajectoryEncoder(self.joint_names)  # serialized: no message objects per tick
        self._chunk_start = -1
        self._chunk: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = []
        self.stats = LoopStats()
        self.gate = RunGate(self, bool(v['start_paused']), counters=lambda: {'published': self.published})
        self._pub = self.gate.publisher(
            self.create_publisher(JointTrajectory, 'reference', QOS_LOCKSTEP if self.lockstep else QOS_PUB))
        if self.lockstep:
            self._clock_sub = self.create_subscription(Clock, '/clock', self._on_clock, QOS_LOCKSTEP)
        else:
            self.pacer = Pacer(self.rate_hz)
            self._now = now_ns(self)
            self._timer = self.create_timer(1.0 / self.rate_hz, self._on_timer)
        self.diag = Diagnostics(self, v['diagnostics_period'], self._status, gate=self.gate,
                                task=TASKS['trajectory_generator'])

    def _on_params(self, changed: set[str]) -> None:
        if changed & _PROFILE:
            self.profile = schema.trajectory(self.params.values)
            self._chunk_start = -1
        if 'diagnostics_period' in changed:
            self.diag.set_period(self.params['diagnostics_period'])

    def _send(self, stamp: int, t: float) -> None:
        ref = self.profile.evaluate(t)
        self._pub.publish(self._encoder.encode(stamp, ref.q.tolist(), ref.dq.tolist(), ref.ddq.tolist()))
        self.published += 1

    def _sample(self, k: int) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The reference at sample ``k`` (t = k / rate), from a chunk evaluated in one call."""
        i = k - self._chunk_start
        if self._chunk_start < 0 or not 0 <= i < len(self._chunk):
            self._chunk_start, i = k, 0
            ref = self.profile.evaluate(np.arange(k, k + CHUNK) / self.rate_hz)
            self._chunk = list(zip(map(tuple, ref.q.tolist()), map(tuple, ref.dq.tolist()),
                                   map(tuple, ref.ddq.tolist())))
        return self._chunk[i]

    def _on_timer(self) -> None:
        if not self.gate.running:
            return
        now = self._now()
        self.stats.tick()
        due = self.pacer.due(now, self._timer.time_until_next_call() if self.pacer.t0_ns is None else None)
        if self.t0_ns is None:
            self.t0_ns = self.pacer.t0_ns
        for k in due:
            q, dq, ddq = self._sample(k)
            self._pub.publish(self._encoder.encode(self.pacer.time_ns(k), q, dq, ddq))
            self.published += 1
        self.stats.steps(len(due))
        self.stats.done()

    def _on_clock(self, msg: Clock) -> None:
        if self.gate.stopped:
            return
        now = stamp_ns(msg.clock)
        if self.t0_ns is None:
            self.t0_ns = now
        self.stats.tick()
        self.stats.steps()
        self._send(now, (now - self.t0_ns) * 1e-9)
        self.stats.done()

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {'clock_mode': self.params['clock_mode'], 'profile': self.params['profile'],
                                  'published': self.published}
        values.update(self.stats.report())
        values['missed_deadlines'] = 0 if self.lockstep else self.pacer.missed
        if self.lockstep and self.t0_ns is None:
            return WARN, 'lockstep: waiting for /clock', values
        return OK, 'publishing', values


def main(args: list[str] | None = None) -> int:
    """Run the node (``--ros-args`` as usual)."""
    return run(TrajectoryGenerator, args)


if __name__ == '__main__':
    raise SystemExit(main())
