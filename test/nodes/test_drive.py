"""The ros2_control test drive (delay_control.testing.drive): its arm, its topics, bad commands, the timeout."""

from __future__ import annotations

import json
import math
import subprocess
import sys
import time

import numpy as np
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray

from delay_control.core.arm import ArmParams
from delay_control.core.integrate import integrate_hold
from delay_control.nodes.stamps import stamp_ns
from delay_control.testing.drive import Drive, DriveConfig

from conftest import ROOT

DRIVE = 'delay_control.testing.drive'


def test_the_arm_is_the_nominal_one_15_percent_heavier_integrated_by_the_core() -> None:
    d = Drive(DriveConfig())
    nominal = ArmParams()
    heavier = ArmParams(nominal.p1 * 1.15, nominal.p2 * 1.15, nominal.p3 * 1.15,
                        tuple(1.15 * v for v in nominal.fd), tuple(1.15 * v for v in nominal.fs))
    assert d.arm == heavier
    assert d.command([5.0, 1.0], 0) is None
    d.latch(1)
    d.advance_to(200)
    want = integrate_hold(heavier, np.zeros(4), np.tile([5.0, 1.0], (200, 1)), 1e-3)[-1]
    assert np.array_equal(d.x, want)
    pos, vel, eff = d.state()  # broadcaster order joint2, gripper, joint1
    assert pos == [want[1], 0.0, want[0]] and vel == [want[3], 0.0, want[2]]
    assert eff[0] == 1.0 and math.isnan(eff[1]) and eff[2] == 5.0


def test_commands_beyond_the_motor_limits_saturate_and_a_late_tick_integrates_every_period() -> None:
    d = Drive(DriveConfig(positions_only=True))
    d.command([1000.0, -50.0], 0)
    d.latch(0)
    assert d.held == (240.0, -20.0) and d.counters['clamped_periods'] == 1
    d.advance_to(7)  # one tick that came 6 periods late
    assert d.k == 7 and d.counters['samples'] == 7 and d.state()[1] == []
    want = integrate_hold(d.arm, np.zeros(4), np.tile([240.0, -20.0], (7, 1)), 1e-3)[-1]
    assert np.array_equal(d.x, want)


