"""The simulated two-link arm as a ROS node: ``joint_states`` out, ``effort_controller/commands`` in.

The core's ``rk4_hold`` integrates the arm with each command held over its period.  Wall clock:
a paced timer samples and holds; lockstep: one step per command, ``/clock`` published.
Topics, parameters, modes and faults: doc/plant_sim.md.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from delay_control import params as schema
from delay_control import sources, topics
from delay_control.core.integrate import rk4_hold
from delay_control.core.sensing import PlantSensing, from_params
from delay_control.nodes.base import LoopNode
from delay_control.nodes.diagnostics import ERROR, OK, WARN
from delay_control.nodes.pacing import Percentiles, window
from delay_control.nodes.process import run
from delay_control.nodes.qos import profile
from delay_control.nodes.stamps import steady_clock
from delay_control.wire import JointStateEncoder, WireError, decode_float64_array, encode_clock

#: Lockstep: wall time the graph must stay connected before stepping starts, s.
SETTLE = 0.5
#: Wall clock: the most samples a stall's catch-up integrates (10 s at 1 kHz; beyond, the arm stands still).
MAX_COAST = 10_000
_MODEL_PARAMS = {'fd', 'fs', 'torque_limit', 'torque_policy', 'disturbance_amplitude', 'disturbance_frequency',
                 'disturbance_phase'}


class PlantSim(LoopNode):
    """The arm: state out on ``joint_states``, torque in on ``effort_controller/commands``."""

    kind = 'plant_sim'

    def __init__(self, node_name: str = 'plant_sim', **kwargs: Any) -> None:
        super().__init__(node_name, schema.arm_params, schema.disturbance, **kwargs)
        v = self.params.values
        self.joint_names = list(v['joint_names'])
        self.period = 1.0 / self.rate_hz
        self.lockstep = v['clock_mode'] == 'lockstep'
        self.substeps = int(v['substeps'])
        self._load_model()
        #: what the controller sees and the motors add (sensing.*; off: the exact state and torque)
        self.sensing = PlantSensing(from_params(v), self.period)
        rk4_hold(self._p, self._dist, np.zeros(4), 0.0, self.period, 0.0, 0.0, 1)  # load the compiled kernel now
        #: ``[q1, q2, dq1, dq2]`` at sample ``k``.
        self.x = np.array([*v['initial_position'], *v['initial_velocity']], dtype=np.float64)
        self.k = 0
        self.aborted = False
        self.counters = {'commands': 0, 'bad_commands': 0, 'stale_steps': 0, 'clamped_steps': 0, 'coasted_steps': 0,
                         'placeholder_commands': 0, 'ignored_before_start': 0, 'ignored_after_end': 0}
        self._held = (0.0, 0.0)  # torque latched for the current period
        self._applied = (0.0, 0.0)  # torque applied over the period that just ended
        # wall mode: recent good commands (arrival time on the node clock, torque), oldest first
        self._cmds: deque[tuple[int, tuple[float, float]]] = deque(maxlen=256)
        self._last_latched = -1
        self._latency = window()
        self._new_problems = 0
        self._encoder = JointStateEncoder(self.joint_names)  # serialized: no message objects per tick
        self.max_steps = int(v['max_steps'])
        self.finished = False
        self.hold(self._final_counters)

        lock = self.lockstep
        self._state_pub = self.publisher(JointState, topics.JOINT_STATES.name, topics.JOINT_STATES.qos(lock))
        self._cmd_sub = self.sources.subscription(sources.watched(self.kind)[0], Float64MultiArray,
                                                  topics.APPLIED.name, self._on_command,
                                                  profile(topics.APPLIED.sub_qos(lock)), raw=True,
                                                  on_block=self._zero_torque)
        if self.lockstep:
            self.running = False
            self._ready_since: float | None = None
            self._published_mono = time.monotonic()
            self._waits = window()
            self._clock_pub = self.publisher(Clock, topics.CLOCK.name, topics.CLOCK.qos(lock))
            self._start_timer = self.create_timer(0.02, self._try_start, clock=steady_clock())
        else:
            self.running = True
            self.pace(self._on_timer)
        self.start_diagnostics()

    # --- parameters ------------------------------------------------------------------

    def _load_model(self) -> None:
        v = self.params.values
        self._p = schema.arm_params(v).as_array()
        self._dist = schema.disturbance(v).as_array()
        self._step: Callable[[float, float, float, float], None] | None = None  # on these arrays, bound at first use
        self._limit = tuple(float(a) for a in v['torque_limit'])
        self._abort_policy = v['torque_policy'] == 'abort'

    def _on_params(self, changed: set[str]) -> None:
        if changed & _MODEL_PARAMS:
            self._load_model()
        if 'torque_policy' in changed and self.aborted:
            self.aborted = False
            self.get_logger().info('torque_policy set: torque abort re-armed')

    # --- commands --------------------------------------------------------------------

    def _parse(self, data: tuple[float, ...] | None) -> tuple[float, float] | None:
        """Return the command, or ``None`` (counted and warned) if it is unusable."""
        if data is None:
            self.counters['bad_commands'] += 1
            self._new_problems += 1
            self.throttled('warning', 'undecodable', 'command dropped: undecodable message')
            return None
        n = len(self.joint_names)
        if len(data) != n:
            self.counters['bad_commands'] += 1
            self._new_problems += 1
            self.throttled('warning', 'length',
                           f'command dropped: {len(data)} values, expected {n} ({", ".join(self.joint_names)})')
            return None
        u1, u2 = float(data[0]), float(data[1])
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.counters['bad_commands'] += 1
            self._new_problems += 1
            self.throttled('warning', 'not finite', f'command dropped: not finite {[u1, u2]}')
            return None
        return u1, u2

    def _zero_torque(self, reason: str) -> None:  # noqa: ARG002 -- SourceWatch's on_block signature
        """A foreign command publisher: zero torque from this period on (also across a stall)."""
        self._held = (0.0, 0.0)

    def _limited(self, u: tuple[float, float]) -> tuple[float, float]:
        if self.aborted or self.sources.blocked:  # a foreign publisher: zero torque (nodes/sources.py)
            return 0.0, 0.0
        u1, u2 = u
        l1, l2 = self._limit
        if abs(u1) <= l1 and abs(u2) <= l2:
            return u1, u2
        if self._abort_policy:
            self.aborted = True
            self.get_logger().error(
                f'torque {[u1, u2]} beyond torque_limit {list(self._limit)} at sample {self.k}: '
                'aborted, applying zero torque from now on')
            self.diag.publish()  # tell a watching orchestrator now, not at the next period
            return 0.0, 0.0
        self.counters['clamped_steps'] += 1
        return min(max(u1, -l1), l1), min(max(u2, -l2), l2)

    def _on_command(self, raw: bytes) -> None:
        try:
            data: tuple[float, ...] | None = decode_float64_array(raw)
        except WireError:
            data = None
        if self.lockstep:
            self._lockstep_step(data)
            return
        u = self._parse(data)
        if u is None:
            return
        self.counters['commands'] += 1
        self._cmds.append((self._now(), u))

    # --- wall mode ---------------------------------------------------------------------

    def _on_timer(self) -> None:
        if not self.gate.running:
            return
        now = self._now()
        due = self.due(now)
        if due and due.start > self.k + 1:  # the pacer skipped samples (a stall longer than its burst)
            self._coast(due.start)
        for j in due:
            if j > 0:
                self._integrate((j - 1) * self.period)
            self.k = j
            stamp = self.pacer.time_ns(j)
            self._publish(stamp)
            self._latch(stamp, now)
        self.stats.steps(len(due))
        self.stats.done()

    def _coast(self, first: int) -> None:
        """Integrate the samples a stall made the pacer skip, unpublished: the arm does not stop when we do.

        Its physics goes on through the stall as a drive's arm would (with the torque held as each
        sample latches it: zero once ``command_timeout`` has passed); only the burst of stale states is
        not sent.  Bounded: at most :data:`MAX_COAST` samples are integrated (about 8 us each).
        """
        start = max(self.k + 1, first - MAX_COAST)
        for j in range(start, first):
            self._integrate((j - 1) * self.period)
            self.k = j
            self._latch(self.pacer.time_ns(j), self.pacer.time_ns(j))
        self.counters['coasted_steps'] += first - start

    def _latch(self, t_ns: int, now_ns: int) -> None:
        """Sample and hold at ``t_ns``: the newest command that had arrived by then drives the next period.

        (When a late tick catches up several samples, a command that arrived after a
        sample's time is not applied from that sample on: the delay never shrinks.)
        """
        cmds = self._cmds
        while len(cmds) > 1 and cmds[1][0] <= t_ns:
            cmds.popleft()
        if not cmds or cmds[0][0] > t_ns:
            u = (0.0, 0.0)
        elif t_ns - cmds[0][0] > self.params['command_timeout'] * 1e9:
            u = (0.0, 0.0)
            self.counters['stale_steps'] += 1
            self._new_problems += 1
            timeout = self.params['command_timeout']
            self.throttled('warning', 'command timeout', f'no command for more than command_timeout = {timeout} s: '
                           'zero torque')
        else:
            rx, u = cmds[0]
            if rx != self._last_latched:
                self._last_latched = rx
                self._latency.append(now_ns - rx)
        self._held = self._limited(u)

    def _integrate(self, t: float) -> None:
        u1, u2 = self.sensing.torque(self.k, self.x, *self._held)
        if self._step is None:
            bind = getattr(rk4_hold, 'bind', None)  # the compiled kernel, its arrays checked once
            p, dist, x, n = self._p, self._dist, self.x, self.substeps
            self._step = bind(p, dist, x, n) if bind is not None else (
                lambda t, h, u1, u2: rk4_hold(p, dist, x, t, h, u1, u2, n))
        self._step(t, self.period, u1, u2)
        self._applied = (u1, u2)

    def _publish(self, stamp: int) -> None:
        q1, q2, v1, v2 = self.sensing.measure(self.x)
        self._state_pub.publish(self._encoder.encode(stamp, (q1, q2), (v1, v2), self._applied))

    # --- lockstep ----------------------------------------------------------------------

    def sample_time_ns(self, k: int) -> int:
        """Lockstep: the sim time of sample ``k``, ns."""
        return round(k * 1e9 / self.rate_hz)

    def _try_start(self) -> None:
        if self.running or not self.gate.running:
            return
        subs = self._state_pub.get_subscription_count()
        pubs = self.count_publishers(self._cmd_sub.topic_name)
        clocks = self._clock_pub.get_subscription_count()
        now = time.monotonic()
        if subs < 1 or pubs < 1 or clocks < 1:
            self._ready_since = None
            self.throttled('info', 'waiting', f'lockstep: waiting for the loop (joint_states subscribers {subs}, '
                           f'command publishers {pubs}, /clock subscribers {clocks})')
            return
        if self._ready_since is None:
            self._ready_since = now
            return
        if now - self._ready_since < SETTLE:
            return
        self.destroy_timer(self._start_timer)
        self.running = True
        self.get_logger().info('lockstep: loop connected, stepping')
        self._publish_lockstep()

    def _publish_lockstep(self) -> None:
        self.sample_ns = stamp = self.sample_time_ns(self.k)
        self._clock_pub.publish(encode_clock(stamp))  # serialized: no message object per step
        self._publish(stamp)
        self._published_mono = time.monotonic()

    def _lockstep_step(self, data: tuple[float, ...] | None) -> None:
        if not self.running:
            self.counters['ignored_before_start'] += 1
            return
        if self.finished or self.gate.stopped:
            self.counters['ignored_after_end'] += 1
            return
        self.stats.tick()
        self._waits.append(int((time.monotonic() - self._published_mono) * 1e9))
        if data is not None and len(data) == 0:
            self.counters['placeholder_commands'] += 1
            u = (0.0, 0.0)
        else:
            got = self._parse(data)
            if got is None:
                u = (0.0, 0.0)
            else:
                self.counters['commands'] += 1
                u = got
        self._held = self._limited(u)
        self._integrate(self.k * self.period)
        self.k += 1
        self.stats.steps()
        self.stats.done()
        if self.max_steps and self.k >= self.max_steps:
            self.finished = True
            self.get_logger().info(f'lockstep: {self.k} samples done (max_steps): stepping stopped')
            self.diag.publish()  # the orchestrator waits for this
            return
        self._publish_lockstep()

    # --- diagnostics -------------------------------------------------------------------

    def _final_counters(self) -> dict[str, Any]:
        return {'samples': self.k, 'finished': self.finished, 'aborted': self.aborted, **self.counters}

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {'clock_mode': 'lockstep' if self.lockstep else 'wall', 'sample': self.k,
                                  'sim_time_s': self.k * self.period, 'finished': self.finished}
        values.update(self.loop_values(self.lockstep))
        values.update(self.counters)
        level, message = OK, 'running'
        if self.lockstep:
            values['command_wait'] = Percentiles('command_wait', self._waits)
            self._waits = window()
            waited = time.monotonic() - self._published_mono
            if not self.running:
                level, message = WARN, 'lockstep: waiting for the loop to connect'
            elif self.finished:
                message = f'lockstep: finished after {self.k} samples (max_steps)'
            elif waited > self.params['lockstep_timeout']:
                level, message = WARN, f'lockstep: no command came back for {waited:.1f} s (sample {self.k})'
                self.throttled('warning', 'no command back', message)
        else:
            values['command_latency'] = Percentiles('command_latency', self._latency)
            self._latency = window()
            if not self._cmds:
                message = 'running, no command received yet (zero torque)'
        if self._new_problems:
            level, message = WARN, f'{self._new_problems} bad or stale commands in the last period'
            self._new_problems = 0
        if self.aborted:
            level, message = ERROR, 'aborted: a command exceeded torque_limit; applying zero torque'
        return level, message, values


def main(args: list[str] | None = None) -> int:
    """Run the node (``--ros-args`` as usual)."""
    return run(PlantSim, args)


if __name__ == '__main__':
    raise SystemExit(main())
