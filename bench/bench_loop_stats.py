"""Cost of the loop statistics a node keeps: per tick (two clock reads) and per diagnostics report.

    .venv/bin/python bench/bench_loop_stats.py [--ticks 1000]

Prints ns per tick for ``tick()`` + ``steps()`` + ``done()`` (what a loop callback adds) against
``tick()`` + ``steps()`` alone (before execution times were kept), and the ms one ``report()``
takes over a window of ``--ticks`` ticks (1 s at 1 kHz; it runs once per diagnostics period).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from delay_control.nodes.pacing import LoopStats


def per_tick(ticks: int, with_done: bool, repeat: int = 20) -> float:
    """Best-of-``repeat`` ns per tick."""
    best = float('inf')
    for _ in range(repeat):
        stats = LoopStats()
        t0 = time.perf_counter_ns()
        for _ in range(ticks):
            stats.tick()
            stats.steps()
            if with_done:
                stats.done()
        best = min(best, (time.perf_counter_ns() - t0) / ticks)
        stats.report()
    return best


def per_report(ticks: int, repeat: int = 20) -> float:
    """Best-of-``repeat`` ms per report over a window of ``ticks`` ticks."""
    best = float('inf')
    for _ in range(repeat):
        stats = LoopStats()
        for _ in range(ticks):
            stats.tick()
            stats.steps()
            stats.done()
        t0 = time.perf_counter_ns()
        stats.report()
        best = min(best, (time.perf_counter_ns() - t0) * 1e-6)
    return best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--ticks', type=int, default=1000)
    a = ap.parse_args()
    print(f'tick + steps + done: {per_tick(a.ticks, True):.0f} ns/tick; '
          f'tick + steps: {per_tick(a.ticks, False):.0f} ns/tick')
    print(f'report over {a.ticks} ticks: {per_report(a.ticks):.3f} ms')


if __name__ == '__main__':
    main()