def test_bad_options_are_refused_in_one_line_naming_them() -> None:
    for args, name in ((['--joints', 'a'], '--joints'), (['--state-order', 'joint1,gripper'], '--state-order'),
                       (['--command-timeout', '0'], '--command-timeout'), (['--mass-scale', 'nan'], '--mass-scale')):
        r = subprocess.run([sys.executable, '-m', DRIVE, *args], cwd=ROOT, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2, (args, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and name in lines[0] and 'Traceback' not in r.stderr, r.stderr


def _start(ros, procs, tmp_path, *extra):
    report = tmp_path / 'drive.json'
    proc = procs.start([DRIVE, '--report', str(report), *extra, '--ros-args', '-r', f'__ns:={ros.namespace}'])
    got: list[tuple[int, JointState]] = []
    ros.probe.create_subscription(JointState, 'joint_states', lambda m: got.append((time.time_ns(), m)), 1000)
    pub = ros.probe.create_publisher(Float64MultiArray, 'effort_controller/commands', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and len(got) > 0, timeout=30), procs.log(proc)
    return proc, got, pub, report


def _effort(msg: JointState) -> dict[str, float]:
    return dict(zip(msg.name, msg.effort))


def test_drive_takes_commands_by_name_drops_bad_ones_and_zeroes_after_the_timeout(ros, procs, tmp_path) -> None:
    timeout = 0.5
    proc, got, pub, report = _start(ros, procs, tmp_path, '--command-timeout', str(timeout))
    # the endpoints are ros2_control's: broadcaster reliable + transient local, controller best effort
    (w,) = ros.probe.get_publishers_info_by_topic(f'{ros.namespace}/joint_states')
    assert w.qos_profile.reliability == ReliabilityPolicy.RELIABLE
    assert w.qos_profile.durability == DurabilityPolicy.TRANSIENT_LOCAL
    (r,) = ros.probe.get_subscriptions_info_by_topic(f'{ros.namespace}/effort_controller/commands')
    assert r.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT
    first = got[-1][1]
    assert list(first.name) == ['joint2', 'gripper', 'joint1'] and len(first.velocity) == 3

    def send(data, seconds):
        end = time.monotonic() + seconds
        last = 0
        while time.monotonic() < end:
            last = time.time_ns()
            pub.publish(Float64MultiArray(data=data))
            ros.spin_for(0.005)
        return last

    send([3.0, 0.5], 0.3)
    assert ros.spin_until(lambda: _effort(got[-1][1])['joint1'] == 3.0, timeout=5)
    e = _effort(got[-1][1])
    assert e['joint2'] == 0.5 and math.isnan(e['gripper'])  # our joint1 is their last, joint2 their first
    last_good = send([3.0, 0.5], 0.1)
    n_bad = len(got)
    send([math.nan, 1.0], 0.1)
    send([1.0, 2.0, 3.0], 0.1)
    send([1.0], 0.05)
    assert ros.spin_until(lambda: _effort(got[-1][1])['joint1'] == 0.0, timeout=timeout + 5), 'no zero after timeout'
    ros.spin_for(0.2)
    # never a bad command applied: up to the timeout only the last good one, then zero for good
    after = [(stamp_ns(m.header.stamp), _effort(m)) for _, m in got[n_bad:]]
    for stamp, e in after:
        assert (e['joint1'], e['joint2']) in ((3.0, 0.5), (0.0, 0.0)), e
    zero_at = next(s for s, e in after if e['joint1'] == 0.0)
    assert zero_at - last_good >= timeout * 1e9  # bad commands do not feed the watchdog
    assert all(e['joint1'] == 0.0 for s, e in after if s >= zero_at)
    assert procs.stop(proc) == 'SIGINT'
    c = json.loads(report.read_text())['counters']
    assert c['dropped_non_finite'] >= 1 and c['dropped_wrong_length'] >= 1 and c['timeouts'] == 1, c
    assert c['commands'] >= 10 and c['published'] > 300, c


def test_a_positions_only_drive_publishes_an_empty_velocity_array(ros, procs, tmp_path) -> None:
    proc, got, _, _ = _start(ros, procs, tmp_path, '--positions-only', '--joints', 'shoulder,elbow')
    assert ros.spin_until(lambda: len(got) >= 50, timeout=10)
    for _, m in got:
        assert list(m.name) == ['elbow', 'gripper', 'shoulder'] and len(m.velocity) == 0 and len(m.position) == 3
        assert math.isnan(m.effort[1])
    assert procs.stop(proc) == 'SIGINT'


def test_a_drive_given_its_command_source_refuses_a_second_publisher(ros, procs, tmp_path) -> None:
    from rclpy.node import Node
    from rclpy.qos import qos_profile_sensor_data

    report = tmp_path / 'drive.json'
    proc = procs.start([DRIVE, '--report', str(report), '--command-source', 'delay_relay', '--ros-args', '-r',
                        f'__ns:={ros.namespace}'])
    got: list[JointState] = []
    ros.probe.create_subscription(JointState, 'joint_states', got.append, 1000)
    relay = ros.add(Node('delay_relay', namespace=ros.namespace, context=ros.context))
    pub = relay.create_publisher(Float64MultiArray, 'effort_controller/commands', 10)
    assert ros.spin_until(lambda: pub.get_subscription_count() > 0 and len(got) > 0, timeout=30), procs.log(proc)
    end = time.monotonic() + 10
    while _effort(got[-1])['joint1'] != 3.0 and time.monotonic() < end:
        pub.publish(Float64MultiArray(data=[3.0, 0.5]))
        ros.spin_for(0.005)
    assert _effort(got[-1])['joint1'] == 3.0, procs.log(proc)
    rogue = ros.add(Node('rogue', namespace=ros.namespace, context=ros.context))
    bad = rogue.create_publisher(Float64MultiArray, 'effort_controller/commands', qos_profile_sensor_data)
    assert ros.spin_until(lambda: bad.get_subscription_count() > 0, timeout=30)
    end = time.monotonic() + 1.0
    while time.monotonic() < end:  # both publish; the rogue's torque must never reach the arm
        pub.publish(Float64MultiArray(data=[3.0, 0.5]))
        bad.publish(Float64MultiArray(data=[30.0, 5.0]))
        ros.spin_for(0.005)
    assert ros.spin_until(lambda: _effort(got[-1])['joint1'] == 0.0, timeout=5), 'no zero torque after the refusal'
    assert all(_effort(m)['joint1'] != 30.0 for m in got)
    assert procs.stop(proc) == 'SIGINT'
    s = json.loads(report.read_text())['sources']
    assert s['command_source'] == f'{ros.namespace}/delay_relay' and s['command_source.refused'] > 0
    assert s['command_source.foreign'].startswith(f'{ros.namespace}/rogue (gid ') or 'not named yet' in \
        s['command_source.foreign']
    assert 'foreign publisher on' in procs.log(proc)
