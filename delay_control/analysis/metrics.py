"""Numbers of a recorded run, vectorised: tracking error, loop timing, gaps, measured delay.

Tracking error (the paper's ``e1 = q_d - q``): for each JointState, the reference *at the state's
stamp* minus the measured position.  A reference stamped exactly there is taken as is, else it is
interpolated linearly between the two whose stamps bracket it (at 1 kHz below 1e-7 rad for the
paper's trajectory); states outside the reference's span are left out and counted.
Measured delay: the commands and a delayed copy (the relay's output, or the effort the plant
reports) are sampled on one uniform grid (zero-order hold), and the lag minimising the mean squared
difference is searched (FFT cross-correlation, then a parabola through the three best lags).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

RAD2DEG = 180.0 / math.pi
#: Longest stretch of samples the delay search uses (262 s at 1 kHz, from the middle of
#: the recording): the delay is a property of the loop, and this bounds the FFT.
MAX_DELAY_SAMPLES = 1 << 18


@dataclass
class ErrorStats:
    """Tracking error of the analysed joints.

    Attributes:
        rms_deg: RMS error per joint, deg.
        max_deg: Maximum absolute error per joint, deg.
        samples: States counted per joint.
        exact: States whose stamp matched a reference stamp exactly.
        interpolated: States whose reference was interpolated.
        outside: States outside the reference's span (left out).
        t_ns: Stamps of the counted states (for figures).
        error_rad: ``(N, J)`` error at those stamps, rad (NaN where not counted).
    """

    rms_deg: list[float]
    max_deg: list[float]
    samples: list[int]
    exact: int
    interpolated: int
    outside: int
    t_ns: np.ndarray = field(repr=False)
    error_rad: np.ndarray = field(repr=False)

    @property
    def matching(self) -> str:
        """How states and references were matched, in words."""
        total = self.exact + self.interpolated + self.outside
        text = (f'{self.exact} of {total} states matched a reference stamp exactly, '
                f'{self.interpolated} interpolated linearly between the bracketing references')
        if self.outside:
            text += f', {self.outside} outside the reference span left out'
        return text


def reference_at(ref_stamp: np.ndarray, ref_pos: np.ndarray,
                 stamps: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Reference positions at ``stamps`` (see module doc).

    Args:
        ref_stamp: Reference stamps, int64 ns (any order; of equal stamps the last received counts).
        ref_pos: ``(M, J)`` reference positions.
        stamps: int64 ns stamps to evaluate at.

    Returns:
        ``(values (N, J), exact mask, inside mask)``; values are NaN outside the span.
    """
    n, joints = stamps.size, ref_pos.shape[1]
    values = np.full((n, joints), np.nan)
    if ref_stamp.size == 0:
        return values, np.zeros(n, bool), np.zeros(n, bool)
    if ref_stamp.size < 2 or (np.diff(ref_stamp) > 0).all():
        uniq, pos = ref_stamp, ref_pos  # the usual case: already increasing
    else:
        # Sort by stamp; of duplicates keep the last received (a republished setpoint).
        rev = ref_stamp[::-1]
        uniq, first_in_rev = np.unique(rev, return_index=True)
        pos = ref_pos[::-1][first_in_rev]
    if uniq.size == n and np.array_equal(uniq, stamps):
        return pos.copy(), np.ones(n, bool), np.ones(n, bool)  # lockstep: one reference per state
    idx = np.searchsorted(uniq, stamps, side='left')
    inb = idx < uniq.size
    exact = np.zeros(n, bool)
    exact[inb] = uniq[idx[inb]] == stamps[inb]
    values[exact] = pos[idx[exact]]
    between = ~exact & (idx > 0) & inb
    i1 = idx[between]
    i0 = i1 - 1
    w = ((stamps[between] - uniq[i0]) / (uniq[i1] - uniq[i0]).astype(np.float64))[:, None]
    values[between] = pos[i0] + w * (pos[i1] - pos[i0])
    return values, exact, exact | between


def tracking_error(stamp: np.ndarray, position: np.ndarray, ref_stamp: np.ndarray, ref_pos: np.ndarray) -> ErrorStats:
    """Error ``reference(stamp) - position`` per joint (see module doc)."""
    ref, exact, inside = reference_at(ref_stamp, ref_pos, stamp)
    err = ref - position
    rms, mx, counts = [], [], []
    for j in range(position.shape[1]):
        e = err[:, j]
        e = e[np.isfinite(e)]
        counts.append(int(e.size))
        rms.append(float(np.sqrt(np.mean(e * e)) * RAD2DEG) if e.size else math.nan)
        mx.append(float(np.max(np.abs(e)) * RAD2DEG) if e.size else math.nan)
    return ErrorStats(rms, mx, counts, int(exact.sum()), int((inside & ~exact).sum()), int((~inside).sum()),
                      stamp, err)


