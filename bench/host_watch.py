"""What the machine takes from every process at once (bench only).

One probe per CPU, pinned there at SCHED_FIFO 99, wakes every millisecond on an absolute
schedule (as cyclictest does) and keeps each wake-up that came late.  Nothing in the guest at a
lower priority can hold it off, so a late wake-up is time its vCPU did not run (the hypervisor)
or the guest kernel would not let it (interrupts off): time no node can make up for.  Over a
loop's stall, the probes' lateness on every CPU says how much of it was the machine's.  The
guest's steal counter does not do: on the 2-core VM of issue 18 it counted none in windows where
the loop stalled for 80-150 ms.  Needs root (SCHED_FIFO); :func:`unavailable` says why not.

    python bench/host_watch.py [SECONDS]    the probes alone on this machine, their figures
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import numpy as np

from delay_control import realtime
from delay_control.run import procs

PERIOD_NS = 1_000_000
#: a wake-up this late is kept (ms); below it is the probe's own noise
LATE_MS = 0.5
PRIORITY = 99
#: a span in which the machine held every CPU's probe off this long (ms) is the machine's
HELD_MS = 20.0


def unavailable() -> str | None:
    """Why the probes cannot run here, or None."""
    if os.geteuid() != 0:
        return 'the probes need root (SCHED_FIFO 99)'
    return None


def probe(cpu: int, out: Path) -> None:
    """A probe's loop on ``cpu`` until SIGINT or SIGTERM; writes its late wake-ups to ``out``."""
    realtime.die_with_parent()  # a bench killed under ``timeout`` leaves no probe at SCHED_FIFO 99
    os.sched_setaffinity(0, {cpu})
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    late: list[tuple[float, float]] = []
    offset = time.time_ns() - time.monotonic_ns()
    start = due = time.monotonic_ns()
    wakeups = 0
    while not stop:
        due += PERIOD_NS
        wait = due - time.monotonic_ns()
        if wait > 0:
            time.sleep(wait / 1e9)
        now = time.monotonic_ns()
        wakeups += 1
        if (lag := (now - due) / 1e6) >= LATE_MS:
            late.append(((due + offset) / 1e9, lag))
        if now - due >= PERIOD_NS:  # skip ahead: one stall is one late wake-up, not a burst of them
            due += (now - due) // PERIOD_NS * PERIOD_NS
    out.write_text(json.dumps({'cpu': cpu, 'start': (start + offset) / 1e9, 'end': time.time(), 'wakeups': wakeups,
                               'late': late}))


class HostWatch:
    """The probes on every CPU around a block; their late wake-ups after it (wall-clock seconds)."""

    def __init__(self) -> None:
        self.late: dict[int, np.ndarray] = {}
        self.span = (math.nan, math.nan)
        self._dir = Path(tempfile.mkdtemp(prefix='host_watch_'))
        self._procs: list[procs.Child] = []

    def __enter__(self) -> HostWatch:
        for cpu in sorted(os.sched_getaffinity(0)):
            self._procs.append(procs.start(f'probe{cpu}', [sys.executable, __file__, '--probe', str(cpu),
                                                           str(self._dir / f'{cpu}.json')],
                                           dict(os.environ), self._dir / f'{cpu}.log'))
        time.sleep(0.3)
        return self

    def __exit__(self, *exc: object) -> None:
        procs.stop(self._procs, (10.0, 1.0))  # SIGINT: each writes its JSON
        for f in self._dir.glob('*.log'):
            f.unlink()
        starts, ends = [], []
        for f in sorted(self._dir.glob('*.json')):
            d = json.loads(f.read_text())
            self.late[d['cpu']] = np.array(d['late'], dtype=np.float64).reshape(-1, 2)
            starts.append(d['start'])
            ends.append(d['end'])
            f.unlink()
        self._dir.rmdir()
        if starts:
            self.span = (max(starts), min(ends))

    def lost(self, a: float, b: float) -> list[float]:
        """Per CPU, the share of [a, b] its probe was held off; NaN where the probes did not cover it."""
        if not self.late or not (self.span[0] <= a < b <= self.span[1]):
            return [math.nan] * max(len(self.late), 1)
        out = []
        for ev in self.late.values():
            # a wake-up due at t, late by L ms, was held off over [t, t + L]: its overlap with [a, b]
            t, lag = ev[:, 0], ev[:, 1] / 1000.0
            overlap = np.clip(np.minimum(t + lag, b) - np.maximum(t, a), 0.0, None)
            out.append(float(overlap.sum() / (b - a)))
        return out

    def held(self, a: float, b: float) -> bool:
        """Whether the machine held every CPU's probe off at least :data:`HELD_MS` within [a, b]."""
        lost = self.lost(a, b)
        return bool(lost) and all(math.isfinite(x) and x * (b - a) * 1000.0 >= HELD_MS for x in lost)

    def summary(self) -> dict[str, Any]:
        """A run's figures: time held off, summed over the CPUs (ms), and the worst wake-up on each."""
        a, b = self.span
        if not self.late or not b > a:
            return {'lost_ms': math.nan, 'worst_ms': []}
        return {'lost_ms': sum(self.lost(a, b)) * (b - a) * 1000.0,
                'worst_ms': [float(ev[:, 1].max()) if ev.size else 0.0 for ev in self.late.values()]}


def main() -> int:
    if len(sys.argv) == 4 and sys.argv[1] == '--probe':
        probe(int(sys.argv[2]), Path(sys.argv[3]))
        return 0
    if why := unavailable():
        print(f'host_watch: skipped: {why}')
        return 0
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    with HostWatch() as watch:
        time.sleep(seconds)
    s = watch.summary()
    print(f'host_watch: {seconds:g} s, {len(watch.late)} CPUs: held off {s["lost_ms"]:.1f} ms in all; worst wake-up '
          + ', '.join(f'{w:.1f}' for w in s['worst_ms']) + ' ms; wake-ups late by >= 2 ms: '
          + ', '.join(str(int((ev[:, 1] >= 2).sum())) for ev in watch.late.values()))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
