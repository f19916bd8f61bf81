"""Each controller against a direct transcription of its equation in the paper."""

from __future__ import annotations

import math

import numpy as np
import pytest

from delay_control.core.arm import ArmParams, inverse_mass_matrix
from delay_control.core.controllers import NS, Controller, ControllerSpec, default_b_matrix, set_window
from delay_control.core.laws import G_K1
from delay_control.core.delay_line import DelayLine, split_delay
from delay_control.core.errors import ConfigError, InputError

H = 1e-3
BIG = (1e9, 1e9)  # limits out of the way of the equation checks
PID = {'ka': (40.0, 5.0), 'alpha1': (8.0, 12.0), 'alpha2': (1.5, 3.0)}
PD = {'kb': (50.0, 4.0), 'alpha': (9.0, 11.0)}


def _inputs(n: int, seed: int = 0) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    q, dq, qr, dqr = (rng.normal(size=(n, 2)) * s for s in (0.3, 1.0, 0.3, 1.0))
    return q, dq, qr, dqr


def _run(spec: ControllerSpec, n: int = 300, seed: int = 0) -> np.ndarray:
    c = Controller(spec, H)
    q, dq, qr, dqr = _inputs(n, seed)
    return np.array([c.step(k * H, q[k], dq[k], qr[k], dqr[k])[0] for k in range(n)])


def _window(us: list[np.ndarray], k: int, tau: float) -> np.ndarray:
    """h * (u_{k-1} + ... + u_{k-d}) + f h u_{k-d-1}: the ZOH integral over [t_k - tau, t_k)."""
    d, f = split_delay(tau, H)
    past = lambda j: us[k - j] if k - j >= 0 else np.zeros(2)  # noqa: E731 -- a one-line closure
    return H * sum((past(j) for j in range(1, d + 1)), np.zeros(2)) + f * H * past(d + 1)


@pytest.mark.parametrize('tau', [0.0, 0.001, 0.02, 0.0235])
def test_pd_ctr_is_eq_37_42(tau: float) -> None:
    spec = ControllerSpec('pd_ctr', PD, assumed_delay=tau, torque_limit=BIG, torque_policy='clamp')
    got = _run(spec)
    q, dq, qr, dqr = _inputs(len(got))
    b = default_b_matrix()
    kb, alpha = np.array(PD['kb']), np.array(PD['alpha'])
    us: list[np.ndarray] = []
    for k in range(len(got)):
        e1, de1 = qr[k] - q[k], dqr[k] - dq[k]
        us.append(kb * (de1 + alpha * e1 - b @ _window(us, k, tau)))
    np.testing.assert_allclose(got, np.array(us), rtol=1e-12, atol=1e-9)


@pytest.mark.parametrize('tau', [0.0, 0.003, 0.0117])
def test_pid_ctr_is_eq_8(tau: float) -> None:
    spec = ControllerSpec('pid_ctr', PID, assumed_delay=tau, torque_limit=BIG, torque_policy='clamp')
    got = _run(spec)
    q, dq, qr, dqr = _inputs(len(got))
    arm = ArmParams()
    ka, a1, a2 = (np.array(PID[k]) for k in ('ka', 'alpha1', 'alpha2'))
    d, f = split_delay(tau, H)
    us: list[np.ndarray] = []
    integral = np.zeros(2)
    integrand = np.zeros(2)
    e2a0 = None
    for k in range(len(got)):
        e2a = (dqr[k] - dq[k]) + a1 * (qr[k] - q[k])
        e2a0 = e2a if e2a0 is None else e2a0
        integral = integral + H * integrand
        u = ka * (e2a + integral) - ka * e2a0
        us.append(u)
        past = lambda j: us[k - j] if k - j >= 0 else np.zeros(2)  # noqa: E731 -- a one-line closure
        u_hat_delayed = (1 - f) * past(d) + f * past(d + 1)
        integrand = a2 * e2a + inverse_mass_matrix(arm, q[k]) @ (u_hat_delayed - u)
    np.testing.assert_allclose(got, np.array(us), rtol=1e-11, atol=1e-8)


