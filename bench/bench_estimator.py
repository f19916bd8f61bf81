"""Cost of the online delay estimator per control step: push alone, averaged with its estimates, and in the loop.

Prints microseconds per step (median of repeats) for the default configuration, tracking and
searching the whole range, on a closed loop's kind of command; and the controller's step as the node
takes it (``Controller.step_one``) beside the same step with estimation in the node's order
(``set_assumed_delay``, the step, ``DelayEstimator.step``: push and follow), interleaved repeats of one run;
and one estimate's cost with the backend's kernel beside the numpy reference.  The machine
may be shared: the figures are only comparable within one run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from delay_control import params
from delay_control.core.controllers import Controller
from delay_control.core import backend
from delay_control.core.delay_estimator import DelayEstimator, EstimatorConfig, estimator_estimate


def _signal(n: int) -> np.ndarray:
    t = np.arange(n) * 1e-3
    u = np.stack([20 * np.sin(1.5 * t) + np.sin(20 * t), 2 * np.sin(1.5 * t + 1) + 0.1 * np.sin(31 * t)], axis=1)
    return u


def _per_step(cfg: EstimatorConfig, u: np.ndarray, y: np.ndarray) -> float:
    est = DelayEstimator(1e-3, cfg)
    rows = [(float(a), float(b), float(c), float(d)) for (a, b), (c, d) in zip(u, y)]
    t0 = time.perf_counter()
    for r in rows:
        est.push(*r)
    return (time.perf_counter() - t0) / len(rows) * 1e6


def _loop(steps: int, auto: bool) -> float:
    """us per step of the controller (default spec), with or without the node's estimation around it."""
    spec = params.controller_spec({})
    ctl = Controller(spec, 1e-3, max_assumed_delay=0.3)
    est = DelayEstimator(1e-3, EstimatorConfig(), limits=spec.torque_limit)
    t = np.arange(steps) * 1e-3
    q = 0.3 * np.sin(1.5 * t)
    ref = 0.3 * np.sin(1.5 * (t + 0.01))
    hist: list[tuple[float, float]] = []
    tau_ns = 30_000_000
    t0 = time.perf_counter()
    for k in range(steps):
        if auto:
            ctl.set_assumed_delay(tau_ns * 1e-9)
        u = ctl.step_one(k * 1e-3, q[k], q[k], 0.0, 0.0, ref[k], ref[k], 0.0, 0.0)
        if auto:
            y = hist[k - 51] if k >= 51 else (0.0, 0.0)  # the effort: the command 50 samples late
            tau_ns = est.step(u[0], u[1], y[0], y[1], True, tau_ns, 1e-3)
        hist.append(u)
    return (time.perf_counter() - t0) / steps * 1e6


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--repeats', type=int, default=5)
    a = ap.parse_args()
    u = _signal(a.steps)
    y = np.zeros_like(u)
    y[51:] = u[:-51]
    for label, cfg in (('default (track 20)', EstimatorConfig()), ('whole range each time', EstimatorConfig(track=0)),
                       ('push only (every = steps)', EstimatorConfig(every=a.steps + 1))):
        runs = sorted(_per_step(cfg, u, y) for _ in range(a.repeats))
        print(f'{backend.BACKEND}: {label:28s} median {runs[len(runs) // 2]:6.2f} us/step  '
              f'(min {runs[0]:.2f}, max {runs[-1]:.2f})')
    plain, auto = [], []
    for _ in range(a.repeats):
        plain.append(_loop(a.steps, False))
        auto.append(_loop(a.steps, True))
    mp, ma = float(np.median(plain)), float(np.median(auto))
    print(f'controller step alone        median {mp:6.2f} us/step; with estimation (node order) {ma:6.2f} us/step: '
          f'+{ma - mp:.2f} us')
    kernels = {backend.BACKEND: estimator_estimate}
    if hasattr(estimator_estimate, '__wrapped__'):
        kernels['python (numpy reference)'] = estimator_estimate.__wrapped__
    for track in (0, 20):
        est = DelayEstimator(1e-3, EstimatorConfig(track=track))
        for k in range(1000):
            est.push(*u[k], *y[k])
        for name, fn in kernels.items():
            times = []
            for _ in range(50):
                t0 = time.perf_counter()
                fn(est.params, est.state, est.buffers)
                times.append(time.perf_counter() - t0)
            what = f'whole range (shifts {est.smin}..{est.smax})' if not track else f'tracked (+-{track} shifts)'
            print(f'one estimate, {what}, window {est.config.window}, {name}: median {np.median(times) * 1e6:.0f} us, '
                  f'max {max(times) * 1e6:.0f} us')


if __name__ == '__main__':
    main()
