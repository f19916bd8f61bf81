"""The offline subcommands: ``sim`` (one closed loop), ``sweep`` (a paper table), ``tune`` (gains into config/)."""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from delay_control import configs
from delay_control.core.laws import LABELS
from delay_control.tables import formats, shape, tuning
from delay_control.tables import runs as table_runs
from delay_control.cli import flags
from delay_control.cli import run as ros
from delay_control.core import backend
from delay_control.core.laws import KINDS
from delay_control.core.errors import DelayControlError
from delay_control.core.delay_estimator import EstimatorConfig
from delay_control.core.sensing import Sensing
from delay_control.core.simulate import Experiment, RunResult, simulate
from delay_control.progress import Progress
from delay_control.study.engine import Engine


def _experiment(args: argparse.Namespace) -> Experiment:
    cfg = configs.load(args.config or configs.default_config())
    return configs.experiment_with(cfg, **flags.experiment_flags(args))


def _describe(res: RunResult) -> str:
    e = res.experiment
    status = ('completed' if res.ok else f'ABORTED at t = {res.aborted_at:.3f} s (torque limit)' if res.aborted
              else f'touched a torque limit {res.limit_hits} times (clamped)')
    return '\n'.join([
        f'controller {e.controller.kind}, delay {e.delay * 1e3:g} ms, assumed {e.controller.assumed_delay * 1e3:g} ms, '
        f'{e.duration:g} s at {e.rate_hz:g} Hz: {status}'
        + (f'\n  delay estimated online: tau_hat {e.controller.assumed_delay * 1e3:g} -> {res.tau_hat_final * 1e3:g} ms'
           if res.tau_hat_final is not None else ''),
        f'  RMS error       link1 {res.rms_deg[0]:8.4f} deg   link2 {res.rms_deg[1]:8.4f} deg',
        f'  max |error|     link1 {res.max_deg[0]:8.4f} deg   link2 {res.max_deg[1]:8.4f} deg',
        f'  peak |torque|   link1 {res.peak_torque[0]:8.3f} N m   link2 {res.peak_torque[1]:8.3f} N m',
    ])  # fmt: skip


def cmd_sim(args: argparse.Namespace) -> int:
    """One closed loop offline."""
    res = simulate(_experiment(args))[0]
    if args.json:
        print(json.dumps({'rows': [res.to_row()]}, indent=2))
    else:
        print(_describe(res))
    return 0 if res.ok or res.experiment.controller.torque_policy == 'clamp' else 1


def _sensing(args: argparse.Namespace) -> Sensing | None:
    """The sensing model the sweep flags ask for, or ``None`` (the configuration's: off)."""
    if not args.sensing:
        if args.velocity_filter or args.torque_noise or args.ripple:
            raise DelayControlError('--velocity-filter, --torque-noise and --ripple need --sensing')
        return None
    ripple = args.ripple or [0.0, 0.0, 0.0, 0.0]
    return Sensing(enabled=True, velocity_filter=args.velocity_filter or 0.0,
                   torque_noise=tuple(args.torque_noise or (0.0, 0.0)), ripple_amplitude=tuple(ripple[:2]),
                   ripple_cycles=tuple(ripple[2:]))  # fmt: skip


