"""The online delay estimator on synthetic shifts: the effort is the command, delayed by a known amount."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delay_control.core.delay_estimator import DelayEstimator, Estimate, EstimatorConfig, follow
from delay_control.core.errors import ConfigError

H = 0.001


def commands(n: int, seed: int = 0) -> np.ndarray:
    """Two joints' commands: a few sines (0.2-8 Hz) and a small broadband part, as a closed loop's."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * H
    u = np.empty((n, 2))
    for j, amp in enumerate((20.0, 2.0)):
        u[:, j] = amp * (np.sin(2 * np.pi * 0.24 * t + j) + 0.3 * np.sin(2 * np.pi * 3.1 * t)
                         + 0.1 * np.sin(2 * np.pi * 7.7 * t + 2 * j))
        u[:, j] += amp * 0.01 * np.convolve(rng.standard_normal(n), np.ones(5) / 5, 'same')
    return u


def delayed(u: np.ndarray, tau: float) -> np.ndarray:
    """The effort a plant reports for ``u`` delayed by ``tau`` (doc/model.md): applied over the period ending now."""
    d = math.floor(tau / H + 1e-9)
    f = tau / H - d
    f = 0.0 if f < 1e-9 else f
    n = u.shape[0]
    y = np.zeros_like(u)
    for k in range(n):
        a = u[k - 1 - d] if k - 1 - d >= 0 else 0.0
        c = u[k - 2 - d] if k - 2 - d >= 0 else 0.0
        y[k] = (1 - f) * a + f * c
    return y


def run(u: np.ndarray, y: np.ndarray, valid: np.ndarray | None = None,
        limits: tuple[float, float] = (math.inf, math.inf), **cfg: object) -> list[tuple[int, Estimate]]:
    est = DelayEstimator(H, EstimatorConfig(**cfg), limits=limits)  # type: ignore[arg-type]
    out = []
    for k in range(u.shape[0]):
        got = est.push(u[k, 0], u[k, 1], y[k, 0], y[k, 1], True if valid is None else bool(valid[k]))
        if got is not None:
            out.append((k, got))
    return out


@pytest.mark.parametrize('tau', [0.0, 0.001, 0.05, 0.1, 0.237])
def test_an_integer_shift_is_found_exactly(tau):
    u = commands(1500)
    got = run(u, delayed(u, tau))
    assert got, 'no estimate at all'
    for _, e in got:
        assert e.delay == pytest.approx(tau, abs=1e-9)
        assert e.confidence > 0.999


@pytest.mark.parametrize('tau', [0.0504, 0.0725, 0.1001, 0.0999])
def test_a_fractional_shift_is_refined_below_one_sample(tau):
    u = commands(1500, seed=1)
    got = run(u, delayed(u, tau))
    assert got
    for _, e in got:
        assert e.delay == pytest.approx(tau, abs=1e-6)  # the model is linear in f: exact without noise


def test_noise_on_the_effort_costs_resolution_and_confidence_but_not_the_shift():
    u = commands(3000, seed=2)
    y = delayed(u, 0.0723)
    rng = np.random.default_rng(5)
    clean = [e for _, e in run(u, y)]
    noisy_y = y + rng.standard_normal(y.shape) * np.array([0.2, 0.02])  # 1 % of each joint's amplitude
    noisy = [e for _, e in run(u, noisy_y)]
    assert noisy
    errors = np.array([e.delay - 0.0723 for e in noisy])
    assert np.median(np.abs(errors)) < 0.1 * H  # a tenth of a sample
    assert np.abs(errors).max() < 0.5 * H
    assert max(e.confidence for e in noisy) < min(e.confidence for e in clean)
    assert min(e.confidence for e in noisy) > 0.5


