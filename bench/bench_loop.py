"""Benchmark of the wall-clock loop through separate processes, with and without real-time scheduling.

In one run of this script, on this machine:

1. rclpy's floor: the loop's topology with minimal nodes (bench/floor_nodes.py), plain
   message objects and serialized bytes, CPU microseconds per tick per role;
2. ``--runs`` wall-clock runs of ``--duration`` s, a process per node, default config,
   with ``--realtime on`` and as many with ``--realtime off``: completed runs, missed
   deadlines per node, period p99 and max, the relay's applied-delay error p99 and max,
   state age at the controller p99, RMS error against a lockstep run of the same config,
   CPU microseconds per tick per node beside its floor;
3. ``--external-runs`` runs of 20 s against the external test drive (delay_control.testing.drive),
   when that module is there;
4. lockstep steps per second with the recorder, one process and a process per node.

    .venv/bin/python bench/bench_loop.py [--runs 5] [--duration 60] [--external-runs 3] [--out DIR]

Every process gets a private ROS domain and localhost discovery (delay_control.ros_env).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import math
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402 -- after sys.path is set

from delay_control import params  # noqa: E402 -- after sys.path is set
from delay_control.bag import open_bag  # noqa: E402 -- after sys.path is set
from delay_control.ros_env import claim_domain, ros_environ  # noqa: E402 -- after sys.path is set
from delay_control.realtime import steal_ms  # noqa: E402 -- after sys.path is set
from delay_control.run import procs  # noqa: E402 -- after sys.path is set
from delay_control.run.outcome import cpu_seconds  # noqa: E402 -- after sys.path is set
from delay_control.run.plan import CONTROL_SIDE, RECORDER_PRIORITY  # noqa: E402 -- after sys.path is set
from delay_control.run.summary import diagnostics_by_node  # noqa: E402 -- after sys.path is set

NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')
FLOOR_ROLE = {'plant_sim': 'plant', 'delay_relay': 'relay', 'predictor_controller': 'controller',
              'trajectory_generator': 'generator', 'recorder': 'recorder'}
PRIO = {**params.REALTIME_PRIORITY, 'recorder': RECORDER_PRIORITY}


def _env() -> dict[str, str]:
    env = ros_environ(claim_domain())
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), *filter(None, [env.get('PYTHONPATH')])])
    return env


def _real_node(node: str) -> list[str]:
    # real time by role, said explicitly: this process's environment may have it off
    rt = [a for k, v in params.realtime_values(node).items() for a in ('-p', f'{k}:={str(v).lower()}')]
    remap = ['-r', 'input:=effort_command', '-r', 'output:=effort_controller/commands'] if node == 'delay_relay' else []
    return [sys.executable, '-m', f'delay_control.nodes.{node}', '--ros-args', *rt, *remap]


def floor_groups(shape: str) -> list[tuple[str, ...]]:
    """The floor's processes for a ``run --processes`` shape: the nodes of each (the recorder alone)."""
    if shape == 'one':
        return [NODES, ('recorder',)]
    if shape == 'control':
        return [('plant_sim',), CONTROL_SIDE, ('recorder',)]
    return [(n,) for n in FLOOR_ROLE]


def floor(api: str, seconds: float, rt: bool, real: str | None = None,
          timing: dict[str, dict[str, float]] | None = None, shape: str = 'node', work: str = '',
          relay_delay: float = 0.0) -> dict[str, float]:
    """CPU us per tick of each floor process, the five roles running together as the loop does.

    ``shape``: the roles grouped into processes as ``run --processes`` groups the nodes (one
    executor a process); the CPU is per process, named by its first node.  With ``real`` (shape
    ``node``), that role is the project's node instead (fed by the floor's others): its cost in the
    same topology, beside the floor role's.  ``timing`` gets each timer role's lateness, by node.
    ``work``: ``floor_nodes.py --work`` (busy Python per callback, by role); ``relay_delay``: its relay
    holds each message so long and releases it with ``delay_relay``'s release (0: forwards at once).
    """
    env = _env()
    children = {}
    reports = {}
    logs = Path(tempfile.mkdtemp(prefix='floor_logs_'))
    for group in floor_groups(shape):
        node = group[0]
        reports[node] = Path(tempfile.mkstemp(prefix=f'floor_{FLOOR_ROLE[node]}_', suffix='.json')[1])
        argv = [sys.executable, str(ROOT / 'bench' / 'floor_nodes.py'), *(FLOOR_ROLE[n] for n in group),
                '--api', api, '--realtime', str(max(PRIO[n] for n in group) if rt else 0),
                '--report', str(reports[node]), *(['--work', work] if work else []),
                *(['--relay-delay', str(relay_delay)] if relay_delay else [])]
        if node == real and len(group) == 1:
            argv = _real_node(node)
        children[node] = procs.start(node, argv, env, logs / f'{node}.log')
    try:
        time.sleep(4.0)  # discovery and matching
        c0 = {n: cpu_seconds(c.pid) for n, c in children.items()}
        t0 = time.monotonic()
        time.sleep(seconds)
        c1 = {n: cpu_seconds(c.pid) for n, c in children.items()}
        dt = time.monotonic() - t0
    finally:
        procs.stop(list(children.values()), (5.0, 2.0))
        shutil.rmtree(logs, ignore_errors=True)
    by_role = {role: node for node, role in FLOOR_ROLE.items()}
    for path in reports.values():
        text = path.read_text()
        path.unlink()
        if timing is not None and text:
            timing.update({by_role[role]: t for role, t in json.loads(text).items()})
    return {n: (c1[n] - c0[n]) / (dt * 1000.0) * 1e6 for n in children if c0[n] is not None and c1[n] is not None}


