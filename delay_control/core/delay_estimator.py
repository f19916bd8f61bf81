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
from functools import partial

import numpy as np

from delay_control.core.backend import kernel
from delay_control.core.errors import ConfigError, InputError

#: Samples between the command and the effort that shows it, at zero delay (reported at the period's end).
LAG = 1
# The packed settings row the kernels read (pack): window, every, the shifts searched (lag included), the
# buffers' length, track; min_confidence, min_excitation, rate, the bounds of tau_hat, period, effort limits.
E_WINDOW, E_EVERY, E_SMIN, E_SMAX, E_SIZE, E_TRACK = range(6)
E_MINCONF, E_MINEXC, E_RATE, E_MIN_DELAY, E_MAX_DELAY, E_PERIOD, E_LIM1, E_LIM2 = range(6, 14)
NE = 14
# The state row: samples entered, estimates made, whether the newest one exists (else None), its delay,
# confidence, shift and valid samples, windows without excitation.
ES_COUNT, ES_ESTIMATES, ES_HAVE, ES_DELAY, ES_CONF, ES_SHIFT, ES_VALID, ES_NOEXC = range(8)
NES = 8
# The buffers' rows (each 2 * size long, every sample written at i and i + size): commands, efforts, weights,
# and a scratch row for the compiled fit's residuals (the Python one allocates its own).
EB_U1, EB_U2, EB_Y1, EB_Y2, EB_W, EB_SCRATCH = range(6)
NEB = 6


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


def pack(config: EstimatorConfig, period: float, limits: tuple[float, float] = (math.inf, math.inf)) -> np.ndarray:
    """The settings row the kernels read (layout ``E_*``) for sample period ``period`` and effort ``limits``."""
    if not (_finite(period) and period > 0):
        raise ConfigError(f'period must be a positive number of seconds, got {period!r}')
    row = np.zeros(NE)
    smax = LAG + math.ceil(config.max_delay / period) + 1
    row[E_WINDOW], row[E_EVERY], row[E_TRACK] = config.window, config.every, config.track
    row[E_SMIN], row[E_SMAX] = LAG + math.floor(config.min_delay / period), smax
    row[E_SIZE] = config.window + smax + 2
    row[E_MINCONF], row[E_MINEXC], row[E_RATE] = config.min_confidence, config.min_excitation, config.rate
    row[E_MIN_DELAY], row[E_MAX_DELAY], row[E_PERIOD] = config.min_delay, config.max_delay, float(period)
    # an effort at a limit (within rounding) is masked: the actuator clipped it
    row[E_LIM1], row[E_LIM2] = float(limits[0]) * (1.0 - 1e-9), float(limits[1]) * (1.0 - 1e-9)
    return row


