"""``delay-control report``: what a recorded run shows, per bag and side by side.

Per bag (:func:`analyse`): the controller and delays of the stored configuration; the delay
*measured* from the recording (the relay's, ``effort_command`` to ``effort_controller/commands``,
and the total input delay, ``effort_command`` to the effort the plant reports); RMS and maximum
tracking error per link in degrees (:mod:`.metrics`); peak torques; loop timing; dropped messages;
and, for a bag cut short, how much of it was read back.  Several bags make a table shaped like the
paper's Table 1 (:mod:`.report_formats`) and overlaid figures of error and torque per link.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from delay_control import sources, step_log
from delay_control.core.delay_estimator import DelayEstimator, EstimatorConfig
from delay_control.core.errors import ConfigError
from delay_control.params import estimator_config
from delay_control.core.laws import LABELS
from delay_control.figures import Trace, plot_traces

from . import metrics
from .configured import configured, section
from .errors import AnalysisError
from .recording import Recording
from .report_formats import FORMATS

EFFORT_TIMINGS = ('end', 'start')


@dataclass(frozen=True)
class ReportOptions:
    """Choices of :func:`analyse`.

    Attributes:
        effort_timing: ``end``: a JointState's effort is the torque applied over the
            period that ended at its stamp (this project's plant); ``start``: over
            the period that starts there.
        max_delay_s: Largest delay searched, s.
    """

    effort_timing: str = 'end'
    max_delay_s: float = 1.0


@dataclass
class BagReport:
    """The numbers of one bag (``data``, JSON-friendly) and its figure traces."""

    data: dict[str, Any]
    error: Trace
    torque: Trace
    links: list[str] = field(default_factory=list)


def _nanpeak(a: np.ndarray) -> list[float | None]:
    out: list[float | None] = []
    for j in range(a.shape[1]):
        col = np.abs(a[:, j])
        col = col[np.isfinite(col)]
        out.append(float(col.max()) if col.size else None)
    return out


def _recovery(rec: Recording) -> dict[str, Any]:
    bag = rec.bag
    reports = [r.as_dict() for r in bag.reports]
    valid = sum(r['bytes_valid'] for r in reports)
    size = sum(r['file_size'] for r in reports)
    return {
        'truncated': bag.truncated,
        'bytes_valid': valid,
        'file_size': size,
        'fraction_valid': valid / size if size else 0.0,
        'messages': bag.message_count,
        'last_log_time_ns': max((r['last_log_time_ns'] or 0 for r in reports), default=0),
        'reasons': [r['reason'] for r in reports if r['truncated']],
        'has_metadata_yaml': bag.metadata_yaml is not None,
        'recovered_record': bag.recovery,
    }


def _period_ns(rec: Recording) -> tuple[float, str]:
    rate = configured(rec.config).rate_hz if rec.config else None
    if rate:
        return 1e9 / rate, f'{rate:g} Hz (configured)'
    period = metrics.estimate_period_ns(np.sort(rec.states.stamp))
    if not math.isfinite(period):
        raise AnalysisError(f'bag {rec.path}: cannot tell the loop rate (no config, fewer than 2 state stamps)')
    return period, f'{1e9 / period:.6g} Hz (median joint_states interval)'


def _state_clock(rec: Recording) -> Callable[[np.ndarray], np.ndarray]:
    """What moves log times onto the states' stamps: less the recorder's lag at that moment, as the states show it.

    The commands carry no stamp, so the measured delays time them by their log time.  A recorder
    that fell behind and caught up (seen: 0.45 s late for 4 s of a 20 s run on a loaded machine)
    logs everything late by the same backlog, in the order it arrived; so a message is moved by
    the lag (log time minus stamp, less its median) of the state logged last before it.  A steady
    recorder moves nothing but jitter; drifting clocks are followed too.
    """
    st = rec.states
    if st is None or len(st.stamp) < 2:
        return lambda log_time: log_time
    order = np.argsort(st.log_time, kind='stable')
    logged = st.log_time[order]
    lag = logged - st.stamp[order]
    excess = np.rint(lag - np.median(lag)).astype(np.int64)

    def move(log_time: np.ndarray) -> np.ndarray:
        i = np.clip(np.searchsorted(logged, log_time, side='right') - 1, 0, logged.size - 1)
        return log_time - excess[i]

    return move


def _effort(rec: Recording) -> np.ndarray:
    st = rec.states
    return st.extra if st.extra is not None else np.full(st.position.shape, np.nan)


def _per_command(rec: Recording, u: np.ndarray, effort: np.ndarray, shift: int) -> dict[str, Any] | str:
    """The age of the command in effect at each state: its stamp less the stamp of the state it was computed from.

    From stamps alone: the controller's step records name each command's state, and the plant's
    effort shows, bit for bit, which command it applied at each of its states (a command that came
    late and was superseded is never applied, and the older one it held stays in effect, ageing:
    the delay the arm got).  Neither the recorder's timing nor a stall of it moves the figure.  Per
    1 s window too, to set beside the relay's diagnostics.  A string says why it cannot be computed.
    """
    from .replay_plan import step_records  # noqa: PLC0415 -- replay's reader of the records, only here

    records = step_records(rec)
    if records is None:
        return 'no step records (/predictor_controller/step_info) name the state of each command'
    n = min(len(u), len(records))
    st = rec.states
    order = np.argsort(st.stamp, kind='stable')
    t, age_ms, applied = metrics.command_age(st.stamp[order] - shift, effort[order], u[:n],
                                             records[:n, step_log.STATE_STAMP])
    if not applied:
        return 'no command is found in the reported effort (a sensing model or the torque limit changes it)'
    windows = metrics.windowed(t, age_ms)
    p50, p99 = np.percentile(age_ms, [50, 99])
    return {'states': int(t.size), 'commands_applied': applied, 'commands': n, 'p50_ms': float(p50),
            'p99_ms': float(p99), 'max_ms': float(age_ms.max()),
            'worst_window': max(windows, key=lambda w: w['p99_ms']), 'windows': windows}


def _online_estimate(rec: Recording, u: np.ndarray, effort: np.ndarray, period_ns: float) -> dict[str, Any] | str:
    """The controller's online delay estimator run over the bag: each command against the effort of its state.

    The state of each command is the one its step record names (a zero sent without a step, or a state
    used twice, is masked, held periods enter as the node entered them); without records, in lockstep
    the k-th state, else the newest state logged before the command.  Per 1 s window: the median of
    the estimates and their lowest confidence (the estimate over time), and ``tau_hat`` as recorded
    when the run estimated online.  A string says why it cannot run.
    """
    from .replay_plan import step_records  # noqa: PLC0415 -- replay's reader of the records, only here

    st = rec.states
    order = np.argsort(st.stamp, kind='stable')
    stamps, eff = st.stamp[order], effort[order]
    records = step_records(rec)
    n = len(u) if records is None else min(len(u), len(records))
    if records is not None:
        want = records[:n, step_log.STATE_STAMP]
        idx = np.clip(np.searchsorted(stamps, want), 0, max(len(stamps) - 1, 0))
        found = (want >= 0) & (len(stamps) > 0) & (stamps[idx] == want)
        held = records[:n, step_log.HELD]
        tau = records[:n, step_log.TAU_HAT]
    elif configured(rec.config).lockstep:
        idx, found, held, tau = np.arange(n), np.arange(n) < len(stamps), np.zeros(n, np.int64), None
        idx = np.minimum(idx, max(len(stamps) - 1, 0))
    else:
        logged = st.log_time[order]
        pos = np.searchsorted(logged, rec.command.log_time[:n], side='right') - 1
        idx, found, held, tau = np.clip(pos, 0, None), pos >= 0, np.zeros(n, np.int64), None
    if not len(stamps) or not found.any():
        return 'no command is paired with a state'
    try:  # the run's own estimator settings when it stored them
        cfg = estimator_config(section(rec.config, 'predictor_controller'))
    except (ConfigError, TypeError, ValueError, KeyError):
        cfg = EstimatorConfig()
    est = DelayEstimator(period_ns * 1e-9, cfg)
    t_est, d_est, c_est = [], [], []
    last_state = -1
    prev = (0.0, 0.0)
    for k in range(n):
        for _ in range(int(held[k])):
            est.push(prev[0], prev[1], math.nan, math.nan, False)
        i = int(idx[k])
        fresh = bool(found[k]) and i != last_state
        y = eff[i] if found[k] else (math.nan, math.nan)
        got = est.push(float(u[k, 0]), float(u[k, 1]), float(y[0]), float(y[1]), fresh)
        if found[k]:
            last_state = i
        prev = (float(u[k, 0]), float(u[k, 1]))
        if got is not None:
            t_est.append(int(stamps[i]))
            d_est.append(got.delay * 1e3)
            c_est.append(got.confidence)
    if not t_est:
        return (f'no estimate: {est.no_excitation} windows without excitation or too few valid samples '
                f'({n} commands)')
    t, d, c = np.array(t_est), np.array(d_est), np.array(c_est)
    sure = c >= cfg.min_confidence
    sec = (t[sure] - stamps[0]) // 1_000_000_000  # 1 s windows from the first state
    windows = [{'t_s': float(w), 'n': int((sec == w).sum()), 'delay_ms': float(np.median(d[sure][sec == w]))}
               for w in np.unique(sec)]
    out: dict[str, Any] = {'estimates': int(t.size), 'confident': int(sure.sum()), 'min_confidence': cfg.min_confidence,
                           'p50_ms': float(np.median(d[sure])) if sure.any() else None,
                           'min_ms': float(d[sure].min()) if sure.any() else None,
                           'max_ms': float(d[sure].max()) if sure.any() else None,
                           'confidence_p50': float(np.median(c)), 'windows': windows,
                           'series': {'t_s': ((t - stamps[0]) * 1e-9).tolist(), 'delay_ms': d.tolist(),
                                      'confidence': c.tolist()}}
    if tau is not None and (tau >= 0).any():
        out['tau_hat_ms'] = {'first': float(tau[tau >= 0][0] * 1e-6), 'last': float(tau[tau >= 0][-1] * 1e-6)}
    return out


def _delays(rec: Recording, period_ns: float, options: ReportOptions) -> dict[str, Any]:
    # 'relay' / 'total': the estimate, or None with the reason under 'unmeasurable'
    out: dict[str, Any] = {}
    cmd = rec.command
    if cmd is None or len(cmd) < 4:
        out['note'] = 'no effort_command topic: the delay cannot be measured'
        return out
    why: dict[str, str] = {}
    on_states = _state_clock(rec)  # computed once, for both delays
    t_cmd = on_states(cmd.log_time)
    order = np.argsort(t_cmd, kind='stable')  # moved by the lag's jitter, a neighbour may pass
    t_cmd, u = t_cmd[order], rec.command_columns(cmd)[order]

    def measure(key: str, t_out: np.ndarray, u_out: np.ndarray) -> None:
        order = np.argsort(t_out, kind='stable')
        t_out, u_out = t_out[order], u_out[order]
        try:
            out[key] = metrics.estimate_delay(t_cmd, u, t_out, u_out, period_ns, options.max_delay_s).as_dict()
        except metrics.UnmeasurableDelay as err:
            out[key], why[key] = None, str(err)

    if rec.applied is not None and len(rec.applied):
        measure('relay', on_states(rec.applied.log_time), rec.command_columns(rec.applied))
    effort = _effort(rec)
    if np.isfinite(effort).any():
        shift = int(round(period_ns)) if options.effort_timing == 'end' else 0
        measure('total', rec.states.stamp - shift, effort)
        out['effort_timing'] = options.effort_timing
        per = _per_command(rec, rec.command_columns(cmd), effort, shift)
        if isinstance(per, str):
            why['per_command'] = per
        else:
            out['per_command'] = per
        online = _online_estimate(rec, rec.command_columns(cmd), effort, period_ns)
        if isinstance(online, str):
            why['online_estimate'] = online
        else:
            out['online_estimate'] = online
    if why:
        out['unmeasurable'] = why
    return out


def analyse(rec: Recording, options: ReportOptions | None = None) -> BagReport:
    """Compute the report of one recording (see module doc).

    Raises:
        AnalysisError: The bag has no reference, or no usable loop rate.
    """
    options = options or ReportOptions()
    if options.effort_timing not in EFFORT_TIMINGS:
        raise AnalysisError(f'effort timing must be one of {", ".join(EFFORT_TIMINGS)}, got {options.effort_timing!r}')
    if rec.reference is None:
        raise AnalysisError(f'bag {rec.path} has no reference topic: the tracking error needs one')
    start = time.perf_counter()
    states, ref = rec.states, rec.reference
    period_ns, rate_text = _period_ns(rec)
    err = metrics.tracking_error(states.stamp, states.position, ref.stamp, ref.position)
    conf = configured(rec.config)
    t0 = int(states.stamp.min()) if len(states) else 0
    cmd_cols = rec.command_columns(rec.command) if rec.command is not None else None
    data: dict[str, Any] = {
        'bag': str(rec.path),
        'name': rec.name,
        'topics': {role: name for role, name in rec.topics.items()},
        'counts': {role: (rec.bag.topics[name].message_count if name else 0) for role, name in rec.topics.items()},
        'joints': list(rec.joints),
        'joints_from': rec.joints_from,
        'has_config': rec.config is not None,
        'configured': conf.as_dict(),
        'rate': rate_text,
        'period_ms': period_ns * 1e-6,
        'duration_s': float((states.stamp.max() - states.stamp.min()) * 1e-9) if len(states) else 0.0,
        'measured_delay': _delays(rec, period_ns, options),
        'error': {
            'rms_deg': err.rms_deg,
            'max_deg': err.max_deg,
            'samples': err.samples,
            'exact': err.exact,
            'interpolated': err.interpolated,
            'outside': err.outside,
            'matching': err.matching,
        },
        'torque': {
            'peak_command': _nanpeak(cmd_cols) if cmd_cols is not None else None,
            'peak_applied': _nanpeak(_effort(rec)),
        },
        'timing_ms': {
            'joint_states_stamps': metrics.period_stats(states.stamp),
            'command_log_times': metrics.period_stats(rec.command.log_time) if rec.command is not None else None,
        },
        'messages': {
            'joint_states': metrics.gap_stats(states.stamp, period_ns),
            'reference': metrics.gap_stats(ref.stamp, period_ns),
            **({'command': metrics.gap_stats(rec.command.log_time, period_ns)} if rec.command is not None else {}),
            **({'applied': metrics.gap_stats(rec.applied.log_time, period_ns)} if rec.applied is not None else {}),
        },
        'recovery': _recovery(rec),
        # who else published on the loop's topics (the recorder's record of the graph; None: not recorded)
        'foreign_publishers': sources.foreign_in_record(rec.bag.custom(sources.PUBLISHERS_KEY)),
        'load_seconds': rec.load_seconds,
    }
    error = Trace(_label(data), (err.t_ns - t0) * 1e-9, err.error_rad * metrics.RAD2DEG)
    if rec.command is not None and cmd_cols is not None:
        torque = Trace(_label(data), (rec.command.log_time - t0) * 1e-9, cmd_cols)
    else:
        torque = Trace(_label(data) + ' (applied)', (states.stamp - t0) * 1e-9, _effort(rec))
    data['analyse_seconds'] = time.perf_counter() - start
    return BagReport(data, error, torque, [f'link{j + 1} ({name})' for j, name in enumerate(rec.joints)])


def _label(data: dict[str, Any]) -> str:
    conf = data['configured']
    parts = [data['name']]
    if conf['controller']:
        parts.append(LABELS.get(conf['controller'], conf['controller']))
    if conf['delay_ms'] is not None:
        parts.append(f'{conf["delay_ms"]:g} ms')
    return ', '.join(parts)


def write_figures(reports: Sequence[BagReport], out: Path, ext: str = '.png') -> list[Path]:
    """Overlaid tracking error and torque per link of every bag; return the files."""
    links = max((rep.links for rep in reports), key=len)
    title = reports[0].data['name'] if len(reports) == 1 else f'{len(reports)} bags'
    paths = [
        plot_traces([r.error for r in reports], out / f'error{ext}', ylabel='error (deg)', links=links,
                    title=f'{title}: tracking error'),
        plot_traces([r.torque for r in reports], out / f'torque{ext}', ylabel='torque (N m)', links=links,
                    title=f'{title}: commanded torque'),
    ]
    delays = []  # the delay estimated online over time, for the bags where it could run
    for r in reports:
        online = r.data['measured_delay'].get('online_estimate')
        if online:
            series = online['series']
            sure = np.asarray(series['confidence']) >= online['min_confidence']  # the estimates a controller follows
            delays.append(Trace(_label(r.data), np.asarray(series['t_s'])[sure],
                                np.asarray(series['delay_ms'])[sure][:, None]))
    if delays:
        paths.append(plot_traces(delays, out / f'delay{ext}', ylabel='ms', links=['estimated delay'],
                                 title=f'{title}: input delay estimated online (commands vs applied effort; '
                                       'confident estimates)'))
    return paths


def write_report(reports: Sequence[BagReport], out: Path, fmt: str = 'md') -> Path:
    """Write the report in ``fmt`` (md, csv, json) to ``out/report.<fmt>``; return the file."""
    if fmt not in FORMATS:
        raise AnalysisError(f'report format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    out.mkdir(parents=True, exist_ok=True)
    path = out / f'report.{fmt}'
    path.write_text(FORMATS[fmt](reports), encoding='utf-8')
    return path
