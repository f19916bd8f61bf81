"""``delay-control report``: what a recorded run shows, per bag and side by side.

Per bag (:func:`analyse`): the controller and delays of the stored
configuration; the delay *measured* from the recording (the relay's, from
``effort_command`` to ``effort_controller/commands``, and the total input
delay, from ``effort_command`` to the effort the plant reports); RMS and
maximum tracking error per link in degrees (see :mod:`.metrics` for how
states and references are matched); peak torques; loop timing; dropped
messages; and, for a bag cut short, how much of it was read back.

Several bags make a table shaped like the paper's Table 1 (rows by delay,
columns controller x link) and overlaid figures of error and torque per link.
"""

from __future__ import annotations

import csv
import io
import json
import math
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core.controllers import KINDS

from . import metrics
from .configured import LABELS, configured
from .errors import AnalysisError
from delay_control.figures import Trace, plot_traces
from .recording import Recording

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


def _effort(rec: Recording) -> np.ndarray:
    st = rec.states
    return st.extra if st.extra is not None else np.full(st.position.shape, np.nan)


def _delays(rec: Recording, period_ns: float, options: ReportOptions) -> dict[str, Any]:
    # 'relay' / 'total': the estimate, or None with the reason under 'unmeasurable'
    out: dict[str, Any] = {}
    cmd = rec.command
    if cmd is None or len(cmd) < 4:
        out['note'] = 'no effort_command topic: the delay cannot be measured'
        return out
    u = rec.command_columns(cmd)
    why: dict[str, str] = {}

    def measure(key: str, t_out: np.ndarray, u_out: np.ndarray) -> None:
        try:
            out[key] = metrics.estimate_delay(cmd.log_time, u, t_out, u_out, period_ns, options.max_delay_s).as_dict()
        except metrics.UnmeasurableDelay as err:
            out[key], why[key] = None, str(err)

    if rec.applied is not None and len(rec.applied):
        measure('relay', rec.applied.log_time, rec.command_columns(rec.applied))
    effort = _effort(rec)
    if np.isfinite(effort).any():
        shift = int(round(period_ns)) if options.effort_timing == 'end' else 0
        order = np.argsort(rec.states.stamp, kind='stable')
        measure('total', rec.states.stamp[order] - shift, effort[order])
        out['effort_timing'] = options.effort_timing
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


# -- text ---------------------------------------------------------------------------------


def _f(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '-'
    return f'{v:.{digits}f}'


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]
    line = lambda r: '| ' + ' | '.join(str(v).ljust(w) for v, w in zip(r, widths)) + ' |'  # noqa: E731
    return [line(header), '|' + '|'.join('-' * (w + 2) for w in widths) + '|', *[line(r) for r in rows]]


def _recovery_text(r: dict[str, Any]) -> str:
    if not r['truncated']:
        rec = r['recovered_record']
        return 'complete' + (f' (repaired by recover_bag: {rec.get("messages")} messages kept)' if rec else '')
    last = r['last_log_time_ns']
    return (f'TRUNCATED: read back {r["bytes_valid"]} of {r["file_size"]} bytes ({100 * r["fraction_valid"]:.1f} %), '
            f'{r["messages"]} messages, up to log time {last * 1e-9:.6f} s'
            f'{"" if r["has_metadata_yaml"] else ", no metadata.yaml"}; {"; ".join(r["reasons"])}')


def _delay_rows(d: dict[str, Any], conf: dict[str, Any], period_ms: float) -> list[list[str]]:
    rows = []
    if conf['delay_ms'] is not None:
        model = conf['delay_model'] or 'constant'
        extra = f', jitter {conf["jitter_ms"]:g} ms' if model != 'constant' else ''
        rows.append(['configured: delay_relay.delay', _f(conf['delay_ms'], 3), _f(conf['delay_ms'] / period_ms, 2),
                     f'{model}{extra}'])
        loop = (f'+ loop_delay {conf["loop_delay_ms"]:g} ms' if conf['tau_hat_ms'] != conf['assumed_delay_ms']
                else f'(loop_delay {conf["loop_delay_ms"]:g} ms not counted: lockstep)' if conf['loop_delay_ms']
                else '')
        rows.append(['configured: tau_hat (predictor)', _f(conf['tau_hat_ms'], 3), _f(conf['tau_hat_ms'] / period_ms, 2),
                     f'assumed_delay {conf["assumed_delay_ms"]:g} ms {loop}'.strip()])
    for key, what in (('relay', 'measured: effort_command -> applied topic (relay)'),
                      ('total', 'measured: effort_command -> joint_states effort (total input delay)')):
        if key in d:
            est = d[key]
            if est is None:
                why = (d.get('unmeasurable') or {}).get(key, 'no signal')
                rows.append([what, 'cannot be measured', '-', why])
                continue
            note = f'residual {est["residual"]:.2g}, {est["span_s"]:.1f} s used'
            if key == 'total':
                note += f', effort timing {d["effort_timing"]}'
            rows.append([what, _f(est['ms'], 3), _f(est['samples'], 2), note])
    return rows