class DelayEstimator:
    """Sliding-window least-squares delay estimator for a two-joint command/effort pair.

    The settings, state and buffers are arrays (:func:`pack`, ``ES_*``, ``EB_*``) that the kernels below
    work on: under the native backend the C transcription in ``_kernels.c`` (the one the offline loop
    with estimation runs), else the Python functions here, which are the reference.

    Args:
        period: Sample period ``h``, s.
        config: Window, bounds and thresholds.
        limits: Torque limits per joint, N m: an effort at a limit is masked (the actuator clipped it).

    """

    def __init__(self, period: float, config: EstimatorConfig | None = None,
                 limits: tuple[float, float] = (math.inf, math.inf)) -> None:
        self.config = cfg = config or EstimatorConfig()
        self.params = pack(cfg, period, limits)
        self.period = float(period)
        self.state = np.zeros(NES)
        self.buffers = np.zeros((NEB, 2 * self.size))
        self._last: tuple[float, Estimate | None] = (0.0, None)  # (estimates made, the newest) as last read
        args = (self.params, self.state, self.buffers)
        bind = getattr(estimator_step, 'bind', None)  # the C kernels on these arrays, checked once
        if bind is not None:
            self._step, self._push = bind(*args), estimator_push.bind(*args)
        else:
            self._step = partial(estimator_step, *args)
            self._push = partial(estimator_push, *args)

    @property
    def smin(self) -> int:
        """The smallest shift searched, samples (lag included)."""
        return int(self.params[E_SMIN])

    @property
    def smax(self) -> int:
        """The largest shift searched, samples (lag included)."""
        return int(self.params[E_SMAX])

    @property
    def size(self) -> int:
        """Samples kept: a window and the largest shift."""
        return int(self.params[E_SIZE])

    @property
    def count(self) -> int:
        """Samples entered."""
        return int(self.state[ES_COUNT])

    @property
    def no_excitation(self) -> int:
        """Windows skipped without excitation (or with too few valid samples)."""
        return int(self.state[ES_NOEXC])

    @property
    def last(self) -> Estimate | None:
        """The newest window's estimate (``None``: none yet, or the newest window had none)."""
        made, est = self._last
        if made != self.state[ES_ESTIMATES]:
            st = self.state
            est = (Estimate(delay=float(st[ES_DELAY]), confidence=float(st[ES_CONF]), shift=float(st[ES_SHIFT]),
                            valid=int(st[ES_VALID])) if st[ES_HAVE] > 0.0 else None)
            self._last = (float(st[ES_ESTIMATES]), est)
        return est

    def reset(self) -> None:
        """Forget every sample."""
        self.state[:] = 0.0
        self.buffers[:] = 0.0
        self._last = (0.0, None)

    def push(self, u1: float, u2: float, y1: float, y2: float, valid: bool = True) -> Estimate | None:
        """Enter step ``k``'s command and effort; every ``every`` samples, return the window's estimate.

        ``valid=False`` (no effort, a state used twice) masks the effort; so does a non-finite effort
        or one at a torque limit.  Returns ``None`` between estimates, before a full window, and for a
        window without excitation.
        """
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise InputError(f'estimator: command is not finite: ({u1}, {u2})')
        return self.last if self._push(u1, u2, y1, y2, bool(valid)) else None

    def step(self, u1: float, u2: float, y1: float, y2: float, valid: bool, tau_ns: int, elapsed: float) -> int:
        """:meth:`push`, then ``tau_hat`` (whole ns) after ``elapsed`` s of following the newest estimate.

        What a node and the offline loop do once per period (:func:`follow`, rounded to whole ns): one call.
        """
        if not (math.isfinite(u1) and math.isfinite(u2)):
            raise InputError(f'estimator: command is not finite: ({u1}, {u2})')
        return int(self._step(u1, u2, y1, y2, bool(valid), int(tau_ns), float(elapsed)))

    def estimate(self) -> Estimate | None:
        """The newest window's estimate (``None``: too few samples or no excitation); kept as :attr:`last`."""
        made = estimator_estimate(self.params, self.state, self.buffers)
        return self.last if made else None


def follow(tau_hat: float, estimate: Estimate | None, config: EstimatorConfig, elapsed: float) -> float:
    """``tau_hat`` after ``elapsed`` seconds of following ``estimate``: rate-limited, bounded.

    ``tau_hat`` moves towards the estimate by at most ``rate * elapsed``, only when the estimate's
    confidence is at least ``min_confidence``, and always stays within ``[min_delay, max_delay]``.
    """
    have = estimate is not None
    return _follow(tau_hat, have, estimate.confidence if have else 0.0, estimate.delay if have else 0.0,
                   config.min_confidence, config.rate, config.min_delay, config.max_delay, elapsed)


def _follow(tau_hat: float, have: bool, confidence: float, delay: float, min_confidence: float, rate: float,
            lo: float, hi: float, elapsed: float) -> float:
    # the update law (doc/predictor_controller.md), once: follow() and the kernels call it
    target = delay if have and confidence >= min_confidence else tau_hat
    step = rate * elapsed
    moved = tau_hat + min(max(target - tau_hat, -step), step)
    return min(max(moved, lo), hi)


# --- the kernels: the reference in Python (numpy), transcribed to C in _kernels.c --------------------------


@partial(kernel, numba=False)
def estimator_push(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, u1: float, u2: float, y1: float, y2: float,
                   valid: bool) -> bool:
    """Enter one sample (:meth:`DelayEstimator.push`); return whether a window was estimated (its result in ``es``)."""
    return _push(ep, es, eb, u1, u2, y1, y2, valid)


