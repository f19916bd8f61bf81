"""One task of a study: a chunk of runs simulated, its rows written as one Parquet file, a small summary back.

This is what a worker runs.  It imports the core (and so loads the compiled kernels) the first
time it runs in a process, never earlier: nothing of ctypes is ever pickled.  A chunk's file is
written to a temporary name and renamed, so a file that exists is complete, and a chunk run twice
(its worker died after writing) writes the same file again: nothing is lost or doubled.
"""

from __future__ import annotations

import contextlib
import math
import os
import time
from pathlib import Path
from typing import Any

#: The metric columns of every row, after run, seed and the axes (and ``gain_margin`` when the spec asks).
METRICS = ('rms_deg_1', 'rms_deg_2', 'max_deg_1', 'max_deg_2', 'peak_torque_1', 'peak_torque_2', 'failed',
           'failed_at', 'aborted', 'limit_hits', 'steps')


def bounds(chunk: int, chunk_size: int, runs: int) -> tuple[int, int]:
    """The runs ``[start, stop)`` of chunk ``chunk``."""
    start = chunk * chunk_size
    return start, min(start + chunk_size, runs)


def chunk_path(out_dir: Path, chunk: int) -> Path:
    """Where chunk ``chunk``'s rows go."""
    return Path(out_dir) / 'chunks' / f'chunk-{chunk:06d}.parquet'


def simulate_chunk(plan: Any, chunk: int, *, serial: bool = True) -> tuple[dict[str, list[Any]], list[Any]]:
    """Simulate chunk ``chunk`` of ``plan``; return its columns and the run results.

    ``serial``: the chunk's runs one after another on this thread (a task: the engine runs chunks side
    by side); else spread over the cores (a chunk run alone, inline).
    """

    from delay_control.core import backend  # noqa: PLC0415 -- loads the kernels, on the worker
    from delay_control.core.simulate import simulate  # noqa: PLC0415 -- as above
    from delay_control.core.tune import gain_margins  # noqa: PLC0415 -- as above

    start, stop = bounds(chunk, plan.chunk_size, plan.runs)
    runs = plan.experiments(start, stop)
    with backend.serial() if serial else contextlib.nullcontext():
        results = simulate([exp for _, _, exp in runs])
        margins = gain_margins([exp for _, _, exp in runs]) if getattr(plan, 'margins', False) else None
    cols: dict[str, list[Any]] = {'run': list(range(start, stop)), 'seed': [s for _, s, _ in runs]}
    for name in plan.axes:
        cols[name] = [row[name] for row, _, _ in runs]
    for name in ('rms_deg', 'max_deg', 'peak_torque'):
        for i in (0, 1):
            cols[f'{name}_{i + 1}'] = [getattr(r, name)[i] for r in results]
    cols['failed'] = [not r.ok for r in results]
    cols['failed_at'] = [math.nan if r.aborted_at is None else r.aborted_at for r in results]
    cols['aborted'] = [r.aborted for r in results]
    cols['limit_hits'] = [r.limit_hits for r in results]
    cols['steps'] = [r.steps for r in results]
    if margins is not None:
        cols['gain_margin'] = margins
    return cols, results


def run_chunk(plan: Any, chunk: int, out_dir: str | None, *, serial: bool = True) -> dict[str, Any]:
    """A study's task: simulate chunk ``chunk``, write its file under ``out_dir``; return a summary.

    Without ``out_dir`` the rows come back instead of a file (``sweep``, ``tune``: a few runs).
    """
    t0 = time.perf_counter()
    cols, results = simulate_chunk(plan, chunk, serial=serial)
    summary: dict[str, Any] = {'chunk': chunk, 'runs': len(cols['run']), 'failed': sum(cols['failed']),
                               'seconds': time.perf_counter() - t0, 'pid': os.getpid()}
    if out_dir is None:
        summary['results'] = results
        return summary
    import pyarrow as pa  # noqa: PLC0415 -- the 'study' extra, on the worker
    import pyarrow.parquet as pq  # noqa: PLC0415 -- as above

    path = chunk_path(Path(out_dir), chunk)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f'.{path.name}.{os.getpid()}.tmp')
    pq.write_table(pa.table(cols), tmp)
    os.replace(tmp, path)
    return summary
