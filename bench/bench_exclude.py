"""Benchmark of what recording a topic costs the loop: wall-clock runs with and without ``--exclude-topics``.

Interleaved pairs of runs (A: every topic recorded, B: ``--exclude-topics TOPIC``), a process per
node, default config, real time on (``run``'s default), so that the machine's drift falls on both:
per run, the stack's CPU per tick (and the recorder's), missed deadlines per node, the period p99
of the worst window, the relay's applied-delay error (p99 of the median and worst window, max) and
the VM steal time; then the medians of each side.

    .venv/bin/python bench/bench_exclude.py [--pairs 4] [--duration 30] [--topic /effort_controller/commands]

Every process gets a private ROS domain and localhost discovery (delay_control.ros_env).
"""

from __future__ import annotations

import argparse
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_loop import NODES, run

from delay_control import topics
from delay_control.realtime import steal_ms


def _row(s: dict) -> dict[str, float]:
    ticks = s['duration_s'] * s['rate_hz']
    cpu = s['cpu_us_per_tick']
    row = {'stack_us': sum(cpu.values()), 'recorder_us': cpu.get('recorder', math.nan)}
    for n in NODES:
        row[f'{n}_missed_pct'] = s['timing'][n]['missed_deadlines'] / ticks * 100
    for n in ('plant_sim', 'predictor_controller'):
        row[f'{n}_p99_ms'] = s['timing'][n]['period_p99_ms']
    row['relay_p99_median_ms'] = s['relay_error']['p99_median_ms']
    row['relay_p99_worst_ms'] = s['relay_error']['p99_ms']
    row['relay_max_ms'] = s['relay_error']['max_ms']
    row['steal_ms'] = s['steal_ms']
    return row


def main() -> int:
    """Run the pairs and print the figures."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument('--pairs', type=int, default=4)
    p.add_argument('--duration', type=float, default=30.0)
    p.add_argument('--topic', default=topics.APPLIED.resolved, choices=topics.EXCLUDABLE)
    p.add_argument('--out', type=Path)
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_exclude_'))
    print(f'# bench_exclude: A records every topic, B leaves out {args.topic}; {args.pairs} pairs of '
          f'{args.duration:g} s, a process per node, real time on; output in {out}; steal so far {steal_ms():.0f} ms')
    rows: dict[str, list[dict[str, float]]] = {'A': [], 'B': []}
    for i in range(args.pairs):
        for side, extra in (('A', []), ('B', ['--exclude-topics', args.topic])):
            s = run(out / f'{side}{i}', '--clock', 'wall', '--duration', f'{args.duration:g}', '--realtime', 'on',
                    *extra)
            if s.get('status') != 'completed' or 'relay_error' not in s:
                print(f'  {side}{i}: {s.get("status")}: {s.get("reason") or s.get("text", "")[:300]}')
                continue
            rows[side].append(r := _row(s))
            print(f'  {side}{i}: ' + ', '.join(f'{k} {v:.3g}' for k, v in r.items()), flush=True)
    print('\n| figure | A: recorded (median, range) | B: left out (median, range) |')
    print('|---|---|---|')
    for key in (rows['A'] or rows['B'] or [{}])[0]:
        cells = []
        for side in 'AB':
            v = [r[key] for r in rows[side]]
            cells.append(f'{np.median(v):.3g} ({min(v):.3g}-{max(v):.3g})' if v else '-')
        print(f'| {key} | {cells[0]} | {cells[1]} |')
    return 0 if len(rows['A']) == len(rows['B']) == args.pairs else 1


if __name__ == '__main__':
    raise SystemExit(main())
