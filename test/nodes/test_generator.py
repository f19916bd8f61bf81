"""trajectory_generator alone."""

from __future__ import annotations

import numpy as np
from rclpy.parameter import Parameter
from rosgraph_msgs.msg import Clock
from trajectory_msgs.msg import JointTrajectory

from delay_control.core.trajectory import SineProfile
from delay_control.nodes.qos import QOS_LOCKSTEP
from delay_control.nodes.stamps import set_stamp, stamp_ns
from delay_control.nodes.trajectory_generator import CHUNK, TrajectoryGenerator


def _check(msgs, profile, t0_ns) -> None:
    for m in msgs:
        assert list(m.joint_names) == ['joint1', 'joint2'] and len(m.points) == 1
        t = (stamp_ns(m.header.stamp) - t0_ns) * 1e-9
        ref = profile.evaluate(t)
        p = m.points[0]
        np.testing.assert_allclose(p.positions, ref.q, rtol=0, atol=1e-12)
        np.testing.assert_allclose(p.velocities, ref.dq, rtol=0, atol=1e-11)
        np.testing.assert_allclose(p.accelerations, ref.ddq, rtol=0, atol=1e-10)


def test_wall_reference_equals_core_trajectory_at_stamps(ros) -> None:
    got = []
    ros.probe.create_subscription(JointTrajectory, 'reference', got.append, 1000)
    values = {'profile': 'sine', 'amplitude': [0.2, -0.1], 'omega': [3.0, 5.0], 'ramp': [50.0, 20.0],
              'offset': [0.05, 0.0], 'phase': [0.3, 0.0]}
    gen = ros.node(TrajectoryGenerator, values)
    assert ros.spin_until(lambda: len(got) >= 450, 10.0)  # past two chunks, the worker evaluated ahead
    gen.worker.join()
    assert gen._ahead is not None and gen._ahead[1] == gen._chunk_start + CHUNK  # the next one, ready
    profile = SineProfile(amplitude=(0.2, -0.1), omega=(3.0, 5.0), ramp=(50.0, 20.0), offset=(0.05, 0.0),
                          phase=(0.3, 0.0))
    stamps = [stamp_ns(m.header.stamp) for m in got]
    steps = np.diff(stamps)
    assert (steps > 0).all() and (steps % 1_000_000 == 0).all(), steps  # on the 1 kHz grid, in order
    # none lost unsaid: a gap is only a stall longer than the pacer's burst, which it counts as skipped
    assert int((steps // 1_000_000 - 1).sum()) <= gen.pacer.skipped, (steps.max(), gen.pacer.skipped)
    assert stamps[0] == gen.t0_ns  # t = 0: the first tick's ...
    # ... which, as every tick, also sent the sample one period (the default lead) ahead of it
    assert gen.published == gen.pacer.next_k - gen.pacer.skipped + 1
    _check(got, profile, gen.t0_ns)
    assert np.ptp([m.points[0].positions[0] for m in got]) > 0.01  # it moves
    # a profile change applies from the next sample, time goes on: every sample after those already sent
    # (up to next_k, the default lead one period ahead; some may still be on their way to the probe)
    assert gen.set_parameters([Parameter('amplitude', value=[0.4, -0.1])])[0].successful
    first_new = gen.t0_ns + (gen.pacer.next_k + 1) * 1_000_000

    def new() -> list:
        return [m for m in got if stamp_ns(m.header.stamp) >= first_new]

    assert ros.spin_until(lambda: len(new()) >= 20, 5.0)
    _check(new(), SineProfile(amplitude=(0.4, -0.1), omega=(3.0, 5.0), ramp=(50.0, 20.0), offset=(0.05, 0.0),
                              phase=(0.3, 0.0)), gen.t0_ns)
    res = gen.set_parameters([Parameter('profile', value='square')])[0]
    assert not res.successful and 'profile' in res.reason


def test_lockstep_one_reference_per_clock_tick(ros) -> None:
    got = []
    ros.probe.create_subscription(JointTrajectory, 'reference', got.append, QOS_LOCKSTEP)
    clock = ros.probe.create_publisher(Clock, '/clock', QOS_LOCKSTEP)
    gen = ros.node(TrajectoryGenerator, {'clock_mode': 'lockstep', 'use_sim_time': True})
    assert ros.spin_until(lambda: clock.get_subscription_count() >= 1
                          and gen.count_subscribers(gen._pub.topic_name) >= 1, 5.0)
    start = 3_000_000_000
    # on the 1 kHz grid (served from the evaluated chunks, across the edge at sample 1000), then a clock of
    # another rate (evaluated at its own time)
    ticks = [start + k * 1_000_000 for k in (*range(20), *range(995, 1005))] + [start + 1_005_250_000 + k * 333_333
                                                                                  for k in range(10)]
    for i, ns in enumerate(ticks):
        msg = Clock()
        set_stamp(msg.clock, ns)
        clock.publish(msg)
        assert ros.spin_until(lambda i=i: len(got) == i + 1, 5.0)
    assert [stamp_ns(m.header.stamp) for m in got] == ticks
    assert gen.t0_ns == start
    _check(got, SineProfile.paper(), start)
    assert got[0].points[0].positions.tolist() == [0.0, 0.0]  # t = 0 at the first tick
