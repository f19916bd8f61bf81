"""``delay-control resim``: the bag's stored configuration re-simulated offline, beside the recording.

The core runs ``params.experiment(config)`` closed loop.  Recorded states are put on the
simulation's time grid by their stamp, counted from the first state's (lockstep bags start at
sim time 0); stamps off the grid by more than a quarter period, or beyond the simulated
duration, are left out.  Both are then given over the same samples: RMS and maximum error
per link, and the largest position difference (with its time).  The recorded error uses the
reference topic when the bag has one, else the configuration's trajectory (said so).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from delay_control import params
from delay_control.core.simulate import RunResult, simulate

from delay_control.core.laws import LABELS
from .errors import AnalysisError, MissingConfigError
from .metrics import RAD2DEG, tracking_error
from delay_control.figures import Trace, plot_traces
from .recording import Recording


@dataclass
class ResimResult:
    """Recorded and simulated run over the matched samples.

    Attributes:
        sim: The simulation's result (over its full duration).
        k: Simulation sample of each matched recorded state.
        t_s: Time of each matched sample, s.
        q_recorded: Recorded positions, rad, ``(M, 2)``.
        q_sim: Simulated positions at the same samples.
        err_recorded: Recorded tracking error, rad.
        err_sim: Simulated tracking error, rad.
        reference_source: ``reference topic`` or ``configured trajectory``.
        left_out: Recorded states not on the simulation's grid.
        links: Link labels.
        name: Bag name.
    """

    sim: RunResult
    k: np.ndarray
    t_s: np.ndarray
    q_recorded: np.ndarray
    q_sim: np.ndarray
    err_recorded: np.ndarray
    err_sim: np.ndarray
    reference_source: str
    left_out: int
    links: list[str]
    name: str

    @staticmethod
    def _stats(err: np.ndarray) -> tuple[list[float], list[float]]:
        rms, mx = [], []
        for j in range(err.shape[1]):
            e = err[:, j][np.isfinite(err[:, j])]
            rms.append(float(np.sqrt(np.mean(e * e)) * RAD2DEG) if e.size else math.nan)
            mx.append(float(np.max(np.abs(e)) * RAD2DEG) if e.size else math.nan)
        return rms, mx

    @property
    def recorded_stats(self) -> tuple[list[float], list[float]]:
        """(RMS, max |e|) per link of the recording, deg."""
        return self._stats(self.err_recorded)

    @property
    def sim_stats(self) -> tuple[list[float], list[float]]:
        """(RMS, max |e|) per link of the simulation over the matched samples, deg."""
        return self._stats(self.err_sim)

    @property
    def max_position_diff(self) -> tuple[list[float], list[float]]:
        """Largest |q_recorded - q_sim| per link, deg, and the time of it, s."""
        d = np.abs(self.q_recorded - self.q_sim)
        vals, when = [], []
        for j in range(d.shape[1]):
            col = np.where(np.isfinite(d[:, j]), d[:, j], -1.0)
            i = int(np.argmax(col)) if col.size else 0
            vals.append(float(col[i] * RAD2DEG) if col.size and col[i] >= 0 else math.nan)
            when.append(float(self.t_s[i]) if col.size else math.nan)
        return vals, when

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly summary."""
        (rr, rm), (sr, sm) = self.recorded_stats, self.sim_stats
        diff, when = self.max_position_diff
        return {'recorded': {'rms_deg': rr, 'max_deg': rm}, 'resim': {'rms_deg': sr, 'max_deg': sm},
                'resim_full_run': {'rms_deg': list(self.sim.rms_deg), 'max_deg': list(self.sim.max_deg),
                                   'ok': self.sim.ok, 'steps': self.sim.steps},
                'max_position_diff_deg': diff, 'at_s': when, 'samples': int(self.k.size), 'left_out': self.left_out,
                'reference_source': self.reference_source}


