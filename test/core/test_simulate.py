"""The closed loop offline: agreement with a step-by-step loop, and the paper's claims."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from delay_control import configs
from delay_control.core.arm import ArmParams, Disturbance
from delay_control.core.controllers import Controller, ControllerSpec
from delay_control.core.delay_line import DelayLine
from delay_control.core.errors import ConfigError
from delay_control.core.integrate import advance
from delay_control.core.simulate import Experiment, simulate

PD = {'kb': (60.0, 6.0), 'alpha': (10.0, 10.0)}
PID = {'ka': (60.0, 6.0), 'alpha1': (10.0, 10.0), 'alpha2': (2.0, 2.0)}


def _step_by_step(exp: Experiment) -> np.ndarray:
    """The same closed loop composed from the public pieces, one call per step."""
    h = exp.period
    ctrl = Controller(exp.controller, h)
    line = DelayLine(exp.delay, h)
    p, dist = exp.arm.as_array(), exp.disturbance.as_array()
    x = np.array(exp.initial_state)
    ref = exp.trajectory.evaluate(np.arange(exp.steps) * h)
    qs = []
    lim = np.array(exp.arm.torque_limit)
    for k in range(exp.steps):
        qs.append(x[:2].copy())
        u = ctrl.step(k * h, x[:2], x[2:], ref.q[k], ref.dq[k])
        line.push(u)
        early, late, f = line.output()
        early, late = np.clip(early[0], -lim, lim), np.clip(late[0], -lim, lim)
        advance(p, dist, x, k * h, h, f[0], early[0], early[1], late[0], late[1], exp.substeps)
    return np.array(qs)


@pytest.mark.parametrize(
    'exp',
    [
        Experiment(ControllerSpec('pd_ctr', PD, assumed_delay=0.02), delay=0.02, duration=1.0),
        Experiment(ControllerSpec('pid_ctr', PID, assumed_delay=0.0125), delay=0.0135, duration=1.0, substeps=3),
        Experiment(ControllerSpec('pid', PID), delay=0.0, duration=0.5,
                   disturbance=Disturbance(amplitude=(2.0, 0.5), frequency=(3.0, 1.0)),
                   initial_state=(0.1, -0.1, 0.0, 0.5)),
    ],
    ids=['pd_ctr', 'pid_ctr-fractional-mismatch', 'pid-disturbance'],
)
def test_batched_loop_equals_step_by_step(exp: Experiment) -> None:
    res = simulate(exp, record=True)[0]
    assert res.trace is not None
    np.testing.assert_allclose(res.trace['q'], _step_by_step(exp), rtol=0, atol=1e-12)


def test_batch_equals_one_at_a_time() -> None:
    exps = [Experiment(ControllerSpec(k, PD if k.startswith('pd') else PID, assumed_delay=d), delay=d, duration=2.0)
            for k in ('pd', 'pd_ctr', 'pid_ctr') for d in (0.005, 0.05)]
    together = simulate(exps)
    for exp, res in zip(exps, together):
        alone = simulate(exp)[0]
        assert alone.rms_deg == res.rms_deg and alone.peak_torque == res.peak_torque


def _table1(kind: str, ms: int) -> Experiment:
    return configs.table_base(1)(kind, ms / 1000.0)


def test_every_controller_tracks_at_1ms() -> None:
    res = simulate([_table1(k, 1) for k in ('pid', 'pid_ctr', 'pd', 'pd_ctr')])
    for r in res:
        assert r.ok, r.to_row()
        assert max(r.rms_deg) < 0.2, r.to_row()


def test_compensation_halves_the_error_at_100ms() -> None:
    """The paper's central claim, with each controller's own tuned gains."""
    runs = simulate([_table1(k, 100) for k in ('pid', 'pid_ctr', 'pd', 'pd_ctr')])
    res = {r.experiment.controller.kind: r for r in runs}
    assert all(r.ok for r in res.values()), {k: r.to_row() for k, r in res.items()}
    for ctr, plain in (('pid_ctr', 'pid'), ('pd_ctr', 'pd')):
        for link in (0, 1):
            assert res[ctr].rms_deg[link] <= 0.5 * res[plain].rms_deg[link], \
                (ctr, link, res[ctr].rms_deg, res[plain].rms_deg)


def test_torque_limit_abort_is_reported() -> None:
    exp = _table1('pd_ctr', 100).with_controller(kind='pd', assumed_delay=0.0)
    hot = exp.with_controller(gains={'kb': (2000.0, 200.0), 'alpha': (20.0, 20.0)}, torque_policy='abort')
    res = simulate(hot)[0]
    assert res.aborted and not res.ok
    assert res.aborted_at is not None and 0.0 < res.aborted_at < exp.duration
    assert res.steps == round(res.aborted_at * exp.rate_hz) + 1
    assert json.loads(json.dumps(res.to_row()))['aborted'] is True
    clamped = simulate(hot.with_controller(torque_policy='clamp'))[0]
    assert not clamped.aborted and clamped.limit_hits > 0 and not clamped.ok
    assert max(clamped.peak_torque[i] / ArmParams().torque_limit[i] for i in (0, 1)) == pytest.approx(1.0)


def test_bad_experiments_are_refused() -> None:
    spec = ControllerSpec('pd', PD)
    with pytest.raises(ConfigError, match='delay'):
        Experiment(spec, delay=-0.1)
    with pytest.raises(ConfigError, match='duration'):
        Experiment(spec, duration=0.0)
    with pytest.raises(ConfigError, match='initial_state'):
        Experiment(spec, initial_state=(0.0, np.nan, 0.0, 0.0))
    with pytest.raises(ConfigError, match='substeps'):
        Experiment(spec, substeps=0)


def test_run_result_row_is_the_documented_json() -> None:
    res = simulate(replace(_table1('pd_ctr', 50), duration=1.0))[0]
    row = res.to_row()
    for key in ('controller', 'delay_ms', 'assumed_delay_ms', 'b_scale_percent', 'rms_deg', 'max_deg', 'peak_torque',
                'aborted', 'aborted_at', 'gains'):
        assert key in row
    assert row['controller'] == 'pd_ctr' and row['delay_ms'] == 50 and len(row['rms_deg']) == 2
