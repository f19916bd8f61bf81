"""plant_sim alone, fed by the test."""

from __future__ import annotations

import math
import time

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.qos import qos_profile_sensor_data
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from delay_control.core.arm import ArmParams
from delay_control.core.integrate import integrate_hold
from delay_control.nodes.qos import QOS_LOCKSTEP
from delay_control.nodes.stamps import stamp_ns
from delay_control.nodes.plant_sim import PlantSim

H = 1e-3


def _collect(ros, topic='joint_states', qos=1000):
    got = []
    ros.probe.create_subscription(JointState, topic, got.append, qos)
    return got


def _command(ros, qos=10):
    pub = ros.probe.create_publisher(Float64MultiArray, 'effort_controller/commands', qos)
    return lambda *u: pub.publish(Float64MultiArray(data=[float(v) for v in u]))


def test_free_response_matches_core(ros) -> None:
    x0 = [0.1, -0.2, 1.0, -0.5]
    got = _collect(ros)
    plant = ros.node(PlantSim, {'initial_position': x0[:2], 'initial_velocity': x0[2:]})
    assert ros.spin_until(lambda: len(got) >= 300)
    t0 = plant.pacer.t0_ns
    ks = [round((stamp_ns(m.header.stamp) - t0) / 1e6) for m in got]
    assert all(stamp_ns(m.header.stamp) == t0 + k * 1_000_000 for m, k in zip(got, ks))
    assert ks == sorted(ks) and len(set(ks)) == len(ks)
    ref = integrate_hold(ArmParams(), x0, np.zeros((max(ks), 2)), H)
    for m, k in zip(got, ks):
        assert list(m.name) == ['joint1', 'joint2']
        assert list(m.effort) == [0.0, 0.0]
        np.testing.assert_allclose([*m.position, *m.velocity], ref[k], rtol=0, atol=1e-12)
    assert abs(got[-1].velocity[0]) < 1.0  # friction slows it down


def test_a_stall_does_not_stop_the_arm(ros) -> None:
    """A stall longer than the pacer's burst: the samples skipped are integrated, not published.

    The arm's physics goes on through a stall of the node, as a real arm's would; before, its state
    stood still while its time jumped on (a step of the tracking error of the reference's motion).
    """
    x0 = [0.1, -0.2, 1.0, -0.5]
    got = _collect(ros)
    plant = ros.node(PlantSim, {'initial_position': x0[:2], 'initial_velocity': x0[2:]})
    assert ros.spin_until(lambda: len(got) >= 50)
    time.sleep(0.2)  # the node's executor is this thread: nothing runs for 200 periods
    n = len(got)
    assert ros.spin_until(lambda: len(got) >= n + 50)
    t0 = plant.pacer.t0_ns
    ks = [round((stamp_ns(m.header.stamp) - t0) / 1e6) for m in got]
    assert max(np.diff(ks)) > plant.pacer.max_burst  # skipped: not published ...
    assert plant.counters['coasted_steps'] >= max(np.diff(ks)) - 1
    ref = integrate_hold(ArmParams(), x0, np.zeros((max(ks), 2)), H)
    for m, k in zip(got, ks):  # ... but integrated: every state is the free response at its time
        np.testing.assert_allclose([*m.position, *m.velocity], ref[k], rtol=0, atol=1e-12)


def test_command_hold_timeout_clamp_and_bad_commands(ros) -> None:
    got = _collect(ros)
    send = _command(ros)
    plant = ros.node(PlantSim, {'command_timeout': 0.05})
    assert ros.spin_until(lambda: plant.count_publishers(plant._cmd_sub.topic_name) >= 1 and len(got) > 5)
    send(10.0, 1.0)
    assert ros.spin_until(lambda: list(got[-1].effort) == [10.0, 1.0], 2.0)
    # no new command: zero torque after command_timeout
    assert ros.spin_until(lambda: list(got[-1].effort) == [0.0, 0.0], 2.0)
    assert plant.counters['stale_steps'] >= 1
    # wrong length and non-finite: dropped and counted, the torque stays as it was (zero)
    send(1.0)
    send(math.nan, 0.0)
    send(1.0, 2.0, 3.0)
    assert ros.spin_until(lambda: plant.counters['bad_commands'] == 3, 2.0)
    ros.spin_for(0.02)
    assert all(list(m.effort) == [0.0, 0.0] for m in got[-10:])
    # a best-effort publisher is heard as well
    best_effort = ros.probe.create_publisher(Float64MultiArray, 'effort_controller/commands', qos_profile_sensor_data)
    assert ros.spin_until(lambda: best_effort.get_subscription_count() >= 1, 2.0)
    best_effort.publish(Float64MultiArray(data=[3.0, 0.5]))
    assert ros.spin_until(lambda: list(got[-1].effort) == [3.0, 0.5], 2.0)
    # beyond the limits: clamped (the default policy)
    send(500.0, -30.0)
    assert ros.spin_until(lambda: list(got[-1].effort) == [240.0, -20.0], 2.0)
    assert plant.counters['clamped_steps'] >= 1 and not plant.aborted


