"""The paper's controllers (PID, PD, PID+CTR, PD+CTR) as a ROS node.

``joint_states`` and ``reference`` in (joints matched by name), ``effort_command`` out, one per
step, and ``~/step_info`` (what each step was computed from, for ``replay``).  Wall clock: one step
per joint state as it arrives (``trigger: arrival``, the drive paces the loop) or a paced timer on the
newest inputs (``timer``); lockstep: one step per state.  Topics, parameters, modes and the
fault handling (zero commands, the predictor window, zero torque on shutdown):
doc/predictor_controller.md.
"""

from __future__ import annotations

import math
from math import isfinite
from collections import OrderedDict, deque
from typing import Any

from rclpy.duration import Duration
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64MultiArray, MultiArrayDimension
from trajectory_msgs.msg import JointTrajectory

from delay_control import params as schema
from delay_control import sources, step_log, topics
from delay_control.core.controllers import GAIN_NAMES, KINDS, Controller
from delay_control.core.delay_estimator import DelayEstimator
from delay_control.nodes.base import LoopNode
from delay_control.nodes.diagnostics import ERROR, OK, WARN
from delay_control.nodes.pacing import BEHIND_SHARE, Percentiles, window
from delay_control.nodes.process import run
from delay_control.nodes.scheduling import REFUSED
from delay_control.nodes.qos import profile
from delay_control.wire import Float64ArrayEncoder, JointStateDecoder, TrajectoryDecoder, WireError

_SPEC_PARAMS = {'controller', 'assumed_delay', 'loop_delay', 'b_matrix', 'b_scale_percent', 'model.p1', 'model.p2',
                'model.p3', 'torque_limit', 'torque_policy', 'gain_schedule', 'gain_schedule_delay'} | {
                    f'{k}.{g}' for k in KINDS for g in GAIN_NAMES[k]}
#: Changes that start tau_hat again from the configured delay (estimation on).
_TAU_PARAMS = {'assumed_delay', 'loop_delay', 'delay_estimation'}
#: What the diagnostics say when the drive reports no effort (estimation on).
NO_EFFORT = 'no applied effort: estimation off'
#: References kept while waiting for the matching state (lockstep).
_REF_BUFFER = 100
#: Wall clock: the newest references kept, of which a step takes the one nearest its state's time.
_WALL_REFS = 8


class _Bad:
    """An input that cannot be used: ``drop`` (NaN: keep the previous one) or an error (zero command)."""

    __slots__ = ('text', 'drop')

    def __init__(self, text: str, drop: bool = False) -> None:
        self.text, self.drop = text, drop


class _Sample:
    """One parsed input: positions, velocities, stamp (ns), and the effort applied (``None``: not reported)."""

    __slots__ = ('q', 'dq', 'stamp', 'effort')

    def __init__(self, q: tuple[float, float], dq: tuple[float, float], stamp: int,
                 effort: tuple[float, float] | None = None) -> None:
        self.q, self.dq, self.stamp, self.effort = q, dq, stamp, effort