@partial(kernel, numba=False)
def estimator_estimate(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> bool:
    """Estimate the newest window (:meth:`DelayEstimator.estimate`); ``False``: too few samples yet."""
    return _estimate(ep, es, eb)


@partial(kernel, numba=False)
def estimator_step(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, u1: float, u2: float, y1: float, y2: float,
                   valid: bool, tau_ns: int, elapsed: float) -> int:
    """Enter one sample, then ``tau_hat`` (whole ns) followed for ``elapsed`` s (:meth:`DelayEstimator.step`)."""
    _push(ep, es, eb, u1, u2, y1, y2, valid)
    moved = _follow(tau_ns * 1e-9, es[ES_HAVE] > 0.0, es[ES_CONF], es[ES_DELAY], ep[E_MINCONF], ep[E_RATE],
                    ep[E_MIN_DELAY], ep[E_MAX_DELAY], elapsed)
    return round(float(moved) * 1e9)


def _push(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, u1: float, u2: float, y1: float, y2: float,
          valid: bool) -> bool:
    ok = valid and math.isfinite(y1) and math.isfinite(y2) and abs(y1) < ep[E_LIM1] and abs(y2) < ep[E_LIM2]
    size = int(ep[E_SIZE])
    count = int(es[ES_COUNT])
    i = count % size
    j = i + size
    eb[EB_U1, i] = eb[EB_U1, j] = u1
    eb[EB_U2, i] = eb[EB_U2, j] = u2
    if ok:
        eb[EB_Y1, i] = eb[EB_Y1, j] = y1
        eb[EB_Y2, i] = eb[EB_Y2, j] = y2
        eb[EB_W, i] = eb[EB_W, j] = 1.0
    else:
        eb[EB_Y1, i] = eb[EB_Y1, j] = 0.0
        eb[EB_Y2, i] = eb[EB_Y2, j] = 0.0
        eb[EB_W, i] = eb[EB_W, j] = 0.0
    count += 1
    es[ES_COUNT] = count
    if count % int(ep[E_EVERY]) or count < int(ep[E_WINDOW]) + int(ep[E_SMAX]):
        return False
    return _estimate(ep, es, eb)


def _estimate(ep: np.ndarray, es: np.ndarray, eb: np.ndarray) -> bool:
    smin, top, track = int(ep[E_SMIN]), int(ep[E_SMAX]), int(ep[E_TRACK])
    if int(es[ES_COUNT]) < int(ep[E_WINDOW]) + top:
        return False
    lo, hi = smin, top
    if track and es[ES_HAVE] > 0.0 and es[ES_CONF] >= ep[E_MINCONF]:
        c = round(float(es[ES_SHIFT]))
        lo, hi = max(smin, c - track), min(top, c + track)
    got = _fit(ep, es, eb, lo, hi)
    if got is not None and (lo, hi) != (smin, top) and not (lo < round(float(got[2])) < hi):
        got = _fit(ep, es, eb, smin, top)  # the best is on the edge: it may lie outside
    es[ES_ESTIMATES] += 1.0
    if got is None:
        es[ES_NOEXC] += 1.0
        es[ES_HAVE] = 0.0
    else:
        es[ES_HAVE] = 1.0
        es[ES_DELAY], es[ES_CONF], es[ES_SHIFT], es[ES_VALID] = got
    return True


def _fit(ep: np.ndarray, es: np.ndarray, eb: np.ndarray, lo: int, hi: int) -> tuple[float, float, float, int] | None:
    """The best shift in ``[lo, hi]`` of the newest window: ``(delay, confidence, shift, valid)`` or ``None``."""
    n, size = int(ep[E_WINDOW]), int(ep[E_SIZE])
    end = int(es[ES_COUNT]) % size + size  # one past the newest sample, in the doubled buffers
    w = eb[EB_W, end - n:end]
    nvalid = int(w.sum())
    if nvalid < n // 2:
        return None
    y = eb[EB_Y1:EB_Y2 + 1, end - n:end]
    useg = eb[EB_U1:EB_U2 + 1, end - n - hi:end - lo]  # u_{k-s} for s in [lo, hi], k in the window
    e_sum = np.zeros(hi - lo + 1)
    scales = []
    for j in range(2):
        uj = useg[j]
        du = np.diff(uj[hi - lo:])  # the command over the window, as a differences scale
        x = float(du @ du)
        if x <= ep[E_MINEXC] ** 2 * du.size:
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
    return (shift - LAG) * ep[E_PERIOD], conf, shift, nvalid
