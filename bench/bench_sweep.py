"""Benchmark: the Table 1 sweep (28 runs of 20 s at 1 kHz), batched vs one at a time.

Prints, from one run of this script:
  * wall time of the 28 runs in one batched simulate() call;
  * wall time of the same 28 runs, one simulate() call each, and the ratio;
  * wall time of the whole `delay-control sweep --table 1` command, start to finish
    (a fresh process: imports, kernels, config files, the table), median and worst of
    five, with each kernel backend available (``DELAY_CONTROL_KERNELS``: the C kernels,
    numba with its on-disk cache warm);
  * for scale, one 20 s run in plain Python (the same kernels uncompiled).

Run: bash scripts/dev bench   (or .venv/bin/python bench/bench_sweep.py)
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import time

from delay_control import configs
from delay_control.core import backend
from delay_control.core.experiments import table_cells
from delay_control.core.simulate import simulate


def main() -> None:
    cells = table_cells(1, configs.table_base(1))
    exps = [c.experiment for c in cells]
    simulate(exps[:1])  # load the compiled kernels once (first use in a process)

    t0 = time.perf_counter()
    batched = simulate(exps)
    t_batch = time.perf_counter() - t0

    t0 = time.perf_counter()
    single = [simulate(e)[0] for e in exps]
    t_single = time.perf_counter() - t0
    assert all(a.rms_deg == b.rms_deg for a, b in zip(batched, single)), 'batched and single runs differ'

    cmd = [sys.executable, '-m', 'delay_control.cli', 'sweep', '--table', '1']
    t_cmd = {}
    for name in ('native', 'numba'):
        env = {**os.environ, backend.ENV: name}
        if subprocess.run(cmd, env=env, capture_output=True).returncode != 0:  # also warms numba's cache
            continue
        times = []
        for _ in range(5):
            t0 = time.perf_counter()
            subprocess.run(cmd, env=env, check=True, capture_output=True)
            times.append(time.perf_counter() - t0)
        t_cmd[name] = times

    code = (
        'import time; from delay_control import configs; from delay_control.core.simulate import simulate; '
        'e = configs.table_base(1)("pd_ctr", 0.05); t = time.perf_counter(); simulate(e); '
        'print(time.perf_counter() - t)'
    )
    out = subprocess.run([sys.executable, '-c', code], env={**os.environ, backend.ENV: 'python'},
                         check=True, capture_output=True, text=True)
    t_plain = float(out.stdout.strip())

    steps = sum(e.steps for e in exps)
    print(f'Table 1 sweep: {len(exps)} runs x {exps[0].duration:g} s at {exps[0].rate_hz:g} Hz = {steps:,} steps')
    print(f'  batched, one call        {t_batch:8.3f} s   ({steps / t_batch / 1e6:.2f} M run-steps/s)')
    print(f'  one call per run         {t_single:8.3f} s   (batched is {t_single / t_batch:.2f}x faster)')
    print(f'  kernels in this process: {backend.BACKEND}')
    for name, times in t_cmd.items():
        print(f'  `delay-control sweep --table 1`, start to finish, {name + " kernels":15s}: '
              f'median {statistics.median(times):.3f} s, worst {max(times):.3f} s of {len(times)}')
    print(f'  one 20 s run, plain Python: {t_plain:.3f} s '
          f'(the whole batched sweep is {t_plain / t_batch:.0f}x faster than this one run)')
    print(f'  cores: {os.cpu_count()}')


if __name__ == '__main__':
    main()
