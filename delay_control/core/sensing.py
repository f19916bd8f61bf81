"""What the controller sees of the arm, and what the motors add: a testbed sensing model, off by default.

With it on (:class:`Sensing`), positions are quantised to resolver counts, velocity is their backward
difference (optionally low-passed), and the torque gains ripple and seeded noise; with it off nothing here runs
and results are bit for bit the ideal plant's.  :func:`measure` and :func:`actuate` are in the numba subset,
shared by the offline loop (and ``_kernels.c``) and the ``plant_sim`` node.  The model: ``doc/model.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

import numpy as np

from delay_control.core.backend import jit
from delay_control.core.errors import ConfigError

if TYPE_CHECKING:
    from numpy.typing import NDArray

#: The paper's resolvers: pulses per revolution.
PAPER_COUNTS_PER_REV = 614400.0

# Parameter row (Sensing.as_array): on, lsb (rad; 0: exact), filter coefficient a, noise on,
# ripple amplitude per link (N m), ripple cycles per radian per link.
N_ON, N_LSB, N_FILT, N_NOISE, N_RA1, N_RA2, N_RN1, N_RN2 = range(8)
NN = 8
# State row: last measured position per link, velocity estimate per link, started.
N_Q1, N_Q2, N_V1, N_V2, N_STARTED = range(5)
NNS = 5


@dataclass(frozen=True)
class Sensing:
    """The sensing and actuation model (see the module doc).

    Attributes:
        enabled: Off: the controller sees the exact state and the arm gets the exact torque.
        counts_per_rev: Position counts per revolution (0: positions exact).
        velocity_filter: Time constant of the first-order filter on the backward difference, s (0: none).
        torque_noise: Standard deviation of white torque noise per link, N m.
        ripple_amplitude: Torque ripple amplitude per link, N m.
        ripple_cycles: Ripple cycles per revolution of the joint, per link.
        seed: Seed of the noise.

    """

    enabled: bool = False
    counts_per_rev: float = PAPER_COUNTS_PER_REV
    velocity_filter: float = 0.0
    torque_noise: tuple[float, float] = (0.0, 0.0)
    ripple_amplitude: tuple[float, float] = (0.0, 0.0)
    ripple_cycles: tuple[float, float] = (0.0, 0.0)
    seed: int = 0

    def __post_init__(self) -> None:
        """Check the values; pairs become tuples of floats."""
        for name in ('counts_per_rev', 'velocity_filter'):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and v >= 0):
                raise ConfigError(f'sensing.{name} must be a non-negative number, got {v!r}')
        for name in ('torque_noise', 'ripple_amplitude', 'ripple_cycles'):
            vals = tuple(float(v) for v in getattr(self, name))
            if len(vals) != 2 or not all(math.isfinite(v) for v in vals) or (name == 'torque_noise' and min(vals) < 0):
                raise ConfigError(f'sensing.{name} must be 2 finite numbers (noise: >= 0), got {vals!r}')
            object.__setattr__(self, name, vals)
        if not isinstance(self.seed, int) or self.seed < 0:
            raise ConfigError(f'sensing.seed must be a non-negative integer, got {self.seed!r}')

    @property
    def noisy(self) -> bool:
        """Whether torque noise is drawn."""
        return self.enabled and any(v > 0 for v in self.torque_noise)

    def as_array(self, h: float) -> NDArray[np.float64]:
        """The parameter row the kernels read, for the period ``h``."""
        out = np.zeros(NN)
        if not self.enabled:
            return out
        out[N_ON] = 1.0
        out[N_LSB] = 2.0 * math.pi / self.counts_per_rev if self.counts_per_rev > 0 else 0.0
        out[N_FILT] = math.exp(-h / self.velocity_filter) if self.velocity_filter > 0 else 0.0
        out[N_NOISE] = 1.0 if self.noisy else 0.0
        out[N_RA1], out[N_RA2] = self.ripple_amplitude
        out[N_RN1], out[N_RN2] = self.ripple_cycles
        return out

    def noise(self, steps: int) -> NDArray[np.float64]:
        """The torque noise of ``steps`` periods, ``(steps, 2)`` N m (zeros when there is none)."""
        if not self.noisy:
            return np.zeros((steps, 2))
        draw = np.random.default_rng(self.seed).standard_normal((steps, 2))
        return np.ascontiguousarray(draw * np.asarray(self.torque_noise))

    def to_row(self) -> dict[str, Any] | bool:
        """For result rows: ``False`` when off, else the values that ran."""
        if not self.enabled:
            return False
        return {'counts_per_rev': self.counts_per_rev, 'velocity_filter': self.velocity_filter,
                'torque_noise': list(self.torque_noise), 'ripple_amplitude': list(self.ripple_amplitude),
                'ripple_cycles': list(self.ripple_cycles), 'seed': self.seed}


def from_params(values: Mapping[str, Any]) -> Sensing:
    """The model ``plant_sim``'s ``sensing.*`` parameters describe (missing ones: the defaults)."""
    d = Sensing()
    v = {f.name: values.get(f'sensing.{f.name}', getattr(d, f.name)) for f in fields(Sensing)}
    v['torque_noise'], v['ripple_amplitude'], v['ripple_cycles'] = (
        tuple(v[k]) for k in ('torque_noise', 'ripple_amplitude', 'ripple_cycles'))
    return Sensing(**v)