def resimulate(rec: Recording) -> ResimResult:
    """Re-simulate the bag's configuration and match it to the recorded states.

    Raises:
        MissingConfigError: The bag stores no configuration.
        ConfigError: The stored configuration is not one the simulator takes.
        AnalysisError: Not two joints; no recorded state on the simulation's grid.
    """
    if rec.config is None:
        raise MissingConfigError(f'bag {rec.path} stores no configuration: nothing to re-simulate')
    if len(rec.joints) != 2:
        raise AnalysisError(f'the simulator has two links; {len(rec.joints)} joints selected: '
                            'pick two with --joint-names')
    exp = params.experiment(rec.config)
    sim = simulate(exp, record=True)[0]
    tr = sim.trace
    assert tr is not None
    st = rec.states
    if not len(st):
        raise AnalysisError(f'bag {rec.path}: no joint states')
    period_ns = 1e9 / exp.rate_hz
    rel = (st.stamp - st.stamp.min()).astype(np.float64)
    k = np.rint(rel / period_ns).astype(np.int64)
    on_grid = (np.abs(rel - k * period_ns) <= 0.25 * period_ns) & (k < tr['t'].size)
    if not on_grid.any():
        raise AnalysisError(f'bag {rec.path}: no recorded state falls on the simulation grid of {exp.rate_hz:g} Hz')
    rows = np.flatnonzero(on_grid)
    k = k[rows]
    q_rec = st.position[rows]
    if rec.reference is not None:
        err = tracking_error(st.stamp[rows], q_rec, rec.reference.stamp, rec.reference.position)
        err_rec, source = err.error_rad, f'reference topic {rec.reference.topic}'
    else:
        ref = exp.trajectory.evaluate(k * exp.period)
        err_rec, source = ref.q - q_rec, 'configured trajectory (the bag has no reference topic)'
    err_sim = tr['q_ref'][k] - tr['q'][k]
    links = [f'link{j + 1} ({n})' for j, n in enumerate(rec.joints)]
    return ResimResult(sim, k, k * exp.period, q_rec, tr['q'][k], err_rec, err_sim, source,
                       int(st.stamp.size - rows.size), links, rec.name)


def format_result(res: ResimResult) -> str:
    """Recorded and re-simulated numbers side by side."""
    spec = res.sim.experiment.controller
    exp = res.sim.experiment
    (rr, rm), (sr, sm) = res.recorded_stats, res.sim_stats
    diff, when = res.max_position_diff
    limit = 'ABORTED at a torque limit' if res.sim.aborted else 'touched a torque limit'
    status = 'completed' if res.sim.ok else limit
    lines = [
        f'resim: {LABELS.get(spec.kind, spec.kind)}, delay {exp.delay * 1e3:g} ms, '
        f'tau_hat {spec.assumed_delay * 1e3:g} ms, '
        f'{exp.duration:g} s at {exp.rate_hz:g} Hz ({status})',
        f'  {res.k.size} recorded states matched to simulation samples ({res.left_out} left out); '
        f'recorded error from the {res.reference_source}',
        f'  {"":22s} {"recorded":>12s} {"resim":>12s}',
    ]
    for j, link in enumerate(res.links):
        lines.append(f'  RMS error {link:12s} {rr[j]:12.6f} {sr[j]:12.6f}  deg')
    for j, link in enumerate(res.links):
        lines.append(f'  max |e|   {link:12s} {rm[j]:12.6f} {sm[j]:12.6f}  deg')
    for j, link in enumerate(res.links):
        lines.append(f'  max |q_recorded - q_resim| {link}: {diff[j]:.6g} deg at t = {when[j]:.3f} s')
    if res.k.size and res.k.max() + 1 < res.sim.trace['t'].size:  # type: ignore[index]
        lines.append(f'  (the simulation ran {exp.duration:g} s; the recording covers {res.t_s.max():.3f} s: '
                     f'the full-run resim RMS is {res.sim.rms_deg[0]:.6f}, {res.sim.rms_deg[1]:.6f} deg)')
    return '\n'.join(lines)


def plot(res: ResimResult, path: Path) -> Path:
    """Tracking error per link, recorded and re-simulated."""
    return plot_traces([Trace('recorded', res.t_s, res.err_recorded * RAD2DEG),
                        Trace('resim', res.t_s, res.err_sim * RAD2DEG)], path, ylabel='error (deg)', links=res.links,
                       title=f'{res.name}: recorded and re-simulated')
