"""predictor_controller alone, fed by the test."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rclpy.parameter import Parameter
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray, Int64MultiArray
from std_srvs.srv import Trigger
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

from delay_control import params as schema
from delay_control import step_log
from delay_control.core.controllers import Controller
from delay_control.core.errors import ConfigError
from delay_control.nodes.diagnostics import ERROR, WARN
from delay_control.nodes.qos import QOS_LOCKSTEP
from delay_control.nodes.stamps import set_stamp
from delay_control.nodes.predictor_controller import NO_EFFORT, PredictorController
from delay_control.nodes.pacing import expand

NAN = math.nan


def _state(stamp_ns, q, dq, names=('joint1', 'joint2')):
    """A joint_state_broadcaster-like message: any order, an extra joint, NaN efforts."""
    m = JointState(name=list(names), position=[float(v) for v in q], velocity=[float(v) for v in dq],
                   effort=[NAN] * len(names))
    set_stamp(m.header.stamp, stamp_ns)
    return m


def _reordered(stamp_ns, q, dq):
    """Our two joints as joint2, an extra joint, joint1."""
    return _state(stamp_ns, [q[1], 7.0, q[0]], [dq[1], NAN, dq[0]], ('joint2', 'gripper', 'joint1'))


def _ref(stamp_ns, q, dq, names=('joint2', 'joint1')):
    """A reference with the joints in reverse order."""
    m = JointTrajectory(joint_names=list(names))
    set_stamp(m.header.stamp, stamp_ns)
    order = [1, 0] if names[0] == 'joint2' else [0, 1]
    m.points = [JointTrajectoryPoint(positions=[float(q[i]) for i in order], velocities=[float(dq[i]) for i in order],
                                     accelerations=[0.0, 0.0])]
    return m


def _wire(ros, qos):
    cmds = []
    ros.probe.create_subscription(Float64MultiArray, 'effort_command', lambda m: cmds.append(list(m.data)), qos)
    state_pub = ros.probe.create_publisher(JointState, 'joint_states', qos)
    ref_pub = ros.probe.create_publisher(JointTrajectory, 'reference', qos)
    return cmds, state_pub, ref_pub


def _connected(ros, ctl, *pubs):
    return ros.spin_until(lambda: all(p.get_subscription_count() >= 1 for p in pubs)
                          and ctl.count_subscribers(ctl._pub.topic_name) >= 1, 5.0)


def _wall_controller(ros, values):
    """A controller with ``values``, wired to the probe and connected: ctl, commands, state and reference publishers."""
    cmds, state_pub, ref_pub = _wire(ros, 100)
    ctl = ros.node(PredictorController, values)
    assert _connected(ros, ctl, state_pub, ref_pub)
    return ctl, cmds, state_pub, ref_pub


@pytest.mark.parametrize('kind', ['pd_ctr', 'pid_ctr'])
def test_lockstep_commands_equal_core_controller(ros, kind) -> None:
    values = {'trigger': 'joint_states', 'controller': kind, 'assumed_delay': 0.0105}
    cmds, state_pub, ref_pub = _wire(ros, QOS_LOCKSTEP)
    ctl = ros.node(PredictorController, values)
    assert _connected(ros, ctl, state_pub, ref_pub)
    rng = np.random.default_rng(3)
    n = 60
    q, dq = rng.normal(size=(n, 2)) * 0.2, rng.normal(size=(n, 2))
    qr, dqr = rng.normal(size=(n, 2)) * 0.2, rng.normal(size=(n, 2))
    core = Controller(schema.controller_spec(values), 1e-3)
    want = []
    for k in range(n):
        stamp = 5_000_000_000 + k * 1_000_000
        # the node counts time from the first state's stamp
        want.append(core.step((stamp - 5_000_000_000) * 1e-9, q[k], dq[k], qr[k], dqr[k])[0].tolist())
        if k % 3 == 0:  # reference after the state: the step waits for it
            state_pub.publish(_reordered(stamp, q[k], dq[k]))
            ros.spin_for(0.01)
            assert len(cmds) == k
            ref_pub.publish(_ref(stamp, qr[k], dqr[k]))
        else:
            ref_pub.publish(_ref(stamp, qr[k], dqr[k]))
            state_pub.publish(_reordered(stamp, q[k], dq[k]))
        assert ros.spin_until(lambda k=k: len(cmds) == k + 1, 5.0)
    assert cmds == want  # bit for bit
    assert ctl.counters['steps'] == n and ctl.counters['zero_commands'] == 0


def test_lockstep_bad_states_and_lost_reference_give_one_zero_command_each(ros) -> None:
    cmds, state_pub, ref_pub = _wire(ros, QOS_LOCKSTEP)
    ctl = ros.node(PredictorController, {'trigger': 'joint_states', 'controller': 'pd'})
    assert _connected(ros, ctl, state_pub, ref_pub)
    ms = 1_000_000
    ref_pub.publish(_ref(0, [0.1, 0.1], [0.0, 0.0]))
    state_pub.publish(_state(0, [0.0, 0.0], [0.0, 0.0]))
    assert ros.spin_until(lambda: len(cmds) == 1)
    assert cmds[0] != [0.0, 0.0]
    state_pub.publish(_state(ms, [NAN, 0.0], [0.0, 0.0]))  # NaN position: never reaches the output
    assert ros.spin_until(lambda: len(cmds) == 2)
    state_pub.publish(_state(2 * ms, [0.0], [0.0], names=('joint1',)))  # joint2 missing
    assert ros.spin_until(lambda: len(cmds) == 3)
    state_pub.publish(_state(3 * ms, [0.0, 0.0], [0.0, 0.0]))  # its reference never comes ...
    ros.spin_for(0.02)
    assert len(cmds) == 3
    ref_pub.publish(_ref(4 * ms, [0.1, 0.1], [0.0, 0.0]))  # ... a newer one does
    assert ros.spin_until(lambda: len(cmds) == 4)
    assert cmds[1:] == [[0.0, 0.0]] * 3
    assert ctl.counters['bad_states'] == 2 and ctl.counters['missing_references'] == 1


def test_step_info_says_what_each_command_came_from(ros) -> None:
    """One row per command (stamps, held periods, zero flag), batched; the rest is published at ~/stop."""
    cmds, state_pub, ref_pub = _wire(ros, QOS_LOCKSTEP)
    rows: list[list[int]] = []
    ros.probe.create_subscription(Int64MultiArray, 'predictor_controller/step_info',
                                  lambda m: rows.extend(np.asarray(m.data).reshape(-1, step_log.WIDTH).tolist()),
                                  QOS_LOCKSTEP)
    ctl = ros.node(PredictorController, {'trigger': 'joint_states', 'controller': 'pd'})
    assert _connected(ros, ctl, state_pub, ref_pub)
    ms = 1_000_000
    n = step_log.BATCH + 3
    for k in range(n):
        ref_pub.publish(_ref((k + 1) * ms, [0.1, 0.1], [0.0, 0.0]))
        state_pub.publish(_state((k + 1) * ms, [NAN, 0.0] if k == 7 else [0.0, 0.0], [0.0, 0.0]))
        assert ros.spin_until(lambda k=k: len(cmds) == k + 1, 5.0)
    assert ros.spin_until(lambda: len(rows) == step_log.BATCH, 5.0)  # the first batch, before any stop
    stop = ros.probe.create_client(Trigger, 'predictor_controller/stop')
    assert stop.wait_for_service(timeout_sec=5.0)
    reply = stop.call_async(Trigger.Request())
    assert ros.spin_until(lambda: reply.done() and len(rows) == n, 5.0), len(rows)
    assert [r[step_log.SEQ] for r in rows] == list(range(n))
    for k, r in enumerate(rows):
        if k == 7:  # the NaN state: a zero without a step
            assert r[1:] == [-1, -1, 0, step_log.ZERO, step_log.AS_BUILT] and cmds[k] == [0.0, 0.0]
        else:
            assert r[1:] == [(k + 1) * ms, (k + 1) * ms, 0, 0, step_log.AS_BUILT] and cmds[k] != [0.0, 0.0]


def test_arrival_mode_steps_once_per_state_with_its_samples_reference(ros) -> None:
    """The wall-clock default: a step per state as it comes, on the reference of its sample; gaps held.

    A state whose reference is older than half a period waits for it, until the next state; of
    references sent ahead, the step takes the one nearest the state's time; states
    that never came are held periods; a drive gone quiet gets one zero command per state_timeout.
    """
    # no periodic status during the test: the one asked for at the end reports what happened since the start
    values = {'controller': 'pd', 'state_timeout': 0.5, 'reference_timeout': 5.0, 'torque_policy': 'clamp',
              'diagnostics_period': 60.0}
    ctl, cmds, state_pub, ref_pub = _wall_controller(ros, values)
    assert ctl.on_arrival and not ctl.lockstep  # the default trigger
    ms = 1_000_000
    t0 = ctl.get_clock().now().nanoseconds
    rng = np.random.default_rng(5)
    q, dq, qr, dqr = (rng.normal(size=(8, 2)) * 0.2 for _ in range(4))
    core = Controller(schema.controller_spec(values), 1e-3)
    want = []

    def expect(k_state, k_ref):
        want.append(core.step(k_state * 1e-3, q[k_state], dq[k_state], qr[k_ref], dqr[k_ref])[0].tolist())

    def settled(n):
        assert ros.spin_until(lambda: len(cmds) >= n, 3.0)
        ros.spin_for(0.02)
        assert len(cmds) == n

    ref_pub.publish(_ref(t0, qr[0], dqr[0]))
    assert ros.spin_until(lambda: ctl._ref is not None, 3.0)
    state_pub.publish(_reordered(t0, q[0], dq[0]))
    expect(0, 0)
    settled(1)
    state_pub.publish(_reordered(t0 + ms, q[1], dq[1]))  # its reference is a period old: it waits ...
    ros.spin_for(0.05)
    assert len(cmds) == 1
    ref_pub.publish(_ref(t0 + ms + ms // 5, qr[1], dqr[1]))  # ... for this one
    expect(1, 1)
    settled(2)
    ref_pub.publish(_ref(t0 + 3 * ms, qr[3], dqr[3]))  # state 2 never comes: a held period
    assert ros.spin_until(lambda: ctl._ref.stamp == t0 + 3 * ms, 3.0)
    state_pub.publish(_reordered(t0 + 3 * ms, q[3], dq[3]))
    core.hold(1)
    expect(3, 3)
    settled(3)
    assert ctl.counters['held_periods'] == 1
    state_pub.publish(_reordered(t0 + 4 * ms, q[4], dq[4]))  # waits; its reference never comes ...
    ros.spin_for(0.05)
    state_pub.publish(_reordered(t0 + 5 * ms, q[5], dq[5]))  # ... so the next state steps it on the newest
    expect(4, 3)
    settled(4)
    ref_pub.publish(_ref(t0 + 5 * ms, qr[5], dqr[5]))
    expect(5, 5)
    settled(5)
    # a generator's lead: references of the next two samples before state 6, on a phase of their own;
    # the step takes the one nearest the state's time, not the newest
    ref_pub.publish(_ref(t0 + 6 * ms + 3 * ms // 10, qr[6], dqr[6]))
    ref_pub.publish(_ref(t0 + 7 * ms + 3 * ms // 10, qr[7], dqr[7]))
    assert ros.spin_until(lambda: ctl._ref.stamp == t0 + 7 * ms + 3 * ms // 10, 3.0)
    state_pub.publish(_reordered(t0 + 6 * ms, q[6], dq[6]))
    expect(6, 6)
    settled(6)
    assert cmds == want  # bit for bit the core's
    assert ctl.counters['steps'] == 6 and ctl.counters['zero_commands'] == 0
    # the drive goes quiet: a zero command once state_timeout has passed, said in the diagnostics
    assert ros.spin_until(lambda: len(cmds) == 7, 3.0)
    assert cmds[-1] == [0.0, 0.0] and ctl.counters['stale_states'] == 1
    level, message, values = ctl._status()
    assert level == WARN and 'no joint_states' in message and values['trigger'] == 'arrival'


def test_timer_mode_matches_core_and_handles_bad_inputs(ros) -> None:
    values = {'trigger': 'timer', 'controller': 'pd', 'state_timeout': 0.3, 'reference_timeout': 5.0,
              'diagnostics_period': 0.1}
    ctl, cmds, state_pub, ref_pub = _wall_controller(ros, values)
    now = ctl.get_clock().now().nanoseconds
    q, dq, qr, dqr = [0.1, -0.2], [0.5, 0.3], [0.3, 0.1], [0.0, 0.2]
    want = Controller(schema.controller_spec(values), 1e-3).step(now * 1e-9, q, dq, qr, dqr)[0].tolist()
    ref_pub.publish(_ref(now, qr, dqr))
    state_pub.publish(_reordered(now, q, dq))
    assert ros.spin_until(lambda: cmds and cmds[-1] == want, 3.0)
    # a NaN position is dropped: the previous state stays in use
    state_pub.publish(_reordered(now + 1000, [NAN, 0.0], dq))
    assert ros.spin_until(lambda: ctl.counters['bad_states'] == 1, 2.0)
    n = len(cmds)
    ros.spin_for(0.02)
    assert all(c == want for c in cmds[n:])
    # a missing joint: an error naming it, and zero commands
    state_pub.publish(_state(now + 2000, [0.1], [0.5], names=('joint1',)))
    assert ros.spin_until(lambda: cmds[-1] == [0.0, 0.0], 2.0)
    assert 'joint2' in ctl._state_error
    level, message, _ = ctl._status()
    assert level == WARN and 'joint2' in message
    # a good state again, then nothing: stale after state_timeout, zero torque
    state_pub.publish(_reordered(ctl.get_clock().now().nanoseconds, q, dq))
    assert ros.spin_until(lambda: cmds[-1] == want, 2.0)
    assert ros.spin_until(lambda: cmds[-1] == [0.0, 0.0] and ctl.counters['stale_states'] > 0, 3.0)
    # a reference older than reference_timeout (changed at run time): zero torque as well
    assert ctl.set_parameters([Parameter('reference_timeout', value=0.05)])[0].successful
    assert ctl.counters['rebuilds'] == 0  # not a controller parameter
    state_pub.publish(_reordered(ctl.get_clock().now().nanoseconds, q, dq))
    assert ros.spin_until(lambda: ctl.counters['stale_references'] > 0, 2.0)
    assert cmds[-1] == [0.0, 0.0]
    values = expand(ctl._status()[2])  # as published: the window's figures computed
    assert values['loop_rate_hz'] > 0 and 'period_p99_ms' in values and 'missed_deadlines' in values


def _plain(v):
    return v if isinstance(v, (str, float, int)) else list(v)


def test_parameter_changes_refused_and_accepted(ros) -> None:
    ctl = ros.node(PredictorController, {'trigger': 'joint_states'})
    for name, value in (('pd_ctr.kb', [-60.0, 6.0]), ('controller', 'pdq'), ('b_matrix', [1.0, 2.0, 2.0, 1.0]),
                        ('assumed_delay', -0.01), ('torque_limit', [240.0]), ('trigger', 'timer')):
        old = ctl.get_parameter(name).value
        res = ctl.set_parameters([Parameter(name, value=value)])[0]
        assert not res.successful, name
        assert name in res.reason, res.reason
        assert _plain(ctl.get_parameter(name).value) == _plain(old)
    assert ctl.counters['rebuilds'] == 0
    assert ctl.set_parameters([Parameter('pd_ctr.kb', value=[30.0, 3.0])])[0].successful
    assert ctl.spec.gains['kb'] == (30.0, 3.0) and ctl.counters['rebuilds'] == 1
    assert ctl.set_parameters([Parameter('controller', value='pid_ctr')])[0].successful
    assert ctl.spec.kind == 'pid_ctr' and ctl.counters['rebuilds'] == 2


def test_positions_only_drive_gets_backward_difference_velocities(ros) -> None:
    """A drive without a velocity state interface: dq is (q_k - q_{k-1}) / (t_k - t_{k-1}).

    It is said once, and shown in diagnostics.
    """
    values = {'trigger': 'joint_states', 'controller': 'pd', 'diagnostics_period': 0.05}
    cmds, state_pub, ref_pub = _wire(ros, QOS_LOCKSTEP)
    ctl = ros.node(PredictorController, values)
    assert _connected(ros, ctl, state_pub, ref_pub)
    core = Controller(schema.controller_spec(values), 1e-3)
    rng = np.random.default_rng(5)
    q = np.cumsum(rng.normal(size=(20, 2)) * 1e-3, axis=0)
    stamps = [7_000_000_000 + k * 1_000_000 + (k % 3) * 1000 for k in range(20)]  # uneven steps
    want = [[0.0, 0.0]]  # the first state has no estimate yet: dropped, one zero command
    for k in range(1, 20):
        dq = (q[k] - q[k - 1]) / ((stamps[k] - stamps[k - 1]) * 1e-9)
        want.append(core.step((stamps[k] - stamps[1]) * 1e-9, q[k], dq, [0.1, 0.1], [0.0, 0.0])[0].tolist())
    for k in range(20):
        ref_pub.publish(_ref(stamps[k], [0.1, 0.1], [0.0, 0.0]))
        state_pub.publish(_state(stamps[k], q[k], []))  # positions only: an empty velocity array
        assert ros.spin_until(lambda k=k: len(cmds) == k + 1, 5.0)
    np.testing.assert_allclose(cmds, want, rtol=1e-12, atol=1e-12)
    assert any(c != [0.0, 0.0] for c in cmds[1:])  # it controls, not zero commands forever
    assert ctl.velocity_source == 'backward_difference' and ctl.counters['estimated_velocities'] == 19
    assert ros.spin_until(lambda: ctl.diag.last is not None and any(
        kv.key == 'velocity_source' and kv.value == 'backward_difference' for kv in ctl.diag.last.values), 2.0)


def _state_with_effort(stamp_ns, q, dq, effort):
    m = JointState(name=['joint1', 'joint2'], position=[float(v) for v in q], velocity=[float(v) for v in dq],
                   effort=[float(v) for v in effort])
    set_stamp(m.header.stamp, stamp_ns)
    return m


AUTO = {'trigger': 'joint_states', 'controller': 'pd_ctr', 'assumed_delay': 0.01, 'delay_estimation': 'auto',
        'estimator.window': 100, 'estimator.every': 10, 'estimator.max_delay': 0.05, 'estimator.rate': 0.5}


def _steps_with_effort(ros, values, n, effort_of):
    """Lockstep steps on random states whose effort is ``effort_of(commands so far, k)``: commands and records."""
    cmds, state_pub, ref_pub = _wire(ros, QOS_LOCKSTEP)
    rows: list[list[int]] = []
    ros.probe.create_subscription(Int64MultiArray, 'predictor_controller/step_info',
                                  lambda m: rows.extend(np.asarray(m.data).reshape(-1, step_log.WIDTH).tolist()),
                                  QOS_LOCKSTEP)
    ctl = ros.node(PredictorController, values)
    assert _connected(ros, ctl, state_pub, ref_pub)
    rng = np.random.default_rng(8)
    q, dq = rng.normal(size=(n, 2)) * 0.05, rng.normal(size=(n, 2)) * 0.2
    qr, dqr = rng.normal(size=(n, 2)) * 0.05, rng.normal(size=(n, 2)) * 0.2
    for k in range(n):
        stamp = (k + 1) * 1_000_000
        ref_pub.publish(_ref(stamp, qr[k], dqr[k]))
        state_pub.publish(_state_with_effort(stamp, q[k], dq[k], effort_of(cmds, k)))
        assert ros.spin_until(lambda k=k: len(cmds) == k + 1, 5.0)
    stop = ros.probe.create_client(Trigger, 'predictor_controller/stop')
    assert stop.wait_for_service(timeout_sec=5.0)
    reply = stop.call_async(Trigger.Request())
    assert ros.spin_until(lambda: reply.done() and len(rows) == n, 5.0), len(rows)
    return ctl, np.array(cmds), np.array(rows), (q, dq, qr, dqr)


def test_lockstep_estimation_moves_tau_hat_to_the_effort_s_delay_and_records_it(ros) -> None:
    """The effort is the command 20 samples late: tau_hat goes from 10 ms to 20 ms, each step's in its record."""
    d = 20

    def effort(cmds, k):  # applied over the period that ended at sample k: u_{k-1-d}
        return cmds[k - 1 - d] if k - 1 - d >= 0 else [0.0, 0.0]

    n = 400
    ctl, cmds, rows, (q, dq, qr, dqr) = _steps_with_effort(ros, AUTO, n, effort)
    tau = rows[:, step_log.TAU_HAT]
    assert tau[0] == 10_000_000 and tau[-1] == 20_000_000
    assert np.abs(np.diff(tau)).max() <= 0.5 * 1e-3 * 1e9 + 1  # 0.5 s/s at 1 kHz
    status = ctl._status()
    assert status[2]['delay_estimation'] == 'auto' and status[2]['tau_hat_s'] == pytest.approx(0.02)
    assert status[2]['delay_estimate_s'] == pytest.approx(0.02, abs=1e-9) and status[2]['delay_confidence'] > 0.99
    # the records are all it takes to compute the commands again: the core, its window moved to each record's tau_hat
    core = Controller(schema.controller_spec(AUTO), 1e-3, max_assumed_delay=0.05)
    want = []
    for k in range(n):
        core.set_assumed_delay(tau[k] * 1e-9)
        want.append(core.step(k * 1e-3, q[k], dq[k], qr[k], dqr[k])[0].tolist())
    assert cmds.tolist() == want


