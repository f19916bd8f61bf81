"""Soak of "no orphan, ever" and "a dead node ends the run within 2 s", idle and beside two busy loops.

Each try starts ``delay-control run`` (wall clock, ``--processes``: default a process per node, the
most processes to orphan; 60 s), waits until it is connected and running, and SIGKILLs one process:

- ``--kill orchestrator`` (default), as the OOM killer would: every pid in its ``pids.json`` must be
  gone within 5 s.
- ``--kill NODE`` (e.g. ``predictor_controller``): the orchestrator must exit non-zero within 2 s,
  naming the node, with every process gone.  Beside the time to exit it prints when the death was
  noticed and how long stopping the rest took (the summary's ``ended_unix_ns``, ``stop_s``), the VM's
  steal, and a bare rclpy process's time from ``rclpy.shutdown()`` to its exit (the libraries' own
  teardown, which every process of the run pays once more as it ends).

Mode ``busy`` runs the same tries beside two busy loops at normal priority, one per core (bounded in
time, killed at the end).  It prints passes of tries per mode and the worst time; whatever it started
is ended by pid, and the Fast DDS files the killed processes leave in /dev/shm are removed
(:mod:`delay_control.run.shm`).

    .venv/bin/python bench/soak_orphans.py [-n 50] [--modes idle,busy] [--kill orchestrator|NODE]
                                           [--realtime off|on] [--processes node] [--out DIR]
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
from delay_control.realtime import steal_ms  # noqa: E402 -- after sys.path is set
from delay_control.ros_env import claim_domain, ros_environ  # noqa: E402 -- after sys.path is set
from delay_control.run import shm  # noqa: E402 -- after sys.path is set
from delay_control.run.procs import running  # noqa: E402 -- after sys.path is set
from delay_control.run.plan import PROCESS_SHAPES  # noqa: E402 -- after sys.path is set
from delay_control.testing.load import busy_loops  # noqa: E402 -- after sys.path is set

#: How long the orphans may take, s (the test suite's bound is 1 s: this soak looks for the ones that never end).
GONE_WITHIN = 5.0
#: How soon a run one of whose nodes was killed must have exited, s (issue 4).
EXIT_WITHIN = 2.0
#: A bare rclpy process: a node, a publisher and a subscription, shut down; the parent times it to its exit.
_BARE = ("import sys, time, rclpy; from std_msgs.msg import String; rclpy.init(); n = rclpy.create_node('bare'); "
         "n.create_publisher(String, 'a', 10); n.create_subscription(String, 'a', lambda m: None, 10); "
         "time.sleep(0.3); n.destroy_node(); rclpy.shutdown(); print(time.time_ns(), flush=True)")


def bare_exit_s(env: dict[str, str]) -> float:
    """Seconds from a bare rclpy process's ``rclpy.shutdown()`` to its exit (Python's and the libraries' teardown)."""
    proc = subprocess.Popen([sys.executable, '-c', _BARE], env=env, stdout=subprocess.PIPE, stdin=subprocess.DEVNULL)
    out, _ = proc.communicate(timeout=60)
    return (time.time_ns() - int(out.split()[-1])) / 1e9
def _ours(pid: int) -> bool:
    try:
        return b'delay_control' in Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return False


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}  # the run claims a domain of its own
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', PYTHONUNBUFFERED='1')
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), *filter(None, [env.get('PYTHONPATH')])])
    return env


def _node_killed(orch: subprocess.Popen[bytes], out: Path, pids: dict[str, int], victim: str) -> dict[str, object]:
    """SIGKILL ``victim``: how soon the orchestrator exited, and whether it named it and left nothing."""
    steal0 = steal_ms()
    killed_at = time.time_ns()
    os.kill(pids[victim], signal.SIGKILL)
    try:
        code = orch.wait(timeout=30.0)
    except subprocess.TimeoutExpired:
        return {'ok': False, 'error': 'the orchestrator had not exited 30 s after the kill'}
    took = (time.time_ns() - killed_at) / 1e9
    left = [n for n, p in pids.items() if running(p)]
    r: dict[str, object] = {'exit_s': took, 'steal_s': (steal_ms() - steal0) / 1000, 'code': code, 'left': left}
    try:
        s = json.loads((out / 'summary.json').read_text(encoding='utf-8'))
    except (OSError, ValueError) as err:
        return {**r, 'ok': False, 'error': f'no summary: {err}'}
    r.update(noticed_s=(s['ended_unix_ns'] - killed_at) / 1e9, stop_s=s['stop_s'], named=s['failed_node'])
    r['ok'] = code not in (0, 130) and s['failed_node'] == victim and not left and took < EXIT_WITHIN
    return r


