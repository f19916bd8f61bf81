"""Other work on the machine, for benches: busy loops at normal priority, one per core."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager

#: A busy loop on CPU argv[1] for at most argv[2] s.
_BUSY = ('import os, sys, time\nos.sched_setaffinity(0, {int(sys.argv[1])})\n'
         'end = time.monotonic() + float(sys.argv[2])\nwhile time.monotonic() < end:\n    pass\n')


@contextmanager
def busy_loops(on: bool, seconds: float, n: int = 2) -> Iterator[None]:
    """``n`` busy loops (CPU 0, 1, ...) while the block runs; each ends by itself after ``seconds``.

    The bound keeps them from outliving a bench that is killed; normal priority, so a real-time
    loop may preempt them and a default-scheduler one competes with them.
    """
    cpus = os.cpu_count() or 1
    procs = [subprocess.Popen([sys.executable, '-c', _BUSY, str(i % cpus), f'{seconds:.1f}'])
             for i in range(n if on else 0)]
    try:
        yield
    finally:
        for p in procs:
            p.kill()
            p.wait()
