"""The sensing model through ROS: the plant node runs the offline model, and the bag records which one ran."""

from __future__ import annotations

import math

import numpy as np

from delay_control import configs, params
from delay_control.bag import open_bag
from delay_control.core.sensing import NNS, measure
from delay_control.core.simulate import simulate

from run_procs import Orchestration, write_config

STEPS = 1000
SENSING = {'sensing.enabled': True, 'sensing.velocity_filter': 0.003, 'sensing.torque_noise': [0.5, 0.05],
           'sensing.ripple_amplitude': [1.0, 0.1], 'sensing.ripple_cycles': [16.0, 8.0], 'sensing.seed': 4}
LSB = 2.0 * math.pi / 614400.0


def _run(tmp_path, name: str, sensing: dict, *args: str):  # type: ignore[no-untyped-def]
    """One run with the sensing model (clamp policy: a busy machine's timing cannot abort it); its out dir."""
    cfg = write_config(tmp_path / f'{name}.yaml', plant_sim=sensing, predictor_controller={'torque_policy': 'clamp'})
    o = Orchestration(tmp_path / name, ['--config', str(cfg), '--single-process', *args])
    code, text = o.finish(timeout=180)
    assert code == 0, text
    return o.out


def _on_counts(q: np.ndarray) -> bool:
    return bool(np.allclose(q / LSB, np.round(q / LSB), rtol=0, atol=1e-6))


def test_lockstep_with_sensing_equals_the_offline_model_and_the_bag_says_so(tmp_path) -> None:
    out = _run(tmp_path, 'lockstep', SENSING, '--clock', 'lockstep', '--duration', str(STEPS / 1000.0))
    config = open_bag(out / 'bag').config
    for name, value in SENSING.items():
        assert config['plant_sim'][name] == value, name
    exp = configs.experiment(params.load_params_file(out / 'params.yaml'))
    assert exp.sensing.enabled and exp.sensing.velocity_filter == 0.003
    res = simulate(exp, record=True)[0]
    js = open_bag(out / 'bag').joint_states('/joint_states', ['joint1', 'joint2'])
    # what the controller saw: the offline true states read through the same model
    sp, ss = exp.sensing.as_array(exp.period), np.zeros(NNS)
    want = np.array([measure(sp, ss, exp.period, *x) for x in np.hstack([res.trace['q'], res.trace['dq']])])
    assert _on_counts(js.position) and np.abs(js.position).max() > 0.001
    np.testing.assert_allclose(js.position, want[:, :2], rtol=0, atol=1e-9)
    np.testing.assert_allclose(js.velocity, want[:, 2:], rtol=0, atol=1e-6)
    # the effort at sample k is the torque that reached the arm over the period before: ripple and noise included
    np.testing.assert_allclose(js.effort[1:], res.trace['u_applied'][:-1], rtol=0, atol=1e-7)
    assert not np.allclose(res.trace['u_applied'][:-1], res.trace['u'][:-1], atol=1e-3)
    # resim builds the experiment from the bag's stored configuration: with the sensing model on, so the
    # recorded (sensed) positions are its true ones read through the resolver, within half a count
    from delay_control.analysis import resim
    from delay_control.analysis.recording import load_recording

    assert params.experiment(open_bag(out / 'bag').config).sensing == exp.sensing
    again = resim.resimulate(load_recording(out / 'bag', need=('joint_states',), want=('reference',)))
    assert again.sim.experiment.sensing == exp.sensing
    assert 0 < max(again.max_position_diff[0]) <= math.degrees(LSB / 2 + 1e-9)  # deg


def test_wall_clock_plant_publishes_the_sensed_state(tmp_path) -> None:
    out = _run(tmp_path, 'wall', dict(SENSING, **{'sensing.velocity_filter': 0.0}), '--clock', 'wall',
               '--duration', '1.0')
    bag = open_bag(out / 'bag')
    assert bag.config['plant_sim']['sensing.enabled'] is True
    js = bag.joint_states('/joint_states', ['joint1', 'joint2'])
    assert js.position.shape[0] > 500 and _on_counts(js.position)
    # every sample's velocity is the backward difference of the sample before, whatever the timing
    next_sample = np.diff(js.stamp) == 1_000_000
    assert next_sample.mean() > 0.9
    diff = np.diff(js.position, axis=0) / 1e-3
    np.testing.assert_allclose(js.velocity[1:][next_sample], diff[next_sample], rtol=0, atol=1e-6)
