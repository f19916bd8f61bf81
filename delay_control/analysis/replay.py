"""``delay-control replay``: the recorded inputs through a core controller, against the recorded commands.

Every recorded ``effort_command`` is one control step of the node; the replay computes it
again from what the node had then, by the node's rules (held periods, zeros sent without a
step, the restart after them, a rebuild when a stamp goes back), with the core's replay loop
(:mod:`delay_control.core.replay`).  Which inputs each command came from is
:mod:`.replay_plan`'s.  With the recorded controller and gains it reproduces the recorded
commands to floating-point precision; another (``--controller``, ``--gains``) answers what
it would have commanded on the same inputs (open loop: the states stay the recorded ones).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from delay_control import param_files, params
from delay_control.core.controllers import Controller, ControllerSpec
from delay_control.core.delay_line import SNAP
from delay_control.core.errors import ConfigError
from delay_control.core.laws import GAIN_NAMES, LABELS
from delay_control.core.replay import COMPUTED, FAULT_ZERO, NO_INPUT, NOT_REPRODUCED, replay_loop

from .configured import configured, controller_spec, section
from .errors import AnalysisError, MissingConfigError
from .metrics import estimate_period_ns
from delay_control.figures import Trace, plot_traces
from .recording import Recording, config_rate_hz
from .replay_plan import Plan, plan_inputs, step_records

__all__ = ['COMPUTED', 'FAULT_ZERO', 'NO_INPUT', 'NOT_REPRODUCED', 'ReplayResult', 'format_result', 'hint',
           'load_gains', 'plot', 'replay', 'step_records']

@dataclass
class ReplayResult:
    """Recorded and replayed commands, ``(N, 2)`` in link order, and how they compare.

    Attributes:
        spec: The controller replayed.
        override: A controller or gains other than the recorded ones were asked for.
        lockstep: References were paired by stamp (lockstep rule).
        t_ns: Log times of the commands.
        recorded: Recorded commands.
        replayed: Replayed commands (NaN where not reproduced).
        status: Per command: :data:`NO_INPUT`, :data:`COMPUTED`, :data:`FAULT_ZERO`, :data:`NOT_REPRODUCED`.
        resets: Controller rebuilds (a stamp going backwards).
        period_s: Nominal period the controller ran with.
        source: How commands were paired with their inputs.
        held: Periods held (late ticks) before the commands, in all.
        unreproduced: Reason -> number of commands left out for it.
        notes: Other remarks.
    """

    spec: ControllerSpec
    override: bool
    lockstep: bool
    t_ns: np.ndarray
    recorded: np.ndarray
    replayed: np.ndarray
    status: np.ndarray
    resets: int
    period_s: float
    source: str = ''
    held: int = 0
    unreproduced: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

    @property
    def diff(self) -> np.ndarray:
        """Replayed minus recorded over the reproduced commands (NaN where the recording has no value)."""
        d = self.replayed - self.recorded
        return d[self.status != NOT_REPRODUCED]

    @property
    def compared(self) -> int:
        """Commands recomputed and compared."""
        return int((self.status != NOT_REPRODUCED).sum())

    @property
    def max_abs_diff(self) -> float:
        """Largest ``|replayed - recorded|`` over compared commands and links (inf if a recorded value is missing)."""
        d = np.abs(self.diff)
        if d.size == 0:
            return 0.0
        return float(np.max(np.where(np.isnan(d), np.inf, d)))

    @property
    def rms_diff(self) -> list[float]:
        """RMS of ``replayed - recorded`` per link, N m (finite entries)."""
        out = []
        for j in range(self.diff.shape[1]):
            d = self.diff[:, j]
            d = d[np.isfinite(d)]
            out.append(float(np.sqrt(np.mean(d * d))) if d.size else math.nan)
        return out

    @property
    def first_mismatch(self) -> int | None:
        """Index (among all commands) of the first compared one differing by more than 1e-9 N m."""
        bad = (self.status != NOT_REPRODUCED) & ~(np.abs(self.replayed - self.recorded) <= 1e-9).all(axis=1)
        idx = np.flatnonzero(bad)
        return int(idx[0]) if idx.size else None


def load_gains(path: Path, kind: str) -> dict[str, Any]:
    """Read gains: a ROS parameter file (its ``predictor_controller`` values) or a YAML mapping.

    A mapping may name gains plainly (``kb: [60, 6]``, for the controller
    ``kind``), dotted (``pd.kb: ...``) or nested (``pd: {kb: ...}``).

    Raises:
        ConfigError: Unreadable file, unknown gain, bad value.
    """
    try:
        doc = yaml.safe_load(Path(path).read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'cannot read gains file {path}: {err}') from err
    if not isinstance(doc, Mapping):
        raise ConfigError(f'gains file {path}: expected a mapping of gain names to values')
    if param_files.is_params_file(doc):
        return params.load_params_file(path).get('predictor_controller', {})
    values = {}
    for name, value in param_files.flatten(doc).items():
        values[name if '.' in name or name in params.defaults('predictor_controller') else f'{kind}.{name}'] = value
    errors = params.check('predictor_controller', values)
    if errors:
        raise ConfigError(f'gains file {path}: ' + '; '.join(errors) + f' ({kind} takes {", ".join(GAIN_NAMES[kind])})')
    return values


def _spec(rec: Recording, controller: str | None, gains: Path | None) -> tuple[ControllerSpec, bool, bool]:
    conf = configured(rec.config)
    if rec.config is None and controller is None and gains is None:
        raise MissingConfigError(f'bag {rec.path} stores no configuration: give --controller (and --gains) to replay')
    values = section(rec.config, 'predictor_controller')
    if controller is not None:
        values['controller'] = controller
    if gains is not None:
        kind = values.get('controller', params.defaults('predictor_controller')['controller'])
        values.update(load_gains(gains, kind))
    return controller_spec(values, lockstep=conf.lockstep), conf.lockstep, controller is not None or gains is not None


def _period(rec: Recording) -> float:
    rate = config_rate_hz(rec.config)
    if rate:
        return 1.0 / rate
    period = estimate_period_ns(np.sort(rec.states.stamp))
    if not math.isfinite(period):
        raise AnalysisError(f'bag {rec.path}: cannot tell the loop rate (no config, too few states)')
    return period * 1e-9


def windows(tau_hat_ns: np.ndarray, period: float) -> tuple[np.ndarray, np.ndarray]:
    """The predictor window ``(d, f)`` of each recorded ``tau_hat`` (ns; -1: as built), split as the node split it.

    The arithmetic of :func:`~delay_control.core.delay_line.split_delay`, elementwise (the same IEEE operations).
    """
    tau = np.asarray(tau_hat_ns, dtype=np.int64)
    samples = (tau * 1e-9) / period
    d = np.floor(samples)
    f = samples - d
    up = f > 1.0 - SNAP
    d, f = np.where(up, d + 1, d), np.where(up | (f < SNAP), 0.0, f)
    on = tau >= 0
    return np.where(on, d, -1).astype(np.int64), np.where(on, f, 0.0)


def run_spec(
    rec: Recording, spec: ControllerSpec, plan: Plan,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Replay ``spec`` by ``plan``: ``(recorded, replayed, status, resets, period)``."""
    if len(rec.joints) != 2:
        raise AnalysisError(f'the controllers are for two links; {len(rec.joints)} joints selected '
                            f'({", ".join(rec.joints)}): pick two with --joint-names')
    assert rec.command is not None and rec.reference is not None
    recorded = rec.command_columns(rec.command)
    si, ri = np.clip(plan.s_idx, 0, None), np.clip(plan.r_idx, 0, None)
    st, ref = rec.states, rec.reference
    period = _period(rec)
    tau_max = float(plan.tau_hat_ns.max()) * 1e-9 if plan.tau_hat_ns.size and plan.tau_hat_ns.max() > 0 else 0.0
    ctrl = Controller(spec, period, max_assumed_delay=tau_max)
    n = recorded.shape[0]
    out = np.zeros((n, 2))
    status = np.zeros(n, dtype=np.int8)
    if n and (len(st) == 0 or len(ref) == 0):
        si = ri = np.zeros(n, dtype=np.int64)
        st_pos = st_vel = r_pos = r_vel = np.zeros((n, 2))
        stamps = np.zeros(n, dtype=np.int64)
    else:
        stamps = np.ascontiguousarray(st.stamp[si])
        st_pos, st_vel = np.ascontiguousarray(st.position[si]), np.ascontiguousarray(st.velocity[si])
        r_pos, r_vel = np.ascontiguousarray(ref.position[ri]), np.ascontiguousarray(ref.velocity[ri])
    dhat, fhat = windows(plan.tau_hat_ns, period)
    resets = replay_loop(
        ctrl.gains[0], ctrl.state[0], ctrl.history[0], np.zeros_like(ctrl.state[0]), np.zeros_like(ctrl.history[0]),
        period, stamps, st_pos, st_vel, r_pos, r_vel, np.ascontiguousarray(plan.plan),
        np.ascontiguousarray(plan.held), dhat, fhat, out, status,
    )  # fmt: skip
    return recorded, out, status, int(resets), period