def test_abort_policy_zero_torque_and_error_status(ros) -> None:
    got = _collect(ros)
    diags = []
    ros.probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 100)
    send = _command(ros)
    plant = ros.node(PlantSim, {'torque_policy': 'abort', 'diagnostics_period': 0.1})
    assert ros.spin_until(lambda: plant.count_publishers(plant._cmd_sub.topic_name) >= 1 and len(got) > 5)
    send(5.0, 0.0)
    assert ros.spin_until(lambda: list(got[-1].effort) == [5.0, 0.0], 2.0)
    send(0.0, 25.0)
    assert ros.spin_until(lambda: plant.aborted, 2.0)
    n = len(got)
    send(5.0, 0.0)  # nothing is applied any more
    assert ros.spin_until(lambda: len(got) > n + 20, 2.0)
    assert all(list(m.effort) == [0.0, 0.0] for m in got[n + 2:])

    def error_status():
        return [s for a in diags for s in a.status if s.name == f'{ros.namespace.lstrip("/")}/plant_sim: arm simulation'
                and s.level == DiagnosticStatus.ERROR]

    assert ros.spin_until(lambda: error_status(), 2.0)
    keys = {kv.key for kv in error_status()[-1].values}
    assert {'loop_rate_hz', 'period_p50_ms', 'period_p99_ms', 'period_max_ms', 'missed_deadlines',
            'bad_commands', 'command_latency_mean_ms'} <= keys
    # setting torque_policy again re-arms the plant
    assert plant.set_parameters_atomically([_param('torque_policy', 'clamp')]).successful
    assert not plant.aborted


def _param(name, value):
    from rclpy.parameter import Parameter

    return Parameter(name, value=value)


def test_lockstep_steps_once_per_command(ros) -> None:
    got = _collect(ros, qos=QOS_LOCKSTEP)
    clocks = []
    ros.probe.create_subscription(Clock, '/clock', clocks.append, QOS_LOCKSTEP)
    send = _command(ros, QOS_LOCKSTEP)
    plant = ros.node(PlantSim, {'clock_mode': 'lockstep', 'initial_velocity': [0.3, 0.1]})
    assert ros.spin_until(lambda: len(got) == 1, 10.0)
    assert stamp_ns(got[0].header.stamp) == 0 and stamp_ns(clocks[0].clock) == 0
    ros.spin_for(0.05)
    assert len(got) == 1  # it waits for a command
    commands = [[], [1.0, 0.5], [1.0], [2.0, -1.0], [math.inf, 0.0], [300.0, 0.0]]
    applied = [[0.0, 0.0], [1.0, 0.5], [0.0, 0.0], [2.0, -1.0], [0.0, 0.0], [240.0, 0.0]]
    for k, u in enumerate(commands):
        send(*u)
        assert ros.spin_until(lambda k=k: len(got) == k + 2, 5.0)
    assert plant.counters['placeholder_commands'] == 1 and plant.counters['bad_commands'] == 2
    assert [stamp_ns(m.header.stamp) for m in got] == [k * 1_000_000 for k in range(len(got))]
    assert [stamp_ns(c.clock) for c in clocks] == [k * 1_000_000 for k in range(len(got))]
    ref = integrate_hold(ArmParams(), [0.0, 0.0, 0.3, 0.1], applied, H)
    for k, m in enumerate(got):
        assert list(m.effort) == (applied[k - 1] if k else [0.0, 0.0])
        np.testing.assert_array_equal([*m.position, *m.velocity], ref[k])