def test_a_drive_without_effort_keeps_the_configured_delay_and_says_so(ros) -> None:
    ctl, _, rows, _ = _steps_with_effort(ros, AUTO, 150, lambda *_: [])
    assert (rows[:, step_log.TAU_HAT] == 10_000_000).all()
    level, message, values = ctl._status()
    assert level == WARN and message == NO_EFFORT == 'no applied effort: estimation off'
    assert values['delay_estimation'] == NO_EFFORT and values['tau_hat_s'] == pytest.approx(0.01)
    assert 'delay_estimate_s' not in values


def test_estimation_settings_are_checked_at_start_and_on_change(ros) -> None:
    ctl = ros.node(PredictorController, {**AUTO, 'trigger': 'timer'})
    res = ctl.set_parameters([Parameter('assumed_delay', value=0.2)])[0]  # beyond estimator.max_delay 0.05
    assert not res.successful and 'estimator.max_delay' in res.reason
    res = ctl.set_parameters([Parameter('estimator.rate', value=0.0)])[0]
    assert not res.successful and 'estimator.rate' in res.reason
    res = ctl.set_parameters([Parameter('estimator.min_delay', value=0.06)])[0]  # above max_delay
    assert not res.successful and 'estimator' in res.reason
    assert ctl.set_parameters([Parameter('estimator.window', value=200)])[0].successful
    assert ctl.estimator.config.window == 200
    with pytest.raises(ConfigError, match='estimator.max_delay'):
        schema.estimator_config({**AUTO, 'assumed_delay': 0.06})


