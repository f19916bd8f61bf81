"""The four controllers of the paper behind one interface.

With ``e1 = q_d - q`` (4) and per-link gains (all products elementwise):

``pid``      traditional PID, eq. (8) without its predictor term::

                 e2a = de1 + alpha1 e1
                 u   = ka (e2a + I) - ka e2a(0),     dI/dt = alpha2 e2a

``pid_ctr``  eq. (8), with a known inertia model ``M``::

                 dI/dt = alpha2 e2a + M^-1(q) (u(t - tau_hat) - u(t))

``pd``       traditional PD: ``u = kb (de1 + alpha e1)``

``pd_ctr``   eqs. (37)/(42), with a constant matrix ``B ~ M^-1``::

                 u = kb e2b,   e2b = de1 + alpha e1 - B int_{t - tau_hat}^{t} u(theta) dtheta

Discrete time, exactly as the plant sees it (see :mod:`delay_control.core.delay_line`):
the command ``u_k`` issued at ``t_k`` is held for one period ``h``.

* The predictor window of ``pd_ctr`` is the exact integral of that held signal over
  ``[t_k - tau_hat, t_k)``: ``h (u_{k-1} + ... + u_{k-d}) + f h u_{k-d-1}`` for
  ``tau_hat = (d + f) h``.  It holds only commands already issued, so the ``u(t)``
  that appears on both sides of (42) is resolved by causality: ``u_k`` itself is
  held over ``[t_k, t_k + h)``, outside the window.  (An implicit rule that also
  counted part of ``u_k`` would need ``(I + kb B h/2) u_k = ...`` solved each step;
  it is not needed for the exact ZOH integral.)  The window is built from the
  commands actually sent (after the torque limit), starting from zero, so it lines
  up sample for sample with the delay the plant applies.
* The integral ``I`` of the PID laws advances by the left-point rule with the
  elapsed time passed in: at step ``k`` it first adds ``(t_k - t_{k-1}) g_{k-1}``,
  where ``g`` is the integrand evaluated at the previous step with the command then
  sent (held constant over the period, so the ``u`` terms are exact).
  ``u(t - tau_hat)`` over that period is ``(1 - f) u_{k-d} + f u_{k-d-1}``.
* ``ka`` multiplies ``I`` from outside, as in (8), so a gain change does not rescale
  the stored integral.

Torque limits: the paper aborts a trial when a command reaches a motor limit
(``policy='abort'``: the controller then commands zero from that step on and says
when); ``policy='clamp'`` saturates instead and counts the samples that hit the limit.

Every controller object is batched: it runs ``batch`` independent controllers
(one row of gains each) in one call.  The per-step law is one compiled function,
:func:`law_step`, which the offline simulator calls too.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from delay_control.core._jit import kernel
from delay_control.core.arm import ArmParams, inverse_inertia, inverse_inertia_py
from delay_control.core.delay_line import ring_get, ring_push, split_delay
from delay_control.core.errors import ConfigError, InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

#: Controller names, in the code order the kernels use.
KINDS = ('pid', 'pid_ctr', 'pd', 'pd_ctr')
#: Gain names each controller takes (per link, two values each).
GAIN_NAMES: dict[str, tuple[str, ...]] = {
    'pid': ('ka', 'alpha1', 'alpha2'),
    'pid_ctr': ('ka', 'alpha1', 'alpha2'),
    'pd': ('kb', 'alpha'),
    'pd_ctr': ('kb', 'alpha'),
}
POLICIES = ('clamp', 'abort')
#: The configuration at which the default ``B = M^-1(q)`` of ``pd_ctr`` is taken:
#: ``q2 = 0``, the middle of the paper's trajectory (q2 stays within +-20 deg).
B_CONFIG_Q2 = 0.0

# Layout of one row of the packed gain array (see ControllerSpec.pack).
G_KIND, G_K1, G_K2, G_A1, G_A2, G_C1, G_C2 = range(7)
G_B11, G_B12, G_B21, G_B22 = range(7, 11)
G_DHAT, G_FHAT, G_LIM1, G_LIM2, G_POLICY, G_MP1, G_MP2, G_MP3 = range(11, 19)
NG = 19
# Layout of one row of the state array.
S_I1, S_I2, S_E01, S_E02, S_G1, S_G2, S_TPREV, S_STARTED = range(8)
S_ABORTED, S_ABORT_T, S_HITS, S_COUNT, S_W1, S_W2 = range(8, 14)
NS = 14


def _pair(name: str, value: object) -> tuple[float, float]:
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
        kind: One of :data:`KINDS`.
        gains: Per-link gains by name (:data:`GAIN_NAMES`), each a pair of floats.
        assumed_delay: ``tau_hat``, s (ignored by ``pid`` and ``pd``).
        b_matrix: Base ``B`` of ``pd_ctr`` (2x2); ``None``: :func:`default_b_matrix`.
            The ``B`` used (:attr:`b_effective`, symmetric positive definite) is this
            scaled by ``b_scale_percent``.
        b_scale_percent: Elementwise change of the default ``B``, % (Table 2).
        inertia_model: The arm whose ``M^-1(q)`` ``pid_ctr`` uses.
        torque_limit: Per link, N m.
        torque_policy: ``'abort'`` (the paper) or ``'clamp'``.

    """

    kind: str
    gains: Mapping[str, Any]
    assumed_delay: float = 0.0
    b_matrix: Any = None
    b_scale_percent: float = 0.0
    inertia_model: ArmParams = field(default_factory=ArmParams)
    torque_limit: tuple[float, float] = (240.0, 20.0)
    torque_policy: str = 'abort'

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

    @property
    def b_effective(self) -> NDArray[np.float64]:
        """``B`` as used: the base matrix (default :func:`default_b_matrix`) times ``1 + b_scale_percent/100``."""
        base = default_b_matrix() if self.b_matrix is None else np.asarray(self.b_matrix, dtype=np.float64)
        return base * (1.0 + self.b_scale_percent / 100.0)

    @property
    def compensated(self) -> bool:
        """Whether the controller has the predictor (CTR) term."""
        return self.kind.endswith('_ctr')

    def window_samples(self, period: float) -> int:
        """History the law needs, in samples."""
        d, _ = split_delay(self.assumed_delay if self.compensated else 0.0, period, name='assumed_delay')
        return d + 2

    def pack(self, period: float) -> NDArray[np.float64]:
        """Return the row of gains the compiled law reads (layout ``G_*``)."""
        row = np.zeros(NG)
        row[G_KIND] = KINDS.index(self.kind)
        names = GAIN_NAMES[self.kind]
        row[G_K1], row[G_K2] = self.gains[names[0]]
        row[G_A1], row[G_A2] = self.gains[names[1]]
        if len(names) > 2:
            row[G_C1], row[G_C2] = self.gains[names[2]]
        (row[G_B11], row[G_B12]), (row[G_B21], row[G_B22]) = self.b_effective.tolist()
        d, f = split_delay(self.assumed_delay if self.compensated else 0.0, period, name='assumed_delay')
        row[G_DHAT], row[G_FHAT] = d, f
        row[G_LIM1], row[G_LIM2] = self.torque_limit
        row[G_POLICY] = POLICIES.index(self.torque_policy)
        row[G_MP1], row[G_MP2], row[G_MP3] = self.inertia_model.p1, self.inertia_model.p2, self.inertia_model.p3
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
        }


