"""The four nodes in lockstep, in one process on one executor, against the offline core."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import QoSProfile
from sensor_msgs.msg import JointState

from delay_control import params as schema
from delay_control.core.simulate import simulate
from delay_control.diagnostic_names import TASKS
from delay_control.nodes.qos import QOS_LOCKSTEP
from delay_control.nodes.stamps import stamp_ns
from delay_control.nodes.compose import add_nodes, loop_specs

from conftest import Ros

STEPS = 2000
CONFIG = {
    'plant_sim': {'clock_mode': 'lockstep', 'initial_velocity': [0.2, -0.1], 'substeps': 2,
                  'disturbance_amplitude': [2.0, 0.5], 'disturbance_frequency': [1.0, 2.0]},
    'delay_relay': {'lockstep': True, 'delay': 0.05},
    'predictor_controller': {'trigger': 'joint_states', 'controller': 'pd_ctr', 'assumed_delay': 0.05,
                             'pd_ctr.kb': [60.0, 6.0], 'pd_ctr.alpha': [10.0, 10.0]},
    'trajectory_generator': {'clock_mode': 'lockstep'},
}
SIM_TIME = {'predictor_controller', 'trajectory_generator'}


def _run(ros):
    states = {}
    diags = []
    ros.probe.create_subscription(
        JointState, 'joint_states', lambda m: states.setdefault(stamp_ns(m.header.stamp), list(m.position)),
        QOS_LOCKSTEP)
    ros.probe.create_subscription(DiagnosticArray, '/diagnostics', diags.append, 100)
    cfg = {k: {**v, **({'use_sim_time': True} if k in SIM_TIME else {}), 'diagnostics_period': 0.2}
           for k, v in CONFIG.items()}
    nodes = add_nodes(ros.executor, loop_specs(cfg, context=ros.context, namespace=ros.namespace))
    ros.nodes.extend(nodes)
    gen, ctl, relay, plant = nodes
    assert ros.spin_until(lambda: plant.k >= STEPS and len(states) >= STEPS, 60.0)
    assert ctl.counters['zero_commands'] == 0 and not ctl.controller.aborted[0]
    assert relay.counters['received'] == plant.k and plant.counters['bad_commands'] == 0
    assert plant.counters['placeholder_commands'] == 50
    return np.array([states[k * 1_000_000] for k in range(STEPS)]), diags


@pytest.fixture(scope='module')
def in_process():
    """One in-process lockstep run: (joint positions per step, diagnostics seen, namespace)."""
    world = Ros()
    try:
        online, diags = _run(world)
        return online, diags, world.namespace
    finally:
        world.close()


def test_lockstep_loop_equals_offline_simulation(in_process) -> None:
    online, diags, namespace = in_process
    exp = schema.experiment({**CONFIG, 'experiment': {'duration': STEPS / 1000.0}})
    res = simulate(exp, record=True)[0]
    assert not res.aborted
    np.testing.assert_allclose(online, res.trace['q'], rtol=0, atol=1e-9)
    assert np.abs(online).max() > 0.01  # it moved
    # diagnostic_updater's naming in a namespace: '<ns>/<node>: <task>', the device under the same name
    ids = {(s.name, s.hardware_id) for a in diags for s in a.status}
    ns = namespace.strip('/')
    assert {(f'{ns}/{n}: {TASKS[n]}', f'delay_control/{ns}/{n}') for n in CONFIG} <= ids


def _params_file(config):
    """The ROS parameter file of ``config`` (dotted names nested, use_sim_time added)."""
    doc = {'/**': {'ros__parameters': {'rate_hz': 1000, 'diagnostics_period': 0.5}}}
    for node, values in config.items():
        tree = {'use_sim_time': True} if node in SIM_TIME else {}
        for name, value in values.items():
            *groups, leaf = name.split('.')
            sub = tree
            for g in groups:
                sub = sub.setdefault(g, {})
            sub[leaf] = value
        doc[node] = {'ros__parameters': tree}
    return yaml.safe_dump(doc)


def test_lockstep_across_processes_is_bit_for_bit_the_in_process_run(in_process, ros, procs, tmp_path) -> None:
    """Four processes, scheduled as the OS likes: the same numbers exactly."""
    states = {}
    # the root namespace (this test run has a ROS domain of its own), so that the file's
    # plain "node_name:" sections match
    deep = QoSProfile(depth=5 * STEPS, reliability=QOS_LOCKSTEP.reliability, durability=QOS_LOCKSTEP.durability)
    ros.probe.create_subscription(
        JointState, '/joint_states', lambda m: states.setdefault(stamp_ns(m.header.stamp), list(m.position)), deep)
    path = tmp_path / 'lockstep.yaml'
    path.write_text(_params_file(CONFIG))
    common = ['--ros-args', '--params-file', str(path)]
    # the plant first, and the others once this probe hears it: it cannot step before they
    # are there, so the probe sees every sample (the loop itself does not need the order)
    plant = procs.start(['delay_control.nodes.plant_sim', *common])
    assert ros.spin_until(lambda: ros.probe.count_publishers('/joint_states') >= 1 or plant.poll() is not None, 60.0)
    ros.spin_for(0.3)
    for module, extra in (('delay_relay', ['-r', 'input:=effort_command', '-r', 'output:=effort_controller/commands']),
                          ('predictor_controller', []), ('trajectory_generator', [])):
        procs.start([f'delay_control.nodes.{module}', *common, *extra])
    ok = ros.spin_until(lambda: len(states) >= STEPS, 60.0)
    assert ok, f'{len(states)} states; logs:\n' + '\n'.join(procs.log(p) for p, _ in procs.procs)
    assert all(k * 1_000_000 in states for k in range(STEPS)), sorted(states)[:5]
    online = np.array([states[k * 1_000_000] for k in range(STEPS)])
    assert np.array_equal(online, in_process[0])
