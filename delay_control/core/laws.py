"""The control laws, one table: each law's kind, label, kernel code and gains, and its per-step maths.

Adding a law is one :class:`Law` row here (its gains, with defaults, docs and ranges, which
the node parameters and config files take from here), its branches in the three functions
below and their C transcription in ``_kernels.c``.  The packed gain and state rows the
kernels read (``G_*``, ``S_*``) and the codes (``LAW_*``) are declared here only: ``setup.py``
reads them from this file's syntax (no numpy at build time, :mod:`.layout_header`) into
the C header, and the loader checks the built library against them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

from delay_control.core.backend import jit
from delay_control.core.arm import inverse_inertia
from delay_control.core.delay_line import ring_get

if TYPE_CHECKING:
    from numpy.typing import NDArray

# One packed gain row (ControllerSpec.pack): kind code, three gain pairs, B, tau_hat, limits, inertia model,
# the gain schedule.
G_KIND, G_K1, G_K2, G_A1, G_A2, G_C1, G_C2 = range(7)
G_B11, G_B12, G_B21, G_B22 = range(7, 11)
G_DHAT, G_FHAT, G_LIM1, G_LIM2, G_POLICY, G_MP1, G_MP2, G_MP3 = range(11, 19)
# The gains scheduled on tau_hat (ControllerSpec.gain_schedule, applied by controllers.set_window): the points
# in use (0: none), the configured gains (the six slots G_K1 .. G_C2), then G_SCHED_POINTS points of
# G_SCHED_WIDTH values each: the delay in samples and a factor per gain slot.
G_SN = 19
G_BASE = 20
G_SCHED = 26
G_SCHED_POINTS = 8
G_SCHED_WIDTH = 7
NG = 82
# One state row: PID integral and e2a(0), integrand, last time, flags, abort, hits, command count, window sum.
S_I1, S_I2, S_E01, S_E02, S_G1, S_G2, S_TPREV, S_STARTED = range(8)
S_ABORTED, S_ABORT_T, S_HITS, S_COUNT, S_W1, S_W2 = range(8, 14)
NS = 14
#: The state the laws start from rest with again (Controller.restart): PID integral, e2a(0), integrand, time.
RESTART_SLOTS = (S_I1, S_I2, S_E01, S_E02, S_G1, S_G2, S_TPREV, S_STARTED)
# The kernels' code of each law (Law.code).
LAW_PID, LAW_PID_CTR, LAW_PD, LAW_PD_CTR = range(4)


@dataclass(frozen=True)
class Gain:
    """One per-link gain: its parameter name, the packed slot of its link-1 value (link 2 follows), default, doc."""

    name: str
    slot: int
    default: tuple[float, float]
    description: str
    lo: float = 1e-9
    hi: float = 1e6


@dataclass(frozen=True)
class Law:
    """One control law: ``kind`` (its name in configs), label, kernel code, gains, whether it predicts."""

    kind: str
    label: str
    code: int
    gains: tuple[Gain, ...]
    compensated: bool = False


KA = Gain('ka', G_K1, (60.0, 6.0), 'PID gain k_a of eq. (8), per link, N m s/rad')
ALPHA1 = Gain('alpha1', G_A1, (10.0, 10.0), 'alpha_1 of e2a = de1 + alpha_1 e1 (5), per link, 1/s')
ALPHA2 = Gain('alpha2', G_C1, (2.0, 2.0), 'alpha_2, the integral gain of eq. (8), per link, 1/s')
KB = Gain('kb', G_K1, (60.0, 6.0), 'PD gain k_b of eq. (42), per link, N m s/rad')
ALPHA = Gain('alpha', G_A1, (10.0, 10.0), 'alpha of e2b = de1 + alpha e1 - B int u (37), per link, 1/s')

#: Every law, by kind, in code order (default gains: tuned for the paper's trajectory at 50 ms; see config/).
LAWS: dict[str, Law] = {law.kind: law for law in (
    Law('pid', 'PID', LAW_PID, (KA, ALPHA1, ALPHA2)),
    Law('pid_ctr', 'PID+CTR', LAW_PID_CTR, (KA, ALPHA1, ALPHA2), compensated=True),
    Law('pd', 'PD', LAW_PD, (KB, ALPHA)),
    Law('pd_ctr', 'PD+CTR', LAW_PD_CTR, (KB, ALPHA), compensated=True),
)}
KINDS = tuple(LAWS)
GAIN_NAMES = {kind: tuple(g.name for g in law.gains) for kind, law in LAWS.items()}
LABELS = {kind: law.label for kind, law in LAWS.items()}
#: The packed layout and the codes by name, as the C library reports them.
LAYOUT = {k: v for k, v in dict(globals()).items() if k.startswith(('G_', 'S_', 'LAW_')) or k in ('NG', 'NS')}


@jit
def law_command(  # type: ignore[no-untyped-def]
    g: NDArray, s: NDArray, hist: NDArray, h: float, t: float, e1: float, e2: float, de1: float, de2: float,
):
    """The command law ``g[G_KIND]`` computes from ``e1 = q_d - q`` and ``de1`` (before the limit); NaN: unknown.

    ``pid``: ``e2a = de1 + alpha1 e1``, ``u = ka (e2a + I) - ka e2a(0)``, ``dI/dt = alpha2 e2a``
    (eq. 8 without its predictor); ``pid_ctr`` adds ``M^-1(q) (u(t - tau_hat) - u(t))`` to
    ``dI/dt`` (:func:`law_sent`).  ``I`` advances by the left-point rule over the elapsed
    ``t - t_prev``, and ``ka`` multiplies it from outside, so a gain change does not rescale it.
    ``pd``: ``u = kb (de1 + alpha e1)``; ``pd_ctr`` (eqs. 37/42) subtracts ``B`` times the exact
    integral of the held commands over ``[t - tau_hat, t)``, for ``tau_hat = (d + f) h``:
    ``h (u_{k-1} + ... + u_{k-d}) + f h u_{k-d-1}``; ``u_k`` itself is held after ``t_k``, outside it.
    """
    code = int(g[G_KIND])
    if code == LAW_PID or code == LAW_PID_CTR:
        r1 = de1 + g[G_A1] * e1
        r2 = de2 + g[G_A2] * e2
        if s[S_STARTED] == 0.0:
            s[S_E01], s[S_E02] = r1, r2
        else:
            dt = t - s[S_TPREV]
            s[S_I1] += dt * s[S_G1]
            s[S_I2] += dt * s[S_G2]
        return g[G_K1] * (r1 + s[S_I1]) - g[G_K1] * s[S_E01], g[G_K2] * (r2 + s[S_I2]) - g[G_K2] * s[S_E02]
    if code == LAW_PD or code == LAW_PD_CTR:
        w1 = 0.0
        w2 = 0.0
        if code == LAW_PD_CTR:
            # s[S_W*] = u_{k-1} + ... + u_{k-d}, kept as a running sum (O(1) per step)
            a, b = ring_get(hist, s[S_COUNT:], int(g[G_DHAT]))
            w1 = h * (s[S_W1] + g[G_FHAT] * a)
            w2 = h * (s[S_W2] + g[G_FHAT] * b)
        u1 = g[G_K1] * (de1 + g[G_A1] * e1 - (g[G_B11] * w1 + g[G_B12] * w2))
        u2 = g[G_K2] * (de2 + g[G_A2] * e2 - (g[G_B21] * w1 + g[G_B22] * w2))
        return u1, u2
    return math.nan, math.nan


@jit
def law_pushed(g: NDArray, s: NDArray, hist: NDArray, u1: float, u2: float):  # type: ignore[no-untyped-def]
    """``(u1, u2)`` has just entered the command history (sent, or held for a period): follow it."""
    dhat = int(g[G_DHAT])
    if int(g[G_KIND]) == LAW_PD_CTR and dhat > 0:
        # u_k enters the window of step k + 1, u_{k-d} leaves it
        a, b = ring_get(hist, s[S_COUNT:], dhat)
        s[S_W1] += u1 - a
        s[S_W2] += u2 - b


@jit
def law_sent(  # type: ignore[no-untyped-def]
    g: NDArray, s: NDArray, hist: NDArray, q2: float, e1: float, e2: float, de1: float, de2: float, u1: float,
    u2: float,
):
    """After a step sent ``(u1, u2)``: the PID integrand over the coming period."""
    code = int(g[G_KIND])
    if code == LAW_PID or code == LAW_PID_CTR:
        s[S_G1] = g[G_C1] * (de1 + g[G_A1] * e1)
        s[S_G2] = g[G_C2] * (de2 + g[G_A2] * e2)
        if code == LAW_PID_CTR:
            # u(t - tau_hat) over [t_k, t_k + h): (1 - f) u_{k-d} + f u_{k-d-1}
            dhat = int(g[G_DHAT])
            fhat = g[G_FHAT]
            a, b = ring_get(hist, s[S_COUNT:], dhat)
            c, d = ring_get(hist, s[S_COUNT:], dhat + 1)
            x1 = (1.0 - fhat) * a + fhat * c - u1
            x2 = (1.0 - fhat) * b + fhat * d - u2
            m11, m12, m22 = inverse_inertia(g[G_MP1], g[G_MP2], g[G_MP3], q2)
            s[S_G1] += m11 * x1 + m12 * x2
            s[S_G2] += m12 * x1 + m22 * x2
