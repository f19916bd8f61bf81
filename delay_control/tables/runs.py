"""The paper's tables run offline: every cell batched, our rows beside the paper's, gain margins, figures.

The ``sweep`` command prints them (:mod:`delay_control.tables.formats` lays them out).  The cells run on the
study engine (:mod:`delay_control.study.engine`): a table is a list of runs, one chunk, inline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any


from delay_control import configs
from delay_control import figures as fig
from delay_control.core.delay_estimator import EstimatorConfig
from delay_control.core.experiments import Cell, table_cells
from delay_control.core.laws import KINDS, LABELS
from delay_control.core.sensing import Sensing
from delay_control.core.simulate import RunResult, simulate
from delay_control.core.tune import gain_margins as core_margins
from delay_control.study.engine import Engine

TITLES = {
    1: 'Table 1: RMS and max |error| per link (deg) by input delay; ours (paper)',
    2: 'Table 2: PD+CTR at 100 ms, B changed elementwise from M^-1; RMS error (deg); ours (paper)',
    3: 'Table 3: actual delay 100 ms, assumed delay off by a percentage; RMS error (deg); ours (paper)',
}


def run_table(
    table: int, *, torque_policy: str = 'abort', gains: str = 'table', variants: bool = False,
    sensing: Sensing | None = None, estimation: EstimatorConfig | None = None,
) -> tuple[list[Cell], list[RunResult]]:
    """Simulate every cell of ``table`` with the gains in ``config/``, batched.

    Args:
        table: 1, 2 or 3.
        torque_policy: ``abort`` (the paper: a trial that touches a limit ends) or ``clamp``.
        gains: Tables 2 and 3: one of :data:`~delay_control.configs.GAIN_SETS` or a parameter file's path; the gains are
            fixed for the whole table.
        variants: Table 3: add the other reading of its -100 % row (the CTR law with ``tau_hat = 0``).
        sensing: Run every cell with this sensing model (``None``: as the configuration says; off there).
        estimation: Run every compensated cell with the predictor following the online delay estimate, starting
            from the cell's assumed delay (Table 3: the row's wrong one).

    """
    base = configs.table_base(table, gains)
    cells = table_cells(table, base, variants=variants)
    exps = [c.experiment.with_controller(torque_policy=torque_policy) for c in cells]
    if sensing is not None:
        exps = [replace(e, sensing=sensing) for e in exps]
    if estimation is not None:
        exps = [replace(e, estimation=estimation) for e in exps]
    return cells, Engine().simulate(exps)


def auto_target(cells: Sequence[Cell], fixed: Sequence[RunResult], auto: Sequence[RunResult],
                tolerance: float = 0.10) -> str:
    """Whether every compensated cell run with estimation completes within ``tolerance`` of its column's nominal
    cell (``tau_hat = tau``, fixed) RMS on both links: the line ``sweep --assumed-delay auto`` prints.

    Table 3's -100 % rows (the traditional laws; the CTR law from ``tau_hat = 0``) are outside the target's
    -90..+100 %: the second is said beside it.
    """
    nominal = {c.controller: r for c, r in zip(cells, fixed) if c.key == 0 and not c.variant}
    worst, where, failed, outside = 0.0, '', [], []
    for c, r in zip(cells, auto):
        if not r.experiment.controller.compensated or c.controller not in nominal:
            continue
        if c.key <= -100:
            ratio = '/'.join(f'{r.rms_deg[j] / nominal[c.controller].rms_deg[j] - 1:+.0%}' for j in (0, 1))
            outside.append(f'{LABELS[c.controller]} from tau_hat = 0: ' + ('aborted' if not r.ok else ratio))
            continue
        if not r.ok:
            failed.append(f'{LABELS[c.controller]} {c.key:+g}')
            continue
        for link in (0, 1):
            off = r.rms_deg[link] / nominal[c.controller].rms_deg[link] - 1.0
            if abs(off) > abs(worst):
                worst, where = off, f'{LABELS[c.controller]} {c.key:+g}{" (" + c.variant + ")" if c.variant else ""} ' \
                                    f'link{link + 1}'
    met = not failed and abs(worst) <= tolerance
    return (f'  target {"MET" if met else "NOT MET"}: with estimation every compensated cell completes within '
            f'{tolerance:.0%} of its nominal cell\'s RMS: worst {worst:+.3%} ({where or "-"}); '
            f'failed: {", ".join(failed) or "none"}' + (f' (outside the target: {"; ".join(outside)})' if outside
                                                        else ''))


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


def gain_margins(cells: Sequence[Cell], *, top: float = 16.0, points: int = 33) -> list[float]:
    """Per cell, its gain margin (:func:`delay_control.core.tune.gain_margins`), run on the study engine."""
    return core_margins([c.experiment for c in cells], top=top, points=points, run=Engine().simulate)


def figures(out_dir: Any, table: int, rows_: Sequence[dict[str, Any]]) -> list[Any]:
    """Draw Table 1's 100 ms runs as the paper's Figs. 2-3, and ``rows_`` beside the paper's; return the files."""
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
