"""The trajectory generator's cost per sample and its worst tick, by the size of the chunk it evaluates at once.

The generator evaluates the trajectory ``CHUNK`` samples at a time (one vectorised call); the tick
that does it takes the whole call, and in a composed process (``run --processes one|control``)
every node's callback waits behind that tick.  For each chunk size: the median call as the
generator makes it (evaluate, then the tuples it sends from), and its cost per sample::

    .venv/bin/python bench/bench_generator.py [--repeats 60]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402 -- after sys.path is set

from delay_control.core.trajectory import SineProfile  # noqa: E402 -- after sys.path is set
from delay_control.nodes import trajectory_generator  # noqa: E402 -- after sys.path is set


def chunk_call(profile: SineProfile, n: int, repeats: int) -> float:
    """Median time of one chunk of ``n`` samples as the generator makes it (evaluate, then tuples), us."""
    times = []
    for r in range(repeats):
        t0 = time.perf_counter_ns()
        ref = profile.evaluate(np.arange(5000 + r, 5000 + r + n) / 1000.0)
        list(zip(map(tuple, ref.q.tolist()), map(tuple, ref.dq.tolist()), map(tuple, ref.ddq.tolist())))
        times.append(time.perf_counter_ns() - t0)
    return float(np.median(times)) / 1e3


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--repeats', type=int, default=60)
    a = ap.parse_args()
    profile = SineProfile.paper()
    print('| chunk, samples | one call, us (median) | per sample, us |')
    print('|---|---|---|')
    for n in (1000, 500, 200, 100, 50):
        call = chunk_call(profile, n, a.repeats)
        print(f'| {n} | {call:.0f} | {call / n:.2f} |')
    print(f'\nthe generator evaluates CHUNK = {trajectory_generator.CHUNK} samples at a time')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