def test_pd_is_traditional_pd() -> None:
    got = _run(ControllerSpec('pd', PD, torque_limit=BIG, torque_policy='clamp'))
    q, dq, qr, dqr = _inputs(len(got))
    want = np.array(PD['kb']) * ((dqr - dq) + np.array(PD['alpha']) * (qr - q))
    np.testing.assert_allclose(got, want, rtol=1e-13)


def test_pid_is_eq_8_without_predictor() -> None:
    got = _run(ControllerSpec('pid', PID, assumed_delay=0.05, torque_limit=BIG, torque_policy='clamp'))
    q, dq, qr, dqr = _inputs(len(got))
    ka, a1, a2 = (np.array(PID[k]) for k in ('ka', 'alpha1', 'alpha2'))
    e2a = (dqr - dq) + a1 * (qr - q)
    integral = np.vstack([np.zeros(2), np.cumsum(H * a2 * e2a, axis=0)[:-1]])
    np.testing.assert_allclose(got, ka * (e2a + integral) - ka * e2a[0], rtol=1e-11, atol=1e-9)


def test_ctr_with_zero_assumed_delay_is_the_traditional_law() -> None:
    for ctr, plain, gains in (('pd_ctr', 'pd', PD), ('pid_ctr', 'pid', PID)):
        a = _run(ControllerSpec(ctr, gains, assumed_delay=0.0, torque_limit=BIG, torque_policy='clamp'), seed=3)
        b = _run(ControllerSpec(plain, gains, assumed_delay=0.0, torque_limit=BIG, torque_policy='clamp'), seed=3)
        np.testing.assert_array_equal(a, b)
    # and the predictor term does change things once tau_hat > 0
    a = _run(ControllerSpec('pid_ctr', PID, assumed_delay=0.01, torque_limit=BIG, torque_policy='clamp'))
    b = _run(ControllerSpec('pid', PID, assumed_delay=0.01, torque_limit=BIG, torque_policy='clamp'))
    assert np.max(np.abs(a - b)) > 1e-3


@pytest.mark.parametrize('tau', [0.005, 0.0125])
def test_window_is_the_torque_still_in_flight(tau: float) -> None:
    """The pd_ctr window equals the part of the sent commands the plant has yet to apply.

    With the delay line the plant uses, the commands issued before t_k deliver
    exactly int_{t_k}^{t_k + tau} of torque after t_k: the predictor's window must
    equal that (an off-by-one window would be a wrong assumed delay).
    """
    n = 120
    rng = np.random.default_rng(5)
    us = [rng.normal(size=2) for _ in range(n)]
    k = 80
    line = DelayLine(tau, H)
    delivered = np.zeros(2)
    for j in range(n):
        # after t_k only the commands issued before k count: later ones are zeroed
        line.push(us[j] if j < k else np.zeros(2))
        early, late, f = line.output()
        if j >= k:
            delivered += H * (f[0] * early[0] + (1 - f[0]) * late[0])
    np.testing.assert_allclose(_window(us, k, tau), delivered, rtol=1e-12)


@pytest.mark.parametrize('tau', [0.004, 0.0117])
def test_held_periods_count_in_the_window_as_what_the_plant_received(tau: float) -> None:
    """Late steps and stale inputs: eq. (37)/(42) over the signal the plant actually got.

    At random samples the controller does not step: the previous command stays in
    effect (``hold()``), or zero is sent (``hold(command=0)``).  Each step must still be
    eq. (42) with the window the ZOH integral of the commands received per period.
    """
    spec = ControllerSpec('pd_ctr', PD, assumed_delay=tau, torque_limit=BIG, torque_policy='clamp')
    c = Controller(spec, H)
    q, dq, qr, dqr = _inputs(400, seed=3)
    rng = np.random.default_rng(9)
    b = default_b_matrix()
    kb, alpha = np.array(PD['kb']), np.array(PD['alpha'])
    received: list[np.ndarray] = []
    steps = 0
    k = 0
    while k < 400:
        what = rng.choice(['step', 'step', 'hold', 'zero'])
        if what == 'step' or not received:
            got = c.step(k * H, q[k], dq[k], qr[k], dqr[k])[0]
            e1, de1 = qr[k] - q[k], dqr[k] - dq[k]
            want = kb * (de1 + alpha * e1 - b @ _window(received, k, tau))
            np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-9)
            received.append(got)
            steps += 1
            k += 1
        else:
            n = int(rng.integers(1, 6))
            c.hold(n, command=np.zeros(2) if what == 'zero' else None)
            received += [np.zeros(2) if what == 'zero' else received[-1]] * n
            k += n
    assert steps > 50 and len(received) >= 400