#: The shape this bench measures (its floor is a process per role): ``run``'s default is ``one``.
PER_NODE = ('--processes', 'node')


def run(out: Path, *args: str, timeout: float = 600.0, prefix: Sequence[str] = ()) -> dict[str, Any]:
    """One ``delay-control run``; its summary plus the numbers read from its bag.

    ``prefix`` goes before the command (e.g. ``runuser -u USER --`` to run it as another user).
    """
    argv = [*prefix, sys.executable, '-m', 'delay_control.cli', 'run', '--out', str(out), '--no-figures', *args]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    env.pop('DELAY_CONTROL_REALTIME', None)
    t0, steal0 = time.monotonic(), steal_ms()
    # cwd too: ``python -m`` puts the working directory before PYTHONPATH, so a run started from another
    # checkout would import that checkout's delay_control, not ROOT's
    p = subprocess.run(argv, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, timeout=timeout,
                       check=False)
    wall, steal = time.monotonic() - t0, steal_ms() - steal0
    try:
        s = json.loads((out / 'summary.json').read_text())
    except OSError:
        return {'status': 'no summary', 'text': p.stdout.decode(errors='replace')[-2000:], 'wall_s': wall}
    s['wall_s'], s['steal_ms'] = wall, steal
    try:
        diag = diagnostics_by_node(open_bag(out / 'bag'))
    except Exception as err:  # noqa: BLE001 - a failed run may have no readable bag
        s['bag_read_error'] = str(err)
        return s
    s['relay_error'] = _worst(diag.get('delay_relay', []), 'delay_error')
    s['state_age'] = _worst(diag.get('predictor_controller', []), 'state_age')
    return s


def _worst(rows: list[dict[str, str]], prefix: str) -> dict[str, float]:
    def num(r: dict[str, str], k: str) -> float:
        try:
            return float(r.get(k, 'nan'))
        except ValueError:
            return math.nan
    core = rows[1:-1] if len(rows) > 2 else rows  # the first and last windows hold the start and stop
    p99 = [(v, num(r, 'steal_ms')) for r in core if math.isfinite(v := num(r, f'{prefix}_p99_ms'))]
    mx = [v for r in core if math.isfinite(v := num(r, f'{prefix}_max_ms'))]
    worst = max(p99, default=(math.nan, math.nan))
    # the worst window's VM steal (all CPUs), and that p99 over the windows with none
    calm = [v for v, steal in p99 if steal == 0.0]
    return {'p99_ms': worst[0], 'p99_median_ms': float(np.median([v for v, _ in p99])) if p99 else math.nan,
            'max_ms': max(mx) if mx else math.nan, 'worst_steal_ms': worst[1],
            'p99_without_steal_ms': max(calm) if calm else math.nan, 'windows_without_steal': len(calm),
            'windows': len(p99)}


def _pct(xs: list[float], q: float) -> float:
    return float(np.percentile(xs, q)) if xs else math.nan


