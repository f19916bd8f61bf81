"""The sensing model against closed forms, in the closed loop, and off: the ideal plant bit for bit."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from delay_control.core.arm import Disturbance
from delay_control.core.controllers import NS, ControllerSpec, law_step
from delay_control.core.delay_line import ring_get, ring_push, split_delay
from delay_control.core.errors import ConfigError
from delay_control.core.integrate import advance
from delay_control.core.sensing import (
    NNS,
    PAPER_COUNTS_PER_REV,
    PlantSensing,
    Sensing,
    actuate,
    from_params,
    measure,
    quantise,
)
from delay_control.core.simulate import Experiment, simulate

H = 1e-3
LSB = 2.0 * math.pi / PAPER_COUNTS_PER_REV


def _measure_series(sensing: Sensing, q: np.ndarray, dq0: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """The model's readings ``(N, 4)`` of positions ``q`` ``(N, 2)`` sampled every ``H``."""
    sp = sensing.as_array(H)
    ss = np.zeros(NNS)
    out = np.empty((q.shape[0], 4))
    for k in range(q.shape[0]):
        dq = dq0 if k == 0 else (0.0, 0.0)  # the true velocity is only read at the first sample
        out[k] = measure(sp, ss, H, q[k, 0], q[k, 1], dq[0], dq[1])
    return out


def test_quantisation_error_is_at_most_half_a_count_and_lands_on_counts() -> None:
    q = np.random.default_rng(1).uniform(-7.0, 7.0, 20000)
    got = np.array([quantise(v, LSB) for v in q])
    assert np.max(np.abs(got - q)) <= 0.5 * LSB * (1 + 1e-9)
    assert np.max(np.abs(got - q)) > 0.49 * LSB  # the bound is reached, so it is the right bound
    counts = got / LSB
    np.testing.assert_allclose(counts, np.round(counts), rtol=0, atol=1e-6)
    assert quantise(0.3, 0.0) == 0.3  # counts_per_rev 0: exact


def test_backward_difference_is_the_mean_velocity_over_the_step() -> None:
    # q = c t^2: the mean velocity over [t_{k-1}, t_k] is c (t_{k-1} + t_k)
    t = np.arange(400) * H
    c = np.array([3.0, -0.7])
    q = c * t[:, None] ** 2
    mean = c * (t[1:, None] + t[:-1, None])
    exact = _measure_series(Sensing(enabled=True, counts_per_rev=0.0), q)
    np.testing.assert_allclose(exact[1:, 2:], mean, rtol=1e-9, atol=1e-12)
    np.testing.assert_array_equal(exact[:, :2], q)
    # quantised: off by at most one count over the step (half a count at each end)
    coarse = _measure_series(Sensing(enabled=True), q)
    assert np.max(np.abs(coarse[1:, 2:] - mean)) <= LSB / H * (1 + 1e-9)


def test_velocity_filter_step_response_is_the_first_order_one() -> None:
    # a ramp at V from t = 0, read from rest: the backward difference steps from 0 to V
    tau = 0.02
    v = 0.4
    t = np.arange(300) * H
    q = np.stack([v * t, -v * t], axis=1)
    got = _measure_series(Sensing(enabled=True, counts_per_rev=0.0, velocity_filter=tau), q)
    want = v * (1.0 - np.exp(-t / tau))
    np.testing.assert_allclose(got[:, 2], want, rtol=0, atol=1e-12)
    np.testing.assert_allclose(got[:, 3], -want, rtol=0, atol=1e-12)
    assert got[int(tau / H), 2] == pytest.approx(v * (1 - math.exp(-1)), abs=1e-12)  # 63 % at one time constant


def test_ripple_and_noise_add_to_the_torque() -> None:
    s = Sensing(enabled=True, ripple_amplitude=(2.0, 0.5), ripple_cycles=(16.0, 8.0))
    sp = s.as_array(H)
    u = actuate(sp, 0.1, -0.2, 10.0, 1.0, 0.3, -0.1)
    assert u[0] == pytest.approx(10.0 + 2.0 * math.sin(1.6) + 0.3, abs=1e-12)
    assert u[1] == pytest.approx(1.0 + 0.5 * math.sin(-1.6) - 0.1, abs=1e-12)
    noisy = Sensing(enabled=True, torque_noise=(1.5, 0.2), seed=7)
    draws = noisy.noise(50000)
    np.testing.assert_allclose(draws.std(axis=0), [1.5, 0.2], rtol=0.02)
    # the node draws period by period (in growing blocks): the same sequence as offline
    plant = PlantSensing(noisy, H, steps=64)
    x = np.zeros(4)
    node = np.array([plant.torque(k, x, 0.0, 0.0) for k in range(1000)])
    np.testing.assert_array_equal(node, noisy.noise(1000))


