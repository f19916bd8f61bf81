"""Cost of the online delay estimator per control step: push alone, and averaged with its estimates.

Prints microseconds per step (median of repeats) for the default configuration, tracking and
searching the whole range, on a closed loop's kind of command.  The machine may be shared: the
figures are only comparable within one run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from delay_control.core.delay_estimator import DelayEstimator, EstimatorConfig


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
        print(f'{label:28s} median {runs[len(runs) // 2]:6.2f} us/step  (min {runs[0]:.2f}, max {runs[-1]:.2f})')
    est = DelayEstimator(1e-3, EstimatorConfig(track=0))
    for k in range(1000):
        est.push(*u[k], *y[k])
    times = []
    for _ in range(50):
        t0 = time.perf_counter()
        est.estimate()
        times.append(time.perf_counter() - t0)
    print(f'one whole-range estimate: median {np.median(times) * 1e6:.0f} us, max {max(times) * 1e6:.0f} us '
          f'(shifts {est.smin}..{est.smax}, window {est.config.window})')


if __name__ == '__main__':
    main()
