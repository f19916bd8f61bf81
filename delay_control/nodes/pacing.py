"""A node's loop: exact-rate pacing of a timer that fires late, and the loop's statistics."""

from __future__ import annotations

import math
import time
from array import array
from typing import Any

import numpy as np

from delay_control.realtime import steal_ms

#: A loop missing this share of its deadlines has fallen behind the wall clock (rclpy's floor misses 0.2-2 %).
BEHIND_SHARE = 0.05


class Pacer:
    """Exact-rate sampling driven by a timer that may fire late.

    Sample ``k`` is due at ``t0 + k / rate``.  :meth:`due` returns the samples whose time
    has come since the last call; a sample run more than one period after its time is a
    missed deadline.  After a stall longer than ``max_burst`` periods the pacer skips
    ahead (those samples are counted as missed and never run).
    """

    def __init__(self, rate_hz: float, max_burst: int = 20) -> None:
        self.rate_hz = float(rate_hz)
        self.period_ns = 1e9 / self.rate_hz
        self.max_burst = max_burst
        self.t0_ns: int | None = None
        self.next_k = 0
        self.missed = 0
        self.skipped = 0

    def start(self, now_ns: int) -> None:
        """Make ``now_ns`` the time of sample 0."""
        self.t0_ns = int(now_ns)
        self.next_k = 0

    def time_ns(self, k: int) -> int:
        """Time of sample ``k``."""
        assert self.t0_ns is not None
        return self.t0_ns + round(k * self.period_ns)

    def due(self, now_ns: int, until_next_ns: int | None = None) -> range:
        """Return the samples to run now.

        The first call starts the pacer.  Given the time to the timer's next tick, sample
        times are put on the timer's schedule (sample 0 = the tick being run), so each tick
        - never early, a little late - runs the one sample that just became due.
        """
        if self.t0_ns is None:
            if until_next_ns is not None and 0 < until_next_ns <= self.period_ns:
                self.start(round(now_ns + until_next_ns - self.period_ns))
            else:
                self.start(now_ns)
        last = math.floor((now_ns - self.t0_ns) / self.period_ns)
        if last < self.next_k:
            return range(0)
        if last - self.next_k + 1 > self.max_burst:
            skip = last - self.next_k + 1 - self.max_burst
            self.skipped += skip
            self.missed += skip
            self.next_k += skip
        first = self.next_k
        for k in range(first, last + 1):
            if now_ns - self.time_ns(k) > self.period_ns:
                self.missed += 1
        self.next_k = last + 1
        return range(first, last + 1)


class LoopStats:
    """Loop rate, period and execution time (wall, monotonic) over one diagnostics window.

    Two clock reads per tick: :meth:`tick` at the start of a loop callback, :meth:`done`
    at its end; the statistics are computed once a period (:meth:`take`, :meth:`report`).  Beside
    them, the VM steal over the window (``steal_ms``, all CPUs, 10 ms resolution): on a
    virtual machine a stalled vCPU looks like a late tick, so a window's worst figures are
    read beside it.
    """

    def __init__(self) -> None:
        self._ticks = window()  # periods, ns
        self._exec = window()  # execution times, ns
        self._last_tick: int | None = None
        self._started: int | None = None
        self._steps = 0
        self.total_steps = 0
        self._window_start = time.monotonic_ns()
        #: /proc/stat's steal at the last window's figures (read where they are computed).
        self.steal_read = steal_ms()

    def tick(self) -> None:
        """Record the start of one run of the loop (a timer callback, or a lockstep step)."""
        now = time.monotonic_ns()
        if self._last_tick is not None:
            self._ticks.append(now - self._last_tick)
        self._last_tick = self._started = now

    def done(self) -> None:
        """Record the end of the run :meth:`tick` started (its execution time); no tick, nothing."""
        if self._started is not None:
            self._exec.append(time.monotonic_ns() - self._started)
            self._started = None

    def steps(self, n: int = 1) -> None:
        """Record ``n`` samples done."""
        self._steps += n
        self.total_steps += n

    def take(self) -> LoopWindow:
        """End the window and start a new one: its samples, whose figures :meth:`LoopWindow.figures` computes.

        Cheap (a few swaps), for the loop's thread; the figures cost about 100 us and are computed
        where the status is published (:class:`delay_control.nodes.diagnostics.Diagnostics`' thread).
        """
        now = time.monotonic_ns()
        ticks, self._ticks = self._ticks, window()
        execs, self._exec = self._exec, window()
        steps, self._steps = self._steps, 0
        start, self._window_start = self._window_start, now
        return LoopWindow(self, ticks, execs, steps, self.total_steps, max(now - start, 1) * 1e-9)

    def report(self) -> dict[str, Any]:
        """The window's numbers now (:meth:`take` and its figures), and a new window."""
        return self.take().figures()


