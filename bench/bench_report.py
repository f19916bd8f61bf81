#!/usr/bin/env python3
"""Benchmark: ``delay-control report`` on a one-hour 1 kHz recorded run.

Writes, in a temporary directory, a lockstep-style bag of ``--minutes`` (default
60) at ``--rate`` (default 1000 Hz) with :class:`delay_control.bag.BagWriter`:
per step a JointState, a JointTrajectory reference, an ``effort_command`` and the
relay's ``effort_controller/commands`` (3.6 M of each for an hour), all logged at
the step's time, plus the stored configuration.  Messages are not serialised one
by one: one template per type is serialised with rosbags, the offsets of its
numeric fields located, and every message of a block of steps filled in with
numpy (stamps and values patched into a copy of the template).

Then ``report`` (and, with ``--replay``, ``replay``) runs in a child process,
and its wall time and peak RSS (the child's own ``resource.getrusage(RUSAGE_SELF)``) are
printed.  The bag is deleted at the end (``--keep DIR`` writes it there instead).

Run: ``python bench/bench_report.py [--minutes 60] [--rate 1000] [--replay]``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # benchmark the checkout this script lives in

from delay_control import configs  # noqa: E402 -- after sys.path is set
from delay_control.bag import BagWriter, jazzy_typestore, serialize  # noqa: E402 -- after sys.path is set

JS, JT, FMA = 'sensor_msgs/msg/JointState', 'trajectory_msgs/msg/JointTrajectory', 'std_msgs/msg/Float64MultiArray'
SEC, NSEC = 0x31323334, 0x35363738  # sentinels that locate the stamp in a template
BLOCK = 60_000  # steps filled in per numpy pass


def _sentinels(k: int) -> np.ndarray:
    # distinct doubles whose bytes occur nowhere else in a template
    return 1.0e-300 * (np.arange(k) + 3.0) * np.pi


class Template:
    """A serialised message whose stamp and float64 fields are patched per message."""

    def __init__(self, msgtype: str, build: Callable[[list[float]], object]) -> None:
        self.values = _sentinels(8)
        data = serialize(msgtype, build(self.values), jazzy_typestore())
        self.bytes = np.frombuffer(data, dtype=np.uint8)
        self.stamp = data.find(np.array([SEC, NSEC], dtype='<u4').tobytes()) if msgtype != FMA else -1
        self.offsets = []
        for v in self.values:
            at = data.find(np.array([v], dtype='<f8').tobytes())
            if at >= 0:
                self.offsets.append(at)
        if msgtype != FMA and self.stamp < 0:
            raise RuntimeError(f'stamp not found in the {msgtype} template')

    def fill(self, stamps: np.ndarray, values: np.ndarray) -> np.ndarray:
        """``(n, L)`` bytes: the template with each row's stamp and values (``(n, fields)``) patched in."""
        n = stamps.size
        out = np.tile(self.bytes, (n, 1))
        if self.stamp >= 0:
            sec, nsec = np.divmod(stamps, 1_000_000_000)
            out[:, self.stamp : self.stamp + 4] = sec.astype('<u4').view(np.uint8).reshape(n, 4)
            out[:, self.stamp + 4 : self.stamp + 8] = nsec.astype('<u4').view(np.uint8).reshape(n, 4)
        for j, at in enumerate(self.offsets):
            out[:, at : at + 8] = np.ascontiguousarray(values[:, j]).astype('<f8').view(np.uint8).reshape(n, 8)
        return out


