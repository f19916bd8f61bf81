"""Wall-clock mode: the total input delay through relay and plant, and the closed loop."""

from __future__ import annotations

import numpy as np
from sensor_msgs.msg import JointState
from std_msgs.msg import Float64MultiArray
from trajectory_msgs.msg import JointTrajectory

from delay_control import params as schema
from delay_control.core.simulate import simulate
from delay_control.nodes.stamps import stamp_ns
from delay_control.nodes.compose import add_nodes, loop_specs
from delay_control.nodes.delay_relay import DelayRelay
from delay_control.nodes.plant_sim import PlantSim
from delay_control.nodes.pacing import expand


def test_total_input_delay_from_issue_to_application(ros) -> None:
    """Issue a torque step, find the first state whose applied torque (effort) shows it.

    The effort of the sample stamped ``t_j`` is the torque applied over ``[t_j - h, t_j)``,
    so the step took effect at ``t_j - h``; minus its issue time this is the total delay.
    """
    delay, h = 0.03, 1e-3
    states = []
    ros.probe.create_subscription(JointState, 'joint_states', states.append, 1000)
    pub = ros.probe.create_publisher(Float64MultiArray, 'effort_command', 10)
    ros.node(DelayRelay, {'delay': delay}, cli_args=['--ros-args', '-r', 'input:=effort_command',
                                                     '-r', 'output:=effort_controller/commands'])
    plant = ros.node(PlantSim, {'command_timeout': 1.0})
    assert ros.spin_until(lambda: pub.get_subscription_count() >= 1
                          and plant.count_publishers(plant._cmd_sub.topic_name) >= 1, 5.0)
    clock = ros.probe.get_clock()
    issued = []
    value = [0.0]

    def tick() -> None:
        pub.publish(Float64MultiArray(data=[value[0], 0.0]))

    ros.probe.create_timer(0.001, tick)
    ros.spin_for(0.1)
    for level in (4.0, -4.0, 4.0, -4.0, 0.0):
        value[0] = level
        issued.append((level, clock.now().nanoseconds))
        tick()
        ros.spin_for(0.1)
    totals = []
    for level, t_issue in issued:
        first = next(m for m in states if stamp_ns(m.header.stamp) > t_issue and m.effort[0] == level)
        totals.append((stamp_ns(first.header.stamp) - h * 1e9 - t_issue) * 1e-9)
    totals = np.array(totals)
    print("total input delay, s:", totals)
    # the relay's delay plus transport and the plant's sample-and-hold (<= ~1 period); loose at the top
    # by how late the plant's own loop ran (its period p99 beyond the period: a slow CI machine gave 36.7 ms)
    late = max(0.0, plant.stats.report()['period_p99_ms'] * 1e-3 - h)
    assert totals.min() > delay - h, totals
    assert np.median(totals) < delay + 3 * h + late, (totals, late)
    values = expand(plant._status()[2])  # as published: the window's figures computed
    assert values['command_latency_mean_ms'] >= 0.0


def test_wall_closed_loop_tracks_like_the_offline_run(ros) -> None:
    duration = 3.0
    cfg = {'trajectory_generator': {'profile': 'sine', 'amplitude': [0.2, 0.2], 'omega': [3.0, 3.0],
                                    'ramp': [1.0, 1.0]}}
    states, refs = [], []
    ros.probe.create_subscription(JointState, 'joint_states', states.append, 1000)
    ros.probe.create_subscription(JointTrajectory, 'reference', refs.append, 1000)
    nodes = add_nodes(ros.executor, loop_specs(cfg, context=ros.context, namespace=ros.namespace))
    ros.nodes.extend(nodes)
    gen, ctl, relay, plant = nodes
    ros.spin_for(duration)
    assert not ctl.controller.aborted[0] and not plant.aborted
    assert plant.k > 0.8 * duration * 1000
    ref = {stamp_ns(r.header.stamp): r.points[0].positions.tolist() for r in refs}
    t0 = gen.t0_ns
    # tracking error at the plant's samples, against the trajectory at the same time
    profile = schema.trajectory(cfg['trajectory_generator'])
    t = np.array([(stamp_ns(m.header.stamp) - t0) * 1e-9 for m in states])
    q = np.array([m.position.tolist() for m in states])
    keep = t > 0.2
    err = np.rad2deg(profile.evaluate(t[keep]).q - q[keep])
    rms = np.sqrt(np.mean(err**2, axis=0))
    offline = simulate(schema.experiment({**cfg, 'experiment': {'duration': duration}}))[0].rms_deg
    print("rms deg online", rms, "offline", offline)
    # Wall clock on a shared 2-core machine: late samples make stale states, which the
    # controller answers with zero commands and a restart, so the bound is loose; a
    # broken or unstable loop is off by tens of degrees or aborts.
    assert np.all(rms < 5.0 * np.array(offline) + 2.0), (rms, offline)
    assert len(ref) > 0.8 * duration * 1000