def format_markdown(reports: Sequence[BagReport]) -> str:
    """Readable report of every bag, then the comparison table (several bags)."""
    lines: list[str] = []
    for rep in reports:
        d = rep.data
        conf = d['configured']
        lines += [f'# {d["name"]}', '', f'- bag: {d["bag"]} ({_recovery_text(d["recovery"])})']
        if d['has_config']:
            lines.append(f'- controller: {conf["controller"]} ({LABELS.get(conf["controller"], "?")}), clock '
                         f'{conf["clock"]}, trigger {conf["trigger"]}' + (f', label "{conf["label"]}"' if conf['label'] else ''))
        else:
            lines.append('- controller: unknown (no configuration stored in the bag)')
        lines.append(f'- rate {d["rate"]}, {d["duration_s"]:.3f} s of joint_states')
        topics = ', '.join(f'{role}={name or "-"} ({d["counts"][role]})' for role, name in d['topics'].items())
        lines += [f'- topics: {topics}', f'- joints ({d["joints_from"]}): {", ".join(d["joints"])}', '']
        lines += ['## Delay', '']
        rows = _delay_rows(d['measured_delay'], conf, d['period_ms'])
        if rows:
            lines += _table(['', 'ms', 'samples', 'note'], rows)
        if 'note' in d['measured_delay']:
            lines.append(d['measured_delay']['note'])
        lines += ['', '## Tracking error (reference at the state stamp - measured position)', '']
        e, tq = d['error'], d['torque']
        peak_cmd = tq['peak_command'] or [None] * len(d['joints'])
        lines += _table(
            ['link', 'RMS (deg)', 'max abs e (deg)', 'peak abs command (N m)', 'peak abs applied (N m)', 'samples'],
            [[f'link{j + 1} ({name})', _f(e['rms_deg'][j]), _f(e['max_deg'][j]), _f(peak_cmd[j], 3),
              _f(tq['peak_applied'][j], 3), str(e['samples'][j])] for j, name in enumerate(d['joints'])],
        )
        lines += ['', f'matching: {e["matching"]}', '', '## Loop timing (interval, ms)', '']
        trows = [[what, str(s['n']), _f(s['p50'], 3), _f(s['p99'], 3), _f(s['max'], 3)]
                 for what, s in d['timing_ms'].items() if s]
        lines += _table(['series', 'n', 'p50', 'p99', 'max'], trows)
        lines += ['', f'## Messages (expected: one per period at {d["rate"]})', '']
        mrows = [[role, str(m['received']), str(m['expected']), str(m['gaps']), str(m['missing']),
                  str(m['repeated']), str(m['backwards']), _f(m['largest_gap_ms'], 3)]
                 for role, m in d['messages'].items()]
        lines += _table(['topic', 'received', 'expected', 'gaps', 'missing', 'repeated', 'backwards',
                         'largest interval ms'], mrows)
        lines.append('')
    if len(reports) > 1:
        lines += format_comparison(reports)
    return '\n'.join(lines).rstrip() + '\n'


def _delay_key(d: dict[str, Any]) -> tuple[float, str]:
    conf = d['configured']['delay_ms']
    if conf is not None:
        return float(conf), f'{conf:g}'
    total = d['measured_delay'].get('total') or d['measured_delay'].get('relay')
    if total:
        return float(total['ms']), f'~{total["ms"]:.1f} (measured)'
    return math.inf, 'unknown'