def _templates() -> dict[str, Template]:
    store = jazzy_typestore()
    T = store.types

    def header() -> object:
        return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=SEC, nanosec=NSEC), frame_id='')

    def js(v: np.ndarray) -> object:
        return T[JS](header=header(), name=['joint1', 'joint2'], position=v[0:2].copy(), velocity=v[2:4].copy(),
                     effort=v[4:6].copy())

    def jt(v: np.ndarray) -> object:
        point = T['trajectory_msgs/msg/JointTrajectoryPoint'](
            positions=v[0:2].copy(), velocities=v[2:4].copy(), accelerations=v[4:6].copy(), effort=np.zeros(0),
            time_from_start=T['builtin_interfaces/msg/Duration'](sec=0, nanosec=0))
        return T[JT](header=header(), joint_names=['joint1', 'joint2'], points=[point])

    def ma(v: np.ndarray) -> object:
        return T[FMA](layout=T['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0), data=v[0:2].copy())

    return {'js': Template(JS, js), 'jt': Template(JT, jt), 'ma': Template(FMA, ma)}


def make_bag(path: Path, minutes: float, rate: float) -> int:
    """Write the benchmark bag; return the number of steps."""
    n = int(round(minutes * 60 * rate))
    delay = 50  # samples
    cfg = configs.override(configs.load(configs.default_config()), 'experiment', duration=max(n / rate, 1e-3),
                           clock='lockstep')
    tpl = _templates()
    w = 2 * np.pi * 0.25
    with BagWriter(path, config=cfg, chunk_size=4 << 20) as bag:
        ids = [bag.add_topic('joint_states', JS), bag.add_topic('reference', JT), bag.add_topic('effort_command', FMA),
               bag.add_topic('effort_controller/commands', FMA)]
        for start in range(0, n, BLOCK):
            k = np.arange(start, min(start + BLOCK, n))
            t = k / rate
            stamps = np.rint(k * 1e9 / rate).astype(np.int64)
            qd = 0.35 * np.stack([np.sin(w * t), np.cos(w * t)], 1)
            dqd = 0.35 * w * np.stack([np.cos(w * t), -np.sin(w * t)], 1)
            q = qd + 1e-3 * np.stack([np.sin(3.1 * t), np.cos(2.3 * t)], 1)
            u = np.stack([10 * np.sin(w * t), np.cos(w * t)], 1)
            ud = np.stack([10 * np.sin(w * (t - delay / rate)), np.cos(w * (t - delay / rate))], 1)
            # the plant's effort at t_k: what was applied over the period that ended there
            tq = t - (delay + 1) / rate
            effort = np.stack([10 * np.sin(w * tq), np.cos(w * tq)], 1)
            rows = [
                tpl['js'].fill(stamps, np.hstack([q, dqd, effort])),
                tpl['jt'].fill(stamps, np.hstack([qd, dqd, -qd])),
                tpl['ma'].fill(stamps, u),
                tpl['ma'].fill(stamps, ud),
            ]
            views = [memoryview(r.reshape(-1)) for r in rows]
            sizes = [r.shape[1] for r in rows]
            write = bag.write
            for i, stamp in enumerate(stamps.tolist()):
                for c in range(4):
                    size = sizes[c]
                    write(ids[c], stamp, views[c][i * size : (i + 1) * size])
    return n


# The child reports its own peak RSS (RUSAGE_CHILDREN would give the largest child so far).
_RUN = ('import resource, sys\n'
        'from delay_control.cli import main\n'
        'code = main(sys.argv[1:])\n'
        "print('MAXRSS_KIB', resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, file=sys.stderr)\n"
        'sys.exit(code)\n')


def _child(argv: list[str]) -> tuple[float, int, str]:
    start = time.perf_counter()
    proc = subprocess.run([sys.executable, '-c', _RUN, *argv], cwd=ROOT, capture_output=True, text=True, check=False)
    wall = time.perf_counter() - start
    if proc.returncode not in (0, 1) or 'MAXRSS_KIB' not in proc.stderr:  # 1: replay found differences
        raise SystemExit(f'{argv[0]} failed ({proc.returncode}):\n{proc.stderr}')
    peak = int(proc.stderr.rsplit('MAXRSS_KIB', 1)[1].split()[0])
    return wall, peak, proc.stdout


def main() -> None:
    """Make the bag, time the commands, print the figures, delete the bag."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--minutes', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--replay', action='store_true', help='time replay too')
    parser.add_argument('--keep', type=Path, metavar='DIR', help='write the bag here and keep it')
    parser.add_argument('--bag', type=Path, help='time an existing bag instead of writing one (kept)')
    args = parser.parse_args()

    tmp = Path(tempfile.mkdtemp(prefix='bench_report_'))
    try:
        if args.bag:
            path = args.bag
        else:
            path = (args.keep or tmp) / 'hour'
            start = time.perf_counter()
            n = make_bag(path, args.minutes, args.rate)
            print(f'bag: {n} steps x 4 messages ({4 * n / 1e6:.1f} M), written in {time.perf_counter() - start:.1f} s')
        size = sum(f.stat().st_size for f in path.glob('*.mcap'))
        print(f'bag {path}: {size / 2**20:.0f} MiB')
        out = tmp / 'report'
        wall, peak, _ = _child(['report', str(path), '--out', str(out), '--format', 'json'])
        body = json.loads((out / 'report.json').read_text())['bags'][0]
        print(f'report: {wall:.2f} s wall (read+decode {body["load_seconds"]:.2f} s, analyse '
              f'{body["analyse_seconds"]:.2f} s), peak RSS {peak / 1024:.0f} MiB; '
              f'RMS {body["error"]["rms_deg"][0]:.4f}/{body["error"]["rms_deg"][1]:.4f} deg, measured delay '
              f'{body["measured_delay"]["relay"]["ms"]:.1f} ms (relay), {body["measured_delay"]["total"]["ms"]:.1f} ms '
              '(total)')
        if args.replay:
            wall, peak, text = _child(['replay', str(path)])
            print(f'replay: {wall:.2f} s wall, peak RSS {peak / 1024:.0f} MiB')
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == '__main__':
    main()
