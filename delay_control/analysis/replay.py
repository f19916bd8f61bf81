"""``delay-control replay``: the recorded inputs through a core controller, against the recorded commands.

Every recorded ``effort_command`` message is one control step of the node; the
replay computes it again from what the node had at that moment:

* the newest usable joint state logged at or before the command (log time;
  at equal log times the command follows, as in lockstep bags where all
  messages of a step carry its time);
* the reference: in lockstep runs (``trigger: joint_states``, or
  ``experiment.clock: lockstep``) the one stamped like that state, as the node
  pairs them; otherwise the newest logged at or before the command;
* the time handed to the core: the state's stamp less the first one's, in s
  (as the node does; the core only takes differences).

The node's rules for zero commands are followed: before any input it commands
zero; a recorded all-zero command where the controller would command torque
is a step the node could not compute (stale or missing input) and is counted,
and, as in the node, the controller restarts from rest at the next step; a
state stamp going backwards restarts it too.

With the recorded controller and gains the replay reproduces the recorded
commands to floating-point precision; another controller (``--controller``,
``--gains``) answers what it would have commanded on the same inputs (open
loop: the states stay the recorded ones).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from delay_control import params
from delay_control.core._jit import kernel
from delay_control.core.controllers import GAIN_NAMES, Controller, ControllerSpec, law_step
from delay_control.core.errors import ConfigError

from .configured import LABELS, configured, controller_spec, section
from .errors import AnalysisError, MissingConfigError
from .metrics import estimate_period_ns
from delay_control.figures import Trace, plot_traces
from .recording import Recording, config_rate_hz

NO_INPUT, COMPUTED, FAULT_ZERO = 0, 1, 2


@dataclass
class ReplayResult:
    """Recorded and replayed commands, ``(N, 2)`` in link order, and how they compare.

    Attributes:
        spec: The controller replayed.
        override: A controller or gains other than the recorded ones were asked for.
        lockstep: References were paired by stamp (lockstep rule).
        t_ns: Log times of the commands.
        recorded: Recorded commands.
        replayed: Replayed commands.
        status: Per command: 0 no input yet, 1 computed, 2 zero in the recording (node fault).
        resets: Controller restarts (after a fault, or a stamp going backwards).
        period_s: Nominal period the controller ran with.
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
    notes: list[str] = field(default_factory=list)

    @property
    def diff(self) -> np.ndarray:
        """Replayed minus recorded (NaN where the recording has no value)."""
        return self.replayed - self.recorded

    @property
    def max_abs_diff(self) -> float:
        """Largest ``|replayed - recorded|`` over commands and links (inf if a recorded value is missing)."""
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
        """Index of the first command differing by more than 1e-9 N m."""
        bad = np.flatnonzero(~(np.abs(self.diff) <= 1e-9).all(axis=1))
        return int(bad[0]) if bad.size else None


@kernel
def _replay_loop(g, s, hist, h, tb, stamps, q, dq, qr, dqr, have, rec_zero, out, status):  # type: ignore[no-untyped-def]
    """Step the controller once per recorded command (see module doc); returns the restarts."""
    resets = 0
    restart = False
    last = np.int64(-(2**62))
    for i in range(stamps.size):
        if not have[i]:
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            status[i] = 0
            restart = True
            continue
        if stamps[i] < last:
            restart = True
        if restart:
            s[:] = 0.0
            hist[:] = 0.0
            if last > -(2**62):
                resets += 1
            restart = False
        t = (stamps[i] - tb) * 1e-9
        u1, u2 = law_step(g, s, hist, h, t, q[i, 0], q[i, 1], dq[i, 0], dq[i, 1], qr[i, 0], qr[i, 1],
                          dqr[i, 0], dqr[i, 1])
        if rec_zero[i] and (u1 != 0.0 or u2 != 0.0):
            # The node commanded zero here without stepping (a stale or missing input).
            out[i, 0] = 0.0
            out[i, 1] = 0.0
            status[i] = 2
            restart = True
        else:
            out[i, 0] = u1
            out[i, 1] = u2
            status[i] = 1
        last = stamps[i]
    return resets