def cmd_sweep(args: argparse.Namespace) -> int:
    """A whole table of the paper, batched, beside the paper's numbers."""
    sensing = _sensing(args)
    if args.gains not in configs.GAIN_SETS:
        args.gains = str(configs.gains_file(args.gains))  # rows and titles name the file that ran
    if args.assumed_delay not in (None, 'auto'):
        raise DelayControlError('sweep --assumed-delay takes auto only (the tables set every cell\'s assumed delay)')
    if args.through_ros:
        if args.assumed_delay == 'auto':
            raise DelayControlError('sweep --assumed-delay auto runs offline; not with --through-ros')
        return ros.cmd_sweep_through_ros(args, sensing)
    t0 = time.perf_counter()
    table = args.table
    sets = [args.gains] if table == 1 else [args.gains, *(g for g in configs.GAIN_SETS if g != args.gains)]
    batches = [(g, s) for g in sets for s in ([sensing, None] if sensing else [None])]
    done: dict[tuple[str, bool], tuple[list, list]] = {}
    failed = 0
    with Progress(f'sweep table {table}', unit='cells', quiet=args.quiet) as bar:
        for g, s in batches:
            cells, results = table_runs.run_table(table, torque_policy=args.torque_policy, gains=g,
                                                  variants=table == 3, sensing=s)
            done[(g, s is not None)] = (cells, results)
            bar.total = bar.total or len(cells) * len(batches)
            failed += sum(not r.ok for r in results)
            bar.update(len(cells), failed=failed)
    runs = [(g, *done[(g, sensing is not None)]) for g in sets]
    ideal = [done[(g, False)][1] for g in sets] if sensing else [None] * len(sets)
    n = sum(len(c) for c, _ in done.values())
    if not args.quiet:
        print(f'table {table}: {n} runs in {time.perf_counter() - t0:.2f} s ({backend.BACKEND} kernels)',
              file=sys.stderr)
    gains, cells, results = runs[0]
    rows = table_runs.rows(cells, results, table, gains)
    for i, ((g, c, r), ref) in enumerate(zip(runs, ideal)):
        title = table_runs.TITLES[table]
        if table != 1:
            title += f'\ngains fixed for the whole table: {configs.describe_gains(g)}'
        if sensing:
            title += f'\nsensing model on (ours with it / the ideal plant (paper)): {sensing.to_row()}'
        print(('\n' if i else '') + formats.format_table(table, c, r, title=title, ideal=ref))
        print(shape.format_shape(table_runs.rows(c, r, table, g), LABELS))
        if args.margins:
            print(formats.format_margins(c, table_runs.gain_margins(c)))
    if args.assumed_delay == 'auto':
        rows += _sweep_auto(args, runs)
    if args.json:
        Path(args.json).write_text(formats.to_json(rows), encoding='utf-8')
    if args.csv:
        Path(args.csv).write_text(formats.to_csv(rows), encoding='utf-8')
    if args.figures:
        for path in table_runs.figures(args.figures, table, rows):
            if not args.quiet:
                print(f'wrote {path}', file=sys.stderr)
    return 0


def cmd_tune(args: argparse.Namespace) -> int:
    """Find gains for a table's cells (see README, "Tuning")."""
    with Progress('tune', unit='runs', quiet=args.quiet) as bar:
        def progress(runs: int, what: str, best: float) -> None:
            bar.update(runs, tuning=what, best=f'{best:.4f} deg' if math.isfinite(best) else 'none admissible yet')

        with Engine(args.scheduler) as engine:
            if args.scheduler:
                engine.client()  # an unreachable scheduler is one line before anything runs
            if args.default:
                if args.delays:
                    raise DelayControlError('tune --default is at 50 ms; --delays is for --table 1')
                out = tuning.tune_default(controllers=args.controllers, rounds=args.rounds, write=args.write,
                                          progress=progress, engine=engine)
            else:
                out = tuning.tune_table(args.table, controllers=args.controllers, delays_ms=args.delays,
                                        rounds=args.rounds, write=args.write, progress=progress, engine=engine)
    text = json.dumps({'rows': out}, indent=2)
    if args.json:
        Path(args.json).write_text(text, encoding='utf-8')
    print(text)
    return 0 if all(r['admissible'] for r in out) else 1


def _sweep_auto(args: argparse.Namespace, runs: list[tuple[str, list, list]]) -> list[dict[str, Any]]:
    """``--assumed-delay auto``: the table again with the predictor following the online estimate, beside fixed."""
    out: list[dict[str, Any]] = []
    for g, cells, fixed in runs:
        t0 = time.perf_counter()
        _, auto = table_runs.run_table(args.table, torque_policy=args.torque_policy, gains=g,
                                       variants=args.table == 3, estimation=EstimatorConfig())
        if not args.quiet:
            print(f'table {args.table} with estimation: {len(cells)} runs in {time.perf_counter() - t0:.2f} s '
                  '(stepped from Python)', file=sys.stderr)
        title = (table_runs.TITLES[args.table].replace('ours (paper)', 'with the delay estimated online (auto) / '
                                                       'assumed delay fixed (paper)')
                 + '\neach compensated cell starts from its assumed delay and follows the estimate'
                 + f'\ngains fixed for the whole table: {configs.describe_gains(g)}')
        print('\n' + formats.format_table(args.table, cells, auto, title=title, ideal=fixed))
        print(table_runs.auto_target(cells, fixed, auto))
        if g == runs[0][0]:
            out = table_runs.rows(cells, auto, args.table, g)
    return out


