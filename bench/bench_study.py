"""What the study engine costs and gains: embedded against today's batched path, 2 workers against 1, a big study.

    .venv/bin/python bench/bench_study.py [--runs 2000] [--big 100000] [--tasks 200] [--skip-big]

1. The same cells (a 2-D grid of 20 s runs, delay x B, Table 2's gains), runs per second: the embedded
   engine (``study``: chunks of 500 as dask tasks on threads, rows to Parquet) against the batched core
   (the experiments built the same way, then one ``simulate`` call over the cores: today's ``sweep`` path).
2. The same study on a ``LocalCluster`` of 1 and of 2 worker processes (one thread each): the speed-up.
3. A ``--big``-run 2-D study (20 s runs), embedded: wall time, and peak RSS of this process (client and
   worker in one).
4. Per-task overhead on a 2-process ``LocalCluster``: ``--tasks`` tasks of one 10-step run each, wall time
   per task beyond the runs' own time.

Every cluster listens on 127.0.0.1; all are closed before the script ends.  The figures are of one run of
the script on whatever else the machine was doing (``uptime`` is printed before and after).
"""

from __future__ import annotations

import argparse
import os
import resource
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from delay_control.core.simulate import simulate
from delay_control.study import engine, results
from delay_control.study import spec as study_spec
from delay_control.study.plan import SpecPlan


def grid_doc(runs: int, duration: float = 20.0, chunk: int = 500) -> dict:
    """A delay x B grid of about ``runs`` runs (PD+CTR, Table 2's gains)."""
    n = max(1, int(round(runs ** 0.5)))
    m = max(1, runs // n)
    return {'name': f'bench {n}x{m}', 'config': 'table2.yaml', 'controllers': ['pd_ctr'], 'duration': duration,
            'grid': {'delay': {'range': [0.02, 0.2], 'count': n}, 'b_scale_percent': {'range': [-50, 100], 'count': m}},
            'chunk_size': chunk, 'max_runs': 10**7}


def run_study(doc: dict, eng: engine.Engine, tmp: Path) -> tuple[float, int]:
    """Wall time of the whole study (spec, chunks, files), and its runs."""
    out = tmp / f'study-{time.monotonic_ns()}'
    t0 = time.perf_counter()
    spec = study_spec.from_dict(doc)
    todo = results.prepare(out, spec, resume=False)
    eng.run(SpecPlan.of(spec), todo, str(out))
    wall = time.perf_counter() - t0
    shutil.rmtree(out)
    return wall, spec.runs


def batched(doc: dict) -> tuple[float, int]:
    """Today's path: build every experiment, one batched ``simulate`` over the cores."""
    t0 = time.perf_counter()
    spec = study_spec.from_dict(doc)
    exps = [e for _, _, e in SpecPlan.of(spec).experiments(0, spec.runs)]
    simulate(exps)
    return time.perf_counter() - t0, spec.runs


def local_cluster(n: int) -> tuple[object, object]:
    from distributed import Client, LocalCluster  # noqa: PLC0415 -- the study extra, only here

    lc = LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host='127.0.0.1',
                      dashboard_address='127.0.0.1:0')
    return lc, Client(lc)


def cpu() -> float:
    """CPU seconds of this process so far, every thread."""
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


def rss_mib() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--runs', type=int, default=2000, help='runs of figures 1 and 2')
    ap.add_argument('--big', type=int, default=100_000, help='runs of figure 3')
    ap.add_argument('--tasks', type=int, default=200, help='tasks of figure 4')
    ap.add_argument('--skip-big', action='store_true')
    args = ap.parse_args()
    print(f'uptime before: {os.popen("uptime").read().strip()}')
    tmp = Path(tempfile.mkdtemp(prefix='bench_study_'))
    try:
        doc = grid_doc(args.runs, chunk=max(100, args.runs // 16))  # enough chunks for 2 workers
        with engine.Engine() as eng:
            run_study(grid_doc(8, 1.0, 4), eng, tmp)  # warm: imports, kernels, the embedded cluster
            c0 = cpu()
            emb, n = run_study(doc, eng, tmp)
            emb_cpu = cpu() - c0
        c0 = cpu()
        bat, _ = batched(doc)
        bat_cpu = cpu() - c0
        print(f'1. {n} runs of 20 s: embedded engine {n / emb:.1f} runs/s ({emb:.1f} s), batched core '
              f'{n / bat:.1f} runs/s ({bat:.1f} s): overhead {emb / bat:.3f}x; CPU {emb_cpu:.1f} s against '
              f'{bat_cpu:.1f} s: {emb_cpu / bat_cpu:.3f}x (less sensitive to what else runs)')
        walls = {}
        for workers in (1, 2):
            lc, client = local_cluster(workers)
            try:
                with engine.Engine(client=client) as eng:
                    run_study(grid_doc(8, 1.0, 4), eng, tmp)
                    walls[workers], _ = run_study(doc, eng, tmp)
            finally:
                client.close()
                lc.close()
        print(f'2. LocalCluster, {n} runs: 1 worker {walls[1]:.1f} s, 2 workers {walls[2]:.1f} s: '
              f'speed-up {walls[1] / walls[2]:.2f}x')
        if not args.skip_big:
            before = rss_mib()
            with engine.Engine() as eng:
                wall, big = run_study(grid_doc(args.big), eng, tmp)
            print(f'3. {big} runs of 20 s embedded: {wall:.0f} s wall ({big / wall:.0f} runs/s), peak RSS '
                  f'{rss_mib():.0f} MiB (before it: {before:.0f} MiB)')
        lc, client = local_cluster(2)
        try:
            with engine.Engine(client=client) as eng:
                tiny = {**grid_doc(args.tasks, 0.01, 1), 'chunk_size': 1}
                run_study({**tiny, 'name': 'warm'}, eng, tmp)
                wall, tasks = run_study(tiny, eng, tmp)
                worker_rss = client.run(lambda: resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
        finally:
            client.close()
            lc.close()
        print(f'4. {tasks} tasks of one 10-step run on a 2-process LocalCluster: {1e3 * wall / tasks:.1f} ms per '
              f'task of wall time (2 at a time: {2e3 * wall / tasks:.1f} ms of a worker each); worker peak RSS '
              f'{max(worker_rss.values()):.0f} MiB')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(f'uptime after: {os.popen("uptime").read().strip()}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