def one_try(out: Path, config: Path, realtime: str, processes: str = 'node',
            kill: str = 'orchestrator') -> dict[str, object]:
    """One run, ``kill`` SIGKILLed once running: what outlived it, and when it ended."""
    env = _env()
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
        if kill != 'orchestrator':
            if kill not in pids:
                return {'ok': False, 'error': f'no process {kill!r} in this run: {", ".join(pids)}'}
            return _node_killed(orch, out, pids, kill)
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


def _row(r: dict[str, object]) -> str:
    if 'exit_s' in r:
        return ', '.join(f'{k} {r[k]:.3f} s' for k in ('exit_s', 'noticed_s', 'stop_s', 'steal_s') if k in r)
    return f'{r.get("last_death_s", float("nan")):.3f} s'


def soak(mode: str, n: int, out: Path, config: Path, realtime: str, processes: str = 'node',
         kill: str = 'orchestrator') -> dict[str, object]:
    """``n`` tries in ``mode`` (``idle`` or ``busy``)."""
    results = []
    with busy_loops(mode == 'busy', n * 150.0):  # bounded: they end by themselves even if this script is killed
        bare_env = ros_environ(claim_domain(), _env()) if kill != 'orchestrator' else {}  # a domain of its own
        bare = [bare_exit_s(bare_env) for _ in range(3)] if bare_env else []
        for i in range(n):
            r = one_try(out / f'{mode}_{i:03d}', config, realtime, processes, kill)
            results.append(r)
            print(f'{mode} {i + 1}/{n}: {"pass" if r["ok"] else "FAIL"} {_row(r)} '
                  f'{r.get("left") or r.get("error") or ""}', file=sys.stderr, flush=True)
    key = 'last_death_s' if kill == 'orchestrator' else 'exit_s'
    times = sorted(float(r[key]) for r in results if key in r)  # type: ignore[arg-type]
    row: dict[str, object] = {'mode': mode, 'kill': kill, 'passes': sum(bool(r['ok']) for r in results), 'tries': n,
                              'within_1s': sum(t < 1.0 for t in times), 'worst_s': times[-1] if times else None,
                              'p50_s': times[len(times) // 2] if times else None,
                              'failures': [r for r in results if not r['ok']]}
    if bare:
        row['bare_rclpy_exit_s'] = sorted(bare)[1]
        for k in ('noticed_s', 'stop_s', 'steal_s'):
            vals = [float(r[k]) for r in results if k in r]  # type: ignore[arg-type]
            row[f'worst_{k}'] = max(vals) if vals else None
    return row


def _line(r: dict[str, object]) -> str:
    def s(v: object) -> str:
        return '-' if v is None else f'{v:.3f} s'
    if r['kill'] == 'orchestrator':
        return (f'{r["mode"]}: {r["passes"]} of {r["tries"]} passed (every process gone within {GONE_WITHIN:g} s), '
                f'{r["within_1s"]} within 1 s (issue 9), worst time to last death {s(r["worst_s"])}')
    return (f'{r["mode"]}, {r["kill"]} killed: {r["passes"]} of {r["tries"]} passed (exit non-zero naming it within '
            f'{EXIT_WITHIN:g} s, nothing left); exit p50 {s(r["p50_s"])}, worst {s(r["worst_s"])}; worst noticed '
            f'{s(r["worst_noticed_s"])}, worst stop {s(r["worst_stop_s"])}, worst steal {s(r["worst_steal_s"])}; '
            f'a bare rclpy process exits {s(r["bare_rclpy_exit_s"])} after rclpy.shutdown()')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    p.add_argument('-n', type=int, default=50, help='tries per mode (default 50)')
    p.add_argument('--modes', default='idle,busy', help='idle, busy or both (default idle,busy)')
    p.add_argument('--realtime', choices=('off', 'on'), default='off',
                   help='the runs\' --realtime (default off: no SCHED_FIFO loops beside other measurements)')
    p.add_argument('--processes', choices=PROCESS_SHAPES, default='node', help="the runs' --processes (default node)")
    p.add_argument('--kill', default='orchestrator',
                   help='what each try SIGKILLs: orchestrator (default) or a process of pids.json, e.g. '
                        'predictor_controller')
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
    rows = [soak(m, args.n, out, config, args.realtime, args.processes, args.kill) for m in modes]
    for r in rows:
        print(_line(r))
    print(json.dumps(rows, default=str))
    return 0 if all(r['passes'] == r['tries'] for r in rows) else 1


if __name__ == '__main__':
    raise SystemExit(main())