def period_stats(times_ns: np.ndarray) -> dict[str, float] | None:
    """Percentiles of the intervals between successive times, ms (``None`` for fewer than 2)."""
    if times_ns.size < 2:
        return None
    d = np.diff(times_ns).astype(np.float64) * 1e-6
    p50, p99 = np.percentile(d, [50, 99])
    return {'n': int(d.size), 'mean': float(d.mean()), 'p50': float(p50), 'p99': float(p99), 'max': float(d.max()),
            'min': float(d.min())}


def longest_interval(times_ns: np.ndarray) -> dict[str, float] | None:
    """The longest interval between successive times: its length (ms), and where it starts and ends (s after the first).

    Over a topic's log times it is the longest a run went without that message: a stall of its
    publisher, or of the recorder (``None`` for fewer than 2 times).
    """
    if times_ns.size < 2:
        return None
    t = np.sort(times_ns)
    d = np.diff(t)
    i = int(np.argmax(d))
    return {'ms': float(d[i] * 1e-6), 'start_s': float((t[i] - t[0]) * 1e-9), 'end_s': float((t[i + 1] - t[0]) * 1e-9),
            'to_last_s': float((t[-1] - t[i + 1]) * 1e-9)}


def gap_stats(times_ns: np.ndarray, period_ns: float) -> dict[str, Any]:
    """Received vs expected messages at one per ``period_ns``; gaps and what they miss.

    A gap is an interval longer than 1.5 periods; it misses ``round(interval / period) - 1``
    messages.  Repeated stamps and stamps going backwards are counted separately.
    """
    n = int(times_ns.size)
    if n == 0:
        return {'received': 0, 'expected': 0, 'gaps': 0, 'missing': 0, 'repeated': 0, 'backwards': 0,
                'largest_gap_ms': 0.0}
    d = np.diff(times_ns)
    long = d > 1.5 * period_ns
    span = int(times_ns.max() - times_ns.min())
    return {
        'received': n,
        'expected': int(round(span / period_ns)) + 1,
        'gaps': int(long.sum()),
        'missing': int(np.sum(np.rint(d[long] / period_ns) - 1)) if long.any() else 0,
        'repeated': int((d == 0).sum()),
        'backwards': int((d < 0).sum()),
        'largest_gap_ms': float(d.max() * 1e-6) if d.size else 0.0,
    }


def estimate_period_ns(stamps: np.ndarray) -> float:
    """Median interval of increasing stamps (the loop period), ns."""
    d = np.diff(stamps)
    d = d[d > 0]
    if d.size == 0:
        return math.nan
    return float(np.median(d))


@dataclass
class DelayEstimate:
    """Lag of ``output`` behind ``input``.

    Attributes:
        samples: Lag in periods (fractional from the parabola).
        ms: Lag in ms.
        residual: Mean squared difference at the lag / mean square of the output (0: exact copy).
        n: Grid samples used.
        span_s: Stretch of time used, s.
    """

    samples: float
    ms: float
    residual: float
    n: int
    span_s: float

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {'ms': self.ms, 'samples': self.samples, 'residual': self.residual, 'grid_samples': self.n,
                'span_s': self.span_s}


class UnmeasurableDelay(ValueError):
    """The recording cannot show the delay; the message says why."""


def _hold(t: np.ndarray, u: np.ndarray, grid: np.ndarray) -> np.ndarray:
    idx = np.searchsorted(t, grid, side='right') - 1
    out = u[np.clip(idx, 0, None)]
    out[idx < 0] = 0.0
    return np.nan_to_num(out, nan=0.0)  # an empty command is zero torque