def test_params_build_the_model_and_bad_values_are_refused() -> None:
    s = from_params({'sensing.enabled': True, 'sensing.velocity_filter': 0.005, 'sensing.torque_noise': [0.1, 0.0]})
    assert s.enabled and s.counts_per_rev == PAPER_COUNTS_PER_REV and s.velocity_filter == 0.005
    assert s.torque_noise == (0.1, 0.0) and s.noisy
    assert from_params({}) == Sensing()
    with pytest.raises(ConfigError, match='sensing.torque_noise'):
        Sensing(torque_noise=(-1.0, 0.0))
    with pytest.raises(ConfigError, match='sensing.velocity_filter'):
        Sensing(velocity_filter=-0.1)


def _experiment(**kw: object) -> Experiment:
    spec = ControllerSpec('pd_ctr', {'kb': (150.0, 8.0), 'alpha': (10.0, 20.0)}, assumed_delay=0.0105)
    return Experiment(spec, delay=0.0115, duration=2.0, disturbance=Disturbance(amplitude=(3.0, 0.4),
                      frequency=(2.0, 5.0)), substeps=2, **kw)  # fmt: skip


def _reference_loop(exp: Experiment) -> np.ndarray:
    """The closed loop as it was before the sensing model: law_step, delay line, advance (same backend)."""
    h = exp.period
    ref = exp.trajectory.evaluate(np.arange(exp.steps) * h)
    g = exp.controller.pack(h)
    s = np.zeros(NS)
    chist = np.zeros((exp.controller.window_samples(h), 2))
    d, f = split_delay(exp.delay, h)
    dhist = np.zeros((d + 2, 2))
    dstate = np.zeros(1)
    p, dist = exp.arm.as_array(), exp.disturbance.as_array()
    lim = exp.arm.torque_limit
    x = np.array(exp.initial_state)
    q = np.empty((exp.steps, 2))
    for k in range(exp.steps):
        q[k] = x[:2]
        u1, u2 = law_step(g, s, chist, h, k * h, x[0], x[1], x[2], x[3], ref.q[k, 0], ref.q[k, 1],
                          ref.dq[k, 0], ref.dq[k, 1])  # fmt: skip
        ring_push(dhist, dstate, u1, u2)
        a = [min(max(v, -m), m) for v, m in zip(ring_get(dhist, dstate, d), lim)]
        c = [min(max(v, -m), m) for v, m in zip(ring_get(dhist, dstate, d + 1), lim)]
        advance(p, dist, x, k * h, h, f, c[0], c[1], a[0], a[1], exp.substeps)
    return q


def test_model_off_is_the_ideal_plant_bit_for_bit() -> None:
    exp = _experiment()
    off, explicit = simulate([exp, replace(exp, sensing=Sensing(enabled=False, torque_noise=(5.0, 5.0)))], record=True)
    want = _reference_loop(exp)
    assert np.array_equal(off.trace['q'], want)
    assert np.array_equal(explicit.trace['q'], want) and explicit.rms_deg == off.rms_deg
    assert off.to_row()['sensing'] is False


def test_model_on_changes_the_loop_by_what_it_models() -> None:
    exp = _experiment()
    ideal, quant, rough = simulate([
        exp,
        replace(exp, sensing=Sensing(enabled=True)),
        replace(exp, sensing=Sensing(enabled=True, torque_noise=(2.0, 0.2), ripple_amplitude=(3.0, 0.3),
                                     ripple_cycles=(16.0, 16.0), seed=3)),
    ], record=True)  # fmt: skip
    # the resolution of the paper's resolvers costs little; ripple and noise cost more
    d_quant = np.max(np.abs(quant.trace['q'] - ideal.trace['q']))
    d_rough = np.max(np.abs(rough.trace['q'] - ideal.trace['q']))
    assert 0 < d_quant < 1e-3 and d_rough > d_quant
    assert quant.to_row()['sensing']['counts_per_rev'] == PAPER_COUNTS_PER_REV
    assert quant.ok and rough.ok
