"""The two-link direct-drive arm of Section 4 of the paper, in SI units, with no gravity (horizontal plane).

Two forms of one model: matrix functions over batches (:func:`mass_matrix`, ...) for analysis and tests, and
:func:`accel`, the forward dynamics per component that the integrator and the compiled loop call; tests check
that they agree.  The equations: ``doc/model.md``.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from delay_control.core.backend import jit
from delay_control.core.errors import ConfigError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

#: Number of joints of the arm.
NJ = 2
#: Layout of :meth:`ArmParams.as_array`.
PARAM_NAMES = ('p1', 'p2', 'p3', 'fd1', 'fd2', 'fs1', 'fs2')


@dataclass(frozen=True)
class ArmParams:
    """Physical constants of the two-link arm.

    Attributes:
        p1: Inertia constant, kg m^2.
        p2: Inertia constant, kg m^2.
        p3: Inertia coupling constant, kg m^2.
        fd: Viscous friction per link, N m s.
        fs: Coulomb-like friction per link (times ``tanh(qdot)``), N m.
        torque_limit: Actuator limits per link, N m (the paper's motors: 240 and 20).

    """

    p1: float = 3.473
    p2: float = 0.196
    p3: float = 0.242
    fd: tuple[float, float] = (5.3, 1.1)
    fs: tuple[float, float] = (8.45, 2.35)
    torque_limit: tuple[float, float] = (240.0, 20.0)

    def __post_init__(self) -> None:
        """Check that the constants describe a physical arm."""
        for name in ('p1', 'p2', 'p3'):
            val = getattr(self, name)
            if not (isinstance(val, (int, float)) and math.isfinite(val) and val > 0):
                raise ConfigError(f'arm parameter {name} must be a positive number, got {val!r}')
        # M must stay positive definite for every q2: p1 p2 - p2^2 - p3^2 > 0 at cos q2 = 1
        # and p1 p2 - p2^2 > 0 in general; the tighter bound is det(M) at q2 = 0.
        if self.p1 * self.p2 - self.p2**2 - self.p3**2 <= 0:
            raise ConfigError(
                f'arm parameters p1={self.p1}, p2={self.p2}, p3={self.p3} give an inertia '
                'matrix that is not positive definite (need p1 p2 - p2^2 - p3^2 > 0)'
            )
        for name in ('fd', 'fs', 'torque_limit'):
            vals = tuple(float(v) for v in getattr(self, name))
            if len(vals) != NJ or not all(math.isfinite(v) and v >= 0 for v in vals):
                raise ConfigError(f'arm parameter {name} must be {NJ} non-negative numbers, got {vals!r}')
            if name == 'torque_limit' and not all(v > 0 for v in vals):
                raise ConfigError(f'arm parameter torque_limit must be positive, got {vals!r}')
            object.__setattr__(self, name, vals)

    def as_array(self) -> NDArray[np.float64]:
        """Return ``[p1, p2, p3, fd1, fd2, fs1, fs2]`` (the layout the kernels take)."""
        return np.array([self.p1, self.p2, self.p3, *self.fd, *self.fs], dtype=np.float64)

    def to_dict(self) -> dict[str, object]:
        """Return a JSON-friendly dict."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    def frictionless(self) -> ArmParams:
        """Return the same arm without friction (for energy checks)."""
        return ArmParams(self.p1, self.p2, self.p3, (0.0, 0.0), (0.0, 0.0), self.torque_limit)


@dataclass(frozen=True)
class Disturbance:
    """A bounded additive disturbance ``d_i(t) = amplitude_i sin(2 pi frequency_i t + phase_i)``.

    Attributes:
        amplitude: Per link, N m.
        frequency: Per link, Hz.
        phase: Per link, rad.

    """

    amplitude: tuple[float, float] = (0.0, 0.0)
    frequency: tuple[float, float] = (0.0, 0.0)
    phase: tuple[float, float] = field(default=(0.0, 0.0))

    def __post_init__(self) -> None:
        """Check shapes and finiteness."""
        for name in ('amplitude', 'frequency', 'phase'):
            vals = tuple(float(v) for v in getattr(self, name))
            if len(vals) != NJ or not all(math.isfinite(v) for v in vals):
                raise ConfigError(f'disturbance {name} must be {NJ} finite numbers, got {vals!r}')
            object.__setattr__(self, name, vals)

    def as_array(self) -> NDArray[np.float64]:
        """Return ``[a1, a2, f1, f2, phi1, phi2]`` (the layout the kernels take)."""
        return np.array([*self.amplitude, *self.frequency, *self.phase], dtype=np.float64)


# --- matrix form ---------------------------------------------------------------------


def mass_matrix(params: ArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """Return ``M(q)`` with shape ``q.shape[:-1] + (2, 2)``."""
    q = np.asarray(q, dtype=np.float64)
    c2 = np.cos(q[..., 1])
    m12 = params.p2 + params.p3 * c2
    out = np.empty(q.shape[:-1] + (2, 2))
    out[..., 0, 0] = params.p1 + 2 * params.p3 * c2
    out[..., 0, 1] = m12
    out[..., 1, 0] = m12
    out[..., 1, 1] = params.p2
    return out


def inverse_mass_matrix(params: ArmParams, q: ArrayLike) -> NDArray[np.float64]:
    """Return ``M(q)^-1`` with shape ``q.shape[:-1] + (2, 2)``."""
    return np.linalg.inv(mass_matrix(params, q))


def mass_matrix_dot(params: ArmParams, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
    """Return the time derivative of ``M(q(t))``."""
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    ds = -params.p3 * np.sin(q[..., 1]) * dq[..., 1]
    out = np.zeros(q.shape[:-1] + (2, 2))
    out[..., 0, 0] = 2 * ds
    out[..., 0, 1] = ds
    out[..., 1, 0] = ds
    return out


def coriolis_matrix(params: ArmParams, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
    """Return the centripetal-Coriolis matrix ``Vm(q, dq)`` of the paper."""
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    s2 = params.p3 * np.sin(q[..., 1])
    out = np.zeros(q.shape[:-1] + (2, 2))
    out[..., 0, 0] = -s2 * dq[..., 1]
    out[..., 0, 1] = -s2 * (dq[..., 0] + dq[..., 1])
    out[..., 1, 0] = s2 * dq[..., 0]
    return out


def friction(params: ArmParams, dq: ArrayLike) -> NDArray[np.float64]:
    """Return ``Fd dq + Fs tanh(dq)``."""
    dq = np.asarray(dq, dtype=np.float64)
    return np.asarray(params.fd) * dq + np.asarray(params.fs) * np.tanh(dq)


def kinetic_energy(params: ArmParams, q: ArrayLike, dq: ArrayLike) -> NDArray[np.float64]:
    """Return ``dq^T M(q) dq / 2`` (the arm's total energy: it has no gravity)."""
    dq = np.asarray(dq, dtype=np.float64)
    return 0.5 * np.einsum('...i,...ij,...j->...', dq, mass_matrix(params, q), dq)


def forward_dynamics(
    params: ArmParams, q: ArrayLike, dq: ArrayLike, u: ArrayLike, d: ArrayLike | None = None
) -> NDArray[np.float64]:
    """Return ``ddq`` for applied torque ``u`` (and disturbance ``d``), batched."""
    q = np.asarray(q, dtype=np.float64)
    dq = np.asarray(dq, dtype=np.float64)
    u = np.asarray(u, dtype=np.float64)
    dist = np.zeros_like(u) if d is None else np.asarray(d, dtype=np.float64)
    p = params.as_array()
    a1, a2 = accel(p, q[..., 1], dq[..., 0], dq[..., 1], u[..., 0] - dist[..., 0], u[..., 1] - dist[..., 1])
    return np.stack([a1, a2], axis=-1)


# --- component form (what the kernels call) ----------------------------------------


@jit
def accel(p: NDArray[np.float64], q2: float, dq1: float, dq2: float, u1: float, u2: float) -> tuple[float, float]:
    """Joint accelerations for net input torque ``(u1, u2)`` (disturbance already subtracted).

    ``p`` is :meth:`ArmParams.as_array`.  Works on floats or on equally shaped arrays.
    The 2x2 inverse is written out: it is exact and keeps the kernel allocation-free.
    """
    c2 = np.cos(q2)
    s2 = p[2] * np.sin(q2)
    m11 = p[0] + 2.0 * p[2] * c2
    m12 = p[1] + p[2] * c2
    m22 = p[1]
    # Vm(q, dq) dq
    h1 = -s2 * dq2 * dq1 - s2 * (dq1 + dq2) * dq2
    h2 = s2 * dq1 * dq1
    r1 = u1 - h1 - p[3] * dq1 - p[5] * np.tanh(dq1)
    r2 = u2 - h2 - p[4] * dq2 - p[6] * np.tanh(dq2)
    det = m11 * m22 - m12 * m12
    return (m22 * r1 - m12 * r2) / det, (m11 * r2 - m12 * r1) / det


def inverse_inertia_py(p1: float, p2: float, p3: float, q2: float) -> tuple[float, float, float]:
    """Return ``(Minv11, Minv12, Minv22)`` of the model ``(p1, p2, p3)`` at ``q2``.

    Plain Python; :func:`inverse_inertia` is the same function compiled, for the
    kernels.  Python callers use this one: a compiled function called from Python
    pays for loading its machine code once per process.
    """
    c2 = np.cos(q2)
    m11 = p1 + 2.0 * p3 * c2
    m12 = p2 + p3 * c2
    det = m11 * p2 - m12 * m12
    return p2 / det, -m12 / det, m11 / det


inverse_inertia = jit(inverse_inertia_py)