@kernel
def law_step(g, s, hist, h, t, q1, q2, dq1, dq2, qd1, qd2, dqd1, dqd2):  # type: ignore[no-untyped-def]
    """One step of one controller: returns the command sent ``(u1, u2)``.

    ``g`` is a packed gain row, ``s`` the state row (updated in place), ``hist`` the
    ring of sent commands (``(H, 2)``, ``H >= d_hat + 2``), ``h`` the nominal period
    (the predictor window's sample width), ``t`` the time of the measurement.
    """
    if s[S_ABORTED] > 0.0:
        return 0.0, 0.0
    kind = int(g[G_KIND])
    e1 = qd1 - q1
    e2 = qd2 - q2
    de1 = dqd1 - dq1
    de2 = dqd2 - dq2
    dhat = int(g[G_DHAT])
    fhat = g[G_FHAT]
    if kind <= 1:  # pid, pid_ctr
        r1 = de1 + g[G_A1] * e1
        r2 = de2 + g[G_A2] * e2
        if s[S_STARTED] == 0.0:
            s[S_E01], s[S_E02] = r1, r2
        else:
            dt = t - s[S_TPREV]
            s[S_I1] += dt * s[S_G1]
            s[S_I2] += dt * s[S_G2]
        u1 = g[G_K1] * (r1 + s[S_I1]) - g[G_K1] * s[S_E01]
        u2 = g[G_K2] * (r2 + s[S_I2]) - g[G_K2] * s[S_E02]
    else:  # pd, pd_ctr
        w1 = 0.0
        w2 = 0.0
        if kind == 3:
            # s[S_W*] = u_{k-1} + ... + u_{k-d}, kept as a running sum (O(1) per step)
            a, b = ring_get(hist, s[S_COUNT:], dhat)
            w1 = h * (s[S_W1] + fhat * a)
            w2 = h * (s[S_W2] + fhat * b)
        u1 = g[G_K1] * (de1 + g[G_A1] * e1 - (g[G_B11] * w1 + g[G_B12] * w2))
        u2 = g[G_K2] * (de2 + g[G_A2] * e2 - (g[G_B21] * w1 + g[G_B22] * w2))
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
    if kind == 3 and dhat > 0:
        # u_k enters the window of step k + 1, u_{k-d} leaves it
        a, b = ring_get(hist, s[S_COUNT:], dhat)
        s[S_W1] += u1 - a
        s[S_W2] += u2 - b
    if kind <= 1:
        s[S_G1] = g[G_C1] * r1
        s[S_G2] = g[G_C2] * r2
        if kind == 1:
            # u(t - tau_hat) over [t_k, t_k + h): (1 - f) u_{k-d} + f u_{k-d-1}
            a, b = ring_get(hist, s[S_COUNT:], dhat)
            c, d = ring_get(hist, s[S_COUNT:], dhat + 1)
            x1 = (1.0 - fhat) * a + fhat * c - u1
            x2 = (1.0 - fhat) * b + fhat * d - u2
            m11, m12, m22 = inverse_inertia(g[G_MP1], g[G_MP2], g[G_MP3], q2)
            s[S_G1] += m11 * x1 + m12 * x2
            s[S_G2] += m12 * x1 + m22 * x2
    s[S_STARTED] = 1.0
    s[S_TPREV] = t
    return u1, u2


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

    """

    def __init__(self, specs: ControllerSpec | Sequence[ControllerSpec], period: float) -> None:
        self.specs: tuple[ControllerSpec, ...] = (specs,) if isinstance(specs, ControllerSpec) else tuple(specs)
        if not self.specs:
            raise ConfigError('at least one controller spec is needed')
        split_delay(0.0, period)  # validates the period
        self.period = float(period)
        self.gains = np.stack([s.pack(self.period) for s in self.specs])
        self.state = np.zeros((self.batch, NS))
        width = max(s.window_samples(self.period) for s in self.specs)
        self.history = np.zeros((self.batch, width, 2))
        self._one: Any = None  # step_one's kernel, bound to the arrays above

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
        for i in (S_I1, S_I2, S_E01, S_E02, S_G1, S_G2, S_TPREV, S_STARTED):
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
            s, hist, g = self.state[b], self.history[b], self.gains[b]
            if s[S_ABORTED] > 0.0:
                continue
            count = s[S_COUNT:]
            u1, u2 = ring_get(hist, count, 0) if given is None else given[b]
            dhat = int(g[G_DHAT])
            for _ in range(int(periods)):
                ring_push(hist, count, u1, u2)
                if int(g[G_KIND]) == 3 and dhat > 0:
                    # the same running-sum update as law_step's: u enters, u_{k-d} leaves
                    a, c = ring_get(hist, count, dhat)
                    s[S_W1] += u1 - a
                    s[S_W2] += u2 - c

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
