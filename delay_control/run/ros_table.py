"""A paper table through the ROS stack (``delay-control sweep --table N --through-ros``).

Every cell becomes a lockstep run of the table's config file plus the cell's overrides, one bag per
cell; its RMS error is printed beside the paper's and the offline core's for the very same experiment
(in lockstep the two agree to rounding).
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import fields, replace
from pathlib import Path
from typing import Any

from delay_control import configs, params
from delay_control.core.errors import ConfigError
from delay_control.core.experiments import Cell, table_cells
from delay_control.core.laws import LABELS
from delay_control.core.sensing import Sensing
from delay_control.core.simulate import Experiment, simulate
from delay_control.progress import Progress
from delay_control.run.plan import RunPlan, make_plan


def cell_plan(table: int, cell: Cell, out: Path, *, duration: float | None, clock: str, single_process: bool,
              torque_policy: str | None = None, sensing: Sensing | None = None) -> tuple[RunPlan, Experiment]:
    """The run of one cell and the offline experiment it must reproduce (``sensing``: the plant's, as ``--sensing``).

    Raises:
        ConfigError: The cell does not translate into node parameters exactly.

    """
    exp = cell.experiment
    if duration is not None:
        exp = replace(exp, duration=duration)
    if torque_policy is not None:
        exp = exp.with_controller(torque_policy=torque_policy)
    if sensing is not None:
        exp = replace(exp, sensing=sensing)
    spec = exp.controller
    path = configs.table_config(table, exp.delay * 1000.0 if table == 1 else None)
    ctrl: dict[str, Any] = {'b_scale_percent': spec.b_scale_percent, 'torque_policy': spec.torque_policy}
    # the cell's own gains, wherever they came from (the table's file, Table 1's, sweep --gains FILE)
    ctrl.update({f'{spec.kind}.{g}': list(v) for g, v in spec.gains.items()})
    name = f'{cell.controller}_{cell.key:+g}'.replace('+', 'p').replace('-', 'm')
    plan = make_plan(config=path, controller=spec.kind, delay=exp.delay, assumed_delay=spec.assumed_delay,
                     duration=exp.duration, clock=clock, processes='one' if single_process else 'node', out=out / name,
                     overrides={'predictor_controller': ctrl, 'plant_sim': sensing_params(exp.sensing)})
    back = params.experiment(plan.config)
    if replace(back, label=exp.label) != exp:
        raise ConfigError(f'table {table} cell {cell.controller} {cell.key:g}: its node parameters do not give '
                          f'the same experiment:\n  cell:   {exp}\n  params: {back}')
    return plan, exp


_HEADER = (f'{"controller":>10} {"key":>7} | {"paper RMS l1, l2":>17} | {"offline RMS l1, l2":>17} | '
           f'{"ROS RMS l1, l2":>17} | status')


def key_label(cell: Cell, exp: Experiment) -> str:
    """The row of a cell; Table 3's -100 % row names the controller it runs, as the offline sweep's table does."""
    label = f'{cell.key:+g}'
    if exp.controller.kind != cell.controller:
        label += f' ({LABELS.get(exp.controller.kind, exp.controller.kind)}: Table 1 gains)'
    return label


def sensing_params(sensing: Sensing) -> dict[str, Any]:
    """``plant_sim``'s ``sensing.*`` parameters of a model (off: none, the configuration's stand)."""
    if not sensing.enabled:
        return {}
    return {f'sensing.{f.name}': list(v) if isinstance(v := getattr(sensing, f.name), tuple) else v
            for f in fields(Sensing)}


def _fmt(v: Any) -> str:
    return f'{v:.4f}' if isinstance(v, float) and math.isfinite(v) else '-'


def run_table(
    table: int, *, duration: float | None = None, out: Path | None = None, clock: str = 'lockstep',
    single_process: bool = True, torque_policy: str | None = None, sensing: Sensing | None = None,
    startup_timeout: float = 60.0, quiet: bool = False, gains: str = 'table',
) -> tuple[int, list[dict[str, Any]]]:
    """Run every cell of ``table``; print the rows; return the exit code and the rows.

    The code is 0 if every cell ran as offline, 1 if one did not, 130 after Ctrl-C (the rows so far).
    ``sensing``: the plant's sensing model (``None``: the configuration's, off); ``out``: default
    ``runs/table<N>_<time>``; ``gains``: as ``sweep --gains`` (:func:`delay_control.configs.table_base`).
    """
    from delay_control.run import summary as summ  # noqa: PLC0415 -- rclpy is loaded only for a run through ROS
    from delay_control.run.orchestrator import Orchestrator  # noqa: PLC0415 -- as above

    out = out or Path('runs') / time.strftime(f'table{table}_%Y%m%d-%H%M%S')
    cells = table_cells(table, configs.table_base(table, gains))
    # every cell checked before anything starts
    plans = [cell_plan(table, c, Path(out), duration=duration, clock=clock, single_process=single_process,
                       torque_policy=torque_policy, sensing=sensing) for c in cells]
    offline = simulate([exp for _, exp in plans])
    rows: list[dict[str, Any]] = []
    lines: list[str] = []
    code = problems = 0
    if not quiet:
        print(f'table {table} through ROS ({clock}, {"one process" if single_process else "a process per node"}): '
              f'{len(cells)} cells, bags under {out}', file=sys.stderr, flush=True)
    with Progress(f'sweep table {table} through ROS', total=len(cells), unit='cells', quiet=quiet) as bar:
        for cell, (plan, exp), off in zip(cells, plans, offline):
            outcome = Orchestrator(plan, startup_timeout=startup_timeout, log=lambda _line: None, quiet=True).run()
            s = summ.build(plan, outcome)
            ros = s.get('error_deg', {}).get('rms') or [math.nan, math.nan]
            aborted = outcome.error is not None and 'abort' in outcome.error.reason
            if outcome.status == 'interrupted':
                summ.write(s, plan.out)
                bar.close()
                print('\n'.join([_HEADER, *lines]))
                print('interrupted', file=sys.stderr)
                return 130, rows
            status = outcome.status if not aborted else f'aborted ({"offline too" if off.aborted else "NOT offline"})'
            lossy = outcome.status == 'completed' and not s.get('lossless')
            if lossy:
                status += ', MESSAGE LOSS'
            if lossy or not (outcome.status == 'completed' or (aborted and off.aborted)):
                code = 1
                problems += 1
            row = {'table': table, 'controller': cell.controller, 'ran': exp.controller.kind, 'key': cell.key,
                   'delay_ms': exp.delay * 1e3, 'assumed_delay_ms': exp.controller.assumed_delay * 1e3,
                   'b_scale_percent': exp.controller.b_scale_percent, 'duration_s': exp.duration,
                   'gain_set': str(gains), 'gains': {g: list(v) for g, v in exp.controller.gains.items()},
                   'paper_rms_deg': list(cell.paper_rms), 'offline_rms_deg': list(off.rms_deg),
                   'offline_aborted': off.aborted, 'ros_rms_deg': ros,
                   'ros_max_deg': s.get('error_deg', {}).get('max'), 'status': outcome.status,
                   'reason': outcome.error.reason if outcome.error else None, 'lossless': s.get('lossless'),
                   'bag': str(plan.bag)}
            rows.append(row)
            summ.write(s, plan.out)
            lines.append(f'{LABELS.get(cell.controller, cell.controller):>10} {key_label(cell, exp):>7} | '
                         f'{cell.paper_rms[0]:8.3f} {cell.paper_rms[1]:8.3f} | '
                         f'{_fmt(off.rms_deg[0]):>8} {_fmt(off.rms_deg[1]):>8} | '
                         f'{_fmt(ros[0]):>8} {_fmt(ros[1]):>8} | {status}')
            bar.update(1, problems=problems, last=f'{LABELS.get(cell.controller, cell.controller)} '
                                                  f'{key_label(cell, exp)} {status}')
    print('\n'.join([_HEADER, *lines]), flush=True)
    return code, rows
