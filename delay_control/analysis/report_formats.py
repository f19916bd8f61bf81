"""The report's formats: markdown per bag, the side-by-side table (rows by delay), CSV and JSON.

They read :class:`.report.BagReport` ``data`` only (JSON-friendly numbers), so a format never
recomputes what :func:`.report.analyse` measured.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from delay_control.core.laws import KINDS, LABELS


if TYPE_CHECKING:
    from .report import BagReport


def _f(v: Any, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return '-'
    return f'{v:.{digits}f}'


def _table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    widths = [max(len(str(r[i])) for r in [header, *rows]) for i in range(len(header))]

    def line(r: Sequence[Any]) -> str:
        return '| ' + ' | '.join(str(v).ljust(w) for v, w in zip(r, widths)) + ' |'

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
        assumed = f'assumed_delay {conf["assumed_delay_ms"]:g} ms {loop}'.strip()
        tau = conf['tau_hat_ms']
        rows.append(['configured: tau_hat (predictor)', _f(tau, 3), _f(tau / period_ms, 2), assumed])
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
    age = d.get('per_command')
    if age:
        w = age['worst_window']
        rows.append(['measured: command age at the arm, p50 (state stamps)', _f(age['p50_ms'], 3),
                     _f(age['p50_ms'] / period_ms, 2),
                     f'p99 {age["p99_ms"]:.1f} ms, max {age["max_ms"]:.1f} ms; worst 1 s window at {w["t_s"]:g} s: '
                     f'p99 {w["p99_ms"]:.1f} ms; {age["commands_applied"]} of {age["commands"]} commands applied'])
    online = d.get('online_estimate')
    if online and online['p50_ms'] is not None:
        over = ', '.join(f'{w["t_s"]:g} s: {w["delay_ms"]:.2f}' for w in online['windows'][:12])
        more = ' ...' if len(online['windows']) > 12 else ''
        tau = online.get('tau_hat_ms')
        tau_text = f'; tau_hat {tau["first"]:g} -> {tau["last"]:g} ms (recorded)' if tau else ''
        rows.append(['estimated online: commands vs effort, p50 (core estimator)', _f(online['p50_ms'], 3),
                     _f(online['p50_ms'] / period_ms, 2),
                     f'{online["min_ms"]:.2f}-{online["max_ms"]:.2f} ms, {online["confident"]} of '
                     f'{online["estimates"]} estimates confident{tau_text}; per 1 s (ms): {over}{more}'])
    return rows


def _foreign_text(found: list[dict[str, Any]] | None) -> str:
    """Who else published on the loop's topics, as the recorder saw the graph."""
    if found is None:
        return '- publishers: not recorded in this bag'
    if not found:
        return '- publishers: only the expected ones on every loop topic'
    return '- FOREIGN publishers: ' + '; '.join(
        f'{f["node"]} (gid {f["gid"]}) on {f["topic"]} (expected {f["expected"]})' for f in found)


def format_markdown(reports: Sequence[BagReport]) -> str:
    """Readable report of every bag, then the comparison table (several bags)."""
    lines: list[str] = []
    for rep in reports:
        d = rep.data
        conf = d['configured']
        lines += [f'# {d["name"]}', '', f'- bag: {d["bag"]} ({_recovery_text(d["recovery"])})']
        if d['has_config']:
            label = f', label "{conf["label"]}"' if conf['label'] else ''
            lines.append(f'- controller: {conf["controller"]} ({LABELS.get(conf["controller"], "?")}), clock '
                         f'{conf["clock"]}, trigger {conf["trigger"]}{label}')
        else:
            lines.append('- controller: unknown (no configuration stored in the bag)')
        lines.append(f'- rate {d["rate"]}, {d["duration_s"]:.3f} s of joint_states')
        topics = ', '.join(f'{role}={name or "-"} ({d["counts"][role]})' for role, name in d['topics'].items())
        lines += [f'- topics: {topics}', f'- joints ({d["joints_from"]}): {", ".join(d["joints"])}']
        lines += [_foreign_text(d.get('foreign_publishers')), '']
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
    header = ['delay ms', *(f'{LABELS.get(k, k)} link{j + 1}' for k in table['controllers']
                            for j in range(table['links']))]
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
