"""Benchmark of ``delay-control run``: wall clock and lockstep, a process per node and one process.

For each of the four runs: wall time (total, and of the experiment itself), CPU seconds
per process (utime + stime from /proc just before it is stopped), messages recorded per
second of the experiment, messages lost (published minus recorded, per the nodes' exact
counts) and the bag's size.

    .venv/bin/python bench/bench_run.py [--duration 20] [--out DIR] [--only wall|lockstep]

Torques are clamped rather than aborted (``torque_policy: clamp``), so that a busy
machine's timing cannot end a wall-clock run early.  Every process gets a private ROS
domain and localhost discovery (``delay_control.ros_env``).
"""

from __future__ import annotations

import argparse
import resource
import sys
import tempfile
import time
from pathlib import Path

# the checkout's package, not an older installed copy (the children import the same one)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from delay_control import configs
from delay_control.run.orchestrator import Orchestrator
from delay_control.run.plan import make_plan


def _config(out: Path) -> Path:
    cfg = configs.override(configs.load(configs.default_config()), 'predictor_controller', torque_policy='clamp')
    path = out / 'bench_config.yaml'
    configs.write(path, cfg, 'bench_run.py: config/default.yaml with torque_policy clamp')
    return path


def _bag_bytes(bag: Path) -> int:
    return sum(p.stat().st_size for p in bag.rglob('*') if p.is_file())


def bench(clock: str, single: bool, duration: float, out: Path, config: Path) -> dict[str, object]:
    """One run; its figures."""
    name = f'{clock}_{"single" if single else "multi"}'
    plan = make_plan(config=config, clock=clock, duration=duration, processes='one' if single else 'node',
                     out=out / name)
    self0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.perf_counter()
    outcome = Orchestrator(plan, log=lambda line: print(f'  {line}', file=sys.stderr, flush=True)).run()
    wall = time.perf_counter() - t0
    self1 = resource.getrusage(resource.RUSAGE_SELF)
    recorded = sum(outcome.recorded.values())
    lost = sum(max(n - outcome.recorded.get(t, 0), 0) for t, n in outcome.published.items())
    return {
        'run': name, 'status': outcome.status, 'wall_s': wall, 'experiment_s': outcome.run_s,
        'connect_s': outcome.connect_s,
        'cpu_s': {**outcome.cpu_s,
                  'orchestrator': (self1.ru_utime - self0.ru_utime) + (self1.ru_stime - self0.ru_stime)},
        'recorded': recorded, 'recorded_per_s': recorded / outcome.run_s if outcome.run_s else 0.0,
        'lost': lost, 'bag_mb': _bag_bytes(plan.bag) / 1e6,
        'per_topic': {t: (outcome.recorded.get(t, 0), n) for t, n in sorted(outcome.published.items())},
        'error': str(outcome.error) if outcome.error else '',
    }


def main() -> int:
    """Run the benchmark and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--duration', type=float, default=20.0)
    p.add_argument('--out', type=Path)
    p.add_argument('--only', choices=('wall', 'lockstep'))
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_run_'))
    out.mkdir(parents=True, exist_ok=True)
    config = _config(out)
    results = []
    for clock in ('wall', 'lockstep'):
        if args.only and clock != args.only:
            continue
        for single in (False, True):
            print(f'{clock}, {"one process" if single else "a process per node"}, {args.duration:g} s ...',
                  file=sys.stderr, flush=True)
            results.append(bench(clock, single, args.duration, out, config))
    print(f'\ndelay-control run benchmark: {args.duration:g} s per run; bags under {out}')
    for r in results:
        cpu = r['cpu_s']
        total = sum(cpu.values())
        print(f'\n{r["run"]}: {r["status"]}{"  (" + r["error"].splitlines()[0] + ")" if r["error"] else ""}')
        print(f'  wall time        {r["wall_s"]:.2f} s total, experiment {r["experiment_s"]:.2f} s, '
              f'connect {r["connect_s"]:.2f} s')
        print('  CPU s/process    ' + ', '.join(f'{k} {v:.2f}' for k, v in cpu.items()) + f'  (sum {total:.2f})')
        print(f'  recorded         {r["recorded"]} messages, {r["recorded_per_s"]:.0f} per second of experiment')
        per_topic = ', '.join(f'{t} {rec}/{pub}' for t, (rec, pub) in r['per_topic'].items())
        print(f'  lost             {r["lost"]}  ({per_topic})')
        print(f'  bag              {r["bag_mb"]:.2f} MB')
    return 0 if all(r['status'] == 'completed' for r in results) else 1


if __name__ == '__main__':
    raise SystemExit(main())
