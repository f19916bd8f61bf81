"""Run the paper's tables offline, compare with the paper, tune their gains.

The command line (:mod:`delay_control.cli`) is a thin layer over these functions.
"""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from delay_control import configs, params
from delay_control.core.controllers import GAIN_NAMES, KINDS
from delay_control.core.laws import LABELS
from delay_control.core.errors import ConfigError
from delay_control.core.experiments import Cell, robust_conditions, table_cells
from delay_control.core.sensing import Sensing
from delay_control.core.simulate import Experiment, RunResult, simulate
from delay_control.core.tune import LOOP_SPREAD, TuneResult, loop_conditions, tune, tuned_row

TITLES = {
    1: 'Table 1: RMS and max |error| per link (deg) by input delay; ours (paper)',
    2: 'Table 2: PD+CTR at 100 ms, B changed elementwise from M^-1; RMS error (deg); ours (paper)',
    3: 'Table 3: actual delay 100 ms, assumed delay off by a percentage; RMS error (deg); ours (paper)',
}


#: Which gains Tables 2 and 3 run with (``sweep --gains``).
GAIN_SETS = {
    'table': "the table's own file (config/table2.yaml, table3.yaml): the gains the paper's results imply",
    'nominal': "Table 1's 100 ms gains: chosen at the nominal cell with Table 1's margins, nothing else",
}


def run_table(
    table: int, *, torque_policy: str = 'abort', gains: str = 'table', variants: bool = False,
    sensing: Sensing | None = None,
) -> tuple[list[Cell], list[RunResult]]:
    """Simulate every cell of ``table`` with the gains in ``config/``, batched.

    Args:
        table: 1, 2 or 3.
        torque_policy: ``abort`` (the paper: a trial that touches a limit ends) or ``clamp``.
        gains: Tables 2 and 3: one of :data:`GAIN_SETS`; the gains are fixed for the whole table.
        variants: Table 3: add the other reading of its -100 % row (the CTR law with ``tau_hat = 0``).
        sensing: Run every cell with this sensing model (``None``: as the configuration says; off there).

    """
    if gains not in GAIN_SETS:
        raise ConfigError(f'gains must be one of {", ".join(GAIN_SETS)}, got {gains!r}')
    base = configs.table_base(1 if gains == 'nominal' else table)
    cells = table_cells(table, base, variants=variants)
    exps = [c.experiment.with_controller(torque_policy=torque_policy) for c in cells]
    if sensing is not None:
        exps = [replace(e, sensing=sensing) for e in exps]
    return cells, simulate(exps)


def rows(
    cells: Sequence[Cell], results: Sequence[RunResult], table: int | None = None, gains: str = 'table'
) -> list[dict[str, Any]]:
    """The documented JSON rows, with the paper's numbers beside ours."""
    out = []
    for cell, res in zip(cells, results):
        row = res.to_row()
        row['table'] = cell.table if table is None else table
        row['key'] = cell.key
        row['column'] = cell.controller
        row['variant'] = cell.variant
        row['gain_set'] = gains if row['table'] != 1 else 'table'
        row['paper_rms_deg'] = list(cell.paper_rms)
        row['paper_max_deg'] = list(cell.paper_max) if cell.paper_max else None
        out.append(row)
    return out


def _fmt(ours: Sequence[float], paper: Sequence[float] | None, res: RunResult,
         ideal: Sequence[float] | None = None) -> list[str]:
    flag = '' if res.ok else ('!' if res.aborted else '*')
    out = []
    for j, o in enumerate(ours):
        text = f'{o:.3f}{flag}' + (f' / {ideal[j]:.3f}' if ideal is not None else '')
        out.append(text + (f' ({paper[j]:.3f})' if paper is not None else ''))
    return out


