"""Benchmark of ``delay-control play``: does a subscriber get the recorded 1 kHz timing?

Plays a recorded bag (``delay-control play`` as a child process) and measures, with an
rclpy subscriber in this process on the same private ROS domain (localhost discovery):

* messages received and the received rate per topic;
* inter-arrival time of the first topic: p50, p99, max (the recorded one beside it);
* lateness against the recorded timing: each message's arrival offset from the first
  minus its recorded log-time offset, less the smallest such value (a constant
  transport delay does not count), p50 / p99 / max;
* what ``play`` said it published, and on Ctrl-C (``--interrupt-after S``) its count;
* as the yardstick, the lateness of a bare 1 kHz loop sleeping to absolute deadlines in a
  process of its own, running meanwhile (the jitter no player in Python can beat on this
  machine at that time).

Arrival times are the middleware's receive stamps (message info), so this process's
own callback latency does not count.

    .venv/bin/python bench/bench_play.py [BAG] [--topics /joint_states /reference] [--interrupt-after S]

Without BAG it records a 10 s lockstep run first (``run --clock lockstep --single-process``).
"""

from __future__ import annotations

import argparse
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# the checkout's package, not an older installed copy (the child imports the same one)
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from delay_control.analysis.play import resolve_timing
from delay_control.bag import open_bag
from delay_control.nodes.messages import message_class
from delay_control.ros_env import apply_to_this_process, claim_domain, ros_environ
from delay_control.run import procs

ROOT = Path(__file__).resolve().parent.parent


def _cli(args: list[str], env: dict[str, str], log: Path) -> procs.Child:
    return procs.start(args[0], [sys.executable, '-m', 'delay_control.cli', *args], env, log, cwd=ROOT)


def _stamp(data: bytes) -> int:
    """``header.stamp`` of a serialised message that starts with a std_msgs/Header (after the CDR header)."""
    sec, nsec = struct.unpack_from('<iI', data, 4)
    return sec * 1_000_000_000 + nsec


def _pct(x: np.ndarray) -> str:
    return f'p50 {np.percentile(x, 50):.3f}, p99 {np.percentile(x, 99):.3f}, max {x.max():.3f} ms'