class Deferred:
    """A status's figures, taken from the loop now and computed later, off the loop's thread."""

    def figures(self) -> dict[str, Any]:
        """The figures, named as the status names them."""
        raise NotImplementedError


class LoopWindow(Deferred):
    """One window of :class:`LoopStats`: loop rate, period and execution time (see :meth:`figures`)."""

    def __init__(self, stats: LoopStats, ticks: array[int], execs: array[int], steps: int, total: int,
                 elapsed_s: float) -> None:
        self._stats, self._ticks, self._exec = stats, ticks, execs
        self._steps, self._total, self._elapsed = steps, total, elapsed_s

    def figures(self) -> dict[str, Any]:
        """Besides this project's keys (``loop_rate_hz``, ``period_*_ms``), controller_manager's
        (``periodicity.*`` in Hz, one per period; ``execution_time.*`` in us).  One sort per
        series (:func:`quantiles`); the VM steal since the last window's figures.
        """
        steal = steal_ms()
        out: dict[str, Any] = {'loop_rate_hz': self._steps / self._elapsed, 'steps': self._total,
                               'steal_ms': steal - self._stats.steal_read}
        self._stats.steal_read = steal
        ticks = np.sort(np.asarray(self._ticks, dtype=np.float64))
        p50, p99 = quantiles(ticks, (50.0, 99.0))
        out.update(period_p50_ms=p50 * 1e-6, period_p99_ms=p99 * 1e-6,
                   period_max_ms=ticks[-1] * 1e-6 if ticks.size else math.nan)
        out.update(_stats('periodicity', 1e9 / ticks[ticks > 0]))
        out.update(_stats('execution_time', np.asarray(self._exec, dtype=np.float64) * 1e-3))
        return out


class Percentiles(Deferred):
    """Mean, p99 and max of a window of nanosecond values, in ms (:func:`percentiles_ms`), as ``<name>_<figure>``."""

    def __init__(self, name: str, values_ns: array[int] | list[int] | list[float]) -> None:
        self._name, self._values = name, values_ns

    def figures(self) -> dict[str, Any]:
        return {f'{self._name}_{k}': v for k, v in percentiles_ms(self._values).items()}


def expand(values: dict[str, Any]) -> dict[str, Any]:
    """``values`` with each :class:`Deferred` replaced, in its place, by its figures."""
    out: dict[str, Any] = {}
    for key, value in values.items():
        if isinstance(value, Deferred):
            out.update(value.figures())
        else:
            out[key] = value
    return out


def window() -> array[int]:
    """A window's samples, ns: appended as cheaply as to a list, read by numpy without a conversion."""
    return array('q')


def quantiles(ordered: np.ndarray, qs: tuple[float, ...]) -> tuple[float, ...]:
    """``np.percentile(values, qs)`` (its linear method) of values already sorted; NaN when empty.

    A numpy percentile costs about 45 us a call; indexing a sorted window costs a few.
    """
    n = ordered.size
    if not n:
        return tuple(math.nan for _ in qs)
    out = []
    for q in qs:
        pos = q / 100.0 * (n - 1)
        lo = int(pos)
        hi = min(lo + 1, n - 1)
        a, b = float(ordered[lo]), float(ordered[hi])
        out.append(a + (b - a) * (pos - lo))
    return tuple(out)


def _stats(name: str, values: np.ndarray) -> dict[str, float]:
    # controller_manager's statistics keys: <name>.average, .standard_deviation, .min, .max
    if not values.size:
        return {f'{name}.{k}': math.nan for k in ('average', 'standard_deviation', 'min', 'max')}
    return {f'{name}.average': float(values.mean()), f'{name}.standard_deviation': float(values.std()),
            f'{name}.min': float(values.min()), f'{name}.max': float(values.max())}


def percentiles_ms(values_ns: array[int] | list[int] | list[float]) -> dict[str, float]:
    """Return mean, p99 and max of nanosecond values, in ms (NaN when empty)."""
    if not len(values_ns):
        return {'mean_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}
    d = np.sort(np.asarray(values_ns, dtype=np.float64)) * 1e-6
    return {'mean_ms': float(d.mean()), 'p99_ms': quantiles(d, (99.0,))[0], 'max_ms': float(d[-1])}