def test_a_reference_that_stops_aborts_the_run_after_input_loss_abort(ros) -> None:
    """Zero commands for a stale reference are a moment's safe state; past input_loss_abort, an abort."""
    values = {'controller': 'pd', 'reference_timeout': 0.05, 'input_loss_abort': 0.2, 'torque_policy': 'clamp',
              'diagnostics_period': 60.0}
    ctl, cmds, state_pub, ref_pub = _wall_controller(ros, values)
    q, dq, qr, dqr = [0.1, -0.2], [0.5, 0.3], [0.3, 0.1], [0.0, 0.2]
    ref_pub.publish(_ref(ctl.get_clock().now().nanoseconds, qr, dqr))
    assert ros.spin_until(lambda: ctl._ref is not None, 3.0)
    # a drive at 1 kHz; the reference never comes again
    drive = ros.probe.create_timer(0.001, lambda: state_pub.publish(_reordered(ctl.get_clock().now().nanoseconds,
                                                                               q, dq)))
    assert ros.spin_until(lambda: ctl.counters['steps'] > 0, 3.0)
    assert ros.spin_until(lambda: ctl.counters['stale_references'] > 0, 3.0)
    assert ctl._status()[0] == WARN  # a gap so far: zero torque, warned
    assert ros.spin_until(lambda: ctl._input_lost is not None, 5.0)
    level, message, _ = ctl._status()
    assert level == ERROR and message.startswith('aborted: reference') and 'input_loss_abort = 0.2 s' in message
    # the reference comes back: the run stays aborted, zero torque
    ref_pub.publish(_ref(ctl.get_clock().now().nanoseconds, qr, dqr))
    n = len(cmds)
    ros.spin_for(0.1)
    ros.probe.destroy_timer(drive)
    assert len(cmds) > n and all(c == [0.0, 0.0] for c in cmds[n:])
    assert ctl.set_parameters([Parameter('input_loss_abort', value=-1.0)])[0].successful is False