def format_table(table: int, cells: Sequence[Cell], results: Sequence[RunResult], *, title: str = '',
                 ideal: Sequence[RunResult] | None = None) -> str:
    """Our numbers beside the paper's, laid out as the paper's table (``ideal``: the ideal plant's beside ours)."""
    by = {(c.controller, c.key, c.variant): (c, r) for c, r in zip(cells, results)}
    ideal_by = {(c.controller, c.key, c.variant): r for c, r in zip(cells, ideal)} if ideal is not None else {}
    kinds = [k for k in KINDS if any(c.controller == k for c in cells)]
    keys = list(dict.fromkeys((c.key, c.variant) for c in cells))
    head_key = {1: 'delay ms', 2: 'B change %', 3: 'delay error %'}[table]
    header = [head_key] + [f'{LABELS[k]} {link}' for k in kinds for link in ('link1', 'link2')]
    blocks = [('RMS', 'rms_deg', 'paper_rms')]
    if table == 1:
        blocks.append(('max |e|', 'max_deg', 'paper_max'))
    lines = [title or TITLES[table]]
    for name, attr, pattr in blocks:
        body = []
        for key, variant in keys:
            label = f'{key:+g}' if table != 1 else f'{key:g}'
            if table == 3 and key == -100:
                label += f' ({variant})' if variant else ' (PID, PD: Table 1 gains)'
            line = [label]
            for k in kinds:
                cell, res = by[(k, key, variant)]
                ref = ideal_by.get((k, key, variant))
                line += _fmt(getattr(res, attr), getattr(cell, pattr), res, getattr(ref, attr) if ref else None)
            body.append(line)
        widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
        lines.append(f'{name}:')
        lines += ['  '.join(v.rjust(w) for v, w in zip(r, widths)) for r in [header, *body]]
    failed = [(c, r) for c, r in zip(cells, results) if not r.ok]
    if failed:
        lines.append('* touched a torque limit (clamped)   ! aborted at a torque limit: the trial would have ended')
        lines.append('failed: ' + ', '.join(
            f'{LABELS[c.controller]} {c.key:+g}{" (" + c.variant + ")" if c.variant else ""}'
            + (f' at {r.aborted_at:.2f} s' if r.aborted else f' ({r.limit_hits} steps at a limit)')
            for c, r in failed))
    return '\n'.join(lines)


def gain_margins(cells: Sequence[Cell], *, top: float = 16.0, points: int = 33) -> list[float]:
    """Per cell, the largest factor on its main gain (``ka``/``kb``, both links) with which it still finishes.

    A trial near its stability limit is where hardware shows large errors; this says how near
    each cell of our model is (``inf``: beyond ``top``; 0: it fails as it is).
    """
    factors = np.geomspace(1.0, top, points)
    exps = []
    for c in cells:
        spec = c.experiment.controller
        name = GAIN_NAMES[spec.kind][0]
        for f in factors:
            gains = dict(spec.gains)
            gains[name] = tuple(f * v for v in gains[name])
            exps.append(c.experiment.with_controller(gains=gains, torque_policy='abort'))
    res = simulate(exps)
    out = []
    for i in range(len(cells)):
        ok = [r.ok for r in res[i * points:(i + 1) * points]]
        bad = next((j for j, o in enumerate(ok) if not o), None)
        out.append(math.inf if bad is None else (0.0 if bad == 0 else float(factors[bad - 1])))
    return out


def format_margins(table: int, cells: Sequence[Cell], margins: Sequence[float]) -> str:
    """The gain margins per column, and how they rank against the paper's errors."""
    from delay_control import shape

    lines = ['Gain margin per cell (largest factor on ka/kb that still finishes; near 1: near instability), '
             'and rho of 1/margin with the paper\'s column:']
    for col in dict.fromkeys(c.controller for c in cells if not c.variant):
        idx = [i for i, c in enumerate(cells) if c.controller == col and not c.variant]
        inv = [1.0 / margins[i] if margins[i] > 0 else math.inf for i in idx]
        rho = [shape.spearman(inv, [cells[i].paper_rms[link] for i in idx]) for link in (0, 1)]
        cellwise = ' '.join(f'{cells[i].key:+g}:{margins[i]:.2f}' for i in idx)
        lines.append(f'  {LABELS[col]:>8}: {cellwise}   rho link1 {rho[0]:+.2f} link2 {rho[1]:+.2f}')
    return '\n'.join(lines)