def comparison(reports: Sequence[BagReport]) -> dict[str, Any]:
    """The side-by-side table: rows by delay, columns controller x link (RMS and max |e|, deg)."""
    kinds: list[str] = []
    cells: dict[tuple[str, str], dict[str, Any]] = {}
    rows: dict[str, float] = {}
    for rep in reports:
        d = rep.data
        kind = d['configured']['controller'] or 'unknown'
        value, label = _delay_key(d)
        while (label, kind) in cells:  # a second bag of the same cell gets a row of its own
            label += f' [{d["name"]}]'
        rows[label] = value
        if kind not in kinds:
            kinds.append(kind)
        cells[(label, kind)] = {'rms_deg': d['error']['rms_deg'], 'max_deg': d['error']['max_deg'], 'bag': d['name']}
    kinds.sort(key=lambda k: KINDS.index(k) if k in KINDS else len(KINDS))
    links = max(len(rep.data['joints']) for rep in reports)
    order = sorted(rows, key=lambda r: (rows[r], r))
    return {'delays': order, 'controllers': kinds, 'links': links,
            'cells': [{'delay': r, 'controller': k, **cells[(r, k)]} for r in order for k in kinds if (r, k) in cells]}


def format_comparison(reports: Sequence[BagReport]) -> list[str]:
    """The comparison table as markdown lines."""
    table = comparison(reports)
    lookup = {(c['delay'], c['controller']): c for c in table['cells']}
    header = ['delay ms'] + [f'{LABELS.get(k, k)} link{j + 1}' for k in table['controllers'] for j in range(table['links'])]
    lines: list[str] = []
    for key, title in (('rms_deg', 'RMS error (deg)'), ('max_deg', 'max abs error (deg)')):
        body = []
        for r in table['delays']:
            row = [r]
            for k in table['controllers']:
                vals = lookup.get((r, k), {}).get(key) or []
                row += [_f(vals[j], 4) if j < len(vals) else '' for j in range(table['links'])]
            body.append(row)
        lines += [f'## Comparison: {title}, rows by delay, columns controller x link', '', *_table(header, body), '']
    return lines


def format_csv(reports: Sequence[BagReport]) -> str:
    """One row per bag and link."""
    buf = io.StringIO()
    cols = ['bag', 'link', 'joint', 'controller', 'configured_delay_ms', 'tau_hat_ms', 'measured_relay_delay_ms',
            'measured_total_delay_ms', 'rms_deg', 'max_deg', 'peak_command_nm', 'peak_applied_nm', 'samples',
            'duration_s', 'truncated']
    w = csv.writer(buf, lineterminator='\n')
    w.writerow(cols)
    for rep in reports:
        d = rep.data
        conf, md = d['configured'], d['measured_delay']
        peak_cmd = d['torque']['peak_command'] or [None] * len(d['joints'])
        for j, joint in enumerate(d['joints']):
            w.writerow([
                d['name'], j + 1, joint, conf['controller'] or '', conf['delay_ms'], conf['tau_hat_ms'],
                (md.get('relay') or {}).get('ms'), (md.get('total') or {}).get('ms'), repr(d['error']['rms_deg'][j]),
                repr(d['error']['max_deg'][j]), peak_cmd[j], d['torque']['peak_applied'][j], d['error']['samples'][j],
                d['duration_s'], d['recovery']['truncated'],
            ])
    return buf.getvalue()


def format_json(reports: Sequence[BagReport]) -> str:
    """Every number of every bag, and the comparison table."""
    body: dict[str, Any] = {'bags': [rep.data for rep in reports]}
    if len(reports) > 1:
        body['comparison'] = comparison(reports)
    return json.dumps(body, indent=2, default=_json_default)


def _json_default(value: Any) -> Any:
    if isinstance(value, (np.integer, np.floating)):
        return value.item()
    raise TypeError(f'not JSON serialisable: {type(value).__name__}')


FORMATS = {'md': format_markdown, 'csv': format_csv, 'json': format_json}


def write_figures(reports: Sequence[BagReport], out: Path, ext: str = '.png') -> list[Path]:
    """Overlaid tracking error and torque per link of every bag; return the files."""
    links = max((rep.links for rep in reports), key=len)
    title = reports[0].data['name'] if len(reports) == 1 else f'{len(reports)} bags'
    return [
        plot_traces([r.error for r in reports], out / f'error{ext}', ylabel='error (deg)', links=links,
                    title=f'{title}: tracking error'),
        plot_traces([r.torque for r in reports], out / f'torque{ext}', ylabel='torque (N m)', links=links,
                    title=f'{title}: commanded torque'),
    ]


def write_report(reports: Sequence[BagReport], out: Path, fmt: str = 'md') -> Path:
    """Write the report in ``fmt`` (md, csv, json) to ``out/report.<fmt>``; return the file."""
    if fmt not in FORMATS:
        raise AnalysisError(f'report format must be one of {", ".join(FORMATS)}, got {fmt!r}')
    out.mkdir(parents=True, exist_ok=True)
    path = out / f'report.{fmt}'
    path.write_text(FORMATS[fmt](reports), encoding='utf-8')
    return path