class PredictorController(LoopNode):
    """Tracks ``reference`` with the configured law, publishing ``effort_command``."""

    kind = 'predictor_controller'

    def __init__(self, node_name: str = 'predictor_controller', **kwargs: Any) -> None:
        super().__init__(node_name, schema.controller_spec, schema.estimator_config, **kwargs)
        v = self.params.values
        self.joint_names = list(v['joint_names'])
        self.lockstep = v['trigger'] == 'joint_states'
        #: Wall clock, one step per state as it arrives (no timer of its own: the drive's rate paces it).
        self.on_arrival = v['trigger'] == 'arrival'
        self.counters = {'steps': 0, 'zero_commands': 0, 'bad_states': 0, 'bad_references': 0, 'stale_states': 0,
                         'stale_references': 0, 'missing_references': 0, 'rebuilds': 0,
                         'held_periods': 0, 'estimated_velocities': 0}
        #: ``measured`` (joint_states velocity) or ``backward_difference`` (a positions-only drive).
        self.velocity_source = 'measured'
        self._prev_q: tuple[int, tuple[float, ...]] | None = None  # (stamp, positions) for the estimate
        self._index_cache: dict[tuple[str, ...], list[int] | str] = {}
        self._tau_ns = -1  # estimation on: the predictor's tau_hat, whole ns (the step records carry it)
        self._build(reset_tau=True)
        Controller(self.spec, 1.0 / self.rate_hz).step(0.0, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))  # warm-up
        self._state: _Sample | None = None
        self._state_error: str | None = None  # the newest state could not be used (missing joint)
        self._ref: _Sample | None = None  # the newest reference
        self._wall_refs: deque[_Sample] = deque(maxlen=_WALL_REFS)  # wall: the newest few, oldest first
        self._ref_error: str | None = None
        self._last_t: int | None = None
        self._ages = window()  # wall: age of the state each step used, ns
        self._sq_error = [0.0, 0.0, 0.0]  # sum of squared tracking errors per link, steps (the running RMS)
        self._t_base: int | None = None  # stamp of the first state stepped: the core's t = 0
        self._faulted = False
        self._abort_logged = False
        self._problem: str | None = None
        self._new_problems = 0
        self._open_since: int | None = None  # wall: since when every step has commanded zero for a stale input, ns
        self._input_lost: str | None = None  # wall: why the run was aborted for a lost input (zero from then on)
        self._encoder = Float64ArrayEncoder(len(self.joint_names))  # serialized: no message objects per tick
        self._states = JointStateDecoder()
        self._references = TrajectoryDecoder()
        self._src = (-1, -1)  # stamps of the state and reference of the step being published
        self._used: _Sample | None = None  # the state of the step being published (its effort: the estimator's)
        self._last_u = (0.0, 0.0)  # the command last published
        self._held = 0  # periods held before it
        self._flags = 0  # step_log flags
        self.hold(lambda: {**self.counters, 'aborted': bool(self.controller.aborted[0]) or self._input_lost is not None,
                           'limit_hits': int(self.controller.limit_hits[0])}, on_stop=lambda: self.step_log.flush())

        lock = self.lockstep
        self._pub = self.publisher(Float64MultiArray, topics.COMMAND.name, topics.COMMAND.qos(lock))
        # what each command was computed from, for replay (delay_control.step_log: batched, ~0 per step)
        self.step_log = step_log.StepLog(self.publisher(Int64MultiArray, step_log.TOPIC, topics.STEP_INFO.qos(lock)),
                                         Int64MultiArray(), MultiArrayDimension)
        # a foreign publisher: its messages are refused and the inputs' error makes every command zero
        state_src, ref_src = sources.watched(self.kind)
        self._state_sub = self.sources.subscription(state_src, JointState, topics.JOINT_STATES.name, self._on_state,
                                                    profile(topics.JOINT_STATES.sub_qos(lock)), raw=True,
                                                    on_block=self._input_blocked)
        self._ref_sub = self.sources.subscription(ref_src, JointTrajectory, topics.REFERENCE.name, self._on_reference,
                                                  profile(topics.REFERENCE.sub_qos(lock)), raw=True,
                                                  on_block=self._input_blocked)
        if self.lockstep:
            self._pending: deque[_Sample | None] = deque()
            self._refs: OrderedDict[int, _Sample] = OrderedDict()
            self._newest_ref = -(2**62)
        elif self.on_arrival:
            self.missed = 0  # states stepped more than a period after their stamp
            self._stepped: int | None = None  # stamp of the newest state stepped on
            self._arrived = self._now()  # when the newest state arrived (or the node started), ns
            self._watchdog_zeros = 0
            self._waiting: _Sample | None = None  # a state waiting for its sample's reference
            # no state for state_timeout: command zero, once per timeout (the watchdog of a drive that went quiet)
            self._watchdog = self.create_timer(v['state_timeout'], self._on_watchdog)
        else:
            self.pace(self._on_timer)
        self.start_diagnostics()

    # --- core controller ---------------------------------------------------------------

    def _build(self, reset_tau: bool = False) -> None:
        v = self.params.values
        self.spec = schema.controller_spec(v)
        self.auto = v['delay_estimation'] == 'auto' and self.spec.compensated
        self.est_config = schema.estimator_config(v)
        cap = max(self.est_config.max_delay, self.spec.assumed_delay) if self.auto else 0.0
        self.controller = Controller(self.spec, 1.0 / self.rate_hz, max_assumed_delay=cap)
        self.estimator = DelayEstimator(1.0 / self.rate_hz, self.est_config, limits=self.spec.torque_limit)
        self._effort_seen = False  # a state of ours with an effort: estimation can run
        self._est_state = -1  # stamp of the state whose effort was last entered (a state used twice is masked)
        if reset_tau or self._tau_ns < 0:
            self._tau_ns = round(self.spec.assumed_delay * 1e9)
        self._abort_logged = False

    def _on_params(self, changed: set[str]) -> None:
        if changed & (_SPEC_PARAMS | _TAU_PARAMS | {p for p in changed if p.startswith('estimator.')}):
            self._build(reset_tau=bool(changed & _TAU_PARAMS))
            self.counters['rebuilds'] += 1
            self._flags |= step_log.REBUILT
            self.get_logger().info(f'controller rebuilt ({", ".join(sorted(changed))} changed): state reset')

    # --- parsing ------------------------------------------------------------------------

    def _indices(self, names: Any) -> list[int] | str:
        """Positions of our joints in ``names``, or the error naming the missing ones."""
        key = tuple(names)
        got = self._index_cache.get(key)
        if got is None:
            where = {n: i for i, n in enumerate(key)}
            missing = [n for n in self.joint_names if n not in where]
            got = f'joint(s) {", ".join(missing)} missing' if missing else [where[n] for n in self.joint_names]
            if len(self._index_cache) > 64:
                self._index_cache.clear()
            self._index_cache[key] = got
        return got

    def _parse(self, what: str, names: Any, pos: Any, vel: Any, stamp: int, eff: Any = ()) -> _Sample | _Bad:
        idx = self._index_cache.get(names) if type(names) is tuple else None  # a list is no key
        if idx is None:
            idx = self._indices(names)
        if isinstance(idx, str):
            return _Bad(f'{what}: {idx} (have {list(names)})')
        i, j = idx
        top = i if i > j else j
        if top >= len(pos) or top >= len(vel):
            return _Bad(f'{what}: {len(pos)} positions and {len(vel)} velocities for {len(names)} joints')
        q1, q2, v1, v2 = float(pos[i]), float(pos[j]), float(vel[i]), float(vel[j])
        if not (isfinite(q1) and isfinite(q2) and isfinite(v1) and isfinite(v2)):
            return _Bad(f'{what}: position/velocity not finite: q={[q1, q2]}, dq={[v1, v2]}', drop=True)
        effort = None
        if len(eff) > top:
            e1, e2 = float(eff[i]), float(eff[j])
            if isfinite(e1) and isfinite(e2):
                effort = (e1, e2)  # NaN: not reported
        return _Sample((q1, q2), (v1, v2), stamp, effort)

    def _bad(self, counter: str, bad: _Bad) -> None:
        self.counters[counter] += 1
        self._new_problems += 1
        self._problem = bad.text
        if bad.drop:
            self.throttled('warning', 'dropped', f'dropped {bad.text}')
        else:
            self.throttled('error', 'bad input', f'{bad.text}: commanding zero')

    def _velocities(self, msg: Any) -> tuple[float, ...] | None:
        """The message's velocities; for a drive that sends positions only, a backward difference."""
        if msg.velocity or not msg.position:
            return msg.velocity
        prev, self._prev_q = self._prev_q, (msg.stamp_ns, msg.position)
        if self.velocity_source != 'backward_difference':
            self.velocity_source = 'backward_difference'
            self.get_logger().warning('joint_states has no velocities: estimating them by backward difference '
                                      'of positions over the stamps')
        if prev is None or len(prev[1]) != len(msg.position) or msg.stamp_ns <= prev[0]:
            return None  # no estimate yet
        dt = (msg.stamp_ns - prev[0]) * 1e-9
        self.counters['estimated_velocities'] += 1
        return tuple((a - b) / dt for a, b in zip(msg.position, prev[1]))

    def _input_blocked(self, reason: str) -> None:
        self._state_error = self._problem = reason  # zero commands: no message reaches _on_state to clear it

    def _on_state(self, data: bytes) -> None:
        if self.gate.stopped:
            return
        try:
            msg = self._states.decode(data)
        except WireError as err:
            got: _Sample | _Bad = _Bad(f'joint_states: undecodable ({err})')
        else:
            vel = self._velocities(msg)
            if vel is None:
                got = _Bad('joint_states: no velocity estimate yet (positions only)', drop=True)
            else:
                got = self._parse('joint_states', msg.name, msg.position, vel, msg.stamp_ns, msg.effort)
        if isinstance(got, _Bad):
            self._bad('bad_states', got)
        if self.lockstep:
            self._pending.append(got if isinstance(got, _Sample) else None)  # one command per state
            self._drain()
        elif isinstance(got, _Sample):
            self._state, self._state_error = got, None
            if self.on_arrival:
                self._on_arrival(got)
        elif not got.drop:
            self._state_error = got.text  # a missing joint: zero command while it lasts
            if self.on_arrival:
                self._on_arrival(None)

    def _on_reference(self, data: bytes) -> None:
        try:
            msg = self._references.decode(data)
        except WireError as err:
            got: _Sample | _Bad = _Bad(f'reference: undecodable ({err})')
        else:
            if msg.points != 1:
                got = _Bad(f'reference: {msg.points} points, expected 1')
            else:
                got = self._parse('reference', msg.joint_names, msg.positions, msg.velocities, msg.stamp_ns)
        if isinstance(got, _Bad):
            self._bad('bad_references', got)
            if not self.lockstep and not got.drop:
                self._ref_error = got.text
            return
        if self.lockstep:
            self._refs[got.stamp] = got
            self._newest_ref = max(self._newest_ref, got.stamp)
            while len(self._refs) > _REF_BUFFER:
                self._refs.popitem(last=False)
            self._drain()
            return
        if self._wall_refs and got.stamp <= self._wall_refs[-1].stamp:
            self._wall_refs.clear()  # the generator restarted (or went back): its older samples are not of this run
        self._wall_refs.append(got)
        self._ref, self._ref_error = got, None
        if self.on_arrival and self._waiting is not None and self._ref_covers(self._waiting):
            self._step_arrived(self._waiting, self._now())

    # --- stepping ---------------------------------------------------------------------------

    def _compute(self, state: _Sample, ref: _Sample) -> tuple[float, float]:
        if self._last_t is not None and state.stamp < self._last_t:
            self.get_logger().warning('joint_states stamp went backwards: controller reset')
            self._build()
        if self._faulted:
            self._faulted = False
            self.controller.restart()  # resuming after commanding zero: from rest, window kept
        self._last_t = state.stamp
        self._src = (state.stamp, ref.stamp)
        if self._t_base is None:
            self._t_base = state.stamp
        self._used = state
        if self.auto:
            self.controller.set_assumed_delay(self._tau_ns * 1e-9)  # the window as tau_hat has moved it
        # the stamp, less a constant (the core only takes differences): exact to the ns
        u = self.controller.step_one((state.stamp - self._t_base) * 1e-9, *state.q, *state.dq, *ref.q, *ref.dq)
        e1, e2 = ref.q[0] - state.q[0], ref.q[1] - state.q[1]
        sq = self._sq_error
        sq[0] += e1 * e1
        sq[1] += e2 * e2
        sq[2] += 1.0
        self.counters['steps'] += 1
        if not self._abort_logged and self.controller.aborted_one():
            self._abort_logged = True
            self.get_logger().error(
                f'torque limit reached at t = {float(self.controller.abort_time[0]):.4f} s: '
                f'aborted (torque_policy=abort), commanding zero{self._behind()}')
            self.diag.publish()  # tell a watching orchestrator now, not at the next period
        return u

    def _behind(self) -> str:
        """For an abort on the wall clock: how far behind its deadlines this node ran, where it did.

        Said at once, in the abort's own line: a node started by hand has no run summary to say it.
        """
        if self.lockstep:
            return ''
        missed, ticks = ((self.missed, self.counters['steps']) if self.on_arrival else
                         (self.pacer.missed, self.pacer.next_k))
        if ticks <= 0 or missed / ticks < BEHIND_SHARE:
            return ''
        return (f'; the loop was behind the wall clock: {missed} of {ticks} deadlines missed ({missed / ticks:.0%}), '
                'so the commands reached the arm later than the predictor assumes'
                + ('; real time was refused (the warning at start says how to grant it)' if REFUSED else ''))

    def _publish(self, u: tuple[float, float] | None) -> None:
        tau = self._tau_ns if self.auto else step_log.AS_BUILT
        if u is None:
            self.counters['zero_commands'] += 1
            self._faulted = True
            u = (0.0, 0.0)
            self.controller.hold(1, command=u)  # the plant gets this zero: the window must know
            self.step_log.add(-1, -1, self._held, self._flags | step_log.ZERO, tau)
            self._used = None
        else:
            self.step_log.add(self._src[0], self._src[1], self._held, self._flags, tau)
        self._held = self._flags = 0
        self._pub.publish(self._encoder.encode(u))
        self._last_u = u
        if self.auto:
            self._estimate(u)

    def _estimate(self, u: tuple[float, float], held: int = 0) -> None:
        """Enter this period's command and the effort its state reports; move tau_hat (doc: the update law)."""
        state, self._used = self._used, None
        if held:  # periods the previous command stayed in effect: no state shows them
            for _ in range(held - 1):
                self.estimator.push(u[0], u[1], math.nan, math.nan, False)
            self._tau_ns = self.estimator.step(u[0], u[1], math.nan, math.nan, False, self._tau_ns, held / self.rate_hz)
            return
        effort = state.effort if state is not None else None
        fresh = state is not None and state.stamp != self._est_state
        if effort is not None:
            self._effort_seen = True
            self._est_state = state.stamp
        if not self._effort_seen:
            return  # a drive without effort: estimation off, tau_hat as configured
        y = effort or (math.nan, math.nan)
        self._tau_ns = self.estimator.step(u[0], u[1], y[0], y[1], fresh and effort is not None, self._tau_ns,
                                           1.0 / self.rate_hz)

    def _drain(self) -> None:
        """Lockstep: step every pending state whose reference is here (in order)."""
        while self._pending:
            state = self._pending[0]
            if state is None:
                self._pending.popleft()
                self._publish(None)
                continue
            ref = self._refs.get(state.stamp)
            if ref is None and self._newest_ref <= state.stamp:
                return  # wait for it
            self._pending.popleft()
            self.sample_ns = state.stamp
            self.stats.tick()
            self.stats.steps()
            if ref is None:
                self._bad('missing_references', _Bad(f'no reference stamped {state.stamp * 1e-9:.6f} s'))
                self._publish(None)
                self.stats.done()
                continue
            for stamp in [s for s in self._refs if s <= state.stamp]:
                del self._refs[stamp]
            self._publish(self._compute(state, ref))
            self.stats.done()

    def _on_timer(self) -> None:
        if not self.gate.running:
            return
        now = self._now()
        due = self.due(now)
        if not due:
            self.stats.done()
            return
        if len(due) > 1:
            self.controller.hold(len(due) - 1)  # late: the last command stayed in effect
            self.counters['held_periods'] += len(due) - 1
            self._held = len(due) - 1
            if self.auto and self._effort_seen:
                self._estimate(self._last_u, held=len(due) - 1)
        self._publish(self._timer_step(now))
        self.stats.steps(len(due))
        self.stats.done()

    def _ref_covers(self, state: _Sample) -> bool:
        """Whether the reference of ``state``'s sample is here: the newest is at most half a period before it.

        (References come on a grid one period apart: none that comes later can be nearer.)
        """
        return self._ref is not None and self._ref.stamp >= state.stamp - 5e8 / self.rate_hz

    def _ref_for(self, state: _Sample) -> _Sample | None:
        """The reference nearest ``state``'s time (the generator's ``lead`` sends it ahead of that time)."""
        best = None
        for ref in reversed(self._wall_refs):
            if best is not None and abs(ref.stamp - state.stamp) >= abs(best.stamp - state.stamp):
                break
            best = ref
        return best

    def _on_arrival(self, state: _Sample | None) -> None:
        """Wall clock, ``trigger: arrival``: one step per new state (``None``: an unusable one, a zero command).

        The step waits for the reference of the state's sample (the generator's clock has its own
        phase: the newest reference may be most of a period older than the state, a lag the error
        would show), until the next state comes.  States that never came (a gap in the stamps) are
        periods in which the previous command stayed in effect, as a late timer tick's are; a state
        no newer than the last one stepped on is not stepped on again.
        """
        now = self._now()
        self._arrived = now
        if not self.gate.running:
            return
        if self._waiting is not None:
            self._step_arrived(self._waiting, now)  # its reference did not come in time: the newest there is
        if self._skipped_stale(state, now):  # a stale state does not wait for its reference either
            return
        if state is not None and self._ref is not None and not self._ref_covers(state):
            self._waiting = state
            return
        self._step_fresh(state, now)  # checked above (and nothing waits now)

    def _step_arrived(self, state: _Sample | None, now: int) -> None:
        """Step on a state that waited for its reference, unless it went stale meanwhile."""
        self._waiting = None
        if not self._skipped_stale(state, now):
            self._step_fresh(state, now)

    def _step_fresh(self, state: _Sample | None, now: int) -> None:
        if state is not None:
            last = self._stepped
            if last is not None and state.stamp <= last and state.stamp > last - self.params['state_timeout'] * 1e9:
                return  # a repeat (or a reordered, older one): stepped on already
            self._stepped = state.stamp
            self.stats.tick()
            if last is not None and state.stamp > last:
                gap = round((state.stamp - last) * self.rate_hz * 1e-9) - 1 - self._watchdog_zeros
                if gap > 0:
                    self.controller.hold(gap)
                    self.counters['held_periods'] += gap
                    self._held = gap
                    if self.auto and self._effort_seen:
                        self._estimate(self._last_u, held=gap)
            self._watchdog_zeros = 0
            if now - state.stamp > 1e9 / self.rate_hz:
                self.missed += 1
        else:
            self.stats.tick()
        self._publish(self._timer_step(now, state))
        self.stats.steps()
        self.stats.done()

    def _skipped_stale(self, state: _Sample | None, now: int) -> bool:
        """Skip ``state`` if it is older than ``state_timeout``, on arrival: no command, the previous one holds.

        Such states come after a stall, as the executor or the drive catches up; a zero command
        for each would enter the predictor window as torque the arm got, while the arm, which
        takes the newest command it has, mostly never saw it (a default run as root without real
        time aborted at the torque limit 0.7 s after three such bursts of about ten zeros).  The
        next fresh state holds the periods skipped (``Controller.hold``); a drive gone quiet still
        gets zero from the watchdog, the drive's own ``command_timeout`` zeroes it, and states that
        stay late abort the run after ``input_loss_abort``.
        """
        if state is None or now - state.stamp <= self.params['state_timeout'] * 1e9:
            return False
        self.missed += 1
        self.counters['stale_states'] += 1
        self._new_problems += 1
        self._problem = (f'joint_states {(now - state.stamp) * 1e-9:.3f} s old '
                         f'(state_timeout {self.params["state_timeout"]} s)')
        self.throttled('warning', 'skipped', f'{self._problem}: skipped, the previous command holds')
        self._lost(now)
        return True

    def _on_watchdog(self) -> None:
        if not self.gate.running:
            return
        now = self._now()
        timeout = self.params['state_timeout'] * 1e9
        if now - self._arrived > timeout:
            self._arrived = now  # once per timeout while it lasts
            self._watchdog_zeros += 1  # a period of the gap the next state shows: counted, not held twice
            age = (now - self._state.stamp) * 1e-9 if self._state is not None else None
            self._stale('stale_states', 'no joint_states for more than state_timeout = '
                        f'{self.params["state_timeout"]} s' + (f' (newest {age:.3f} s old)' if age is not None else ''))
            self._lost(now)
            self._publish(None)

    def _timer_step(self, now: int, state: _Sample | None = None) -> tuple[float, float] | None:
        """A wall-clock step on ``state`` (default the newest) and the reference nearest its time; ``None``: zero."""
        v = self.params.values
        state = state or self._state
        ref = self._ref_for(state) if state is not None else self._ref
        if self._state_error or self._ref_error or self._input_lost:
            return None
        if state is None or ref is None:
            self._problem = f'waiting for {"joint_states" if state is None else "reference"}'
            self.throttled('warning', 'waiting', f'{self._problem}: commanding zero')
            return None
        self._ages.append(now - state.stamp)
        if now - state.stamp > v['state_timeout'] * 1e9:
            self._stale('stale_states', f'joint_states {(now - state.stamp) * 1e-9:.3f} s old '
                        f'(state_timeout {v["state_timeout"]} s)')
            return self._lost(now)
        if now - ref.stamp > v['reference_timeout'] * 1e9:
            self._stale('stale_references', f'reference {(now - ref.stamp) * 1e-9:.3f} s old '
                        f'(reference_timeout {v["reference_timeout"]} s)')
            return self._lost(now)
        self._open_since = None
        return self._compute(state, ref)

    def _lost(self, now: int) -> None:
        """A zero command for a stale input: past ``input_loss_abort`` of them in a row, abort the run.

        Zero torque is the safe state for a moment's gap, but a loop that has run open for long is
        no experiment: its numbers would be those of an arm left to coast (a run whose reference
        stopped for 6 s once ended "completed" at 8 deg RMS).  Counted once the loop has closed.
        """
        limit = self.params['input_loss_abort']
        if not self.counters['steps'] or self._input_lost:
            return None
        if self._open_since is None:
            self._open_since = now
        elif limit > 0 and now - self._open_since > limit * 1e9:
            self._input_lost = (f'{self._problem} for {(now - self._open_since) * 1e-9:.3f} s '
                                f'(input_loss_abort = {limit:g} s)')
            self.get_logger().error(f'aborted: {self._input_lost}, commanding zero from now on')
            self.diag.publish()  # tell a watching orchestrator now, not at the next period
        return None

    def _stale(self, counter: str, text: str) -> None:
        self.counters[counter] += 1
        self._new_problems += 1
        self._problem = text
        self.throttled('warning', counter, f'{text}: commanding zero')

    # --- diagnostics ---------------------------------------------------------------------

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {'controller': self.spec.kind, 'trigger': self.params['trigger'],
                                  'tau_hat_s': self._tau_ns * 1e-9 if self.auto else self.spec.assumed_delay}
        values.update(self._estimation_values())
        values.update(self.loop_values(self.lockstep or self.on_arrival))
        if self.on_arrival:
            values['missed_deadlines'] = self.missed
        values.update(self.counters)
        values['limit_hits'] = int(self.controller.limit_hits[0])
        values['velocity_source'] = self.velocity_source
        sq = self._sq_error
        if sq[2]:  # as the controller sees it: its state against the reference it used
            values['tracking_rms_deg'] = ' '.join(f'{math.degrees(math.sqrt(v / sq[2])):.4f}' for v in sq[:2])
        if not self.lockstep:
            ages, self._ages = self._ages, window()
            values['state_age'] = Percentiles('state_age', ages)
        level, message = OK, 'controlling'
        if self._new_problems or (not self.lockstep and (self._state is None or self._ref is None)):
            level, message = WARN, self._problem or 'waiting for inputs'
            self._new_problems = 0
        if self.auto and not self._effort_seen and level == OK and self.counters['steps']:
            level, message = WARN, NO_EFFORT
        if self.controller.aborted[0]:
            level = ERROR
            message = f'aborted at t = {float(self.controller.abort_time[0]):.4f} s: torque limit reached'
        elif self._input_lost:
            level, message = ERROR, f'aborted: {self._input_lost}'
        return level, message, values

    def _estimation_values(self) -> dict[str, Any]:
        if not self.auto:
            return {'delay_estimation': 'off'}
        if not self._effort_seen:
            return {'delay_estimation': NO_EFFORT}
        last = self.estimator.last
        out: dict[str, Any] = {'delay_estimation': 'auto', 'no_excitation_windows': self.estimator.no_excitation}
        if last is not None:
            out.update({'delay_estimate_s': round(last.delay, 9), 'delay_confidence': round(last.confidence, 4)})
        return out

    def destroy_node(self) -> None:
        """Leave the drive at zero torque when stopped by a signal (no ``~/stop``: e.g. the orchestrator died)."""
        gate = getattr(self, 'gate', None)
        if gate is not None and gate.running and self._pub.count:
            try:
                self._pub.publish(self._encoder.encode((0.0, 0.0)))
                self._pub.wait_for_all_acked(Duration(seconds=0.2))  # it must leave before the node goes
                self.get_logger().info('stopping: commanded zero torque')
            except Exception:  # noqa: BLE001 - the context is already gone: nothing can be sent
                pass
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (``--ros-args`` as usual)."""
    return run(PredictorController, args)


if __name__ == '__main__':
    raise SystemExit(main())