def figures(out_dir: Any, table: int, rows_: Sequence[dict[str, Any]]) -> list[Any]:
    """Draw Table 1's 100 ms runs as the paper's Figs. 2-3, and ``rows_`` beside the paper's; return the files."""
    from pathlib import Path

    from delay_control import figures as fig

    out = Path(out_dir)
    base = configs.table_base(1)
    exps = [replace(base(kind, 0.1), delay=0.1).with_controller(assumed_delay=0.1) for kind in KINDS]
    series = [
        {'label': LABELS[e.controller.kind], 't': r.trace['t'], 'q': r.trace['q'], 'q_ref': r.trace['q_ref'],
         'u': r.trace['u']}
        for e, r in zip(exps, simulate(exps, record=True))
    ]
    paths = fig.plot_runs(series, out / 'table1_100ms.png', title='Table 1, 100 ms input delay (paper Figs. 2-3)')
    gains = rows_[0].get('gain_set', 'table') if rows_ else 'table'
    name = f'table{table}_rms.png' if table == 1 or gains == 'table' else f'table{table}_rms_{gains}.png'
    title = TITLES[table].replace('ours (paper)', 'ours beside the paper')
    paths.append(fig.plot_table_rms(rows_, out / name, title=title, labels=LABELS))
    return paths


def to_json(rows_: Sequence[dict[str, Any]]) -> str:
    """The documented JSON document ``{"rows": [...]}``."""
    return json.dumps({'rows': list(rows_)}, indent=2)


def to_csv(rows_: Sequence[dict[str, Any]]) -> str:
    """One line per run; pairs become ``_1``/``_2`` columns."""
    flat = []
    for r in rows_:
        f: dict[str, Any] = {}
        for k, v in r.items():
            if k == 'gains':
                for g, vals in v.items():
                    f[f'gain_{g}_1'], f[f'gain_{g}_2'] = vals
            elif isinstance(v, list):
                f[f'{k}_1'], f[f'{k}_2'] = v
            elif isinstance(v, dict):
                f[k] = json.dumps(v, sort_keys=True)
            elif v is not None or k in ('aborted_at',):
                f[k] = v
        flat.append(f)
    fields = list(dict.fromkeys(k for f in flat for k in f))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator='\n')
    w.writeheader()
    w.writerows(flat)
    return buf.getvalue()


# --- tuning -----------------------------------------------------------------------

TUNE_HEADER = """{title}
Gains from `delay-control tune --table {table} --write` (the procedure: README, "Tuning";
delay_control/core/tune.py). Loads unchanged with `--ros-args --params-file`.
{extra}"""


def _template(delay: float, controller: str, clock: str = 'wall') -> dict[str, dict[str, Any]]:
    plant = params.defaults('plant_sim')
    return {
        '/**': {'joint_names': ['joint1', 'joint2'], 'rate_hz': 1000.0},
        'experiment': {'duration': 20.0, 'clock': clock, 'label': ''},
        'plant_sim': {k: plant[k] for k in ('p1', 'p2', 'p3', 'fd', 'fs', 'torque_limit', 'substeps')},
        'delay_relay': {'delay': delay},
        'trajectory_generator': {'profile': 'paper'},
        # loop_delay: what a wall-clock ROS loop adds to the relay's delay (one sample of
        # read-compute-write); the offline and lockstep loops add none and ignore it.
        'predictor_controller': {'controller': controller, 'assumed_delay': delay, 'loop_delay': 0.001, 'torque_policy': 'abort'},
    }


def _gains_params(kind: str, res: TuneResult) -> dict[str, list[float]]:
    return {f'{kind}.{g}': [round(v, 6) for v in vals] for g, vals in res.gains.items()}


