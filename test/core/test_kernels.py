"""The three implementations of the hot loops (C, numba, Python) give the same numbers.

The Python functions are the reference; the C transcription (``_kernels.c``) and the
numba compilation must agree with them on random inputs and on whole closed loops,
and the C wrappers must refuse arrays they would misread.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from delay_control.core import _native, backend
from delay_control.core.arm import ArmParams, Disturbance
from delay_control.core.controllers import KINDS, NS, S_ABORT_T, S_ABORTED, S_HITS, ControllerSpec, law_step
from delay_control.core import replay
from delay_control.core.delay_estimator import EB_W, NEB, DelayEstimator, EstimatorConfig, estimator_estimate
from delay_control.core.delay_estimator import estimator_step
from delay_control.core.errors import InputError
from delay_control.core.integrate import advance, rk4_hold
from delay_control.core.laws import LAWS

native = pytest.mark.skipif(backend.BACKEND != 'native', reason='the C kernels are not built here')
#: Every law's default gains, from the table (pid: ka 60/6, alpha1 10, alpha2 2; pd: kb 60/6, alpha 10).
GAINS = {kind: {g.name: g.default for g in law.gains} for kind, law in LAWS.items()}


def _backend_env(name: str) -> dict[str, str]:
    return {**os.environ, backend.ENV: name}


def _available() -> list[str]:
    out = ['python']
    if _native.library_path() is not None:
        out.append('native')
    try:
        import numba  # noqa: F401 -- imported only to learn whether numba is installed
    except ImportError:
        pass
    else:
        out.append('numba')
    return out


SIM = (
    'import json, sys; from delay_control.core import backend; '
    'from delay_control.core.arm import Disturbance; '
    'from delay_control.core.controllers import ControllerSpec; '
    'from delay_control.core.simulate import Experiment, simulate; '
    'exps = [Experiment(ControllerSpec(k, g, assumed_delay=0.0105, torque_policy=p), delay=0.0115, duration=0.4, '
    '        substeps=3, disturbance=Disturbance(amplitude=(3.0, 0.4), frequency=(2.0, 5.0))) '
    '        for k, g, p in json.loads(sys.argv[1])]; '
    'res = simulate(exps, record=True); '
    'from delay_control.core import simulate as sm; '
    'print(json.dumps({"backend": backend.BACKEND, "numba": "numba" in sys.modules, '
    '  "auto_loop_in_c": hasattr(sm._run_auto, "__wrapped__"), '
    '  "q": [r.trace["q"].tolist() for r in res], "u": [r.trace["u"].tolist() for r in res], '
    '  "rms": [r.rms_deg for r in res], "aborted": [r.aborted_at for r in res]}))'
)


def test_every_backend_runs_the_same_closed_loops() -> None:
    """Every law (and one driven into its limit), fractional delays, disturbance: all backends agree."""
    cases = [[k, GAINS[k], 'abort'] for k in KINDS]
    cases.append(['pd_ctr', {'kb': (4000.0, 400.0), 'alpha': (10.0, 10.0)}, 'abort'])  # aborts
    cases.append(['pid', {'ka': (400.0, 40.0), 'alpha1': (10.0, 10.0), 'alpha2': (2.0, 2.0)}, 'clamp'])
    runs = {}
    for name in _available():
        out = subprocess.run([sys.executable, '-c', SIM, json.dumps(cases)], env=_backend_env(name),
                             capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
        runs[name] = json.loads(out.stdout)
        assert runs[name]['backend'] == name
    ref = runs['python']
    n = len(KINDS)
    assert ref['aborted'][n] is not None and all(a is None for a in ref['aborted'][:n])
    for name, got in runs.items():
        for key in ('q', 'u', 'rms'):
            for a, b in zip(got[key], ref[key]):
                np.testing.assert_allclose(np.array(a, dtype=float), np.array(b, dtype=float), rtol=1e-10, atol=1e-12,
                                           err_msg=f'{name} vs python: {key}')  # fmt: skip
        assert got['aborted'] == pytest.approx(ref['aborted'], abs=1e-12)
    if 'native' in runs and 'numba' in runs:
        # the C transcription and numba do the same IEEE operations in the same order
        assert runs['native']['q'] == runs['numba']['q']


SIM_SENSING = SIM.replace(
    'for k, g, p in json.loads(sys.argv[1])]; ',
    'for k, g, p in json.loads(sys.argv[1])]; '
    'from dataclasses import replace; from delay_control.core.sensing import Sensing; '
    'exps = [replace(e, sensing=Sensing(enabled=True, velocity_filter=0.004 * i, torque_noise=(0.5 * (i % 2), 0.1), '
    '        ripple_amplitude=(2.0, 0.2), ripple_cycles=(16.0, 8.0), seed=i)) for i, e in enumerate(exps)]; ',
)


SIM_AUTO = SIM.replace(
    'for k, g, p in json.loads(sys.argv[1])]; ',
    'for k, g, p in json.loads(sys.argv[1])]; '
    'from dataclasses import replace; from delay_control.core.delay_estimator import EstimatorConfig; '
    'from delay_control.core.delay_line import DelaySchedule; '
    'est = EstimatorConfig(window=100, every=10, max_delay=0.05); '
    'exps = [replace(e, duration=1.2, delay=0.02, estimation=est, '
    '        delay_schedule=DelaySchedule(0.02, [0.6, 0.03]) if i % 2 else None) for i, e in enumerate(exps)]; '
    'sched = ((0.005, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0), (0.0107, 0.9, 1.0, 0.8, 0.95, 0.7, 1.0), '
    '         (0.03, 0.5, 0.6, 0.7, 0.8, 0.6, 0.9)); '
    'exps = [e.with_controller(gain_schedule=sched) if i >= 2 else e for i, e in enumerate(exps)]; ',
).replace('"aborted": [r.aborted_at for r in res]', '"aborted": [r.aborted_at for r in res], '
          '"tau": [r.trace["tau_hat"].tolist() for r in res]')


def test_every_backend_runs_the_same_loop_with_the_delay_estimated() -> None:
    """Estimation on (tau_hat moving, the window and a gain schedule moved by set_window), a delay that steps:
    all backends agree.

    Native: the whole loop, estimator included, is the C one (``_run_auto``); python: the reference;
    numba: the reference loop around numba's kernels.  The estimator's C sums run in another order
    than numpy's (``_kernels.c``): the tolerance is the other laws' (1e-10 relative on ``q``, ``u``,
    RMS), and ``tau_hat`` to 1.5 ns (its whole ns: a rounding may differ by one).
    """
    assert SIM_AUTO != SIM and '"tau"' in SIM_AUTO
    cases = [[k, GAINS[k], 'abort'] for k in ('pd_ctr', 'pid_ctr')] * 2
    runs = {}
    for name in _available():
        out = subprocess.run([sys.executable, '-c', SIM_AUTO, json.dumps(cases)], env=_backend_env(name),
                             capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
        runs[name] = json.loads(out.stdout)
        assert runs[name]['backend'] == name
        assert runs[name]['auto_loop_in_c'] == (name == 'native')
    ref = runs['python']
    for tau in ref['tau']:
        assert tau[0] == pytest.approx(0.0105) and abs(tau[-1] - tau[0]) > 0.005  # it moved
    assert ref['tau'][1][-1] == pytest.approx(0.03, abs=1e-6)  # the stepped delay's run followed the step
    for name, got in runs.items():
        for key in ('q', 'u', 'rms'):
            for a, b in zip(got[key], ref[key]):
                np.testing.assert_allclose(np.array(a, dtype=float), np.array(b, dtype=float), rtol=1e-10, atol=1e-12,
                                           err_msg=f'{name} vs python: {key}')  # fmt: skip
        for a, b in zip(got['tau'], ref['tau']):
            np.testing.assert_allclose(a, b, rtol=0, atol=1.5e-9, err_msg=f'{name} vs python: tau_hat')


@native
def test_delay_estimator_in_c_equals_python() -> None:
    """The C estimator (push, tracked and whole-range fits, follow) against the numpy reference, step for step.

    A closed loop's kind of command; the effort that command delayed 50 ms, then 103.7 ms (a fraction),
    with noise, a tenth of the samples masked, link 1 clipped at 25 N m, a gap of NaN, and a stretch without
    excitation.  Equal: the buffers, every ``tau_hat`` (whole ns), the valid and no-excitation counts;
    every estimate's delay and confidence to 1e-10 (the sums' order differs, ``_kernels.c``).
    """
    h, n = 0.001, 6000
    rng = np.random.default_rng(7)
    t = np.arange(n) * h
    u = np.stack([20 * np.sin(1.5 * t) + np.sin(20 * t) + 0.3 * rng.standard_normal(n),
                  2 * np.sin(1.5 * t + 1) + 0.1 * np.sin(31 * t)], axis=1)
    u[4000:4600] = u[4000]  # no excitation: every shift fits
    y = np.zeros_like(u)
    y[51:3000], y[3000:] = u[:2949], 0.7 * u[2895:n - 105] + 0.3 * u[2896:n - 104]  # 50 ms, then 103.7 ms
    y += rng.standard_normal(y.shape) * np.array([0.1, 0.01])
    y[:, 0] = np.clip(y[:, 0], -25.0, 25.0)
    y[2000:2050] = np.nan
    valid = rng.random(n) > 0.1
    for cfg in (EstimatorConfig(), EstimatorConfig(track=0), EstimatorConfig(window=100, every=7, max_delay=0.2,
                                                                             track=5, min_confidence=0.9)):
        c, p = DelayEstimator(h, cfg, limits=(25.0, 1e9)), DelayEstimator(h, cfg, limits=(25.0, 1e9))
        tc = tp = 50_000_000
        estimates = 0
        for k in range(n):
            tc = estimator_step(c.params, c.state, c.buffers, *u[k], *y[k], bool(valid[k]), tc, h)
            tp = estimator_step.__wrapped__(p.params, p.state, p.buffers, *u[k], *y[k], bool(valid[k]), tp, h)
            assert tc == tp, (cfg, k)
            a, b = c.last, p.last
            assert (a is None) == (b is None), (cfg, k)
            if a is not None and b is not None:
                estimates += 1
                assert a.valid == b.valid and math.floor(a.shift) == math.floor(b.shift)
                assert abs(a.delay - b.delay) <= 1e-10 and abs(a.confidence - b.confidence) <= 1e-10, (cfg, k, a, b)
        np.testing.assert_array_equal(c.buffers[:EB_W + 1], p.buffers[:EB_W + 1])
        assert c.no_excitation == p.no_excitation > 0 and c.count == p.count == n
        assert estimates > n // 2 and tc * 1e-9 > 0.095  # it followed the step (gated at confidence 0.9: part way)
        assert abs(tc * 1e-9 - 0.1037) < 2e-4 or cfg.min_confidence > 0.5
        assert estimator_estimate(c.params, c.state, c.buffers) == estimator_estimate.__wrapped__(
            p.params, p.state, p.buffers) is True  # fmt: skip
        assert c.last == p.last or abs(c.last.delay - p.last.delay) <= 1e-10
    with pytest.raises(InputError, match='estimator buffers'):
        estimator_step(c.params, c.state, np.zeros((NEB, 10)), 0.0, 0.0, 0.0, 0.0, True, 0, h)


def test_every_backend_runs_the_same_sensing_model() -> None:
    """Quantisation, backward difference and filter, ripple and noise: all backends agree; C equals numba."""
    assert SIM_SENSING != SIM
    cases = [[k, GAINS[k], 'abort'] for k in KINDS]
    runs = {}
    for name in _available():
        out = subprocess.run([sys.executable, '-c', SIM_SENSING, json.dumps(cases)], env=_backend_env(name),
                             capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
        runs[name] = json.loads(out.stdout)
    ref = runs['python']
    for name, got in runs.items():
        for key in ('q', 'u', 'rms'):
            for a, b in zip(got[key], ref[key]):
                np.testing.assert_allclose(np.array(a, dtype=float), np.array(b, dtype=float), rtol=1e-10, atol=1e-12,
                                           err_msg=f'{name} vs python: {key}')  # fmt: skip
    if 'native' in runs and 'numba' in runs:
        assert runs['native']['q'] == runs['numba']['q'] and runs['native']['u'] == runs['numba']['u']


def test_native_start_does_not_import_numba() -> None:
    """The point of the C kernels: a fresh process starts without numba's half second."""
    if 'native' not in _available():
        pytest.skip('the C kernels are not built here')
    out = subprocess.run([sys.executable, '-c', SIM, json.dumps([['pd', GAINS['pd'], 'abort']])],
                         env={k: v for k, v in os.environ.items() if k != backend.ENV},
                         capture_output=True, text=True, timeout=300, check=True)  # fmt: skip
    got = json.loads(out.stdout)
    assert got['backend'] == 'native' and not got['numba']