def test_clamped_efforts_are_masked():
    u = commands(1500, seed=3) * 1.5  # link 1 up to ~ 42 N m
    y = np.clip(delayed(u, 0.06), -25.0, 25.0)  # the actuator saturates at 25 N m on link 1
    assert np.mean(np.abs(y[:, 0]) >= 25.0) > 0.1  # many clipped samples
    masked = run(u, y, limits=(25.0, 1e9))
    assert masked and all(e.delay == pytest.approx(0.06, abs=1e-9) for _, e in masked)
    assert all(e.valid < 400 for _, e in masked)  # the clipped ones were left out
    unmasked = run(u, y)
    assert max(abs(e.delay - 0.06) for _, e in unmasked) > 1e-6  # the clipping would have biased it


def test_gaps_dropped_and_held_samples_are_masked():
    u = commands(1500, seed=4)
    y = delayed(u, 0.0831)
    rng = np.random.default_rng(0)
    valid = rng.random(1500) > 0.25  # a quarter missing
    y[~valid] = rng.standard_normal((int((~valid).sum()), 2)) * 50  # whatever a missing sample holds
    y[100:160] = np.nan  # a gap: no effort at all
    valid[100:160] = True  # NaN alone must mask
    got = run(u, y, valid)
    assert got
    assert all(e.delay == pytest.approx(0.0831, abs=1e-6) for _, e in got)


def test_a_window_without_excitation_gives_no_estimate():
    n = 1000
    u = np.tile([3.0, -1.0], (n, 1))  # a constant command: every shift fits
    est = DelayEstimator(H, EstimatorConfig())
    outs = [est.push(*u[k], *u[k]) for k in range(n)]
    assert all(o is None for o in outs)
    assert est.no_excitation > 0
    # too few valid samples: none either
    u2 = commands(1000)
    y2 = delayed(u2, 0.05)
    est2 = DelayEstimator(H, EstimatorConfig())
    outs2 = [est2.push(*u2[k], *y2[k], k % 3 == 0) for k in range(1000)]
    assert all(o is None for o in outs2)


def test_a_step_of_the_delay_is_followed_within_a_window():
    u = commands(3000, seed=6)
    y = np.concatenate([delayed(u, 0.05)[:1500], delayed(u, 0.1)[1500:]])
    got = run(u, y)
    before = [e for k, e in got if k < 1500]
    after = [e for k, e in got if k >= 1500 + 400 + 102]  # the window has left the old delay
    assert before and after
    assert all(e.delay == pytest.approx(0.05, abs=1e-9) for e in before)
    assert all(e.delay == pytest.approx(0.1, abs=1e-9) for e in after)


def test_follow_is_rate_limited_bounded_and_gated_by_confidence():
    cfg = EstimatorConfig(min_delay=0.01, max_delay=0.2, rate=0.1, min_confidence=0.6)
    good = Estimate(delay=0.15, confidence=0.9, shift=151, valid=400)
    assert follow(0.05, good, cfg, 0.01) == pytest.approx(0.051)  # 0.1 s/s for 10 ms
    assert follow(0.1495, good, cfg, 0.01) == pytest.approx(0.15)  # reaches it, no overshoot
    assert follow(0.05, Estimate(0.15, 0.5, 151, 400), cfg, 0.01) == 0.05  # not confident: stays
    assert follow(0.05, None, cfg, 0.01) == 0.05
    assert follow(0.199, Estimate(5.0, 1.0, 5001, 400), cfg, 1.0) == 0.2  # bounded
    assert follow(0.011, Estimate(0.0, 1.0, 1, 400), cfg, 1.0) == 0.01
    tau = 0.05
    for _ in range(2000):  # a second at 1 kHz: 0.1 s/s moves 0.1 s at most
        tau = follow(tau, good, cfg, 0.001)
    assert tau == pytest.approx(0.15)


def test_bad_settings_are_refused_naming_them():
    for kw, name in (({'window': 5}, 'window'), ({'max_delay': -1.0}, 'max_delay'), ({'rate': 0.0}, 'rate'),
                     ({'min_confidence': 2.0}, 'min_confidence'), ({'every': 0}, 'every')):
        with pytest.raises(ConfigError, match=name):
            EstimatorConfig(**kw)
    with pytest.raises(ConfigError, match='period'):
        DelayEstimator(0.0)
