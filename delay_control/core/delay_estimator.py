"""The input delay measured online: the shift between the commands sent and the effort the plant reports applied.

A drive that reports the torque it applies (``JointState.effort``, the effort state interface)
shows the delayed command itself, so the shift needs no plant model, and feedback does not bias
it: both signals are the command.  One sample per control step: ``u_k``, the command sent at step
``k``, and ``y_k``, the effort in the state that step used (applied over the period that ended at
that state).  With the core's timing (:mod:`.delay_line`) and ``tau = (d + f) h``

    y_k = (1 - f) u_{k-lag-d} + f u_{k-lag-d-1}

with ``lag = 1`` (the effort of a period is reported at its end).  :class:`DelayEstimator` finds
``d + f`` by least squares over a sliding window: first the whole shift for every candidate (three
correlations), then ``f`` in closed form on the two intervals beside the best one (the model above is
linear in ``f``).  Samples whose effort is missing, held (a state used twice) or at a torque limit
(the actuator clipped it) are masked.  A window without excitation (the command barely changes:
every shift fits) gives no estimate.  Its confidence is ``1 - R / E_far``, ``R`` the best fit's
residual and ``E_far`` the best residual two or more samples away: 1 when the shift is unique,
0 when another fits as well.

:func:`follow` is the update law of the predictor's ``tau_hat``: towards a confident estimate, at a
bounded rate, within bounds (doc/predictor_controller.md).  Time is passed in, never read.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from delay_control.core.errors import ConfigError, InputError

#: Samples between the command and the effort that shows it, at zero delay (reported at the period's end).
LAG = 1


@dataclass(frozen=True)
class EstimatorConfig:
    """What the estimator looks at and how fast ``tau_hat`` follows it.

    Attributes:
        window: Samples per estimate (a few hundred: long enough to be excited, short to follow a change).
        every: Samples between estimates (the cost is paid once per ``every`` steps).
        min_delay: Lower bound of the search and of ``tau_hat``, s.
        max_delay: Upper bound of the search and of ``tau_hat``, s.
        min_confidence: An estimate below this confidence is not followed.
        min_excitation: A joint whose command changes by less than this per sample (RMS, N m) is not used;
            with no joint left the window has no estimate.
        rate: Largest change of ``tau_hat``, s per s.
        track: Search radius around the last confident estimate, samples (0: always the whole range);
            the whole range is searched when the best shift falls on the radius's edge.

    """

    window: int = 400
    every: int = 25
    min_delay: float = 0.0
    max_delay: float = 0.3
    min_confidence: float = 0.5
    min_excitation: float = 1e-6
    rate: float = 0.5
    track: int = 20

    def __post_init__(self) -> None:
        """Refuse a bad value, naming it."""
        checks = (
            ('window', isinstance(self.window, int) and 20 <= self.window <= 100_000, 'a whole number in [20, 1e5]'),
            ('every', isinstance(self.every, int) and 1 <= self.every <= 100_000, 'a whole number in [1, 1e5]'),
            ('min_delay', _finite(self.min_delay) and self.min_delay >= 0.0, 'finite and >= 0'),
            ('max_delay', _finite(self.max_delay) and self.max_delay > self.min_delay, 'finite and > min_delay'),
            ('min_confidence', _finite(self.min_confidence) and 0.0 <= self.min_confidence <= 1.0, 'in [0, 1]'),
            ('min_excitation', _finite(self.min_excitation) and self.min_excitation >= 0.0, 'finite and >= 0'),
            ('rate', _finite(self.rate) and self.rate > 0.0, 'finite and > 0'),
            ('track', isinstance(self.track, int) and self.track >= 0, 'a whole number >= 0'),
        )
        for name, ok, want in checks:
            if not ok:
                raise ConfigError(f'estimator {name} must be {want}, got {getattr(self, name)!r}')


def _finite(x: object) -> bool:
    return isinstance(x, (int, float)) and math.isfinite(x)


@dataclass(frozen=True)
class Estimate:
    """One window's result: the delay (s), its confidence (0..1), and the shift in samples (lag included)."""

    delay: float
    confidence: float
    shift: float
    valid: int