@pytest.mark.parametrize(
    ('env', 'want'),
    [
        ({backend.ENV: 'fortran'}, "DELAY_CONTROL_KERNELS='fortran': choose one of native, numba, python"),
        ({backend.ENV: ' NUMBA ', 'NUMBA_DISABLE_JIT': '1'}, 'NUMBA_DISABLE_JIT is set'),
    ],
    ids=['unknown', 'numba-disabled'],
)
def test_a_bad_or_unavailable_backend_is_refused_by_name(env: dict[str, str], want: str) -> None:
    out = subprocess.run([sys.executable, '-c', 'import delay_control.core.simulate'], env={**os.environ, **env},
                         capture_output=True, text=True, timeout=120)  # fmt: skip
    assert out.returncode != 0 and want in out.stderr


@native
@pytest.mark.parametrize('kind', KINDS)
@pytest.mark.parametrize('policy', ['abort', 'clamp'])
def test_law_step_in_c_equals_the_python_law(kind: str, policy: str) -> None:
    """Random measurements and irregular times, long enough to fill and wrap the window.

    ``clamp`` keeps hitting a limit at the law's median command; ``abort`` runs under one
    twice its largest until a large error at step 300 ends it.  (The limits come from a
    run without them, so any law of the table is driven into both.)
    """
    rng = np.random.default_rng(7)
    h = 0.001
    times = np.cumsum(h * rng.uniform(0.5, 1.5, 400))
    meas = rng.normal(0.0, 0.3, (400, 8))
    big = 300

    def spec(limit: tuple[float, float]) -> ControllerSpec:
        return ControllerSpec(kind, GAINS[kind], assumed_delay=0.0043, torque_policy=policy, torque_limit=limit,
                              b_scale_percent=-30.0)  # fmt: skip

    free = spec((1e12, 1e12))
    g, s, hist = free.pack(h), np.zeros(NS), np.zeros((free.window_samples(h) + 2, 2))
    u = np.abs([law_step.__wrapped__(g, s, hist, h, t, *m) for t, m in zip(times, meas)])
    limit = np.median(u[1:], axis=0) if policy == 'clamp' else 2.0 * u.max(axis=0)
    meas[big] *= 1e4
    lim = spec((float(limit[0]), float(limit[1])))
    g, s_c, hist_c = lim.pack(h), np.zeros(NS), np.zeros((lim.window_samples(h) + 2, 2))
    s_py, hist_py = s_c.copy(), hist_c.copy()
    moved = 0
    for k, (t, m) in enumerate(zip(times, meas)):
        a = law_step(g, s_c, hist_c, h, t, *m)
        b = law_step.__wrapped__(g, s_py, hist_py, h, t, *m)
        moved += k > 0 and a != (0.0, 0.0)  # the PID laws start from zero by construction
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(s_c, s_py, rtol=1e-12, atol=1e-12)
        np.testing.assert_array_equal(hist_c, hist_py)
    hits, aborted = s_c[S_HITS], s_c[S_ABORTED] > 0
    if policy == 'clamp':
        assert hits > 20 and not aborted and moved == 399
    else:
        assert aborted and moved == big - 1 and s_c[S_ABORT_T] == times[big]