def report_wall(label: str, runs: list[dict[str, Any]], lockstep_rms: list[float], floors: dict[str, dict]) -> None:
    done = [r for r in runs if r.get('status') == 'completed']
    print(f'\n### wall clock, a process per node, {label}: {len(done)} of {len(runs)} runs completed')
    for r in runs:
        if r.get('status') != 'completed':
            print(f'  run {r.get("status")}: {r.get("failed_node")}: {r.get("reason") or r.get("text", "")[:300]}')
    if not done:
        return
    ticks = [r['duration_s'] * r['rate_hz'] for r in done]
    print('| node | missed deadlines (worst run) | period p99 (worst window) | period max | CPU us/tick (median) '
          '| floor plain | floor raw |')
    print('|---|---|---|---|---|---|---|')
    for n in (*NODES, 'recorder'):
        cpu = float(np.median([r['cpu_us_per_tick'].get(n, math.nan) for r in done]))
        fp, fr = floors.get('plain', {}).get(n, math.nan), floors.get('raw', {}).get(n, math.nan)
        if n == 'recorder':
            print(f'| {n} | - | - | - | {cpu:.0f} | {fp:.0f} | {fr:.0f} |')
            continue
        missed = max(r['timing'][n]['missed_deadlines'] / t * 100 for r, t in zip(done, ticks))
        p99 = max(r['timing'][n]['period_p99_ms'] for r in done)
        mx = max(r['timing'][n]['period_max_ms'] for r in done)
        print(f'| {n} | {missed:.3f} % | {p99:.3f} ms | {mx:.2f} ms | {cpu:.0f} | {fp:.0f} | {fr:.0f} |')
    total = [sum(r['cpu_us_per_tick'].values()) for r in done]
    print(f'whole stack: {np.median(total):.0f} us per tick = {np.median(total) / 1000:.2f} cores '
          f'(floor plain {sum(floors.get("plain", {}).values()) / 1000:.2f}, '
          f'raw {sum(floors.get("raw", {}).values()) / 1000:.2f} cores)')
    re_p99 = max(r['relay_error']['p99_ms'] for r in done)
    re_max = max(r['relay_error']['max_ms'] for r in done)
    age = max(r['state_age']['p99_ms'] for r in done)
    print(f'relay applied-delay error: p99 {re_p99:.3f} ms (worst window of all runs; median window '
          f'{np.median([r["relay_error"]["p99_median_ms"] for r in done]):.3f} ms), max {re_max:.3f} ms')
    print(f'state age at the controller: p99 {age:.3f} ms (worst window)')
    print('VM steal time per run (the hypervisor\'s, all CPUs): '
          + ', '.join(f'{r.get("steal_ms", math.nan):.0f}' for r in done) + ' ms')
    rms = np.array([r['error_deg']['rms'] for r in done])
    rel = np.abs(rms / np.asarray(lockstep_rms) - 1.0) * 100
    print('RMS error link1/link2 deg: ' + '; '.join(f'{a:.4f}/{b:.4f}' for a, b in rms)
          + f' (lockstep {lockstep_rms[0]:.4f}/{lockstep_rms[1]:.4f}); worst deviation {rel.max():.1f} %')


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--runs', type=int, default=5)
    p.add_argument('--duration', type=float, default=60.0)
    p.add_argument('--floor-duration', type=float, default=20.0)
    p.add_argument('--external-runs', type=int, default=3)
    p.add_argument('--lockstep-duration', type=float, default=10.0)
    p.add_argument('--gc-duration', type=float, default=30.0, help="one run per realtime.gc mode (0: none)")
    p.add_argument('--only', choices=('floor', 'wall', 'gc', 'external', 'lockstep'), action='append')
    p.add_argument('--out', type=Path)
    args = p.parse_args()
    only = set(args.only or ('floor', 'wall', 'gc', 'external', 'lockstep'))
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_loop_'))
    print(f'# bench_loop: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, output in {out}')
    floors: dict[str, dict[str, float]] = {}
    if 'floor' in only:
        timing: dict[str, dict[str, dict[str, float]]] = {}
        for api in ('plain', 'raw'):
            floors[api] = floor(api, args.floor_duration, rt=True, timing=timing.setdefault(api, {}))
        print('\n### rclpy floor (minimal nodes, same topology, EventsExecutor, SCHED_FIFO by role), us per tick')
        for api, f in floors.items():
            per_node = ', '.join(f'{n} {v:.0f}' for n, v in f.items())
            print(f'  {api}: {per_node}; all {sum(f.values()) / 1000:.2f} cores')
        print('\n### the floor\'s own deadlines (timer roles; missed: run more than a period late), '
              f'{args.floor_duration:g} s less 4 s of discovery')
        for api, roles in timing.items():
            per_role = ', '.join(f'{n} {t["missed"] / t["samples"] * 100:.3f} % (p99 {t["lateness_p99_ms"]:.2f} ms, '
                                 f'max {t["lateness_max_ms"]:.1f} ms)' for n, t in roles.items() if t.get('samples'))
            print(f'  {api}: {per_role}')
        print('\n### each node in the floor topology (the other four roles minimal, raw), us per tick')
        print('| node | the node | the minimal role, same run of the others | ratio |')
        print('|---|---|---|---|')
        for node in NODES:
            mixed = floor('raw', args.floor_duration, rt=True, real=node)
            base = floor('raw', args.floor_duration, rt=True)
            print(f'| {node} | {mixed[node]:.0f} | {base[node]:.0f} | {mixed[node] / base[node]:.2f} |')
    if 'wall' in only:
        lock = run(out / 'lockstep_ref', '--clock', 'lockstep', '--single-process', '--duration', f'{args.duration:g}',
                   '--realtime', 'off')
        lockstep_rms = lock['error_deg']['rms']
        print(f'\nlockstep reference ({args.duration:g} s, one process): '
              f'RMS {lockstep_rms[0]:.4f} / {lockstep_rms[1]:.4f} deg')
        for rt in ('on', 'off'):
            runs = [run(out / f'wall_rt{rt}_{i}', '--clock', 'wall', '--duration', f'{args.duration:g}',
                        '--realtime', rt, *PER_NODE) for i in range(args.runs)]
            report_wall(f'--realtime {rt}', runs, lockstep_rms, floors)
    if 'gc' in only and args.gc_duration:
        print(f'\n### the garbage collector ({args.gc_duration:g} s per mode, SCHED_FIFO by role)')
        for mode in ('default', 'freeze', 'manual'):
            cfg = gc_config(out, mode)
            s = run(out / f'gc_{mode}', '--config', str(cfg), '--realtime', 'config', '--duration',
                    f'{args.gc_duration:g}', *PER_NODE)
            if s.get('status') != 'completed':
                print(f'  gc {mode}: {s.get("status")}: {s.get("reason")}')
                continue
            t = s['timing']
            ticks = s['duration_s'] * s['rate_hz']
            print(f'  gc {mode}: ' + '; '.join(f'{n} missed {t[n]["missed_deadlines"] / ticks * 100:.3f} %, '
                                               f'max period {t[n]["period_max_ms"]:.2f} ms' for n in NODES))
    if 'external' in only and args.external_runs:
        if importlib.util.find_spec('delay_control.testing.drive') is None:
            print('\n### external drive: skipped (delay_control.testing.drive is not in this checkout)')
        else:
            external(out, args.external_runs)
    if 'lockstep' in only:
        print(f'\n### lockstep steps per second ({args.lockstep_duration:g} s runs, recorder on)')
        for rt in ('on', 'off'):  # on: SCHED_FIFO by role, as `run` does by default
            for shape, processes in (('one process', 'one'), ('a process per node', 'node')):
                s = run(out / f'lockstep_{processes}_rt_{rt}', '--clock', 'lockstep', '--duration',
                        f'{args.lockstep_duration:g}', '--realtime', rt, '--processes', processes)
                steps = s.get('steps') or 0
                rate = steps / s['run_s'] if s.get('run_s') else math.nan
                cpu = s.get('cpu_us_per_tick', {})
                print(f'  {shape}, realtime {rt}: {rate:.0f} steps/s ({steps} steps in {s.get("run_s", math.nan):.2f} '
                      's); CPU us per step: ' + ', '.join(f'{n} {v:.0f}' for n, v in cpu.items()))
    return 0