def estimate_delay(
    t_in: np.ndarray, u_in: np.ndarray, t_out: np.ndarray, u_out: np.ndarray, period_ns: float, max_lag_s: float
) -> DelayEstimate:
    """Estimate how far ``u_out`` lags ``u_in`` (both ``(N, K)``, times in ns, sorted).

    Lags from ``-max_lag`` to ``+max_lag`` are searched (a negative result means the
    "output" leads: wrong topics, or the effort convention, ``--effort-timing``).

    Raises:
        UnmeasurableDelay: The series do not overlap, one carries no signal or a constant
            (a shifted constant looks the same at every lag), or no lag in the searched
            range fits better than the range's end.
    """
    k = min(u_in.shape[1], u_out.shape[1])
    if k == 0 or t_in.size < 4 or t_out.size < 4 or not period_ns > 0:
        raise UnmeasurableDelay(f'too few samples ({t_in.size} in, {t_out.size} out, {k} columns)')
    start, stop = max(t_in[0], t_out[0]), min(t_in[-1], t_out[-1])
    total = int((stop - start) // period_ns) + 1 if stop >= start else 0
    n = min(total, MAX_DELAY_SAMPLES)
    if n < 8:
        raise UnmeasurableDelay(f'the two series overlap for {max(n, 0)} periods only')
    first = (total - n) // 2  # the middle of a long recording, clear of start and end
    grid = start + np.rint((first + np.arange(n)) * period_ns).astype(np.int64)
    lo, hi = np.searchsorted(t_in, grid[0], side='right') - 1, np.searchsorted(t_in, grid[-1], side='right')
    t_in, u_in = t_in[max(lo, 0) : hi], u_in[max(lo, 0) : hi]
    lo, hi = np.searchsorted(t_out, grid[0], side='right') - 1, np.searchsorted(t_out, grid[-1], side='right')
    t_out, u_out = t_out[max(lo, 0) : hi], u_out[max(lo, 0) : hi]
    x = _hold(t_in, u_in[:, :k], grid)
    y = _hold(t_out, u_out[:, :k], grid)
    for what, z in (('input', x), ('output', y)):
        if not np.any(z):
            raise UnmeasurableDelay(f'the {what} is zero throughout')
        if np.all(np.ptp(z, axis=0) <= 1e-12 * np.max(np.abs(z), axis=0)):
            values = ', '.join(f'{v:.6g}' for v in z[0])
            raise UnmeasurableDelay(f'the {what} is constant ({values}): a constant looks the same at every lag')
    lag_max = max(1, min(int(round(max_lag_s * 1e9 / period_ns)), n // 2))
    nfft = 1 << int(math.ceil(math.log2(n + lag_max + 1)))
    corr = np.zeros(2 * lag_max + 1)
    for c in range(k):
        fx = np.fft.rfft(x[:, c], nfft)
        fy = np.fft.rfft(y[:, c], nfft)
        cc = np.fft.irfft(np.conj(fx) * fy, nfft)  # cc[l] = sum_m x[m] y[m + l]
        corr += np.concatenate([cc[nfft - lag_max :], cc[: lag_max + 1]])
    lags = np.arange(-lag_max, lag_max + 1)
    cx = np.concatenate([[0.0], np.cumsum(np.sum(x * x, axis=1))])
    cy = np.concatenate([[0.0], np.cumsum(np.sum(y * y, axis=1))])
    # Overlap for lag l >= 0: x[0 : n - l] with y[l : n]; for l < 0: x[-l : n] with y[0 : n + l].
    pos = lags >= 0
    sx = np.where(pos, cx[n - np.abs(lags)], cx[n] - cx[np.abs(lags)])
    sy = np.where(pos, cy[n] - cy[np.abs(lags)], cy[n - np.abs(lags)])
    mse = (sx + sy - 2.0 * corr) / (n - np.abs(lags))
    mse = np.maximum(mse, 0.0)  # rounding of the FFT
    best = int(np.argmin(mse))
    frac = 0.0
    if 0 < best < mse.size - 1:
        a, b, c2 = mse[best - 1], mse[best], mse[best + 1]
        den = a - 2.0 * b + c2
        if den > 0:
            frac = float(np.clip(0.5 * (a - c2) / den, -0.5, 0.5))
    if best in (0, mse.size - 1):
        span = lag_max * period_ns * 1e-6
        raise UnmeasurableDelay(f'no lag within +-{span:g} ms fits: the best is at the end of the search '
                                '(raise --max-delay, or check that the topics belong together)')
    lag = float(lags[best]) + frac
    power = float(cy[n] / n) if cy[n] > 0 else 1.0
    return DelayEstimate(
        samples=lag,
        ms=lag * period_ns * 1e-6,
        residual=float(mse[best] / power),
        n=n,
        span_s=float(n * period_ns * 1e-9),
    )


def first_applied(commands: np.ndarray, effort: np.ndarray, start: np.ndarray) -> np.ndarray:
    """For each command row, the first state row at or after ``start`` whose effort equals it exactly; -1: none.

    The plant reports the torque it applies as the state's effort, so a command that reached it
    shows up there bit for bit (unless a sensing model or a torque limit changed it).  A delay line
    never reorders, so a match before an earlier command's is dropped.  Zero commands and repeats
    of the previous command are ambiguous and left at -1.  Vectorised: rows become ids of their
    exact bits, and each command is looked up among the states of its id in one search.
    """
    u = np.ascontiguousarray(commands, dtype=np.float64)
    eff = np.ascontiguousarray(effort, dtype=np.float64)
    out = np.full(len(u), -1, dtype=np.int64)
    if not len(u) or not len(eff) or u.shape[1:] != eff.shape[1:]:
        return out
    # one id per distinct row, commands and states together: a 64-bit hash of the row's bits
    # (a collision could only merge two ids; every match is checked bit for bit below)
    bits = np.concatenate([u, eff]).view(np.uint64)
    mixed = np.zeros(len(bits), np.uint64)
    for c in range(bits.shape[1]):
        mixed = (mixed ^ bits[:, c]) * np.uint64(0x9E3779B97F4A7C15 + 2 * c)
    _, ids = np.unique(mixed, return_inverse=True)
    ids = ids.ravel().astype(np.int64)
    hit, state_id = ids[:len(u)], ids[len(u):]
    repeat = np.zeros(len(u), bool)
    repeat[1:] = hit[1:] == hit[:-1]
    ok = ~repeat & u.any(axis=1) & np.isfinite(u).all(axis=1)
    # states sorted by (id, index): the first of a command's id at or after its start, in one search
    n = np.int64(len(eff) + 1)
    combined = np.sort(state_id * n + np.arange(len(eff)))
    query = hit * n + np.asarray(start, dtype=np.int64)
    by_query = np.argsort(query)  # sorted needles: searchsorted walks instead of jumping
    pos = np.empty(len(u), np.int64)
    pos[by_query] = np.searchsorted(combined, query[by_query])
    found = ok & (pos < combined.size)
    found[found] &= combined[pos[found]] // n == hit[found]  # a state of the command's own id
    out[found] = combined[pos[found]] % n
    found[found] &= (eff[out[found]].view(np.uint64) == u[found].view(np.uint64)).all(axis=1)
    out[~found] = -1
    # in order: a command applied before an earlier one is not the one the delay line delivered
    seen = np.maximum.accumulate(np.where(found, out, -1))
    late = np.zeros(len(u), bool)
    late[1:] = found[1:] & (out[1:] < seen[:-1])
    out[late] = -1
    return out


def windowed(t_ns: np.ndarray, values: np.ndarray, window_ns: int = 1_000_000_000) -> list[dict[str, float]]:
    """p50, p99 and max of ``values`` in consecutive windows of ``t_ns`` (sorted; from its first time), ms values in."""
    if t_ns.size == 0:
        return []
    idx = (t_ns - t_ns[0]) // window_ns
    cuts = np.flatnonzero(np.diff(idx)) + 1  # sorted times: each window is one slice
    out = []
    for lo, hi in zip(np.r_[0, cuts], np.r_[cuts, idx.size]):
        v = values[lo:hi]
        p50, p99 = np.percentile(v, [50, 99])
        out.append({'t_s': float(idx[lo] * window_ns * 1e-9), 'n': int(v.size), 'p50_ms': float(p50),
                    'p99_ms': float(p99), 'max_ms': float(v.max())})
    return out


def command_age(stamps: np.ndarray, effort: np.ndarray, commands: np.ndarray,
                computed: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
    """How old the command in effect at each state is: ``(t_ns, age_ms, commands applied)``.

    ``stamps`` (sorted) and ``effort`` are the plant's states (the time each effort took effect);
    ``commands[k]`` was computed from the state stamped ``computed[k]``.  The command in effect at a
    state is the newest one found applied by then (:func:`first_applied`): a command that came late
    and was superseded is never applied, and the older one stays in effect, ageing, as the arm got it.
    From the first applied command on.
    """
    at = first_applied(commands, effort, np.searchsorted(stamps, computed, side='left'))
    found = np.flatnonzero(at >= 0)
    if not found.size:
        return np.zeros(0, np.int64), np.zeros(0), 0
    rows = np.arange(at[found[0]], stamps.size)
    in_effect = found[np.searchsorted(at[found], rows, side='right') - 1]
    t = stamps[rows]
    return t, (t - computed[in_effect]) * 1e-6, int(found.size)