@native
def test_integrators_in_c_equal_python() -> None:
    rng = np.random.default_rng(3)
    p = ArmParams().as_array()
    dist = Disturbance(amplitude=(4.0, 1.0), frequency=(3.0, 7.0), phase=(0.2, -1.0)).as_array()
    for _ in range(50):
        x0 = rng.normal(0.0, 1.0, 4)
        u = rng.normal(0.0, 20.0, 4)
        t, frac, n = rng.uniform(0, 10), rng.choice([0.0, 0.3, 0.5, 0.97]), int(rng.integers(1, 6))
        a, b, c = x0.copy(), x0.copy(), x0.copy()
        rk4_hold(p, dist, a, t, 0.002, u[0], u[1], n)
        rk4_hold.__wrapped__(p, dist, b, t, 0.002, u[0], u[1], n)
        rk4_hold.bind(p, dist, c, n)(t, 0.002, u[0], u[1])  # the plant's form: its arrays checked once
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)
        np.testing.assert_array_equal(a, c)
        a, b = x0.copy(), x0.copy()
        advance(p, dist, a, t, 0.001, frac, *u, n)
        advance.__wrapped__(p, dist, b, t, 0.001, frac, *u, n)
        np.testing.assert_allclose(a, b, rtol=1e-13, atol=1e-15)