def test_hold_refuses_bad_input_and_leaves_an_aborted_controller_alone() -> None:
    c = Controller(ControllerSpec('pd_ctr', PD, assumed_delay=0.005), H)
    with pytest.raises(InputError, match='periods'):
        c.hold(-1)
    with pytest.raises(InputError, match='command'):
        c.hold(1, command=[np.nan, 0.0])
    c.step(0.0, [0, 0], [0, 0], [0.0, 10.0], [0, 0])  # 4 * 10 * 11 N m > 20: aborts
    assert c.aborted[0]
    before = c.history.copy(), c.state.copy()
    c.hold(3)
    np.testing.assert_array_equal(c.history, before[0])
    np.testing.assert_array_equal(c.state, before[1])


def test_torque_limit_abort_and_clamp() -> None:
    spec = ControllerSpec('pd', {'kb': (1000.0, 1000.0), 'alpha': (1.0, 1.0)}, torque_limit=(240.0, 20.0))
    c = Controller(spec, H)
    np.testing.assert_allclose(c.step(0.0, [0, 0], [0, 0], [0.01, 0.0], [0, 0]), [[10.0, 0.0]])
    out = c.step(H, [0, 0], [0, 0], [0.0, 0.1], [0, 0])  # 1000 * 0.1 = 100 N m > 20
    assert np.all(out == 0) and c.aborted[0] and c.abort_time[0] == pytest.approx(H)
    assert np.all(c.step(2 * H, [0, 0], [0, 0], [0.0, 0.0], [0, 0]) == 0)  # stays off
    clamp = Controller(ControllerSpec('pd', spec.gains, torque_policy='clamp'), H)
    np.testing.assert_array_equal(clamp.step(0.0, [0, 0], [0, 0], [1.0, -1.0], [0, 0]), [[240.0, -20.0]])
    assert clamp.limit_hits[0] == 1 and not clamp.aborted[0]


def test_batch_rows_are_independent() -> None:
    specs = [ControllerSpec('pd_ctr', PD, assumed_delay=0.01, torque_limit=BIG, torque_policy='clamp'),
             ControllerSpec('pid_ctr', PID, assumed_delay=0.02, torque_limit=BIG, torque_policy='clamp')]
    batch = Controller(specs, H)
    q, dq, qr, dqr = _inputs(50)
    out = np.array([batch.step(k * H, q[k], dq[k], qr[k], dqr[k]) for k in range(50)])
    for i, spec in enumerate(specs):
        np.testing.assert_array_equal(out[:, i], _run(spec, n=50))


def test_b_scaling_is_applied_once_however_often_a_spec_is_copied() -> None:
    from dataclasses import replace

    spec = ControllerSpec('pd_ctr', PD, assumed_delay=0.1, b_scale_percent=-75.0)
    np.testing.assert_allclose(spec.b_effective, 0.25 * default_b_matrix(), rtol=1e-15)
    copied = replace(replace(spec, torque_policy='clamp'), assumed_delay=0.05)
    np.testing.assert_array_equal(copied.b_effective, spec.b_effective)
    np.testing.assert_array_equal(copied.pack(H)[7:11], spec.pack(H)[7:11])
    given = ControllerSpec('pd_ctr', PD, b_matrix=[[2.0, 0.5], [0.5, 1.0]], b_scale_percent=100.0)
    np.testing.assert_array_equal(replace(given, torque_policy='clamp').b_effective, [[4.0, 1.0], [1.0, 2.0]])