def add_subcommands(sub: Any) -> None:
    """Add sim, sweep and tune to the subparsers action ``sub``."""
    p = sub.add_parser('sim', help='one closed loop offline; print its metrics')
    flags.add(p, *flags.EXPERIMENT)
    p.add_argument('--json', action='store_true', help='print the JSON rows instead of text')
    p.set_defaults(func=cmd_sim)

    p = sub.add_parser('sweep', help="one of the paper's tables, batched, beside the paper's numbers")
    p.add_argument('--table', type=int, choices=(1, 2, 3), required=True)
    p.add_argument('--json', metavar='FILE', help='write the JSON rows here')
    p.add_argument('--csv', metavar='FILE', help='write a CSV here')
    flags.add(p, 'torque_policy', torque_policy={'default': 'abort', 'help': 'abort (the paper, default) or clamp'})
    p.add_argument('--gains', default='table', metavar='{table,nominal,FILE}',
                   help="Tables 2, 3: the gains fixed for the table: its own file (default; the gains the paper's "
                        "results imply), Table 1's 100 ms gains, or a parameter file of the same layout (e.g. "
                        "config/table3_low_alpha.yaml); the table's own and Table 1's are printed too, the one named "
                        "here goes to --json/--csv (and runs through ROS with --through-ros)")
    p.add_argument('--figures', metavar='DIR', type=Path,
                   help="draw figures into DIR: Table 1's 100 ms runs as the paper's Figs. 2-3, and our RMS beside "
                        "the paper's for this table")
    p.add_argument('--margins', action='store_true',
                   help='also find how near each cell is to instability (its gain margin) and rank that against the '
                        "paper's errors")
    p.add_argument('--sensing', action='store_true',
                   help="run with the plant's sensing model (resolver of 614,400 counts/rev, backward-difference "
                        'velocity), beside the ideal plant')
    p.add_argument('--velocity-filter', type=float, metavar='S',
                   help='with --sensing: velocity filter time constant, s')
    p.add_argument('--torque-noise', type=float, nargs=2, metavar=('N1', 'N2'),
                   help='with --sensing: white torque noise std per link, N m')
    p.add_argument('--ripple', type=float, nargs=4, metavar=('A1', 'A2', 'C1', 'C2'),
                   help='with --sensing: torque ripple amplitude per link (N m) and cycles per revolution')
    flags.add(p, 'quiet', quiet={'help': 'no progress or file lines on stderr'})
    flags.add(p, 'assumed_delay', assumed_delay={
        'help': 'auto: also run the table with the predictor following the delay estimated online (each cell '
                'starting from its assumed delay), beside the fixed one; --json/--csv get those rows too'})
    p.add_argument('--through-ros', action='store_true',
                   help='run every cell through the ROS nodes (lockstep, one bag per cell), beside the offline numbers '
                        '(with --sensing: the plant node runs the sensing model, the offline numbers too)')
    ros.add_through_ros_flags(p)
    p.set_defaults(func=cmd_sweep)

    p = sub.add_parser('tune', help="find gains for a table's cells, or the default config, with margins (batched)")
    which = p.add_mutually_exclusive_group(required=True)
    which.add_argument('--table', type=int, choices=(1, 2, 3))
    which.add_argument('--default', action='store_true',
                       help='config/default.yaml: 50 ms, with margins for a loop through ROS (delay +-15%% for 40 s)')
    p.add_argument('--controllers', nargs='+', choices=KINDS, help='only these (default: the table\'s)')
    p.add_argument('--delays', nargs='+', type=float, metavar='MS', help='Table 1: only these delays, ms')
    p.add_argument('--rounds', type=int, default=2, help='coordinate-descent rounds (default 2)')
    p.add_argument('--write', action='store_true', help='update the gains in config/ (--default: default.yaml)')
    p.add_argument('--json', metavar='FILE', help='write the results here too')
    p.add_argument('--scheduler', metavar='ADDRESS',
                   help="run the candidates' batches on a Dask cluster (tcp://HOST:8786; default: in this process)")
    flags.add(p, 'quiet')
    p.set_defaults(func=cmd_tune)

