"""How long a stall of the whole loop the main job rides through: the loop process held (SIGSTOP) mid-run.

A machine that does not run its vCPUs holds every node of the loop at once; so does SIGSTOP of
the composed process (``run --processes one``, the main job's shape), while the recorder runs on
and its log times show the stall.  For each stall length, runs of the default config (real time as
``run`` asks for it), the stall ``--at`` seconds after the start, interleaved (each repetition runs
every mode and length once), as root and as a normal user (``bench_shapes.user_prefix``).  It
prints runs completed of runs started, the stall the run's summary measured, the RMS error against
a lockstep run of the same length, how long after the stall the failed runs ended, and, as root,
what the machine itself held off over each run (:mod:`host_watch`): a run may also meet a stall of
the machine's.  The figure to read beside ``bench_shapes.py``'s aborts: a stall of the machine
longer than the longest one ridden through here is one no setting of the loop's rides through.

    .venv/bin/python bench/bench_stall.py [--stalls 0 100 150 200 300] [--runs 3] [--duration 10] [--at 4]
                                          [--modes root user] [--out DIR]

Every process gets a private ROS domain and localhost discovery (``run``'s default); every process
started here is ended before the script returns.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import signal
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402 -- after sys.path is set
from bench_loop import run  # noqa: E402 -- after sys.path is set
from bench_shapes import user_prefix  # noqa: E402 -- after sys.path is set
from host_watch import HostWatch, unavailable  # noqa: E402 -- after sys.path is set

from delay_control.run import procs  # noqa: E402 -- after sys.path is set

_ABORT_AT = re.compile(r'at t = ([0-9.]+) s')


def _argv(out: Path, mode: str, duration: float) -> tuple[list[str], dict[str, str]]:
    """The CLI's argv and environment for one run in ``mode`` (``user``: through :func:`user_prefix`)."""
    cli = [sys.executable, '-m', 'delay_control.cli', 'run', '--out', str(out), '--no-figures', '--clock', 'wall',
           '--processes', 'one', '--duration', f'{duration:g}', '--realtime', 'on']
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop('DELAY_CONTROL_REALTIME', None)
    if mode == 'root':
        return cli, env
    prefix = user_prefix(out.parent)
    if prefix is None:
        raise PermissionError('the user mode needs root and setpriv')
    home = out.parent
    return [*prefix, 'env', f'PYTHONPATH={ROOT}', f'HOME={home}', f'MPLCONFIGDIR={home}',
            f'PATH={env.get("PATH", "")}', *cli], env


def stalled_run(out: Path, mode: str, duration: float, at: float, stall_ms: float) -> dict[str, Any]:
    """One run with the loop process held for ``stall_ms`` (0: none), ``at`` s after it started; its summary."""
    argv, env = _argv(out, mode, duration)
    child = procs.start('run', argv, env, None, cwd=ROOT)  # told the bench's pid: killed, it takes the run along
    p = child.proc
    text: list[str] = []
    stopped = None
    try:
        assert p.stdout is not None
        for line in p.stdout:  # until the nodes are started
            text.append(line)
            if 'starting' in line:
                break
        drain = threading.Thread(target=lambda: text.extend(p.stdout), daemon=True)  # type: ignore[arg-type]
        drain.start()
        time.sleep(at)
        if stall_ms > 0 and p.poll() is None:
            stopped = json.loads((out / 'pids.json').read_text())['loop']
            os.kill(stopped, signal.SIGSTOP)
            time.sleep(stall_ms / 1000.0)
            os.kill(stopped, signal.SIGCONT)
            stopped = None
        p.wait(timeout=duration + 120.0)
        drain.join(10.0)
    finally:
        if stopped is not None:
            os.kill(stopped, signal.SIGCONT)
        procs.stop([child], (60.0, 5.0))  # it ends its children on SIGINT
    try:
        s = json.loads((out / 'summary.json').read_text())
    except OSError:
        return {'status': 'no summary', 'text': ''.join(text)[-2000:]}
    return s


