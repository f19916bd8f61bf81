"""The default configuration through a step of the delay from 50 to 100 ms, offline (issue 20's step target).

Its gains are tuned at 50 ms; at 100 ms they leave a slowly growing oscillation even with the right
``tau_hat`` (a constant 100 ms aborts at a torque limit after about 46 s), which the step's transient
excites sooner.  With ``gain_schedule: table1`` the gains follow ``tau_hat`` as Table 1's tuned gains
follow the delay, and the run completes.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from delay_control import configs, params
from delay_control.core.delay_line import DelaySchedule
from delay_control.core.simulate import simulate


def _step_run(schedule: str, duration: float = 20.0):  # type: ignore[no-untyped-def]
    cfg = configs.override(configs.load(configs.default_config()), 'predictor_controller', delay_estimation='auto',
                           gain_schedule=schedule)
    exp = params.experiment(cfg)
    exp = dataclasses.replace(exp, duration=duration, delay=0.05, delay_schedule=DelaySchedule(0.05, [6.0, 0.1]))
    return simulate(exp, record=True)[0]


def test_the_default_gains_follow_tau_hat_through_a_step_to_100_ms_and_the_run_completes() -> None:
    got = _step_run('table1', duration=30.0)
    assert not got.aborted and got.limit_hits == 0 and max(got.peak_torque) < 20.0
    tr = got.trace
    t, est, tau = tr['t'], tr['estimate'], tr['tau_hat']
    after = (t >= 7.0) & np.isfinite(est)  # 1 s after the step
    assert after.any() and np.abs(est[after] - 0.1).max() < 0.002
    assert abs(tau[-1] - 0.1) < 1e-6
    # the gains the node would use at the end: Table 1's change from 50 to 100 ms, times the configured
    k1 = params.table1_schedule('pd_ctr', 0.05)[5][1]
    assert k1 < 0.6  # kb of link 1 about halves (config/table1_050ms.yaml -> table1_100ms.yaml)


def test_without_the_schedule_the_same_step_aborts() -> None:
    got = _step_run('off')
    assert got.aborted and got.aborted_at > 7.0  # long after tau_hat is right: the 50 ms gains at 100 ms
