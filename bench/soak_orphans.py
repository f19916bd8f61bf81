"""Soak of "no orphan, ever": a killed orchestrator's processes all end, idle and beside two busy loops.

Each try starts ``delay-control run`` (wall clock, ``--processes``: default a process per node, the
most processes to orphan; 60 s), waits until it is
connected and running, SIGKILLs the orchestrator (as the OOM killer would) and checks that every
pid in its ``pids.json`` is gone within 5 s.  Mode ``busy`` runs the same tries beside two busy
loops at normal priority, one per core (bounded in time, killed at the end).  It prints passes of
tries per mode and the worst time to the last death; whatever it started is ended by pid, and the
Fast DDS files the killed processes leave in /dev/shm are removed (:mod:`delay_control.run.shm`).

    .venv/bin/python bench/soak_orphans.py [-n 50] [--modes idle,busy] [--realtime off|on] [--processes node]
                                           [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))  # the checkout's package, as its children import it

from delay_control import configs  # noqa: E402 -- after sys.path is set
from delay_control.run import shm  # noqa: E402 -- after sys.path is set
from delay_control.run.procs import running  # noqa: E402 -- after sys.path is set
from delay_control.run.plan import PROCESS_SHAPES  # noqa: E402 -- after sys.path is set
from delay_control.testing.load import busy_loops  # noqa: E402 -- after sys.path is set

#: How long the orphans may take, s (the test suite's bound is 1 s: this soak looks for the ones that never end).
GONE_WITHIN = 5.0
def _ours(pid: int) -> bool:
    try:
        return b'delay_control' in Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return False


def one_try(out: Path, config: Path, realtime: str, processes: str = 'node') -> dict[str, object]:
    """One run, killed once running: which of its processes outlived it, and when the last one ended."""
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}  # the run claims a domain of its own
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), *filter(None, [env.get('PYTHONPATH')])])
    log_path = out.parent / f'{out.name}.log'
    with open(log_path, 'wb') as log:
        orch = subprocess.Popen([sys.executable, '-m', 'delay_control.cli', 'run', '--config', str(config),
                                 '--duration', '60', '--realtime', realtime, '--processes', processes,
                                 '--out', str(out)], cwd=ROOT, env=env,
                                stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL, start_new_session=True)
    pids: dict[str, int] = {}
    try:
        end = time.monotonic() + 120.0
        while 'starting' not in log_path.read_text(encoding='utf-8', errors='replace'):
            if orch.poll() is not None or time.monotonic() > end:
                return {'ok': False, 'error': 'did not start: ' + log_path.read_text(errors='replace')[-400:]}
            time.sleep(0.05)
        time.sleep(1.0)  # running, not just connected
        pids = json.loads((out / 'pids.json').read_text(encoding='utf-8'))
        files = shm.held_by(pids.values())
        orch.kill()
        orch.wait()
        t0 = time.monotonic()
        while any(running(p) for p in pids.values()) and time.monotonic() - t0 < GONE_WITHIN:
            time.sleep(0.01)
        last = time.monotonic() - t0
        left = [n for n, p in pids.items() if running(p)]
        shm.remove_dead(files)
        return {'ok': not left, 'last_death_s': last, 'left': left}
    finally:
        if orch.poll() is None:
            orch.kill()
            orch.wait()
        for pid in pids.values():
            if _ours(pid) and running(pid):
                try:
                    os.killpg(pid, signal.SIGKILL)  # each child leads its own session
                except OSError:
                    pass


def soak(mode: str, n: int, out: Path, config: Path, realtime: str, processes: str = 'node') -> dict[str, object]:
    """``n`` tries in ``mode`` (``idle`` or ``busy``)."""
    results = []
    with busy_loops(mode == 'busy', n * 150.0):  # bounded: they end by themselves even if this script is killed
        for i in range(n):
            r = one_try(out / f'{mode}_{i:03d}', config, realtime, processes)
            results.append(r)
            print(f'{mode} {i + 1}/{n}: {"pass" if r["ok"] else "FAIL"} '
                  f'{r.get("last_death_s", float("nan")):.3f} s {r.get("left") or r.get("error") or ""}',
                  file=sys.stderr, flush=True)
    deaths = [float(r['last_death_s']) for r in results if 'last_death_s' in r]
    return {'mode': mode, 'passes': sum(bool(r['ok']) for r in results), 'tries': n,
            'worst_last_death_s': max(deaths) if deaths else None,
            'failures': [r for r in results if not r['ok']]}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('-n', type=int, default=50, help='tries per mode (default 50)')
    p.add_argument('--modes', default='idle,busy', help='idle, busy or both (default idle,busy)')
    p.add_argument('--realtime', choices=('off', 'on'), default='off',
                   help='the runs\' --realtime (default off: no SCHED_FIFO loops beside other measurements)')
    p.add_argument('--processes', choices=PROCESS_SHAPES, default='node', help="the runs' --processes (default node)")
    p.add_argument('--out', type=Path, help='where the runs go (default: a fresh temporary directory)')
    args = p.parse_args()
    modes = [m for m in args.modes.split(',') if m]
    if args.n < 1 or not modes or set(modes) - {'idle', 'busy'}:
        p.error('-n must be at least 1 and --modes a list of idle and busy')
    out = args.out or Path(tempfile.mkdtemp(prefix='soak_orphans-'))
    out.mkdir(parents=True, exist_ok=True)
    config = out / 'clamp.yaml'  # a busy machine's timing must not end a run at a torque limit
    configs.write(config, configs.override(configs.load(configs.default_config()), 'predictor_controller',
                                           torque_policy='clamp'), 'soak_orphans.py: default with clamp')
    rows = [soak(m, args.n, out, config, args.realtime, args.processes) for m in modes]
    for r in rows:
        worst = r['worst_last_death_s']
        print(f'{r["mode"]}: {r["passes"]} of {r["tries"]} passed (every process gone within {GONE_WITHIN:g} s), '
              f'worst time to last death {"-" if worst is None else f"{worst:.3f} s"}')
    print(json.dumps(rows, default=str))
    return 0 if all(r['passes'] == r['tries'] for r in rows) else 1


if __name__ == '__main__':
    raise SystemExit(main())
