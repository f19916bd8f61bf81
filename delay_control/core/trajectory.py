"""Desired trajectories with exact derivatives (Assumption 2 needs the third).

The default :class:`SineProfile` is the paper's ``q_d = 20 sin(1.5 t) (1 - exp(-0.01 t^3))`` deg on both
joints; the general profile and its parameters: ``doc/model.md``.  Radians and seconds throughout.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, NamedTuple

import numpy as np

from delay_control.core.errors import ConfigError, InputError

if TYPE_CHECKING:
    from numpy.typing import ArrayLike, NDArray

DEG = math.pi / 180.0


class Reference(NamedTuple):
    """Desired position and its derivatives, each shaped ``t.shape + (2,)``, SI units."""

    q: NDArray[np.float64]
    dq: NDArray[np.float64]
    ddq: NDArray[np.float64]
    dddq: NDArray[np.float64]


def _pair(name: str, value: object) -> tuple[float, float]:
    if isinstance(value, (tuple, list)) and len(value) == 2 and all(type(v) in (float, int) for v in value):
        a, b = float(value[0]), float(value[1])  # the common case, without numpy
        if not (math.isfinite(a) and math.isfinite(b)):
            raise ConfigError(f'trajectory {name} must be finite, got {value!r}')
        return a, b
    vals = np.broadcast_to(np.asarray(value, dtype=np.float64), (2,))
    if not np.all(np.isfinite(vals)):
        raise ConfigError(f'trajectory {name} must be finite, got {value!r}')
    return float(vals[0]), float(vals[1])


@dataclass(frozen=True)
class SineProfile:
    """A ramped sine per joint; the defaults are the paper's trajectory.

    Attributes:
        amplitude: rad, per joint.
        omega: Angular frequency, rad/s, per joint.
        ramp: Smooth-start coefficient ``c`` in ``1 - exp(-c t^3)``, 1/s^3 (0: none).
        offset: rad, per joint.
        phase: rad, per joint.

    """

    amplitude: tuple[float, float] = (20.0 * DEG, 20.0 * DEG)
    omega: tuple[float, float] = (1.5, 1.5)
    ramp: tuple[float, float] = (0.01, 0.01)
    offset: tuple[float, float] = (0.0, 0.0)
    phase: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        """Normalise every field to a pair of floats and check it."""
        for name in ('amplitude', 'omega', 'ramp', 'offset', 'phase'):
            object.__setattr__(self, name, _pair(name, getattr(self, name)))
        if any(c < 0 for c in self.ramp):
            raise ConfigError(f'trajectory ramp must be >= 0, got {self.ramp!r}')

    @classmethod
    def paper(cls) -> SineProfile:
        """The paper's ``20 sin(1.5 t)(1 - exp(-0.01 t^3))`` degrees on both links."""
        return cls()

    def to_dict(self) -> dict[str, list[float]]:
        """Return a JSON-friendly dict."""
        return {k: list(getattr(self, k)) for k in ('amplitude', 'omega', 'ramp', 'offset', 'phase')}

    def evaluate(self, t: ArrayLike) -> Reference:
        """Return position, velocity, acceleration and jerk at times ``t`` (s)."""
        t = np.asarray(t, dtype=np.float64)[..., None]
        if not np.all(np.isfinite(t)):
            raise InputError('trajectory time must be finite')
        amp = np.asarray(self.amplitude)
        w = np.asarray(self.omega)
        c = np.asarray(self.ramp)
        arg = w * t + np.asarray(self.phase)
        s0, c0 = np.sin(arg), np.cos(arg)
        s1, s2, s3 = w * c0, -(w**2) * s0, -(w**3) * c0
        # ramp c = 0 means no smooth start: the factor (1 - e) is 1, so e = 0
        e = np.where(c > 0, np.exp(-c * t**3), 0.0)
        g0 = 1.0 - e
        g1 = 3.0 * c * t**2 * e
        g2 = (6.0 * c * t - 9.0 * c**2 * t**4) * e
        g3 = (6.0 * c - 54.0 * c**2 * t**3 + 27.0 * c**3 * t**6) * e
        return Reference(
            q=np.asarray(self.offset) + amp * s0 * g0,
            dq=amp * (s1 * g0 + s0 * g1),
            ddq=amp * (s2 * g0 + 2.0 * s1 * g1 + s0 * g2),
            dddq=amp * (s3 * g0 + 3.0 * s2 * g1 + 3.0 * s1 * g2 + s0 * g3),
        )
