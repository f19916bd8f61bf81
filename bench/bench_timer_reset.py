"""What resetting one timer does to the other timers of rclpy's EventsExecutor (one reason the relay has no timer).

    .venv/bin/python bench/bench_timer_reset.py [--seconds 10]

Two 1 kHz timers (a plant's and a generator's, say) and a third one share an ``EventsExecutor``;
each of the two sleeps 3 ms every 97th call, so the executor falls behind now and then, as a loaded
loop does.  Interleaved, the same run twice: ``none`` resets nothing; ``reset`` resets the third
timer in each call of the other two (as a release timer re-aimed at every release would be).  Each
reset makes rclpy's timers manager scan its timers again, and a timer already due and waiting in the
queue is queued once more: rcl then runs it twice, the second time early (under 0.2 ms after the
first), and moves its next call a period on.  Prints, per timer and setting, its calls, the early
ones and its longest gap.  The process runs on a private ROS domain with localhost discovery.

One run, 2026-12-20 23:00 UTC, idle, 10 s and 30 s: ``none`` 1 and 5 early calls of 9456 and 9553,
longest gap 6.4-6.7 ms; ``reset`` 122 and 208 early calls (620 and 1334 in 30 s), longest gap
12.1 ms (16.5 ms in 30 s).  The script itself, 23:20, 10 s: 12 and 10 early calls against 204 and
427, longest gap 6.6-6.8 ms against 8.8-8.9 ms.  rclcpp's EventsExecutor has kin of this
(ros2/rclcpp#2889, timers missed after a reset; #2771, bursts after an overrun).  A release timer
that is never reset (its period set in each call for the call after the next) still starved the
generator's timer in the same executor: in ``test_run_netns.py`` (the control process at the
default scheduler beside a drive over a veth) the reference stopped for about 0.8 s, 3 runs of 3,
and with the release thread 2 of 2 passed, both beside a stray process busy on about 0.8 of a core;
so the relay releases from its thread (doc/delay_relay.md).
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np
import rclpy
from rclpy.experimental import EventsExecutor

from delay_control.ros_env import claim_domain, ros_environ


def trial(reset: bool, seconds: float) -> dict[str, dict[str, float]]:
    """One executor with the three timers for ``seconds``: per periodic timer, calls, early calls, longest gap."""
    context = rclpy.Context()
    rclpy.init(context=context)
    node = rclpy.create_node('bench_timer_reset', context=context)
    calls: dict[str, list[int]] = {'plant': [], 'generator': []}
    other = node.create_timer(0.0005, lambda: None)

    def callback(name: str) -> Callable[[], None]:
        def tick() -> None:
            calls[name].append(time.monotonic_ns())
            if reset:
                other.reset()
            if len(calls[name]) % 97 == 0:
                time.sleep(0.003)  # a slow call now and then: the executor falls behind
        return tick

    for name in calls:
        node.create_timer(0.001, callback(name))
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    end = time.monotonic() + seconds
    try:
        while time.monotonic() < end:
            executor.spin_once(timeout_sec=0.01)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
    out = {}
    for name, stamps in calls.items():
        gaps = np.diff(np.asarray(stamps)) / 1e6
        out[name] = {'calls': len(stamps), 'early': int((gaps < 0.2).sum()), 'max_gap_ms': float(gaps.max())}
    return out


def main() -> int:
    """Both settings, interleaved, one table."""
    p = argparse.ArgumentParser()
    p.add_argument('--seconds', type=float, default=10.0)
    args = p.parse_args()
    os.environ.update(ros_environ(claim_domain()))
    print('| setting | timer | calls | early (< 0.2 ms after the last) | longest gap, ms |\n|---|---|---|---|---|')
    for setting in ('none', 'reset'):
        for name, r in trial(setting == 'reset', args.seconds).items():
            print(f'| {setting} | {name} | {r["calls"]} | {r["early"]} | {r["max_gap_ms"]:.1f} |', flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
