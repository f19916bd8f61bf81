"""Fixed-step RK4 integration of the arm under zero-order-hold torque.

The state of one arm is ``x = [q1, q2, dq1, dq2]``.  A torque held constant over
an interval is integrated with ``substeps`` classical RK4 steps; the disturbance
is evaluated at each stage time.  :func:`advance` integrates a whole control
period in which the delayed torque may switch once (a delay that is not a whole
number of periods), splitting the period at the switch so that the result is
the exact ZOH response up to RK4's own error.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from delay_control.core.backend import jit, kernel
from delay_control.core.arm import ArmParams, Disturbance, accel

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

TWO_PI = 2.0 * np.pi


@jit
def _deriv(p: NDArray[np.float64], dist: NDArray[np.float64], t: float, q2: float, dq1: float, dq2: float,
           u1: float, u2: float) -> tuple[float, float]:
    if dist[0] != 0.0:
        u1 -= dist[0] * np.sin(TWO_PI * dist[2] * t + dist[4])
    if dist[1] != 0.0:
        u2 -= dist[1] * np.sin(TWO_PI * dist[3] * t + dist[5])
    return accel(p, q2, dq1, dq2, u1, u2)


@kernel
def rk4_hold(p: NDArray[np.float64], dist: NDArray[np.float64], x: NDArray[np.float64], t: float, duration: float,
             u1: float, u2: float, substeps: int) -> None:
    """Integrate ``x`` in place over ``[t, t + duration]`` with torque ``(u1, u2)`` held."""
    if duration <= 0.0:
        return
    h = duration / substeps
    q1, q2, v1, v2 = x[0], x[1], x[2], x[3]
    for i in range(substeps):
        ts = t + i * h
        a1, a2 = _deriv(p, dist, ts, q2, v1, v2, u1, u2)
        k2q1, k2q2 = v1 + 0.5 * h * a1, v2 + 0.5 * h * a2
        b1, b2 = _deriv(p, dist, ts + 0.5 * h, q2 + 0.5 * h * v2, k2q1, k2q2, u1, u2)
        k3q1, k3q2 = v1 + 0.5 * h * b1, v2 + 0.5 * h * b2
        c1, c2 = _deriv(p, dist, ts + 0.5 * h, q2 + 0.5 * h * k2q2, k3q1, k3q2, u1, u2)
        k4q1, k4q2 = v1 + h * c1, v2 + h * c2
        e1, e2 = _deriv(p, dist, ts + h, q2 + h * k3q2, k4q1, k4q2, u1, u2)
        q1 += h / 6.0 * (v1 + 2.0 * k2q1 + 2.0 * k3q1 + k4q1)
        q2 += h / 6.0 * (v2 + 2.0 * k2q2 + 2.0 * k3q2 + k4q2)
        v1 += h / 6.0 * (a1 + 2.0 * b1 + 2.0 * c1 + e1)
        v2 += h / 6.0 * (a2 + 2.0 * b2 + 2.0 * c2 + e2)
    x[0], x[1], x[2], x[3] = q1, q2, v1, v2


@kernel
def advance(p: NDArray[np.float64], dist: NDArray[np.float64], x: NDArray[np.float64], t: float, h: float, frac: float,
            u_early1: float, u_early2: float, u_late1: float, u_late2: float, substeps: int) -> None:
    """Integrate one control period ``[t, t + h]``.

    The torque is ``u_early`` for the first ``frac * h`` and ``u_late`` for the rest
    (``frac = 0``: ``u_late`` throughout).  Substeps are shared in proportion.
    """
    if frac > 0.0:
        n_early = max(1, int(round(substeps * frac)))
        n_late = max(1, substeps - n_early)
        rk4_hold(p, dist, x, t, frac * h, u_early1, u_early2, n_early)
        rk4_hold(p, dist, x, t + frac * h, (1.0 - frac) * h, u_late1, u_late2, n_late)
    else:
        rk4_hold(p, dist, x, t, h, u_late1, u_late2, substeps)


def integrate_hold(
    params: ArmParams,
    x0: ArrayLike,
    torque: ArrayLike,
    h: float,
    *,
    t0: float = 0.0,
    substeps: int = 1,
    disturbance: Disturbance | None = None,
) -> NDArray[np.float64]:
    """Integrate one arm from ``x0`` under a sequence of held torques.

    Args:
        params: The arm.
        x0: Initial ``[q1, q2, dq1, dq2]``.
        torque: Shape ``(N, 2)``: the torque held over each of ``N`` periods.
        h: Period, s.
        t0: Start time, s.
        substeps: RK4 steps per period.
        disturbance: Optional additive disturbance.

    Returns:
        States at the ``N + 1`` period boundaries, shape ``(N + 1, 4)``.

    """
    p = params.as_array()
    dist = (disturbance or Disturbance()).as_array()
    u = np.asarray(torque, dtype=np.float64).reshape(-1, 2)
    x = np.array(x0, dtype=np.float64).reshape(4)
    out = np.empty((u.shape[0] + 1, 4))
    out[0] = x
    for k in range(u.shape[0]):
        rk4_hold(p, dist, x, t0 + k * h, h, u[k, 0], u[k, 1], substeps)
        out[k + 1] = x
    return out
