"""The delay measured online through ROS: a lockstep run whose relay delay steps, followed, and replayed exactly."""

from __future__ import annotations

import numpy as np

from delay_control import params, step_log
from delay_control.analysis import replay, report
from delay_control.analysis.recording import load_recording
from delay_control.core.simulate import simulate

from run_procs import Orchestration, write_config

STEPS = 4000


def test_a_lockstep_run_follows_a_step_of_the_delay_and_replays_command_for_command(tmp_path) -> None:
    """Relay 50 ms, then 80 ms from t = 2 s; the predictor starts at a wrong 30 ms and follows both."""
    cfg = write_config(tmp_path / 'auto.yaml',
                       delay_relay={'delay_model': 'steps', 'delay': 0.05, 'delay_schedule': [2.0, 0.08]},
                       predictor_controller={'delay_estimation': 'auto', 'assumed_delay': 0.03})
    o = Orchestration(tmp_path / 'run', ['--config', str(cfg), '--clock', 'lockstep', '--duration',
                                         str(STEPS / 1000.0), '--single-process', '--no-figures'])
    code, text = o.finish(timeout=180)
    assert code == 0, text
    assert 'predictor starts at 30 ms and follows the delay estimated online' in text
    assert o.summary()['delay_estimation'] == 'auto'
    rec = load_recording(o.out / 'bag', need=('joint_states', 'reference', 'command'), want=())
    records = replay.step_records(rec)
    assert records is not None and records.shape == (STEPS, step_log.WIDTH)
    tau = records[:, step_log.TAU_HAT] * 1e-9
    assert records[0, step_log.TAU_HAT] == 30_000_000
    assert abs(tau[1900] - 0.05) < 1e-4  # the first delay, before the step
    assert abs(tau[-1] - 0.08) < 1e-4  # the second
    assert np.abs(np.diff(tau)).max() <= 0.5e-3 + 1e-9  # rate-limited: 0.5 s/s (estimator.rate)
    assert tau.min() >= 0.0 and tau.max() <= 0.3  # bounded
    # the step records carry tau_hat: the replay is the run again, command for command
    res = replay.replay(rec)
    assert res.source.startswith('step records') and not res.unreproduced
    assert res.compared == STEPS and (res.status == replay.COMPUTED).all()
    assert res.max_abs_diff <= 1e-9, (res.max_abs_diff, res.first_mismatch)
    # without them the window is the configured one: the commands differ once tau_hat moved
    plain = replay.run_spec(rec, res.spec, replay.plan_inputs(rec, True, False))
    assert np.abs(plain[1] - plain[0]).max() > 1e-3
    # and the offline core, its estimator and the lockstep relay's rule stepped in Python, gives the same run
    exp = params.experiment(params.load_params_file(o.out / 'params.yaml'))
    assert exp.estimation is not None and exp.delay_schedule is not None
    res_off = simulate(exp, record=True)[0]
    np.testing.assert_allclose(rec.states.position, res_off.trace['q'], rtol=0, atol=1e-9)
    np.testing.assert_array_equal(np.round(res_off.trace['tau_hat'] * 1e9), records[:, step_log.TAU_HAT])
    # report runs the same estimator over the bag: the delay over time, before and after the step
    bag_report = report.analyse(load_recording(o.out / 'bag'))
    assert (tmp_path / 'rep' / 'delay.png') in report.write_figures([bag_report], tmp_path / 'rep')
    online = bag_report.data['measured_delay']['online_estimate']
    by_second = {w['t_s']: w['delay_ms'] for w in online['windows']}
    assert by_second[1.0] == 50.0 and by_second[3.0] == 80.0
    assert online['tau_hat_ms'] == {'first': 30.0, 'last': 80.0}