#: A bare 1 kHz loop sleeping to absolute deadlines; prints its lateness in ms (p50 p99 max).
_BARE_LOOP = """
import sys, time
import numpy as np
n = int(float(sys.argv[1]) * 1000)
t0 = time.monotonic()
late = np.empty(n)
for k in range(n):
    deadline = t0 + k * 1e-3
    left = deadline - time.monotonic()
    if left > 0:
        time.sleep(left)
    late[k] = time.monotonic() - deadline
late *= 1e3
print(np.percentile(late, 50), np.percentile(late, 99), late.max())
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('bag', nargs='?', type=Path)
    ap.add_argument('--topics', nargs='+', default=['/joint_states', '/reference'])
    ap.add_argument('--timing', choices=('auto', 'log', 'stamp'), default='auto', help="play's --timing")
    ap.add_argument('--interrupt-after', type=float, metavar='S', help='Ctrl-C play after S s of playing')
    opts = ap.parse_args()

    dom = claim_domain()
    env = ros_environ(dom)
    apply_to_this_process(dom)
    tmp = Path(tempfile.mkdtemp(prefix='bench_play_'))
    bag_path = opts.bag
    if bag_path is None:
        bag_path = tmp / 'run' / 'bag'
        print('recording a 10 s lockstep run ...', flush=True)
        rec = _cli(['run', '--clock', 'lockstep', '--single-process', '--duration', '10', '--no-figures',
                    '--out', str(tmp / 'run')], env, tmp / 'run.log')
        if rec.proc.wait() != 0:
            print((tmp / 'run.log').read_text(), file=sys.stderr)
            return 1
    bag = open_bag(bag_path)
    topics = [t for t in opts.topics if t in bag.topics]
    first = topics[0]
    recorded = {t: bag.raw(t) for t in topics}
    # the times play schedules by: stamps (lockstep bags of run, --timing auto) or log times
    timing = resolve_timing(bag, opts.timing)
    stamps_rec = [_stamp(recorded[first].payload(i)) for i in range(len(recorded[first]))]
    rec_log = dict(zip(stamps_rec, stamps_rec if timing == 'stamp' else recorded[first].log_time.tolist()))

    ctx = Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    node = rclpy.create_node('bench_play_listener', context=ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(node)
    got: dict[str, list[tuple[int, int]]] = {t: [] for t in topics}

    def listener(topic: str) -> Callable[[bytes, dict], None]:
        out = got[topic]

        def on_message(data: bytes, info: dict) -> None:  # type: ignore[type-arg]
            out.append((int(info['received_timestamp']), _stamp(data)))

        return on_message

    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    for t in topics:
        node.create_subscription(message_class(bag.topics[t].msgtype), t, listener(t), qos, raw=True)
    log = tmp / 'play.log'
    # the yardstick, at the same time: a bare 1 kHz sleep loop in a process of its own
    seconds = opts.interrupt_after if opts.interrupt_after is not None else bag.duration_ns * 1e-9
    bare = subprocess.Popen([sys.executable, '-c', _BARE_LOOP, str(seconds)], stdout=subprocess.PIPE, text=True)
    timing_flag = [] if opts.timing == 'auto' else ['--timing', opts.timing]
    proc = _cli(['play', str(bag_path), '--topics', *topics, '--wait-for-subscribers', '20', *timing_flag], env, log)
    interrupt_at = None
    try:
        while proc.alive():
            ex.spin_once(timeout_sec=0.005)
            if interrupt_at is None and opts.interrupt_after is not None and got[first]:
                interrupt_at = time.monotonic() + opts.interrupt_after
            if interrupt_at is not None and time.monotonic() > interrupt_at:
                proc.proc.send_signal(signal.SIGINT)
                interrupt_at = float('inf')
        end = time.monotonic() + 0.5
        while time.monotonic() < end:
            ex.spin_once(timeout_sec=0.005)
    finally:
        procs.stop([proc], (10.0, 10.0))
        bare_out = bare.communicate(timeout=seconds + 30)[0].split()
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=ctx)
    p50, p99, worst = (float(v) for v in bare_out)
    print(f'bare 1 kHz sleep loop in another process meanwhile, lateness: p50 {p50:.3f}, p99 {p99:.3f}, '
          f'max {worst:.3f} ms (load {os.getloadavg()[0]:.1f})')
    print(f'bag {bag_path}: {", ".join(f"{t} {len(recorded[t])}" for t in topics)} messages, '
          f'{bag.duration_ns * 1e-9:.2f} s')
    print('play said: ' + ' | '.join(line for line in log.read_text().splitlines() if line.startswith('play:')))
    for t in topics:
        arr = np.array([a for a, _ in got[t]], dtype=np.int64)
        span = (arr[-1] - arr[0]) * 1e-9 if arr.size > 1 else float('nan')
        print(f'{t}: received {arr.size} of {len(recorded[t])}, rate {(arr.size - 1) / span:.1f} Hz over {span:.2f} s')
    arr = np.array([a for a, _ in got[first]], dtype=np.int64)
    stamps = [s for _, s in got[first]]
    if arr.size > 2:
        gaps = np.diff(arr) * 1e-6
        sched = np.array([rec_log[s] for s in stamps_rec], dtype=np.int64)
        print(f'{first} inter-arrival: {_pct(gaps)} (scheduled by {timing}: {_pct(np.diff(np.sort(sched)) * 1e-6)})')
        logged = np.array([rec_log.get(s, -1) for s in stamps], dtype=np.int64)
        ok = logged >= 0
        late = (arr[ok] - arr[ok][0]) - (logged[ok] - logged[ok][0])
        late = (late - late.min()) * 1e-6
        print(f'{first} lateness vs recorded timing ({timing}): {_pct(late)}')
        in_order = all(b >= a for a, b in zip(logged[ok], logged[ok][1:]))
        print(f'{first} in recorded order: {in_order}')
    os.environ.pop('ROS_DOMAIN_ID', None)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