@native
def test_replay_loop_in_c_equals_python() -> None:
    """Every plan (zero, step, checked step, rebuild, skip), held periods and a stamp going back: all agree."""
    rng = np.random.default_rng(11)
    n, h = 600, 0.001
    for kind, moving in (('pd_ctr', False), ('pid_ctr', False), ('pd_ctr', True), ('pid_ctr', True)):
        spec = ControllerSpec(kind, GAINS[kind], assumed_delay=0.01)
        g = spec.pack(h)
        stamps = (np.arange(n, dtype=np.int64) * 1_000_000) + 5_000_000_000
        stamps[300:] -= 50_000_000  # a restart
        q, dq, qr, dqr = (np.ascontiguousarray(rng.normal(0, 0.2, (n, 2))) for _ in range(4))
        plan = rng.choice(np.array([replay.P_SKIP, replay.P_ZERO, replay.P_STEP, replay.P_CHECK, replay.P_RESET],
                                   dtype=np.int8), n, p=[0.02, 0.03, 0.85, 0.08, 0.02])
        plan[:3] = replay.P_ZERO
        held = np.where(rng.random(n) > 0.95, rng.integers(1, 4, n), 0).astype(np.int64)
        # estimation on: tau_hat moving from 10 to 30 ms over the run (a fraction every step); off: as built
        tau = np.linspace(0.01, 0.03, n)
        dhat = np.floor(tau / h).astype(np.int64) if moving else np.full(n, -1, dtype=np.int64)
        fhat = tau / h - np.floor(tau / h) if moving else np.zeros(n)
        outs = []
        for fn in (replay.replay_loop, replay.replay_loop.__wrapped__):
            s, hist, gg = np.zeros(NS), np.zeros((32, 2)), g.copy()
            out, status = np.zeros((n, 2)), np.zeros(n, dtype=np.int8)
            resets = fn(gg, s, hist, np.zeros_like(s), np.zeros_like(hist), h, stamps, q, dq, qr, dqr, plan, held,
                        dhat, fhat, out, status)
            outs.append((resets, out, status, s, hist))
        (ra, oa, sa, xa, ha), (rb, ob, sb, xb, hb) = outs
        assert ra == rb and ra > 0
        np.testing.assert_array_equal(sa, sb)
        np.testing.assert_allclose(oa, ob, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(xa, xb, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(ha, hb, rtol=1e-12, atol=1e-12)
        assert set(np.unique(sa)) == {0, 1, 2, 3}


@native
def test_c_wrappers_refuse_arrays_they_would_misread() -> None:
    p, dist = ArmParams().as_array(), Disturbance().as_array()
    with pytest.raises(InputError, match='x must be a C-contiguous float64'):
        rk4_hold(p, dist, np.zeros(4, dtype=np.float32), 0.0, 0.001, 0.0, 0.0, 1)
    with pytest.raises(InputError, match='x must be a C-contiguous'):
        rk4_hold(p, dist, np.zeros(8)[::2], 0.0, 0.001, 0.0, 0.0, 1)
    with pytest.raises(InputError, match='p must have shape'):
        rk4_hold(p[:5].copy(), dist, np.zeros(4), 0.0, 0.001, 0.0, 0.0, 1)
    with pytest.raises(InputError, match='substeps'):
        rk4_hold(p, dist, np.zeros(4), 0.0, 0.001, 0.0, 0.0, 0)
    with pytest.raises(InputError, match='x must be a C-contiguous'):
        rk4_hold.bind(p, dist, np.zeros(8)[::2], 1)
    with pytest.raises(InputError, match='substeps'):
        rk4_hold.bind(p, dist, np.zeros(4), 0)
    g = ControllerSpec('pd', GAINS['pd']).pack(0.001)
    with pytest.raises(InputError, match='s must have shape'):
        law_step(g, np.zeros(3), np.zeros((4, 2)), 0.001, 0.0, *([0.0] * 8))
    with pytest.raises(InputError, match='hist must have shape'):
        law_step(g, np.zeros(NS), np.zeros(8), 0.001, 0.0, *([0.0] * 8))


@native
def test_layout_mismatch_is_caught() -> None:
    lib = _native.load()
    assert lib is not None
    lay = _native.layout(lib)
    from delay_control.core import delay_estimator, laws, sensing, simulate

    python = {**vars(laws), **vars(simulate), **vars(sensing), **vars(replay), **vars(delay_estimator),
              'ABI': _native.ABI}
    assert {name: python.get(name) for name in lay} == lay
    with pytest.raises(OSError, match='S_COUNT'):
        _native.check_layout(lib, {'S_COUNT': lay['S_COUNT'] + 1}, 'a test')
