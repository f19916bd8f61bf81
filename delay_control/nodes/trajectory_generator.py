"""The desired trajectory as a ROS node: ``reference`` (trajectory_msgs/JointTrajectory), one point each.

Wall clock: a paced timer, ``t = 0`` at the first tick, each sample published ``lead`` ahead of its
time; lockstep: one reference per ``/clock``.
Topics, parameters and modes: doc/trajectory_generator.md.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from delay_control import params as schema
from delay_control import topics
from delay_control.nodes.base import LoopNode
from delay_control.nodes.diagnostics import OK, WARN
from delay_control.nodes.process import run
from delay_control.nodes.qos import profile
from delay_control.wire import TrajectoryEncoder, WireError, decode_stamp

_PROFILE = {'profile', 'amplitude', 'omega', 'ramp', 'offset', 'phase'}
#: The trajectory is evaluated this many samples at a time (one vectorised call, by the node's worker,
#: ahead of its use): as cheap per sample as 1000 (about 1.2 us), and each call holds the worker, and
#: the GIL, a fifth as long (bench/bench_generator.py).
CHUNK = 200


class TrajectoryGenerator(LoopNode):
    """Publishes the reference trajectory."""

    kind = 'trajectory_generator'

    def __init__(self, node_name: str = 'trajectory_generator', **kwargs: Any) -> None:
        super().__init__(node_name, schema.trajectory, **kwargs)
        v = self.params.values
        self.joint_names = list(v['joint_names'])
        self.lockstep = v['clock_mode'] == 'lockstep'
        self.profile = schema.trajectory(v)
        self._lead = round(v['lead'] * self.rate_hz)  # wall: samples published ahead of their time
        self.t0_ns: int | None = None
        self.published = 0
        self._encoder = TrajectoryEncoder(self.joint_names)  # serialized: no message objects per tick
        self._chunk_start = -1
        self._chunk: list[tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]] = []
        self._ahead: tuple[Any, int, list[Any]] | None = None  # (profile, first sample, chunk) from the worker
        self.hold(lambda: {'published': self.published})
        self._pub = self.publisher(JointTrajectory, topics.REFERENCE.name, topics.REFERENCE.qos(self.lockstep))
        if self.lockstep:
            self._clock_sub = self.create_subscription(Clock, topics.CLOCK.name, self._on_clock,
                                                       profile(topics.CLOCK.sub_qos(True)), raw=True)
        else:
            self.pace(self._on_timer)
        self.start_diagnostics()

    def _on_params(self, changed: set[str]) -> None:
        if changed & _PROFILE:
            self.profile = schema.trajectory(self.params.values)
            self._chunk_start = -1

    def _send(self, stamp: int, q: Any, dq: Any, ddq: Any) -> None:
        self._pub.publish(self._encoder.encode(stamp, q, dq, ddq))
        self.published += 1

    def _sample(self, k: int) -> tuple[tuple[float, ...], tuple[float, ...], tuple[float, ...]]:
        """The reference at sample ``k`` (t = k / rate), from a chunk evaluated in one call.

        The worker evaluates the next chunk while this one is used (a tick that evaluated one took
        0.2-1.4 ms, and in a composed process every node's callback waited behind it).
        """
        i = k - self._chunk_start
        if self._chunk_start < 0 or not 0 <= i < len(self._chunk):
            ahead, self._ahead = self._ahead, None
            fresh = ahead is not None and ahead[0] is self.profile and ahead[1] == k
            self._chunk = ahead[2] if fresh else self._chunk_at(k)
            self._chunk_start, i = k, 0
            self.worker.submit(self._prefetch, self.profile, k + CHUNK)
        return self._chunk[i]

    def _chunk_at(self, k: int, profile: Any = None) -> list[tuple[tuple[float, ...], ...]]:
        ref = (profile or self.profile).evaluate(np.arange(k, k + CHUNK) / self.rate_hz)
        return list(zip(map(tuple, ref.q.tolist()), map(tuple, ref.dq.tolist()), map(tuple, ref.ddq.tolist())))

    def _prefetch(self, profile: Any, k: int) -> None:
        """In the worker: the chunk from sample ``k`` of ``profile`` (used only if that is still the profile)."""
        self._ahead = (profile, k, self._chunk_at(k, profile))

    def _on_timer(self) -> None:
        if not self.gate.running:
            return
        due = self.due(self._now())
        lead = self._lead
        if self.t0_ns is None:
            self.t0_ns = self.pacer.t0_ns
            due = range(due.start - lead, due.stop)  # the first tick: the samples up to its lead too
        for k in due:
            self._send(self.pacer.time_ns(k + lead), *self._sample(k + lead))
        self.stats.steps(len(due))
        self.stats.done()

    def _on_clock(self, data: bytes) -> None:
        if self.gate.stopped:
            return
        try:
            now = decode_stamp(data)
        except WireError as exc:
            self.throttled('error', 'clock', f'/clock: {exc}: tick ignored')
            return
        self.sample_ns = now
        if self.t0_ns is None:
            self.t0_ns = now
        self.stats.tick()
        self.stats.steps()
        elapsed = now - self.t0_ns
        k = round(elapsed * self.rate_hz * 1e-9)
        if round(k * 1e9 / self.rate_hz) == elapsed:  # on our sample grid (the plant's rule): from the chunk
            self._send(now, *self._sample(k))
        else:  # a clock of another rate
            ref = self.profile.evaluate(elapsed * 1e-9)
            self._send(now, ref.q.tolist(), ref.dq.tolist(), ref.ddq.tolist())
        self.stats.done()

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {'clock_mode': self.params['clock_mode'], 'profile': self.params['profile'],
                                  'published': self.published}
        values.update(self.loop_values(self.lockstep))
        if self.lockstep and self.t0_ns is None:
            return WARN, 'lockstep: waiting for /clock', values
        return OK, 'publishing', values


def main(args: list[str] | None = None) -> int:
    """Run the node (``--ros-args`` as usual)."""
    return run(TrajectoryGenerator, args)


if __name__ == '__main__':
    raise SystemExit(main())