class DelayEstimator:
    """Sliding-window least-squares delay estimator for a two-joint command/effort pair.

    Args:
        period: Sample period ``h``, s.
        config: Window, bounds and thresholds.
        limits: Torque limits per joint, N m: an effort at a limit is masked (the actuator clipped it).

    """

    def __init__(self, period: float, config: EstimatorConfig | None = None,
                 limits: tuple[float, float] = (math.inf, math.inf)) -> None:
        if not (_finite(period) and period > 0):
            raise ConfigError(f'period must be a positive number of seconds, got {period!r}')
        self.config = cfg = config or EstimatorConfig()
        self.period = float(period)
        self.smin = LAG + math.floor(cfg.min_delay / period)
        self.smax = LAG + math.ceil(cfg.max_delay / period) + 1
        self.size = cfg.window + self.smax + 2
        # every sample is written twice, at i and i + size: any span of `size` samples is contiguous
        self._u = np.zeros((2, 2 * self.size))
        self._y = np.zeros((2, 2 * self.size))
        self._w = np.zeros(2 * self.size)
        self._lim = (float(limits[0]) * (1.0 - 1e-9), float(limits[1]) * (1.0 - 1e-9))
        self.count = 0
        self.last: Estimate | None = None
        self.no_excitation = 0  # windows skipped without excitation

    def reset(self) -> None:
        """Forget every sample."""
        self._u[:] = 0.0
        self._y[:] = 0.0
        self._w[:] = 0.0
        self.count = 0
        self.last = None

    def push(self, u1: float, u2: float, y1: float, y2: float, valid: bool = True) -> Estimate | None:
        """Enter step ``k``'s command and effort; every ``every`` samples, return the window's estimate.

        ``valid=False`` (no effort, a state used twice) masks the effort; so does a non-finite effort
        or one at a torque limit.  Returns ``None`` between estimates, before a full window, and for a
        window without excitation.
        """
        ok = valid and math.isfinite(y1) and math.isfinite(y2) and abs(y1) < self._lim[0] and abs(y2) < self._lim[1]
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise InputError(f'estimator: command is not finite: ({u1}, {u2})')
        i = self.count % self.size
        j = i + self.size
        u, y, w = self._u, self._y, self._w
        u[0, i] = u[0, j] = u1
        u[1, i] = u[1, j] = u2
        if ok:
            y[0, i] = y[0, j] = y1
            y[1, i] = y[1, j] = y2
            w[i] = w[j] = 1.0
        else:
            y[0, i] = y[0, j] = 0.0
            y[1, i] = y[1, j] = 0.0
            w[i] = w[j] = 0.0
        self.count += 1
        if self.count % self.config.every or self.count < self.config.window + self.smax:
            return None
        return self.estimate()

    def _span(self) -> int:
        """Index (in the doubled buffers) of the oldest of the newest ``size`` samples (unwritten: zero, masked)."""
        return self.count % self.size

    def estimate(self) -> Estimate | None:
        """The newest window's estimate (``None``: too few samples or no excitation); kept as :attr:`last`."""
        cfg = self.config
        n = cfg.window
        if self.count < n + self.smax:
            return None
        top = self.smax
        lo, hi = self.smin, top
        prev = self.last
        if cfg.track and prev is not None and prev.confidence >= cfg.min_confidence:
            c = int(round(prev.shift))
            lo, hi = max(self.smin, c - cfg.track), min(top, c + cfg.track)
        got = self._fit(lo, hi)
        if got is not None and (lo, hi) != (self.smin, top) and not (lo < round(got.shift) < hi):
            got = self._fit(self.smin, top)  # the best is on the edge: it may lie outside
        if got is None:
            self.no_excitation += 1
        self.last = got
        return got

    def _fit(self, lo: int, hi: int) -> Estimate | None:
        cfg = self.config
        n = cfg.window
        b = self._span()
        end = b + self.size  # one past the newest sample
        w = self._w[end - n:end]
        nvalid = int(w.sum())
        if nvalid < n // 2:
            return None
        y = self._y[:, end - n:end]
        useg = self._u[:, end - n - hi:end - lo]  # u_{k-s} for s in [lo, hi], k in the window
        e_sum = np.zeros(hi - lo + 1)
        scales = []
        for j in range(2):
            uj = useg[j]
            du = np.diff(uj[hi - lo:])  # the command over the window, as a differences scale
            x = float(du @ du)
            if x <= cfg.min_excitation ** 2 * du.size:
                scales.append(0.0)
                continue
            yj = y[j]
            a = float(yj @ yj)
            cross = np.correlate(uj, yj, 'valid')  # y already masked: zero where w is
            energy = np.correlate(uj * uj, w, 'valid')
            e_sum += (a - 2.0 * cross + energy)[::-1] / x  # index m <-> shift lo + m
            scales.append(1.0 / x)
        if not any(scales):
            return None
        m = int(np.argmin(e_sum))
        s = lo + m
        scale = np.array(scales)[:, None]  # per joint; 0 leaves a joint out
        best = (math.inf, float(s))
        for s0 in (s - 1, s):  # the intervals [s0, s0 + 1] beside the best whole shift
            if s0 < lo or s0 + 1 > hi:
                continue
            a = useg[:, hi - s0:hi - s0 + n]  # u_{k-s0}, both joints
            c = useg[:, hi - s0 - 1:hi - s0 - 1 + n]  # u_{k-s0-1}
            d0 = y - w * a  # the residual at f = 0
            ya = d0 * scale
            dc = w * (c - a)
            p, q, r0 = float(np.vdot(ya, dc)), float(np.vdot(dc * scale, dc)), float(np.vdot(ya, d0))
            f = min(max(p / q, 0.0), 1.0) if q > 0 else 0.0
            res = r0 - 2.0 * f * p + f * f * q
            if res < best[0]:
                best = (res, s0 + f)
        res, shift = best
        if not math.isfinite(res):
            res, shift = float(e_sum[m]), float(s)
        far = np.abs(lo + np.arange(e_sum.size) - shift) >= 2.0
        e_far = float(e_sum[far].min()) if far.any() else float(e_sum.max())
        conf = 1.0 - max(res, 0.0) / e_far if e_far > 0 else 0.0
        conf = min(max(conf, 0.0), 1.0)
        return Estimate(delay=(shift - LAG) * self.period, confidence=conf, shift=shift, valid=nvalid)


def follow(tau_hat: float, estimate: Estimate | None, config: EstimatorConfig, elapsed: float) -> float:
    """``tau_hat`` after ``elapsed`` seconds of following ``estimate``: rate-limited, bounded.

    ``tau_hat`` moves towards the estimate by at most ``rate * elapsed``, only when the estimate's
    confidence is at least ``min_confidence``, and always stays within ``[min_delay, max_delay]``.
    """
    if estimate is None or estimate.confidence < config.min_confidence:
        target = tau_hat
    else:
        target = estimate.delay
    step = config.rate * elapsed
    moved = tau_hat + min(max(target - tau_hat, -step), step)
    return min(max(moved, config.min_delay), config.max_delay)