def test_arrival_mode_skips_a_stale_state_and_holds_the_previous_command(ros) -> None:
    """A state older than state_timeout on arrival gives no command; the next fresh one holds the gap."""
    values = {'controller': 'pd', 'state_timeout': 0.05, 'reference_timeout': 5.0, 'torque_policy': 'clamp',
              'diagnostics_period': 60.0}
    ctl, cmds, state_pub, ref_pub = _wall_controller(ros, values)
    ms = 1_000_000
    q, dq, qr, dqr = [0.1, -0.2], [0.5, 0.3], [0.3, 0.1], [0.0, 0.2]
    core = Controller(schema.controller_spec(values), 1e-3)
    t0 = ctl.get_clock().now().nanoseconds - 40 * ms  # state 0 is 40 ms old: still fresh
    ref_pub.publish(_ref(t0, qr, dqr))
    assert ros.spin_until(lambda: ctl._ref is not None, 3.0)
    state_pub.publish(_reordered(t0, q, dq))
    want = [core.step(0.0, q, dq, qr, dqr)[0].tolist()]
    assert ros.spin_until(lambda: len(cmds) == 1, 3.0)
    ros.spin_until(lambda: ctl.get_clock().now().nanoseconds - t0 > 56 * ms, 1.0)
    state_pub.publish(_reordered(t0 + ms, [0.2, 0.0], dq))  # 55 ms old on arrival: stale
    assert ros.spin_until(lambda: ctl.counters['stale_states'] == 1, 3.0)
    assert len(cmds) == 1  # no zero command for it (the watchdog's comes only after 50 ms of silence)
    k = (ctl.get_clock().now().nanoseconds - t0) // ms  # a fresh state, on the sample grid
    ref_pub.publish(_ref(t0 + k * ms, qr, dqr))
    assert ros.spin_until(lambda: ctl._ref.stamp == t0 + k * ms, 3.0)
    state_pub.publish(_reordered(t0 + k * ms, q, dq))
    core.hold(k - 1)  # the periods from state 0 to it: the previous command in effect
    want.append(core.step(k * 1e-3, q, dq, qr, dqr)[0].tolist())
    assert ros.spin_until(lambda: len(cmds) == 2, 3.0)
    assert cmds == want, (ctl._problem, ctl.counters)
    assert ctl.counters['held_periods'] == k - 1 and ctl.counters['zero_commands'] == 0
    level, message, _ = ctl._status()
    assert level == WARN and 'skipped' not in message and 'joint_states' in message