def _ended_after(s: dict[str, Any], at_s: float | None) -> float | None:
    """For a failed run, seconds from the stall's start (trajectory time) to the abort it names."""
    m = _ABORT_AT.search(str(s.get('reason') or ''))
    return float(m.group(1)) - at_s if m and at_s is not None else None


def _row(mode: str, stall_ms: float, runs: list[dict[str, Any]], lock: tuple[float, float]) -> str:
    done = sum(r['status'] == 'completed' for r in runs)
    measured = [r['stall']['ms'] for r in runs if (r.get('stall') or {}).get('ms') is not None]
    rms = np.array([r['error_deg']['rms'] for r in runs if r['status'] == 'completed' and r.get('error_deg')])
    worst = (f'{rms[:, 0].min():.3f}-{rms[:, 0].max():.3f} / {rms[:, 1].min():.3f}-{rms[:, 1].max():.3f} '
             f'({(rms / np.array(lock)).max() * 100 - 100:+.0f} %)') if rms.size else '-'
    ends = [f'{e:.2f}' for r in runs if r['status'] != 'completed'
            for e in [_ended_after(r, (r.get('stall') or {}).get('start_s'))] if e is not None]
    held = [r['host']['lost_ms'] for r in runs if math.isfinite((r.get('host') or {}).get('lost_ms', math.nan))]
    return (f'| {mode} | {stall_ms:g} | {done}/{len(runs)} | '
            f'{", ".join(f"{x:.0f}" for x in measured) or "-"} | {worst} | {", ".join(ends) or "-"} | '
            f'{", ".join(f"{x:.0f}" for x in held) or "-"} |')


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    ap.add_argument('--stalls', type=float, nargs='+', default=[0, 100, 150, 200, 300], help='ms')
    ap.add_argument('--runs', type=int, default=3)
    ap.add_argument('--duration', type=float, default=10.0)
    ap.add_argument('--at', type=float, default=4.0, help='s after the start')
    ap.add_argument('--modes', nargs='+', default=['root', 'user'], choices=['root', 'user'])
    ap.add_argument('--out', type=Path)
    a = ap.parse_args()
    if a.at >= a.duration - 1.0:
        ap.error('--at must leave at least 1 s of the run after the stall')
    out = a.out or Path(tempfile.mkdtemp(prefix='bench_stall_'))
    modes = [m for m in a.modes if m == 'root' or os.geteuid() == 0]
    if modes != a.modes:
        print('user mode skipped: it needs root (setpriv)')
    lock = run(out / 'lockstep_ref', '--clock', 'lockstep', '--processes', 'one', '--duration', f'{a.duration:g}')
    lock_rms = tuple(lock['error_deg']['rms'])
    print(f'lockstep reference ({a.duration:g} s): RMS {lock_rms[0]:.4f} / {lock_rms[1]:.4f} deg; out {out}')
    probes = unavailable()
    if probes:
        print(f'host_watch: {probes}')
    results: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for rep in range(a.runs):
        for mode in modes:
            for stall in a.stalls:
                where = out / mode / f'stall{stall:g}_{rep}'
                t0 = time.time()
                if probes:
                    s = stalled_run(where, mode, a.duration, a.at, stall)
                else:
                    with HostWatch() as w:
                        s = stalled_run(where, mode, a.duration, a.at, stall)
                    s['host'] = w.summary()
                results.setdefault((mode, stall), []).append(s)
                print(f'{mode} stall {stall:g} ms #{rep}: {s["status"]} {s.get("reason") or ""} '
                      f'(measured {(s.get("stall") or {}).get("ms", math.nan):.0f} ms; {time.time() - t0:.0f} s)',
                      flush=True)
    print('\n| mode | loop held, ms | completed | longest stall measured, ms | RMS link 1 / link 2, deg '
          '(worst vs lockstep) | failed runs ended, s after the stall | machine held off, ms a run |')
    print('|---|---|---|---|---|---|---|')
    for (mode, stall), runs in results.items():
        print(_row(mode, stall, runs, lock_rms))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