def replay(rec: Recording, *, controller: str | None = None, gains: Path | None = None,
           use_records: bool = True) -> ReplayResult:
    """Replay the recording (pairing: :func:`.replay_plan.plan_inputs`); ``use_records=False`` ignores step records.

    Raises:
        MissingConfigError: No stored configuration and no override.
        ConfigError: Bad override.
        AnalysisError: Not two joints, unknown rate, malformed step records.
    """
    if rec.command is None or rec.reference is None:
        raise AnalysisError(f'bag {rec.path}: replay needs the effort_command and reference topics')
    spec, lockstep, override = _spec(rec, controller, gains)
    plan = plan_inputs(rec, lockstep, use_records)
    recorded, out, status, resets, period = run_spec(rec, spec, plan)
    return ReplayResult(spec, override, lockstep, rec.command.log_time, recorded, out, status, resets, period,
                        source=plan.source, held=int(plan.held.sum()), unreproduced=plan.unreproduced,
                        notes=plan.notes)


def hint(res: ReplayResult, rec: Recording) -> str:
    """A clue for a mismatch: whether the other reading of ``loop_delay`` reproduces the recording."""
    loop = float(section(rec.config, 'predictor_controller').get('loop_delay', 0.0) or 0.0)
    if res.override or loop == 0.0:
        return ''
    other = res.spec.assumed_delay + (loop if res.lockstep else -loop)
    try:
        alt = ControllerSpec(**{**_spec_fields(res.spec), 'assumed_delay': other})
    except ConfigError:
        return ''
    recorded, out, status, _, _ = run_spec(rec, alt, plan_inputs(rec, res.lockstep))
    if np.all(np.abs(out - recorded)[status != NOT_REPRODUCED] <= 1e-9):
        how = 'added' if res.lockstep else 'left out'
        return (f'; with tau_hat = {other * 1e3:g} ms (loop_delay {how}) they match: '
                'the run did not follow the lockstep/wall rule for loop_delay')
    return ''