def test_an_abort_while_behind_the_wall_clock_says_so_at_once(ros, capfd) -> None:
    """States stepped 5 ms after their stamp (late, not stale), and a limit the first command passes.

    By hand there is no run summary: the abort's own ERROR line says the loop was behind.
    """
    values = {'controller': 'pd', 'torque_policy': 'abort', 'torque_limit': [1e-3, 1e-3], 'reference_timeout': 5.0,
              'diagnostics_period': 60.0}
    ctl, cmds, state_pub, ref_pub = _wall_controller(ros, values)
    ms = 1_000_000
    t0 = ctl.get_clock().now().nanoseconds - 5 * ms
    ref_pub.publish(_ref(t0, [0.3, 0.1], [0.0, 0.2]))
    assert ros.spin_until(lambda: ctl._ref is not None, 3.0)
    state_pub.publish(_reordered(t0, [0.1, -0.2], [0.5, 0.3]))
    assert ros.spin_until(lambda: bool(ctl.controller.aborted[0]), 3.0)
    assert ctl.missed == 1 and ctl.counters['steps'] == 1
    err = capfd.readouterr().err
    line = next(x for x in err.splitlines() if 'torque limit reached' in x)
    assert 'the loop was behind the wall clock: 1 of 1 deadlines missed (100%)' in line, line
