"""``study SPEC.yaml``: a robustness study on the engine (embedded, or a Dask cluster); ``study summary DIR``."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path
from typing import Any

from delay_control.cli import flags
from delay_control.core.errors import ConfigError
from delay_control.core.laws import KINDS
from delay_control.progress import Progress


def _doc(args: argparse.Namespace) -> dict[str, Any]:
    """The spec file's document with the flags' overrides (they count in its hash)."""
    from delay_control.study.spec import read  # noqa: PLC0415 -- the study package loads on use

    path = Path(args.target[0])
    doc = read(path)
    if not isinstance(doc, dict):
        raise ConfigError(f'{path}: a study spec is a mapping, got {type(doc).__name__}')
    for key in ('controllers', 'duration', 'torque_policy', 'chunk_size', 'config'):
        value = getattr(args, key)
        if value is not None:
            doc[key] = str(value) if key == 'config' else value
    return doc


def cmd_study(args: argparse.Namespace) -> int:
    """Run a study, or summarise one (``study summary DIR``)."""
    from delay_control.study import engine, plan, results  # noqa: PLC0415 -- dask and pyarrow load on use
    from delay_control.study import spec as study_spec  # noqa: PLC0415 -- as above

    if args.target[0] == 'summary':
        if len(args.target) != 2:
            raise ConfigError('usage: delay-control study summary RESULTS_DIR')
        print(results.summary(Path(args.target[1])))
        return 0
    if len(args.target) != 1:
        raise ConfigError(f'one spec file, got {" ".join(args.target)} (or: study summary RESULTS_DIR)')
    path = Path(args.target[0])
    try:
        spec = study_spec.from_dict(_doc(args), base_dir=path.parent, max_runs=args.max_runs)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from None
    out = args.out or path.with_suffix('')
    todo = results.prepare(out, spec, resume=args.resume)
    runs_left = sum(min(spec.chunk_size, spec.runs - c * spec.chunk_size) for c in todo)
    study_plan = plan.SpecPlan.of(spec)
    t0 = time.perf_counter()
    failed = 0
    before = spec.runs - runs_left
    name = f'study {spec.name or path.stem}' + (f' ({before} runs done before)' if before else '')
    try:
        with engine.Engine(args.scheduler) as eng, Progress(name, total=runs_left, unit='runs',
                                                             quiet=args.quiet) as bar:
            def done(summary: dict[str, Any]) -> None:
                nonlocal failed
                failed += summary['failed']
                bar.update(summary['runs'], failed=failed)

            if not args.quiet:
                print(f'study: {spec.runs} runs in {spec.chunks} chunks of {spec.chunk_size}, {len(todo)} to run '
                      f'({eng.where}), into {out}', file=sys.stderr)
            eng.run(study_plan, todo, str(out), done)
    except KeyboardInterrupt:
        # counted once the engine is closed: the chunks that were running when Ctrl-C came are finished by then
        left = len(results.remaining(out, spec.chunks))
        print(f'study: interrupted; {spec.chunks - left} of {spec.chunks} chunks are written in {out} '
              f'(--resume completes the study)', file=sys.stderr)
        raise
    if not args.quiet:
        print(f'study: {runs_left} runs in {time.perf_counter() - t0:.1f} s, {failed} failed', file=sys.stderr)
    if args.csv:
        n = results.write_csv(out, args.csv)
        if not args.quiet:
            print(f'wrote {args.csv} ({n} rows)', file=sys.stderr)
    if args.figures:
        from delay_control.study import figures  # noqa: PLC0415 -- matplotlib loads on use

        for p in figures.draw(out, args.figures):
            if not args.quiet:
                print(f'wrote {p}', file=sys.stderr)
    print(results.summary(out))
    return 0


def add_subcommands(sub: Any) -> None:
    """Add ``study`` to the subparsers action ``sub``."""
    p = sub.add_parser('study', help='a robustness study: axes over any parameter, as grids or Monte Carlo draws, '
                                     'run in chunks on Dask (embedded, or a cluster); or: study summary DIR')
    p.add_argument('target', nargs='+', metavar='SPEC.yaml | summary DIR',
                   help='the study spec (README, "Studies"), or "summary" and a results directory')
    p.add_argument('--out', type=Path, metavar='DIR',
                   help='results directory (default: the spec\'s path without .yaml)')
    p.add_argument('--resume', action='store_true', help='complete an interrupted study (its spec unchanged)')
    p.add_argument('--csv', type=Path, metavar='FILE', help='also write every row to FILE (for small studies)')
    p.add_argument('--figures', type=Path, metavar='DIR', help='draw heat maps (2-D grids) or histograms and CDFs '
                                                             '(Monte Carlo) into DIR')
    p.add_argument('--scheduler', metavar='ADDRESS', help='a Dask scheduler (tcp://HOST:8786; default '
                                                         '$DASK_SCHEDULER_ADDRESS, else embedded in this process)')
    p.add_argument('--max-runs', type=int, metavar='N', help='raise (or lower) the limit on runs (default 10^6)')
    p.add_argument('--chunk-size', type=int, metavar='N', help='runs per task (overrides the spec; default 500)')
    p.add_argument('--controllers', nargs='+', choices=KINDS, help='overrides the spec\'s controllers')
    p.add_argument('--config', type=Path, help='the base parameter file (overrides the spec\'s)')
    flags.add(p, 'duration', 'torque_policy', duration={'help': 'length of each run, s (overrides the spec)'})
    flags.add(p, 'quiet')
    p.set_defaults(func=cmd_study)