def gc_config(out: Path, mode: str) -> Path:
    """The default configuration with SCHED_FIFO by role and ``realtime.gc: mode`` for every node."""
    from delay_control import configs  # noqa: PLC0415 -- only the gc mode of the bench needs the configs

    cfg = configs.load(configs.default_config())
    for node in params.REALTIME_PRIORITY:
        cfg = configs.override(cfg, node, **{**params.realtime_values(node), 'realtime.gc': mode})
    path = out / f'gc_{mode}.yaml'
    out.mkdir(parents=True, exist_ok=True)
    configs.write(path, cfg, f'bench_loop.py: default config, SCHED_FIFO by role, realtime.gc {mode}')
    return path


def external(out: Path, runs: int) -> None:
    """Runs against the external test drive, a process of its own on the wall clock."""
    done = 0
    print(f'\n### external drive (delay_control.testing.drive), {runs} runs of 20 s, a process per node')
    for i in range(runs):
        env = _env()
        # a ros2_control PC runs its loop at SCHED_FIFO 50 (controller_manager); so does the test drive here
        drive = procs.start('drive', ['chrt', '-f', '50', sys.executable, '-m', 'delay_control.testing.drive'],
                            env, out / f'external_{i}_drive.log', cwd=ROOT)
        try:
            os.environ['ROS_DOMAIN_ID'] = env['ROS_DOMAIN_ID']
            s = run(out / f'external_{i}', '--plant', 'external', '--clock', 'wall', '--duration', '20', *PER_NODE)
        finally:
            os.environ.pop('ROS_DOMAIN_ID', None)
            procs.stop([drive], (5.0, 2.0))
        ok = s.get('status') == 'completed'
        done += ok
        rms = s.get('error_deg', {}).get('rms', [math.nan, math.nan])
        print(f'  run {i}: {s.get("status")}{"" if ok else ": " + str(s.get("reason"))}; RMS {rms[0]:.4f}/{rms[1]:.4f} '
              f'deg; relay error p99 {s.get("relay_error", {}).get("p99_ms", math.nan):.3f} ms')
    print(f'  {done} of {runs} completed')


if __name__ == '__main__':
    raise SystemExit(main())
