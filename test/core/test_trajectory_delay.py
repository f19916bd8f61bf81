"""Trajectory derivatives and the delay line."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delay_control.core.delay_line import DelayLine, split_delay
from delay_control.core.errors import ConfigError, InputError
from delay_control.core.trajectory import DEG, SineProfile


def test_paper_trajectory_closed_form() -> None:
    traj = SineProfile.paper()
    t = np.array([0.0, 2.0, 30.0])
    ref = traj.evaluate(t)
    want = 20 * DEG * np.sin(1.5 * t) * (1 - np.exp(-0.01 * t**3))
    np.testing.assert_allclose(ref.q[:, 0], want, rtol=1e-14, atol=1e-16)
    np.testing.assert_array_equal(ref.q[:, 0], ref.q[:, 1])
    # a smooth start: position, velocity and acceleration all zero at t = 0
    assert ref.q[0, 0] == ref.dq[0, 0] == ref.ddq[0, 0] == 0.0


@pytest.mark.parametrize('profile', [
    SineProfile.paper(),
    SineProfile(amplitude=(0.5, -0.2), omega=(2.0, 0.7), ramp=(0.3, 0.0), offset=(0.1, 1.0), phase=(0.4, -1.0)),
])
def test_derivatives_match_finite_differences(profile: SineProfile) -> None:
    t = np.linspace(0.05, 12.0, 200)
    eps = 1e-5
    ref = profile.evaluate(t)
    hi, lo = profile.evaluate(t + eps), profile.evaluate(t - eps)
    for d, (f_hi, f_lo) in zip((ref.dq, ref.ddq, ref.dddq), ((hi.q, lo.q), (hi.dq, lo.dq), (hi.ddq, lo.ddq))):
        np.testing.assert_allclose(d, (f_hi - f_lo) / (2 * eps), rtol=1e-6, atol=1e-7)


def test_zero_ramp_starts_at_full_amplitude() -> None:
    profile = SineProfile(amplitude=(0.5, 0.5), omega=(2.0, 2.0), ramp=(0.0, 0.0), phase=(np.pi / 2, 0.0))
    ref = profile.evaluate(np.array([0.0, 1.0]))
    np.testing.assert_allclose(ref.q[:, 0], 0.5 * np.cos([0.0, 2.0]), atol=1e-15)
    np.testing.assert_allclose(ref.dq[:, 1], 1.0 * np.cos([0.0, 2.0]), atol=1e-15)


def test_trajectory_refuses_bad_values() -> None:
    with pytest.raises(ConfigError, match='ramp'):
        SineProfile(ramp=(-1.0, 0.0))
    with pytest.raises(ConfigError, match='amplitude'):
        SineProfile(amplitude=(math.nan, 0.0))
    with pytest.raises(InputError):
        SineProfile().evaluate([0.0, math.inf])


@pytest.mark.parametrize('n', [0, 1, 7, 50])
def test_delay_line_shifts_by_whole_samples(n: int) -> None:
    h = 1e-3
    line = DelayLine(n * h, h)
    assert line.samples[0] == n and line.fraction[0] == 0.0
    rng = np.random.default_rng(n)
    u = rng.normal(size=(200, 2))
    out = []
    for k in range(200):
        line.push(u[k])
        early, late, f = line.output()
        out.append(late[0])
    out = np.array(out)
    np.testing.assert_array_equal(out[:n], 0.0)
    np.testing.assert_array_equal(out[n:], u[: 200 - n])


def test_fractional_delay_rule() -> None:
    assert split_delay(0.05, 1e-3) == (50, 0.0)  # 0.05 / 0.001 is 50.000000000000007 in floats
    assert split_delay(0.0025, 1e-3) == (2, pytest.approx(0.5))
    line = DelayLine(0.0025, 1e-3)
    for k in range(5):
        line.push([k + 1.0, -(k + 1.0)])
    early, late, f = line.output()
    # pushed 1..5: the period after the 5th push holds u_{k-3} = 2 for half, then u_{k-2} = 3
    np.testing.assert_array_equal(early[0], [2.0, -2.0])
    np.testing.assert_array_equal(late[0], [3.0, -3.0])
    assert f[0] == pytest.approx(0.5)


def test_delay_line_bad_input() -> None:
    with pytest.raises(ConfigError, match='delay'):
        DelayLine(-0.01, 1e-3)
    with pytest.raises(ConfigError, match='period'):
        DelayLine(0.01, 0.0)
    line = DelayLine(0.01, 1e-3)
    with pytest.raises(InputError, match='not finite'):
        line.push([math.nan, 0.0])


def test_delay_schedule_steps_and_drift() -> None:
    from delay_control.core.delay_line import DelaySchedule

    steps = DelaySchedule(0.05, [5.0, 0.1, 10.0, 0.07])
    assert [steps.at(t) for t in (0.0, 4.999, 5.0, 9.99, 10.0, 99.0)] == [0.05, 0.05, 0.1, 0.1, 0.07, 0.07]
    assert steps.max_delay == 0.1
    drift = DelaySchedule(0.05, [5.0, 0.1, 10.0, 0.07], drift=True)
    assert [round(drift.at(t), 12) for t in (0.0, 2.5, 5.0, 7.5, 10.0, 99.0)] == [0.05, 0.075, 0.1, 0.085, 0.07, 0.07]
    assert DelaySchedule(0.02, []).at(3.0) == 0.02
    for bad, what in (([1.0], 'pairs'), ([2.0, 0.1, 1.0, 0.2], 'increase'), ([1.0, -0.1], '>= 0'),
                      ([-1.0, 0.1], 'increase')):
        with pytest.raises(ConfigError, match=what):
            DelaySchedule(0.05, bad)