def tune_table(
    table: int,
    *,
    controllers: Sequence[str] | None = None,
    delays_ms: Sequence[float] | None = None,
    rounds: int = 2,
    write: bool = False,
    progress: Callable[[int, str, float], None] | None = None,
) -> list[dict[str, Any]]:
    """Tune the gains of ``table``'s cells; with ``write``, update the files in ``config/``."""
    out: list[dict[str, Any]] = []

    def base_exp(kind: str, delay: float, path: Any) -> Experiment:
        try:
            cfg = configs.load(path)
        except Exception:  # noqa: BLE001 - no file yet: start from the template
            cfg = _template(delay, kind)
            cfg.pop('/**')
        cfg = configs.override(cfg, 'predictor_controller', controller=kind, assumed_delay=delay)
        cfg = configs.override(cfg, 'delay_relay', delay=delay)
        return configs.experiment(cfg)

    if table == 1:
        for ms in delays_ms or configs.table1_delays_ms():
            path = configs.table_config(1, ms)
            delay = ms / 1000.0
            cfg = _template(delay, 'pd_ctr')
            for kind in controllers or KINDS:
                res = tune(base_exp(kind, delay, path), rounds=rounds, progress=progress)
                out.append({'table': 1, 'controller': kind, 'delay_ms': ms, **tuned_row(res)})
                if res.admissible:
                    cfg['predictor_controller'].update(_gains_params(kind, res))
            if write:
                _merge_write(path, cfg, TUNE_HEADER.format(title=f'Table 1 at {ms:g} ms input delay.', table=1, extra=''))
    else:
        path = configs.table_config(table)
        delay = 0.1
        kinds = controllers or (['pd_ctr'] if table == 2 else ['pd_ctr', 'pid_ctr'])
        cfg = _template(delay, kinds[0])
        for kind in kinds:
            res = tune(base_exp(kind, delay, path), checked=robust_conditions(table), rounds=rounds, progress=progress)
            out.append({'table': table, 'controller': kind, 'delay_ms': 100, **tuned_row(res)})
            if res.admissible:
                cfg['predictor_controller'].update(_gains_params(kind, res))
        if write:
            what = 'Table 2' if table == 2 else 'Table 3 but -100 % (the traditional controller runs there)'
            _merge_write(
                path,
                cfg,
                TUNE_HEADER.format(
                    title=f'Table {table} at 100 ms input delay.',
                    table=table,
                    extra=(f"One gain set for the whole table, as the paper's: every cell of {what} must finish;\n"
                           "these are the gains the paper's results imply (README, \"Results\")."),
                ),
            )
    return out


DEFAULT_HEADER = """The main job: the paper's trajectory for 20 s, PD+CTR at 50 ms delay, wall clock.
Gains from `delay-control tune --default --write` (the procedure: README, "Tuning";
delay_control/core/tune.py): Table 1's procedure at 50 ms, plus margins for a loop
through ROS (the actual delay {spread:.0%} shorter or longer, for {duration:g} s). Loads
unchanged with `--ros-args --params-file`."""


def tune_default(
    *,
    controllers: Sequence[str] | None = None,
    rounds: int = 2,
    write: bool = False,
    progress: Callable[[int, str, float], None] | None = None,
    spread: float = LOOP_SPREAD,
    duration: float = 40.0,
) -> list[dict[str, Any]]:
    """Tune the gains of the default configuration (50 ms, for loops through ROS); with ``write``, update it.

    Table 1's gains at 50 ms sit where the offline loop does best; a loop through ROS
    sees a delay that varies around the relay's, so these gains must also survive
    :func:`~delay_control.core.tune.loop_conditions`.
    """
    delay = 0.05
    path = configs.default_config()
    cfg = _template(delay, 'pd_ctr')
    cfg['experiment']['label'] = 'default: PD+CTR at 50 ms'
    checked = list(loop_conditions(spread, duration).values())
    out: list[dict[str, Any]] = []
    loaded = configs.override(configs.load(path), 'delay_relay', delay=delay)
    for kind in controllers or KINDS:
        exp = configs.experiment(configs.override(loaded, 'predictor_controller', controller=kind, assumed_delay=delay))
        res = tune(exp, checked=checked, rounds=rounds, progress=progress)
        out.append({'table': 'default', 'controller': kind, 'delay_ms': 50, **tuned_row(res)})
        if res.admissible:
            cfg['predictor_controller'].update(_gains_params(kind, res))
    if write:
        _merge_write(path, cfg, DEFAULT_HEADER.format(spread=spread, duration=duration))
    return out


def _merge_write(path: Any, cfg: dict[str, dict[str, Any]], header: str) -> None:
    """Write ``cfg``, keeping gains of controllers that were not tuned this time."""
    try:
        old = configs.load(path)
    except Exception:  # noqa: BLE001 - no usable old file
        old = {}
    new = cfg['predictor_controller']
    ctrl = {k: v for k, v in new.items() if '.' not in k}
    ctrl.update({k: v for k, v in old.get('predictor_controller', {}).items() if '.' in k})
    ctrl.update({k: v for k, v in new.items() if '.' in k})
    configs.write(path, {**cfg, 'predictor_controller': ctrl}, header)