def _spec_fields(spec: ControllerSpec) -> dict[str, Any]:
    return {'kind': spec.kind, 'gains': dict(spec.gains), 'assumed_delay': spec.assumed_delay,
            'b_matrix': spec.b_matrix, 'b_scale_percent': spec.b_scale_percent, 'inertia_model': spec.inertia_model,
            'torque_limit': spec.torque_limit, 'torque_policy': spec.torque_policy}


def format_result(res: ReplayResult) -> str:
    """The comparison in words."""
    spec = res.spec
    n = res.t_ns.size
    counts = {k: int((res.status == k).sum()) for k in (NO_INPUT, COMPUTED, FAULT_ZERO, NOT_REPRODUCED)}
    gains = ', '.join(f'{k} {list(v)}' for k, v in spec.gains.items())
    how = 'as recorded' if not res.override else 'override'
    d = res.diff
    per_link = [float(np.nanmax(np.abs(d[:, j]))) if np.isfinite(d[:, j]).any() else math.nan for j in range(2)]
    restarts = int(((res.status[1:] == COMPUTED) & (res.status[:-1] == FAULT_ZERO)).sum())
    lines = [
        f'replay: {LABELS.get(spec.kind, spec.kind)} ({spec.kind}, {how}), tau_hat {spec.assumed_delay * 1e3:g} ms, '
        f'gains {gains}, period {res.period_s * 1e3:g} ms',
        f'  inputs: {res.source}',
        f'  {n} recorded commands: {counts[COMPUTED]} computed, {counts[NO_INPUT]} zero before the first step, '
        f'{counts[FAULT_ZERO]} zero without a step (stale or missing input), {counts[NOT_REPRODUCED]} not reproduced; '
        f'{res.held} held periods (late ticks), {restarts} restarts after a zero, {res.resets} rebuilds '
        '(stamp went back)',
    ]
    for reason, k in res.unreproduced.items():
        lines.append(f'  not reproduced: {k} command(s): {reason}')
    lines += [f'  note: {note}' for note in res.notes]
    lines += [
        f'  max |replayed - recorded|: {res.max_abs_diff:.3g} N m (link1 {per_link[0]:.3g}, link2 {per_link[1]:.3g}) '
        f'over the {res.compared} compared',
        f'  RMS difference: link1 {res.rms_diff[0]:.6g} N m, link2 {res.rms_diff[1]:.6g} N m',
    ]
    if res.override:
        rms_rec = [float(np.sqrt(np.nanmean(res.recorded[:, j] ** 2))) for j in range(2)]
        lines.append(f'  (RMS of the recorded commands: link1 {rms_rec[0]:.6g} N m, link2 {rms_rec[1]:.6g} N m)')
    return '\n'.join(lines)


def plot(res: ReplayResult, rec: Recording, path: Path) -> Path:
    """Recorded and replayed commands per link over time."""
    t0 = int(rec.states.stamp.min()) if len(rec.states) else 0
    t = (res.t_ns - t0) * 1e-9
    name = LABELS.get(res.spec.kind, res.spec.kind)
    return plot_traces([Trace('recorded', t, res.recorded), Trace(f'replayed {name}', t, res.replayed)], path,
                       ylabel='torque (N m)', links=[f'link{j + 1} ({n})' for j, n in enumerate(rec.joints)],
                       title=f'{rec.name}: commands, recorded and replayed')
