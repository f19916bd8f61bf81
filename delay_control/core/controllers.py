"""The controllers of :mod:`delay_control.core.laws` behind one interface: a spec, and a batch stepped together.

Discrete time, exactly as the plant sees it (:mod:`delay_control.core.delay_line`): the
command ``u_k`` issued at ``t_k`` is held for one period ``h``, and the laws' history is
the commands actually sent (after the torque limit), so a predictor window lines up sample
for sample with the delay the plant applies.  Torque limits: the paper aborts a trial when
a command reaches a motor limit (``'abort'``: zero from that step on, and when); ``'clamp'``
saturates and counts.  The per-step law is one compiled function, :func:`law_step`, which
the offline simulator and the replay loop call too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from delay_control.core.backend import jit, kernel
from delay_control.core.arm import ArmParams, inverse_inertia_py
from delay_control.core.delay_line import ring_get, ring_push, split_delay
from delay_control.core.errors import ConfigError, InputError
from delay_control.core.laws import G_B11, G_B12, G_B21, G_B22, G_DHAT, G_FHAT, G_KIND, G_LIM1, G_LIM2, G_MP1
from delay_control.core.laws import G_MP2, G_MP3, G_POLICY, LAW_PD_CTR, LAWS, NG, RESTART_SLOTS, S_COUNT, S_STARTED
from delay_control.core.laws import G_BASE, G_K1, G_SCHED, G_SCHED_POINTS, G_SCHED_WIDTH, G_SN, S_TPREV, S_W1, S_W2
from delay_control.core.laws import law_command, law_pushed, law_sent
from delay_control.core.laws import GAIN_NAMES as GAIN_NAMES, KINDS as KINDS  # this module's API too
from delay_control.core.laws import NS as NS, S_ABORT_T as S_ABORT_T, S_ABORTED as S_ABORTED, S_HITS as S_HITS

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

POLICIES = ('clamp', 'abort')
#: The configuration at which the default ``B = M^-1(q)`` of ``pd_ctr`` is taken:
#: ``q2 = 0``, the middle of the paper's trajectory (q2 stays within +-20 deg).
B_CONFIG_Q2 = 0.0


def _pair(name: str, value: object) -> tuple[float, float]:
    if isinstance(value, (tuple, list)) and len(value) == 2 and all(type(v) in (float, int) for v in value):
        a, b = float(value[0]), float(value[1])  # the common case, without numpy (a study builds 10^6 specs)
        if not (math.isfinite(a) and math.isfinite(b) and a > 0 and b > 0):
            raise ConfigError(f'gain {name} must be positive and finite on both links, got {value!r}')
        return a, b
    try:
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (2,))
    except (TypeError, ValueError) as err:
        raise ConfigError(f'gain {name} must be one number or two (one per link), got {value!r}') from err
    if not np.all(np.isfinite(arr)) or np.any(arr <= 0):
        raise ConfigError(f'gain {name} must be positive and finite on both links, got {value!r}')
    return float(arr[0]), float(arr[1])


def default_b_matrix(model: ArmParams | None = None) -> NDArray[np.float64]:
    """Return ``M^-1`` of ``model`` (default: the paper's arm) at ``q2 = B_CONFIG_Q2``."""
    m = model or ArmParams()
    i11, i12, i22 = inverse_inertia_py(m.p1, m.p2, m.p3, B_CONFIG_Q2)
    return np.array([[i11, i12], [i12, i22]])


@dataclass(frozen=True)
class ControllerSpec:
    """Everything that defines one controller.

    Attributes:
        kind: One of :data:`~delay_control.core.laws.KINDS`.
        gains: Per-link gains by name (the law's, :data:`~delay_control.core.laws.LAWS`), each a pair of floats.
        assumed_delay: ``tau_hat``, s (ignored by ``pid`` and ``pd``).
        b_matrix: Base ``B`` of ``pd_ctr`` (2x2); ``None``: :func:`default_b_matrix`.
            The ``B`` used (:attr:`b_effective`, symmetric positive definite) is this
            scaled by ``b_scale_percent``.
        b_scale_percent: Elementwise change of the default ``B``, % (Table 2).
        inertia_model: The arm whose ``M^-1(q)`` ``pid_ctr`` uses.
        torque_limit: Per link, N m.
        torque_policy: ``'abort'`` (the paper) or ``'clamp'``.
        gain_schedule: The gains follow ``tau_hat`` when the window moves (:func:`set_window`, estimation
            on): points ``(delay s, f1, ..., f6)``, delays increasing, up to ``G_SCHED_POINTS``; the law's six
            gain slots (``G_K1 .. G_C2``: k, alpha, alpha2 per link) are the configured ones times the factors,
            linear in ``tau_hat`` between points and the end point's beyond them.  Empty: gains fixed.

    """

    kind: str
    gains: Mapping[str, Any]
    assumed_delay: float = 0.0
    b_matrix: Any = None
    b_scale_percent: float = 0.0
    inertia_model: ArmParams = field(default_factory=ArmParams)
    torque_limit: tuple[float, float] = (240.0, 20.0)
    torque_policy: str = 'abort'
    gain_schedule: tuple[tuple[float, ...], ...] = ()

    def __post_init__(self) -> None:
        """Validate every field; a bad one raises :class:`ConfigError` naming it."""
        if self.kind not in KINDS:
            raise ConfigError(f'unknown controller {self.kind!r}; choose one of {", ".join(KINDS)}')
        if not isinstance(self.gains, Mapping):
            raise ConfigError(f'gains must be a mapping of name to value, got {self.gains!r}')
        want = GAIN_NAMES[self.kind]
        unknown = sorted(set(self.gains) - set(want))
        if unknown:
            raise ConfigError(f'{self.kind}: unknown gain(s) {", ".join(unknown)}; it takes {", ".join(want)}')
        missing = [n for n in want if n not in self.gains]
        if missing:
            raise ConfigError(f'{self.kind}: missing gain(s) {", ".join(missing)}')
        object.__setattr__(self, 'gains', {n: _pair(n, self.gains[n]) for n in want})
        split_delay(self.assumed_delay, 1.0, name='assumed_delay')
        object.__setattr__(self, 'assumed_delay', float(self.assumed_delay))
        if self.torque_policy not in POLICIES:
            raise ConfigError(f'torque_policy must be one of {", ".join(POLICIES)}, got {self.torque_policy!r}')
        lim = _pair('torque_limit', self.torque_limit)
        object.__setattr__(self, 'torque_limit', lim)
        if not math.isfinite(self.b_scale_percent) or self.b_scale_percent <= -100:
            raise ConfigError(f'b_scale_percent must be finite and > -100, got {self.b_scale_percent!r}')
        # b_matrix stays the unscaled base (None: the default), so that copying a spec
        # with dataclasses.replace never applies b_scale_percent twice
        if self.b_matrix is not None:
            base = np.asarray(self.b_matrix, dtype=np.float64)
            if base.shape != (2, 2):
                raise ConfigError(f'b_matrix must be 2x2, got shape {base.shape}')
            object.__setattr__(self, 'b_matrix', tuple(map(tuple, base.tolist())))
        bmat = self.b_effective
        if not np.all(np.isfinite(bmat)) or not np.allclose(bmat, bmat.T, rtol=1e-12, atol=0):
            raise ConfigError(f'b_matrix must be finite and symmetric, got {bmat.tolist()}')
        if np.any(np.linalg.eigvalsh(bmat) <= 0):
            raise ConfigError(f'b_matrix must be positive definite, got {bmat.tolist()}')
        sched = tuple(tuple(float(v) for v in point) for point in self.gain_schedule)
        ok = len(sched) <= G_SCHED_POINTS and all(
            len(pt) == G_SCHED_WIDTH and all(map(math.isfinite, pt)) and pt[0] >= 0 and min(pt[1:]) > 0 for pt in sched)
        if not ok or any(b[0] <= a[0] for a, b in zip(sched, sched[1:])):
            raise ConfigError(f'gain_schedule must be up to {G_SCHED_POINTS} points (delay s >= 0, increasing; '
                              f'{G_SCHED_WIDTH - 1} positive factors), got {self.gain_schedule!r}')
        object.__setattr__(self, 'gain_schedule', sched)

    @property
    def b_effective(self) -> NDArray[np.float64]:
        """``B`` as used: the base matrix (default :func:`default_b_matrix`) times ``1 + b_scale_percent/100``."""
        base = default_b_matrix() if self.b_matrix is None else np.asarray(self.b_matrix, dtype=np.float64)
        return base * (1.0 + self.b_scale_percent / 100.0)

    @property
    def compensated(self) -> bool:
        """Whether the controller has the predictor (CTR) term."""
        return LAWS[self.kind].compensated

    def window_samples(self, period: float) -> int:
        """History the law needs, in samples."""
        d, _ = split_delay(self.assumed_delay if self.compensated else 0.0, period, name='assumed_delay')
        return d + 2

    def pack(self, period: float) -> NDArray[np.float64]:
        """Return the row of gains the compiled law reads (layout ``G_*``)."""
        row = np.zeros(NG)
        law = LAWS[self.kind]
        row[G_KIND] = law.code
        for gain in law.gains:
            row[gain.slot], row[gain.slot + 1] = self.gains[gain.name]
        (row[G_B11], row[G_B12]), (row[G_B21], row[G_B22]) = self.b_effective.tolist()
        d, f = split_delay(self.assumed_delay if self.compensated else 0.0, period, name='assumed_delay')
        row[G_DHAT], row[G_FHAT] = d, f
        row[G_LIM1], row[G_LIM2] = self.torque_limit
        row[G_POLICY] = POLICIES.index(self.torque_policy)
        row[G_MP1], row[G_MP2], row[G_MP3] = self.inertia_model.p1, self.inertia_model.p2, self.inertia_model.p3
        row[G_BASE:G_BASE + G_SCHED_WIDTH - 1] = row[G_K1:G_K1 + G_SCHED_WIDTH - 1]
        row[G_SN] = len(self.gain_schedule)
        for i, (delay, *factors) in enumerate(self.gain_schedule):
            at = G_SCHED + i * G_SCHED_WIDTH
            row[at] = delay / period  # samples, as set_window's window
            row[at + 1:at + G_SCHED_WIDTH] = factors
        return row

    def to_dict(self) -> dict[str, Any]:
        """Return a JSON-friendly dict."""
        return {
            'controller': self.kind,
            'gains': {k: list(v) for k, v in self.gains.items()},
            'assumed_delay': self.assumed_delay,
            'b_matrix': self.b_effective.tolist(),
            'b_scale_percent': self.b_scale_percent,
            'torque_limit': list(self.torque_limit),
            'torque_policy': self.torque_policy,
            'gain_schedule': [list(pt) for pt in self.gain_schedule],
        }


@kernel
def law_step(  # type: ignore[no-untyped-def]
    g: np.ndarray, s: np.ndarray, hist: np.ndarray, h: float, t: float, q1: float, q2: float, dq1: float, dq2: float,
    qd1: float, qd2: float, dqd1: float, dqd2: float,
):
    """One step of one controller: returns the command sent ``(u1, u2)``.

    ``g`` is a packed gain row, ``s`` the state row (updated in place), ``hist`` the
    ring of sent commands (``(H, 2)``, ``H >= d_hat + 2``), ``h`` the nominal period
    (the predictor window's sample width), ``t`` the time of the measurement.
    """
    if s[S_ABORTED] > 0.0:
        return 0.0, 0.0
    e1 = qd1 - q1
    e2 = qd2 - q2
    de1 = dqd1 - dq1
    de2 = dqd2 - dq2
    u1, u2 = law_command(g, s, hist, h, t, e1, e2, de1, de2)
    # torque limit
    lim1 = g[G_LIM1]
    lim2 = g[G_LIM2]
    if abs(u1) >= lim1 or abs(u2) >= lim2 or not (np.isfinite(u1) and np.isfinite(u2)):
        s[S_HITS] += 1.0
        if g[G_POLICY] > 0.0 or not (np.isfinite(u1) and np.isfinite(u2)):
            s[S_ABORTED] = 1.0
            s[S_ABORT_T] = t
            s[S_STARTED] = 1.0
            s[S_TPREV] = t
            return 0.0, 0.0
        u1 = min(max(u1, -lim1), lim1)
        u2 = min(max(u2, -lim2), lim2)
    ring_push(hist, s[S_COUNT:], u1, u2)
    law_pushed(g, s, hist, u1, u2)
    law_sent(g, s, hist, q2, e1, e2, de1, de2, u1, u2)
    s[S_STARTED] = 1.0
    s[S_TPREV] = t
    return u1, u2


@kernel
def set_window(g: np.ndarray, s: np.ndarray, hist: np.ndarray, d: int, f: float) -> None:  # type: ignore[no-untyped-def]
    """``tau_hat`` becomes ``(d + f) h`` (a compensated law; ``hist`` holds ``d + 2`` commands or more).

    The window is the same as a controller built with that ``tau_hat`` would have: ``pd_ctr``'s
    running sum is recomputed from the command history (``u_{k-1} + ... + u_{k-d}``), so moving
    ``tau_hat`` moves the predicted integral continuously (the fraction ``f`` carries it from one
    whole sample to the next), never by a jump of the command.  Called before a step, every step; the
    sum is recomputed only when ``d`` changes (else the running sum is that window's already).
    With a gain schedule (``G_SN`` points), the gains become the configured ones times its factors at
    ``d + f`` samples: linear between points, the end point's beyond (ControllerSpec.gain_schedule).
    """
    same = int(g[G_DHAT]) == d
    g[G_DHAT] = d
    g[G_FHAT] = f
    n = int(g[G_SN])
    if n > 0:
        x = d + f
        i = 0
        while i + 1 < n and g[G_SCHED + (i + 1) * G_SCHED_WIDTH] <= x:
            i += 1
        p0 = G_SCHED + i * G_SCHED_WIDTH
        p1 = p0
        w = 0.0
        if i + 1 < n and x > g[p0]:
            p1 = p0 + G_SCHED_WIDTH
            w = (x - g[p0]) / (g[p1] - g[p0])
        for j in range(G_SCHED_WIDTH - 1):
            a = g[p0 + 1 + j]
            b = g[p1 + 1 + j]
            g[G_K1 + j] = g[G_BASE + j] * (a + (b - a) * w)
    if int(g[G_KIND]) == LAW_PD_CTR and not same:
        w1 = 0.0
        w2 = 0.0
        for j in range(d):
            a, b = ring_get(hist, s[S_COUNT:], j)
            w1 += a
            w2 += b
        s[S_W1] = w1
        s[S_W2] = w2


@jit
def hold_periods(  # type: ignore[no-untyped-def]
    g: np.ndarray, s: np.ndarray, hist: np.ndarray, periods: int, u1: float, u2: float,
):
    """``(u1, u2)`` enters the command history ``periods`` times without a step (not when aborted)."""
    if s[S_ABORTED] > 0.0:
        return
    for _ in range(periods):
        ring_push(hist, s[S_COUNT:], u1, u2)
        law_pushed(g, s, hist, u1, u2)


def _batch_pairs(name: str, value: ArrayLike, batch: int) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    try:
        arr = np.broadcast_to(arr, (batch, 2))
    except ValueError as err:
        raise InputError(f'{name} must have shape ({batch}, 2) or (2,), got {arr.shape}') from err
    if not np.all(np.isfinite(arr)):
        raise InputError(f'{name} is not finite: {arr.tolist()}')
    return arr


class Controller:
    """A batch of controllers stepped together (``batch = len(specs)``).

    Args:
        specs: One spec, or one per run.
        period: Nominal sample period ``h``, s.
        max_assumed_delay: The largest ``tau_hat`` :meth:`set_assumed_delay` may set, s (the window's size).

    """

    def __init__(self, specs: ControllerSpec | Sequence[ControllerSpec], period: float,
                 max_assumed_delay: float = 0.0) -> None:
        self.specs: tuple[ControllerSpec, ...] = (specs,) if isinstance(specs, ControllerSpec) else tuple(specs)
        if not self.specs:
            raise ConfigError('at least one controller spec is needed')
        split_delay(0.0, period)  # validates the period
        self.period = float(period)
        self.gains = np.stack([s.pack(self.period) for s in self.specs])
        self.state = np.zeros((self.batch, NS))
        width = max(s.window_samples(self.period) for s in self.specs)
        width = max(width, split_delay(max_assumed_delay, self.period, name='max_assumed_delay')[0] + 2)
        self.history = np.zeros((self.batch, width, 2))
        self._one: Any = None  # step_one's kernel, bound to the arrays above
        self._set: Any = None  # set_window's, per compensated run
        self._tau_hat, self._window = math.nan, (0, 0.0)  # the last set_assumed_delay

    def set_assumed_delay(self, tau_hat: float) -> tuple[int, float]:
        """Move every compensated run's ``tau_hat`` to ``tau_hat`` (:func:`set_window`); returns ``(d, f)``.

        Raises:
            ConfigError: ``tau_hat`` is negative, not finite, or beyond the window (``max_assumed_delay``).

        """
        if tau_hat == self._tau_hat:
            return self._window
        d, f = split_delay(tau_hat, self.period, name='tau_hat')
        if d + 2 > self.history.shape[1]:
            raise ConfigError(f'tau_hat {tau_hat!r} s is beyond the window of {self.history.shape[1] - 2} samples '
                              '(max_assumed_delay)')
        if self._set is None:
            bind = getattr(set_window, 'bind', None)  # the C kernel on these arrays, checked once
            self._set = [(bind(self.gains[b], self.state[b], self.history[b]) if bind is not None else
                          (lambda d_, f_, b=b: set_window(self.gains[b], self.state[b], self.history[b], d_, f_)))
                         for b, spec in enumerate(self.specs) if spec.compensated]
        for fn in self._set:
            fn(d, f)
        self._tau_hat, self._window = tau_hat, (d, f)
        return d, f

    @property
    def batch(self) -> int:
        """Number of controllers."""
        return len(self.specs)

    @property
    def aborted(self) -> NDArray[np.bool_]:
        """Per run: whether a torque limit aborted it."""
        return self.state[:, S_ABORTED] > 0

    @property
    def abort_time(self) -> NDArray[np.float64]:
        """Per run: the time of the abort (NaN where none)."""
        return np.where(self.aborted, self.state[:, S_ABORT_T], np.nan)

    @property
    def limit_hits(self) -> NDArray[np.int64]:
        """Per run: how many steps a command reached a torque limit."""
        return self.state[:, S_HITS].astype(np.int64)

    def reset(self) -> None:
        """Return to the initial state (zero integral, empty window, not aborted)."""
        self.state[:] = 0.0
        self.history[:] = 0.0

    def restart(self) -> None:
        """Start the laws from rest again, keeping the command history (and any abort).

        The PID integral empties and ``e2a(0)`` is taken anew at the next step, so the
        PID laws resume from a zero command: continuous with the zero a fault sent.
        The command history - what the plant has still to receive - is kept, so the
        predictor stays right through the restart (an empty window would mispredict
        for ``tau_hat`` after it).  PD and PD+CTR have no other state.
        """
        for i in RESTART_SLOTS:
            self.state[:, i] = 0.0

    def hold(self, periods: int = 1, command: ArrayLike | None = None) -> None:
        """Record periods in which no new command was computed.

        The plant keeps receiving something in those periods: the command last sent
        (``command=None``, a late control step whose predecessor stayed in effect) or
        ``command`` (for example the zero sent while an input was stale).  It enters
        the command history once per period, as if sent again, so that the predictor
        window stays the integral of what the plant actually receives.  The PID
        integral is not advanced here: the next :meth:`step` integrates over the whole
        elapsed time.  An aborted controller keeps commanding zero and is left as is.

        Raises:
            InputError: ``periods`` is negative or ``command`` is not finite or of the wrong shape.

        """
        if not (isinstance(periods, (int, np.integer)) and periods >= 0):
            raise InputError(f'periods must be a non-negative whole number, got {periods!r}')
        given = None if command is None else _batch_pairs('command', command, self.batch)
        for b in range(self.batch):
            s, hist = self.state[b], self.history[b]
            u1, u2 = ring_get(hist, s[S_COUNT:], 0) if given is None else given[b]
            hold_periods(self.gains[b], s, hist, int(periods), float(u1), float(u2))

    def step_one(self, t: float, q1: float, q2: float, dq1: float, dq2: float, qd1: float, qd2: float,
                 dqd1: float, dqd2: float) -> tuple[float, float]:
        """:meth:`step` for a batch of one, on plain floats: what a node calls once per period.

        The same law on the same state, without the batch broadcasting (which costs tens of
        microseconds a call, a tenth of a 1 kHz node's budget).

        Raises:
            InputError: Not a batch of one, or an input is not finite; the state is unchanged.

        """
        if self.batch != 1:
            raise InputError(f'step_one steps a batch of one, this one has {self.batch}')
        if not all(map(math.isfinite, (t, q1, q2, dq1, dq2, qd1, qd2, dqd1, dqd2))):
            raise InputError(f'an input is not finite: t={t}, q=({q1}, {q2}), dq=({dq1}, {dq2}), '
                             f'q_ref=({qd1}, {qd2}), dq_ref=({dqd1}, {dqd2})')
        if self._one is None:
            bind = getattr(law_step, 'bind', None)  # the compiled kernel, its arrays checked once
            g, st, hist = self.gains[0], self.state[0], self.history[0]
            self._one = bind(g, st, hist) if bind is not None else (
                lambda *a: law_step(g, st, hist, *a))
        u1, u2 = self._one(self.period, float(t), q1, q2, dq1, dq2, qd1, qd2, dqd1, dqd2)
        return float(u1), float(u2)

    def aborted_one(self) -> bool:
        """Whether the first (or only) run was aborted by a torque limit."""
        return bool(self.state[0, S_ABORTED] > 0.0)

    def step(self, t: float, q: ArrayLike, dq: ArrayLike, q_ref: ArrayLike, dq_ref: ArrayLike) -> NDArray[np.float64]:
        """Compute and return the commands to send, shape ``(batch, 2)``.

        Args:
            t: Time of the measurement, s (any clock; only differences are used).
            q: Measured positions, rad.
            dq: Measured velocities, rad/s.
            q_ref: Desired positions, rad.
            dq_ref: Desired velocities, rad/s.

        Raises:
            InputError: An input is not finite or has the wrong shape; the state is unchanged.

        """
        if not math.isfinite(t):
            raise InputError(f'time is not finite: {t!r}')
        n = self.batch
        arrs = [_batch_pairs(name, v, n) for name, v in (('q', q), ('dq', dq), ('q_ref', q_ref), ('dq_ref', dq_ref))]
        out = np.empty((n, 2))
        h = self.period
        for b in range(n):
            out[b] = law_step(
                self.gains[b], self.state[b], self.history[b], h, float(t),
                *arrs[0][b], *arrs[1][b], *arrs[2][b], *arrs[3][b],
            )  # fmt: skip
        return out
