"""The input delay the plant sees: a buffer of the commands issued, one per sample.

At sample ``k`` the controller issues ``u_k`` and the plant integrates ``[t_k, t_k + h)`` with the delayed
zero-order-hold command: for ``tau = (d + f) h``, ``u_{k-d-1}`` for the first ``f h``, then ``u_{k-d}``; zero
before the first command.  ``f`` within 1e-9 of 0 or 1 is snapped.  The whole convention: ``doc/model.md``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from delay_control.core.backend import jit
from delay_control.core.errors import ConfigError, InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

#: A fraction closer than this to 0 or 1 is snapped (0.05 s at 1 kHz is 50 samples).
SNAP = 1e-9


def split_delay(delay: float, period: float, *, name: str = 'delay') -> tuple[int, float]:
    """Return ``(d, f)`` with ``delay = (d + f) * period``, ``d >= 0``, ``0 <= f < 1``.

    Raises:
        ConfigError: ``delay`` is negative or not finite, or ``period`` is not positive.

    """
    if not (isinstance(period, (int, float)) and math.isfinite(period) and period > 0):
        raise ConfigError(f'period must be a positive number of seconds, got {period!r}')
    if not (isinstance(delay, (int, float, np.floating)) and math.isfinite(delay) and delay >= 0):
        raise ConfigError(f'{name} must be a non-negative number of seconds, got {delay!r}')
    d, f = split_samples(float(delay) / period, SNAP)
    return int(d), float(f)


@jit
def split_samples(samples: float, snap: float) -> tuple[int, float]:
    """``samples = d + f``: whole ``d``, ``0 <= f < 1``, ``f`` within ``snap`` of 0 or 1 snapped (:func:`split_delay`).

    Unchecked (``samples >= 0``): for the kernels, which move a window every step (``snap`` is :data:`SNAP`).
    """
    d = math.floor(samples)
    f = samples - d
    if f < snap:
        f = 0.0
    elif f > 1.0 - snap:
        d, f = d + 1, 0.0
    return d, f


@jit
def ring_push(hist: NDArray[np.float64], state: NDArray[np.float64], u1: float, u2: float) -> None:
    """Append ``(u1, u2)`` to ring ``hist`` (shape ``(H, 2)``); ``state[0]`` counts pushes."""
    n = int(state[0])
    i = n % hist.shape[0]
    hist[i, 0] = u1
    hist[i, 1] = u2
    state[0] = n + 1


@jit
def ring_get(hist: NDArray[np.float64], state: NDArray[np.float64], j: int) -> tuple[float, float]:
    """Return the command pushed ``j`` pushes ago (``j = 0``: the newest), zero before the first."""
    n = int(state[0])
    if j >= n or j >= hist.shape[0]:
        return 0.0, 0.0
    i = (n - 1 - j) % hist.shape[0]
    return hist[i, 0], hist[i, 1]


class DelayLine:
    """A batch of delay lines, one per run, each with its own delay.

    Args:
        delay: Seconds, a scalar or one per run.
        period: Sample period, s.
        batch: Number of runs (inferred from ``delay`` when it is an array).

    """

    def __init__(self, delay: ArrayLike, period: float, batch: int | None = None) -> None:
        delays = np.atleast_1d(np.asarray(delay, dtype=np.float64))
        if batch is not None:
            delays = np.broadcast_to(delays, (batch,)).copy()
        splits = [split_delay(float(tau), period) for tau in delays]
        self.period = float(period)
        self.samples = np.array([s[0] for s in splits], dtype=np.int64)
        self.fraction = np.array([s[1] for s in splits], dtype=np.float64)
        self._hist = np.zeros((delays.size, int(self.samples.max()) + 2, 2))
        self._state = np.zeros((delays.size, 1))

    @property
    def batch(self) -> int:
        """Number of runs."""
        return int(self.samples.size)

    def reset(self) -> None:
        """Forget every command (the line outputs zero again)."""
        self._hist[:] = 0.0
        self._state[:] = 0.0

    def push(self, u: ArrayLike) -> None:
        """Enter the commands issued at this sample, shape ``(batch, 2)``."""
        u = np.asarray(u, dtype=np.float64).reshape(self.batch, 2)
        if not np.all(np.isfinite(u)):
            raise InputError('delay line: command is not finite')
        for b in range(self.batch):
            ring_push(self._hist[b], self._state[b], u[b, 0], u[b, 1])

    def output(self) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
        """Return ``(u_early, u_late, f)`` for the period after the last push (see module doc)."""
        early = np.empty((self.batch, 2))
        late = np.empty((self.batch, 2))
        for b in range(self.batch):
            d = int(self.samples[b])
            late[b] = ring_get(self._hist[b], self._state[b], d)
            early[b] = ring_get(self._hist[b], self._state[b], d + 1)
        return early, late, self.fraction.copy()


class DelaySchedule:
    """A delay that changes at set times: steps (``50 -> 100 -> 70 ms``) or a drift between the same points.

    ``points`` is ``[t0, d0, t1, d1, ...]`` (s): from ``t_i`` on the delay is ``d_i``, before ``t0``
    it is ``base``.  ``drift``: linear from ``(0, base)`` through every point instead, constant after the
    last.  The time is the caller's (a relay's time since its first input, or sample / rate): it is passed
    in, never read.

    Raises:
        ConfigError: An odd number of values, times not increasing from >= 0, or a delay negative or not finite.

    """

    def __init__(self, base: float, points: ArrayLike, *, drift: bool = False) -> None:
        flat = np.asarray(points, dtype=np.float64).ravel()
        if flat.size % 2:
            raise ConfigError(f'delay_schedule must be pairs [t0, d0, t1, d1, ...] (s), got {flat.size} values')
        times, delays = flat[0::2], flat[1::2]
        if not (np.all(np.isfinite(flat)) and math.isfinite(base) and base >= 0):
            raise ConfigError(f'delay_schedule and delay must be finite, got {flat.tolist()} and {base!r}')
        if np.any(delays < 0):
            raise ConfigError(f'delay_schedule delays must be >= 0 s, got {delays.tolist()}')
        if times.size and (times[0] < 0 or np.any(np.diff(times) <= 0)):
            raise ConfigError(f'delay_schedule times must increase from >= 0 s, got {times.tolist()}')
        self.base, self.drift = float(base), bool(drift)
        self.times, self.delays = times, delays

    @property
    def max_delay(self) -> float:
        """The largest delay of the schedule, s."""
        return float(max(self.base, *self.delays.tolist())) if self.delays.size else self.base

    @property
    def max_rise(self) -> float:
        """The largest step up of the delay, s: a relay then releases nothing for that long (0 for a drift)."""
        if self.drift or not self.delays.size:
            return 0.0
        return float(max(0.0, *np.diff(np.concatenate(([self.base], self.delays))).tolist()))

    def at(self, t: float) -> float:
        """The delay at time ``t`` (s)."""
        times = self.times
        if not times.size:
            return self.base
        if self.drift:
            return float(np.interp(t, np.concatenate(([0.0], times)), np.concatenate(([self.base], self.delays)))
                         if times[0] > 0 else np.interp(t, times, self.delays))
        i = int(np.searchsorted(times, t, side='right'))
        return self.base if i == 0 else float(self.delays[i - 1])
