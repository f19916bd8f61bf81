"""What a suppressed warning costs: rclpy's ``throttle_duration_sec`` against :class:`Throttled`.

rclpy identifies the caller with ``inspect`` on every throttled call, logged or not; a loop that
warns on every stale input pays it each tick (:mod:`delay_control.nodes.logs`).

    .venv/bin/python bench/bench_logs.py [--calls 5000]
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import rclpy
import rclpy.logging

from delay_control.nodes.logs import Throttled


def per_call_us(call: Callable[[], object], calls: int) -> float:
    """Mean cost of ``call`` over ``calls`` calls after a first one (which logs), us."""
    call()
    t = time.perf_counter()
    for _ in range(calls):
        call()
    return (time.perf_counter() - t) / calls * 1e6


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--calls', type=int, default=5000)
    args = p.parse_args()
    rclpy.init()
    try:
        logger = rclpy.logging.get_logger('bench_logs')
        throttled = Throttled(logger, 60.0)
        ours = per_call_us(lambda: throttled('warning', 'stale', 'stale input: commanding zero'), args.calls)
        theirs = per_call_us(lambda: logger.warning('stale input: commanding zero', throttle_duration_sec=60.0),
                             args.calls)
    finally:
        rclpy.shutdown()
    print(f'a suppressed warning, mean of {args.calls}: rclpy throttle_duration_sec {theirs:.1f} us, '
          f'Throttled {ours:.2f} us ({theirs / ours:.0f}x)')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