def test_bad_inputs_and_settings_raise_clear_errors() -> None:
    with pytest.raises(ConfigError, match='unknown controller'):
        ControllerSpec('lqr', PD)
    with pytest.raises(ConfigError, match='kb'):
        ControllerSpec('pd', {'kb': (-1.0, 2.0), 'alpha': (1.0, 1.0)})
    with pytest.raises(ConfigError, match='missing gain'):
        ControllerSpec('pid', {'ka': 1.0})
    with pytest.raises(ConfigError, match='unknown gain'):
        ControllerSpec('pd', {**PD, 'ki': 1.0})
    with pytest.raises(ConfigError, match='assumed_delay'):
        ControllerSpec('pd_ctr', PD, assumed_delay=-0.1)
    with pytest.raises(ConfigError, match='positive definite'):
        ControllerSpec('pd_ctr', PD, b_matrix=[[1.0, 2.0], [2.0, 1.0]])
    with pytest.raises(ConfigError, match='torque_policy'):
        ControllerSpec('pd', PD, torque_policy='ignore')
    c = Controller(ControllerSpec('pd', PD), H)
    with pytest.raises(InputError, match='q'):
        c.step(0.0, [math.nan, 0.0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(InputError, match='shape'):
        c.step(0.0, [0.0, 0.0, 0.0], [0, 0], [0, 0], [0, 0])
    with pytest.raises(InputError, match='time'):
        c.step(math.inf, [0.0, 0.0], [0, 0], [0, 0], [0, 0])
    # a refused step leaves the state alone
    assert not c.state.any()


def test_restart_resumes_from_zero_and_keeps_the_window() -> None:
    """After a fault that sent zero: PID restarts bumplessly, the predictor keeps what is in flight."""
    q, dq, qr, dqr = _inputs(60, seed=4)
    for kind, gains in (('pid_ctr', PID), ('pd_ctr', PD)):
        spec = ControllerSpec(kind, gains, assumed_delay=0.01, torque_limit=BIG, torque_policy='clamp')
        a, b = Controller(spec, H), Controller(spec, H)
        for k in range(40):
            a.step(k * H, q[k], dq[k], qr[k], dqr[k])
            b.step(k * H, q[k], dq[k], qr[k], dqr[k])
        a.hold(3, command=np.zeros(2))
        b.hold(3, command=np.zeros(2))
        a.restart()
        np.testing.assert_array_equal(a.history, b.history)
        ua = a.step(43 * H, q[43], dq[43], qr[43], dqr[43])
        ub = b.step(43 * H, q[43], dq[43], qr[43], dqr[43])
        if kind == 'pid_ctr':
            np.testing.assert_array_equal(ua, 0.0)  # u = ka (e2a + I) - ka e2a(0), with I = 0
            assert np.all(ub != 0.0)
        else:
            np.testing.assert_array_equal(ua, ub)  # PD+CTR has no state but the window


@pytest.mark.parametrize('tau_hat', [0.01, 0.1, 0.2])
def test_the_predictor_divides_pd_ctrs_steady_gain_by_one_plus_k_b_tau_hat(tau_hat: float) -> None:
    """Held error, long after tau_hat: the window holds tau_hat u, so (I + K B tau_hat) u = K alpha e.

    This is why our Tables 2 and 3 columns rise with B and tau_hat (README, "Results").
    """
    spec = ControllerSpec('pd_ctr', PD, assumed_delay=tau_hat, torque_limit=BIG, torque_policy='clamp')
    c = Controller(spec, H)
    e = np.array([0.02, -0.01])
    for k in range(20_000):  # 20 s: every transient of the window has died out
        u = c.step(k * H, np.zeros(2), np.zeros(2), e, np.zeros(2))[0]
    k_mat = np.diag(PD['kb'])
    want = np.linalg.solve(np.eye(2) + k_mat @ default_b_matrix() * tau_hat, k_mat @ (np.array(PD['alpha']) * e))
    np.testing.assert_allclose(u, want, rtol=1e-6)


def test_a_moving_tau_hat_is_eq_37_42_with_the_window_of_each_step() -> None:
    """set_assumed_delay before each step: the command is eq. (42) with that step's tau_hat, whatever came before."""
    spec = ControllerSpec('pd_ctr', PD, assumed_delay=0.005, torque_limit=BIG, torque_policy='clamp')
    n = 300
    taus = 0.005 + 0.02 * np.sin(np.arange(n) / 40.0) ** 2  # up and down through many whole samples
    c = Controller(spec, H, max_assumed_delay=0.03)
    q, dq, qr, dqr = _inputs(n)
    got = []
    for k in range(n):
        c.set_assumed_delay(float(taus[k]))
        got.append(c.step(k * H, q[k], dq[k], qr[k], dqr[k])[0])
    b = default_b_matrix()
    kb, alpha = np.array(PD['kb']), np.array(PD['alpha'])
    us: list[np.ndarray] = []
    for k in range(n):
        us.append(kb * (dqr[k] - dq[k] + alpha * (qr[k] - q[k]) - b @ _window(us, k, taus[k])))
    np.testing.assert_allclose(np.array(got), np.array(us), rtol=1e-11, atol=1e-9)


@pytest.mark.parametrize('kind', ['pd_ctr', 'pid_ctr'])
def test_moving_tau_hat_across_a_whole_sample_does_not_jump_the_command(kind: str) -> None:
    gains = PD if kind == 'pd_ctr' else PID
    spec = ControllerSpec(kind, gains, assumed_delay=0.02, torque_limit=BIG, torque_policy='clamp')
    q, dq, qr, dqr = _inputs(201)
    outs = []
    for tau in (0.02 - 1e-8, 0.02, 0.02 + 1e-8):  # just below, at and just above 20 samples
        c = Controller(spec, H, max_assumed_delay=0.05)
        for k in range(200):
            c.step(k * H, q[k], dq[k], qr[k], dqr[k])
        c.set_assumed_delay(tau)
        outs.append(c.step(200 * H, q[200], dq[200], qr[200], dqr[200])[0])
        if kind == 'pid_ctr':  # its predictor enters the integrand: one step further shows it
            outs[-1] = c.step(201 * H, q[200], dq[200], qr[200], dqr[200])[0]
    scale = np.abs(outs[1]).max()
    assert np.abs(outs[0] - outs[1]).max() < 1e-4 * scale and np.abs(outs[2] - outs[1]).max() < 1e-4 * scale
    with pytest.raises(ConfigError, match='beyond the window'):
        Controller(spec, H, max_assumed_delay=0.05).set_assumed_delay(0.06)


def test_a_gain_schedule_moves_the_gains_with_tau_hat_and_bounds_them() -> None:
    """set_window sets the law's gains to the configured ones times the schedule's factors at tau_hat:
    linear between points, the end point's beyond them; the C kernel and the Python one agree exactly."""
    sched = ((0.01, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0), (0.03, 0.5, 0.8, 0.6, 0.7, 0.9, 0.4))
    spec = ControllerSpec('pid_ctr', PID, assumed_delay=0.01, gain_schedule=sched)
    base = spec.pack(H)
    slots = slice(G_K1, G_K1 + 6)
    last = np.array(sched[1][1:])
    for tau, share in ((0.0, 0.0), (0.01, 0.0), (0.015, 0.25), (0.02, 0.5), (0.03, 1.0), (0.05, 1.0)):
        factors = 1.0 + share * (last - 1.0)  # linear from the first point to the last, constant beyond
        got = []
        for fn in (set_window, getattr(set_window, '__wrapped__', set_window)):
            g = base.copy()
            d, f = split_delay(tau, H)
            fn(g, np.zeros(NS), np.zeros((64, 2)), d, f)
            got.append(g)
        np.testing.assert_array_equal(got[0], got[1])
        np.testing.assert_allclose(got[0][slots], base[slots] * factors, rtol=1e-12)
    with pytest.raises(ConfigError, match='gain_schedule'):
        ControllerSpec('pd_ctr', PD, gain_schedule=((0.02, 1.0, 1, 1, 1, 1, 1), (0.01, 1.0, 1, 1, 1, 1, 1)))


def test_table1_schedule_holds_the_configured_gains_where_they_were_tuned_and_only_lowers_them() -> None:
    from delay_control import params  # the schedule is read from config/ (not core)

    sched = params.table1_schedule('pd_ctr', 0.05)
    by_delay = {round(pt[0], 6): pt[1:] for pt in sched}
    assert by_delay[0.05] == (1.0,) * 6 and all(max(f) <= 1.0 for f in by_delay.values())
    # Table 1: kb of link 1 and both alphas fall with the delay from 50 to 100 ms (config/table1_*.yaml)
    assert by_delay[0.1][0] == pytest.approx(271.442 / 528.195) and by_delay[0.1][2] == pytest.approx(10.377 / 18.626)
    assert params.table1_schedule('pd', 0.05) == ()