def _flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(_flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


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
    if any(isinstance(v, Mapping) and 'ros__parameters' in v for v in doc.values()):
        return params.load_params_file(path).get('predictor_controller', {})
    values = {}
    for name, value in _flatten(doc).items():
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
        values.update(load_gains(gains, values.get('controller', params.defaults('predictor_controller')['controller'])))
    return controller_spec(values, lockstep=conf.lockstep), conf.lockstep, controller is not None or gains is not None


def _inputs(rec: Recording, lockstep: bool) -> tuple[np.ndarray, np.ndarray]:
    """Index of the state and of the reference each command was computed from (-1: none yet)."""
    assert rec.command is not None and rec.reference is not None
    c = rec.command.log_time
    st, ref = rec.states, rec.reference
    ok_s = np.flatnonzero(np.isfinite(st.position).all(axis=1) & np.isfinite(st.velocity).all(axis=1))
    pos = np.searchsorted(st.log_time[ok_s], c, side='right') - 1
    s_idx = np.where(pos >= 0, ok_s[np.clip(pos, 0, None)], -1) if ok_s.size else np.full(c.size, -1)
    ok_r = np.flatnonzero(np.isfinite(ref.position).all(axis=1) & np.isfinite(ref.velocity).all(axis=1))
    if ok_r.size == 0:
        return s_idx, np.full(c.size, -1)
    if lockstep:
        # the reference stamped like the state (of equal stamps, the last received)
        stamps = ref.stamp[ok_r]
        order = np.argsort(stamps, kind='stable')
        sorted_st, sorted_idx = stamps[order], ok_r[order]
        want = st.stamp[np.clip(s_idx, 0, None)]
        hit = np.searchsorted(sorted_st, want, side='right') - 1
        found = (hit >= 0) & (sorted_st[np.clip(hit, 0, None)] == want) & (s_idx >= 0)
        return s_idx, np.where(found, sorted_idx[np.clip(hit, 0, None)], -1)
    pos = np.searchsorted(ref.log_time[ok_r], c, side='right') - 1
    return s_idx, np.where(pos >= 0, ok_r[np.clip(pos, 0, None)], -1)


def _period(rec: Recording) -> float:
    rate = config_rate_hz(rec.config)
    if rate:
        return 1.0 / rate
    period = estimate_period_ns(np.sort(rec.states.stamp))
    if not math.isfinite(period):
        raise AnalysisError(f'bag {rec.path}: cannot tell the loop rate (no config, too few states)')
    return period * 1e-9


def run_spec(rec: Recording, spec: ControllerSpec, lockstep: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray, int, float]:
    """Replay ``spec``: ``(recorded, replayed, status, resets, period)``."""
    if len(rec.joints) != 2:
        raise AnalysisError(f'the controllers are for two links; {len(rec.joints)} joints selected '
                            f'({", ".join(rec.joints)}): pick two with --joint-names')
    assert rec.command is not None and rec.reference is not None
    recorded = rec.command_columns(rec.command)
    s_idx, r_idx = _inputs(rec, lockstep)
    have = (s_idx >= 0) & (r_idx >= 0)
    si, ri = np.clip(s_idx, 0, None), np.clip(r_idx, 0, None)
    st, ref = rec.states, rec.reference
    period = _period(rec)
    ctrl = Controller(spec, period)
    stamps = np.ascontiguousarray(st.stamp[si])
    tb = int(stamps[have][0]) if have.any() else 0
    rec_zero = np.all(recorded == 0.0, axis=1)
    out = np.zeros((stamps.size, 2))
    status = np.zeros(stamps.size, dtype=np.int8)
    resets = _replay_loop(
        ctrl.gains[0], ctrl.state[0], ctrl.history[0], period, np.int64(tb), stamps,
        np.ascontiguousarray(st.position[si]), np.ascontiguousarray(st.velocity[si]),
        np.ascontiguousarray(ref.position[ri]), np.ascontiguousarray(ref.velocity[ri]), have, rec_zero, out, status,
    )  # fmt: skip
    return recorded, out, status, int(resets), period


def replay(rec: Recording, *, controller: str | None = None, gains: Path | None = None) -> ReplayResult:
    """Replay the recording (see module doc).

    Raises:
        MissingConfigError: No stored configuration and no override.
        ConfigError: Bad override.
        AnalysisError: Not two joints, unknown rate.
    """
    if rec.command is None or rec.reference is None:
        raise AnalysisError(f'bag {rec.path}: replay needs the effort_command and reference topics')
    spec, lockstep, override = _spec(rec, controller, gains)
    recorded, out, status, resets, period = run_spec(rec, spec, lockstep)
    return ReplayResult(spec, override, lockstep, rec.command.log_time, recorded, out, status, resets, period)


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
    recorded, out, _, _, _ = run_spec(rec, alt, res.lockstep)
    if np.all(np.abs(out - recorded) <= 1e-9):
        return (f'; with tau_hat = {other * 1e3:g} ms (loop_delay {"added" if res.lockstep else "left out"}) they match: '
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
    counts = {k: int((res.status == k).sum()) for k in (NO_INPUT, COMPUTED, FAULT_ZERO)}
    gains = ', '.join(f'{k} {list(v)}' for k, v in spec.gains.items())
    how = 'as recorded' if not res.override else 'override'
    pairing = ('lockstep: each state with the reference of its stamp' if res.lockstep
               else 'newest state and reference at each command')
    d = res.diff
    per_link = [float(np.nanmax(np.abs(d[:, j]))) if np.isfinite(d[:, j]).any() else math.nan for j in range(2)]
    lines = [
        f'replay: {LABELS.get(spec.kind, spec.kind)} ({spec.kind}, {how}), tau_hat {spec.assumed_delay * 1e3:g} ms, '
        f'gains {gains}, period {res.period_s * 1e3:g} ms',
        f'  {n} recorded commands: {counts[COMPUTED]} computed, {counts[NO_INPUT]} before any input (zero), '
        f'{counts[FAULT_ZERO]} zero in the recording (node fault), {res.resets} controller restarts; {pairing}',
        f'  max |replayed - recorded|: {res.max_abs_diff:.3g} N m (link1 {per_link[0]:.3g}, link2 {per_link[1]:.3g})',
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