@jit
def quantise(q: float, lsb: float) -> float:
    """``q`` rounded to the nearest multiple of ``lsb`` (``lsb = 0``: ``q``)."""
    if lsb > 0.0:
        return np.floor(q / lsb + 0.5) * lsb
    return q


@jit
def lowpass(y: float, x: float, a: float) -> float:
    """One step of ``y' = (x - y) / T`` with ``x`` held, ``a = exp(-h / T)`` (``a = 0``: ``x``)."""
    return a * y + (1.0 - a) * x


@jit
def measure(sp: NDArray[np.float64], ss: NDArray[np.float64], h: float, q1: float, q2: float, dq1: float, dq2: float,
            ) -> tuple[float, float, float, float]:
    """The measured ``(q1, q2, dq1, dq2)`` at this sample; advances the state row ``ss``."""
    m1 = quantise(q1, sp[N_LSB])
    m2 = quantise(q2, sp[N_LSB])
    if ss[N_STARTED] == 0.0:
        ss[N_V1] = dq1
        ss[N_V2] = dq2
        ss[N_STARTED] = 1.0
    else:
        ss[N_V1] = lowpass(ss[N_V1], (m1 - ss[N_Q1]) / h, sp[N_FILT])
        ss[N_V2] = lowpass(ss[N_V2], (m2 - ss[N_Q2]) / h, sp[N_FILT])
    ss[N_Q1] = m1
    ss[N_Q2] = m2
    return m1, m2, ss[N_V1], ss[N_V2]


@jit
def sensed(sp: NDArray[np.float64], ss: NDArray[np.float64], h: float, x: NDArray[np.float64],
           ) -> tuple[float, float, float, float]:
    """What the controller sees of ``x`` at this sample: :func:`measure` when the sensing model is on, else ``x``."""
    if sp[N_ON] > 0.0:
        return measure(sp, ss, h, x[0], x[1], x[2], x[3])
    return x[0], x[1], x[2], x[3]


@jit
def actuate(sp: NDArray[np.float64], q1: float, q2: float, u1: float, u2: float, n1: float, n2: float,
            ) -> tuple[float, float]:
    """The torque reaching the arm over a period: ``u`` plus ripple at ``q`` plus noise ``n``."""
    if sp[N_RA1] != 0.0:
        u1 += sp[N_RA1] * np.sin(sp[N_RN1] * q1)
    if sp[N_RA2] != 0.0:
        u2 += sp[N_RA2] * np.sin(sp[N_RN2] * q2)
    return u1 + n1, u2 + n2


@jit
def to_arm(plim: NDArray[np.float64], sp: NDArray[np.float64], noise: NDArray[np.float64], k: int,
           x: NDArray[np.float64], a1: float, a2: float, c1: float, c2: float) -> tuple[float, float, float, float]:
    """Step ``k``'s two commands in effect (earlier ``a``, later ``c``) as the arm gets them.

    The actuator saturates whatever it is sent, then the sensing model's actuator (:func:`actuate`)
    when it is on: one rule for every offline loop (``_kernels.c``'s ``to_arm`` is its C twin).
    """
    a1 = min(max(a1, -plim[0]), plim[0])
    a2 = min(max(a2, -plim[1]), plim[1])
    c1 = min(max(c1, -plim[0]), plim[0])
    c2 = min(max(c2, -plim[1]), plim[1])
    if sp[N_ON] > 0.0:
        n1, n2 = 0.0, 0.0
        if sp[N_NOISE] > 0.0:
            n1, n2 = noise[k, 0], noise[k, 1]
        a1, a2 = actuate(sp, x[0], x[1], a1, a2, n1, n2)
        c1, c2 = actuate(sp, x[0], x[1], c1, c2, n1, n2)
    return a1, a2, c1, c2


class PlantSensing:
    """The model for a node that steps the arm one period at a time (``plant_sim``)."""

    def __init__(self, sensing: Sensing, period: float, steps: int = 1 << 16) -> None:
        self.sensing = sensing
        self.period = period
        self.sp = sensing.as_array(period)
        self.ss = np.zeros(NNS)
        self._steps = steps
        self._noise = sensing.noise(steps) if sensing.noisy else None

    def measure(self, x: NDArray[np.float64]) -> tuple[float, float, float, float]:
        """The state the controller sees at this sample (the exact one when the model is off)."""
        if not self.sensing.enabled:
            return float(x[0]), float(x[1]), float(x[2]), float(x[3])
        m = measure(self.sp, self.ss, self.period, x[0], x[1], x[2], x[3])
        return float(m[0]), float(m[1]), float(m[2]), float(m[3])

    def torque(self, k: int, x: NDArray[np.float64], u1: float, u2: float) -> tuple[float, float]:
        """The torque reaching the arm over period ``k`` for the held ``u`` (``u`` when the model is off)."""
        if not self.sensing.enabled:
            return u1, u2
        n1 = n2 = 0.0
        if self._noise is not None:
            n1, n2 = self._noise_at(k)
        a = actuate(self.sp, x[0], x[1], u1, u2, n1, n2)
        return float(a[0]), float(a[1])

    def _noise_at(self, k: int) -> tuple[float, float]:
        # the offline loop draws all periods as one (steps, 2) array from one generator;
        # numpy's generator gives the same sequence in blocks, so draw it block by block
        while k >= self._steps:
            more = self.sensing.noise(2 * self._steps)
            self._noise, self._steps = more, 2 * self._steps
        assert self._noise is not None
        return float(self._noise[k, 0]), float(self._noise[k, 1])
