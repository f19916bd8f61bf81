"""Measure a real network path's one-way delay and write it as a ``delay_relay`` trace (``delay_model: trace``).

A sender process sends one UDP datagram every ``--period`` s to a receiver process at ``--host``,
each carrying its CLOCK_MONOTONIC send time; the receiver takes its own CLOCK_MONOTONIC at arrival.
Both run on this machine, so the clocks are one and the difference is the one-way delay of the path
(the kernel's UDP stack over the interface ``--host`` routes to: 127.0.0.1 is the loopback), as
a 1 kHz command stream sees it, scheduling of both processes included.  Lost datagrams are not
traced (their count is printed).  Writes a ROS parameter file:

    .venv/bin/python bench/measure_path_trace.py --out config/traces/loopback_udp_1khz.yaml [--count 5000]

The trace is what the path gave in that one run on a shared machine; the file's header names it.
"""

from __future__ import annotations

import argparse
import datetime
import multiprocessing as mp
import os
import socket
import struct
import time
from pathlib import Path

import yaml

_PACK = struct.Struct('<qq')  # sequence number, send time ns


def _receive(host: str, port: int, count: int, ready: mp.Event, out: mp.Queue) -> None:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((host, port))
    sock.settimeout(2.0)
    ready.set()
    got = {}
    try:
        while len(got) < count:
            data = sock.recv(64)
            now = time.monotonic_ns()
            seq, sent = _PACK.unpack(data[:_PACK.size])
            got[seq] = now - sent
    except socket.timeout:
        pass
    out.put(got)


def main() -> None:
    """Measure and write the trace."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--host', default='127.0.0.1')
    ap.add_argument('--port', type=int, default=47811)
    ap.add_argument('--count', type=int, default=5000)
    ap.add_argument('--period', type=float, default=0.001)
    ap.add_argument('--out', type=Path, required=True)
    a = ap.parse_args()
    ready, out = mp.Event(), mp.Queue()
    rx = mp.Process(target=_receive, args=(a.host, a.port, a.count, ready, out))
    rx.start()
    ready.wait(5.0)
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    start = time.monotonic_ns()
    for i in range(a.count):
        due = start + round(i * a.period * 1e9)
        while (now := time.monotonic_ns()) < due:
            time.sleep(max(0.0, (due - now) * 1e-9 - 50e-6))
        sock.sendto(_PACK.pack(i, time.monotonic_ns()), (a.host, a.port))
    got = out.get(timeout=30.0)
    rx.join(5.0)
    delays = [got[i] * 1e-9 for i in sorted(got)]
    lost = a.count - len(delays)
    ms = sorted(d * 1e3 for d in delays)
    stats = (f'p50 {ms[len(ms) // 2]:.4f} ms, p99 {ms[int(len(ms) * 0.99)]:.4f} ms, max {ms[-1]:.4f} ms, '
             f'{lost} of {a.count} lost')
    when = datetime.datetime.now(datetime.timezone.utc).strftime('%Y-%m-%d %H:%M UTC')
    header = (f'# A delay_relay trace measured on a real path: UDP over {a.host} (host {socket.gethostname()}, '
              f'{os.cpu_count()} CPUs, shared), {a.count} datagrams\n# at {1 / a.period:g} Hz, one-way delay '
              f'by CLOCK_MONOTONIC (one clock: sender and receiver on this machine), {when},\n'
              f'# by bench/measure_path_trace.py. {stats}. One delay per message, replayed cyclically.\n')
    doc = {'delay_relay': {'ros__parameters': {'delay_model': 'trace',
                                               'delay_trace': [round(d, 9) for d in delays]}}}
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(header + yaml.safe_dump(doc, default_flow_style=None, width=120), encoding='utf-8')
    print(f'wrote {a.out}: {stats}')


if __name__ == '__main__':
    main()
