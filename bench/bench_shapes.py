"""Which process shape holds the wall-clock loop, for every way a user starts it (issue 18).

In one run of this script, on this machine, interleaved (each repetition runs every mode and
shape once before the next repetition starts):

* modes: ``root`` (idle machine, real time as ``run`` asks for it), ``load`` (root, beside two
  busy loops at normal priority, one per core), ``user`` (a normal account without rtprio or
  memlock rights: what most users have), ``userload`` (that account beside the two busy loops: a
  user's machine with other work on it, the hardest case), ``hand`` (the four executables started as ``ros2 run``
  starts them, default parameters and remaps only, watched from outside);
* shapes (``run --processes``): ``one``, ``control``, ``node``.

For each mode and shape it prints runs completed of runs started, missed deadlines against
rclpy's floor (bench/floor_nodes.py: minimal nodes, same topology, measured in the same run and
mode, its roles grouped into processes as the shape groups the nodes), each node's period p99 in
its worst steady window against its floor role's (the node most above it), the relay's
applied-delay error p99 (worst window, with that window's VM steal, and the worst of the windows
without steal) and max against the floor timer's lateness p99, RMS against
a lockstep run, CPU per tick, and VM steal.  As root, every run and floor runs beside
:mod:`host_watch`'s probes (one per CPU at SCHED_FIFO 99): the time the machine held them off, and
the share of the run's longest joint-state gap it held each off, which says whether that stall was
the machine's or the loop's.

    .venv/bin/python bench/bench_shapes.py [--runs 3] [--duration 30] [--modes root load user userload hand]
                                           [--shapes one control node] [--out DIR]

``user`` and ``userload`` need root (it makes the account ``dcbench`` if missing, and runs the CLI through
``setpriv``); it is skipped otherwise.  Every process gets a private ROS domain and localhost
discovery; every process started here is ended before the script returns.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import pwd
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / 'bench'))

import numpy as np  # noqa: E402 -- after sys.path is set
from bench_loop import NODES, floor, run  # noqa: E402 -- after sys.path is set
from host_watch import HostWatch, unavailable  # noqa: E402 -- after sys.path is set

from delay_control.analysis.metrics import longest_interval  # noqa: E402 -- after sys.path is set
from delay_control.bag import open_bag  # noqa: E402 -- after sys.path is set
from delay_control.diagnostic_names import node_of  # noqa: E402 -- after sys.path is set

from delay_control.ros_env import claim_domain, ros_environ  # noqa: E402 -- after sys.path is set
from delay_control.run.plan import PROCESS_SHAPES  # noqa: E402 -- after sys.path is set
from delay_control.testing import probe  # noqa: E402 -- after sys.path is set
from delay_control.testing.load import busy_loops  # noqa: E402 -- after sys.path is set

MODES = ('root', 'load', 'user', 'userload', 'hand')
USER = 'dcbench'


def user_prefix(out: Path) -> list[str] | None:
    """argv that runs a command as :data:`USER` (made if missing), or None without root.

    ``setpriv`` with only CAP_DAC_READ_SEARCH kept: the interpreter here may live under /root,
    which the account could not read otherwise; it has neither CAP_SYS_NICE nor CAP_IPC_LOCK, and
    root's rtprio limit (0) and memlock limit, so real time is refused as for most users.
    """
    if os.geteuid() != 0 or not shutil.which('setpriv'):
        return None
    try:
        user = pwd.getpwnam(USER)
    except KeyError:
        subprocess.run(['useradd', '--no-create-home', '--shell', '/usr/sbin/nologin', USER], check=True)
        user = pwd.getpwnam(USER)
    out.mkdir(parents=True, exist_ok=True)
    shutil.chown(out, USER)
    return ['setpriv', f'--reuid={user.pw_uid}', f'--regid={user.pw_gid}', '--clear-groups',
            '--inh-caps=+dac_read_search', '--ambient-caps=+dac_read_search']


def watched(out: Path, mode: str, shape: str, duration: float) -> dict[str, Any]:
    """:func:`one_run` under a :class:`HostWatch`: what the machine took, over the run and its longest stall.

    The stall is the longest interval between two joint states in the bag (the recorder's log
    times); ``host.gap_lost`` is the share of it each CPU's probe was held off.
    """
    if unavailable():
        return one_run(out, mode, shape, duration)
    with HostWatch() as watch:
        s = one_run(out, mode, shape, duration)
    host = watch.summary()
    path = next((p for p in (out / 'bag', out.parent / 'user' / out.name / 'bag') if p.exists()), None)
    try:
        bag = open_bag(path) if path else None
        log_time = bag.raw('/joint_states').log_time if bag else np.zeros(0, dtype=np.int64)
        if (gap := longest_interval(log_time)) is not None:
            first = float(log_time.min()) * 1e-9
            host['gap_ms'] = gap['ms']
            host['gap_lost'] = watch.lost(first + gap['start_s'], first + gap['end_s'])
        if bag:
            host['missed_held'] = missed_in_held(bag, watch, float(s.get('rate_hz') or 1000.0))
    except Exception as err:  # noqa: BLE001 - a failed run may have no readable bag
        host['gap_error'] = str(err)
    s['host'] = host
    return s


def missed_in_held(bag: Any, watch: HostWatch, rate_hz: float, node: str = 'predictor_controller') -> dict[str, float]:
    """``node``'s missed deadlines, and those in windows the machine held (:meth:`HostWatch.held`).

    The windows are the node's diagnostics windows (their log times; the node counts its misses
    cumulatively); ``free_pct``: the misses outside them, per cent of the ticks outside them.
    """
    rows = [(sample.log_time * 1e-9, float(st.values['missed_deadlines'])) for sample in bag.diagnostics('/diagnostics')
            for st in sample.status if node_of(st.name) == node and 'missed_deadlines' in st.values]
    total = held = free_s = 0.0
    windows = nheld = 0
    for (t0, m0), (t1, m1) in zip(rows[1:-1], rows[2:-1]):  # the first and last hold the start and the stop
        windows += 1
        total += m1 - m0
        if watch.held(t0, t1):
            held += m1 - m0
            nheld += 1
        else:
            free_s += t1 - t0
    return {'missed': total, 'in_held': held, 'held_windows': nheld, 'windows': windows,
            'free_pct': (total - held) / (free_s * rate_hz) * 100.0 if free_s else math.nan}


def floor_missed_in_held(role: dict[str, Any], watch: HostWatch, bin_s: float = 1.0) -> float:
    """A floor role's missed deadlines outside the windows the machine held, per cent of its ticks there.

    The windows: ``bin_s`` bins over the role's report span (as long as the nodes' diagnostics windows).
    """
    a, b = role.get('span_s', (math.nan, math.nan))
    if not (math.isfinite(a) and b > a + bin_s and role.get('samples')):
        return math.nan
    bins = range(int((b - a) / bin_s))
    held = {i for i in bins if watch.held(a + i * bin_s, a + (i + 1) * bin_s)}
    free = [t for t in role['missed_at_s'] if int((t - a) / bin_s) in bins and int((t - a) / bin_s) not in held]
    ticks = role['samples'] * (1.0 - len(held) / len(bins))
    return len(free) / ticks * 100.0 if ticks else math.nan


def one_run(out: Path, mode: str, shape: str, duration: float) -> dict[str, Any]:
    """One ``run --clock wall`` of the default config in ``mode`` and ``shape``."""
    args = ['--clock', 'wall', '--processes', shape, '--duration', f'{duration:g}', '--realtime', 'on']
    if mode not in ('user', 'userload'):
        with busy_loops(mode == 'load', duration + 30.0):
            return run(out, *args)
    home = out.parent / 'user'
    prefix = user_prefix(home)
    if prefix is None:
        return {'status': 'skipped (needs root and setpriv)'}
    env = ['env', f'PYTHONPATH={ROOT}', f'HOME={home}', f'MPLCONFIGDIR={home}',
           'ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST', f'PATH={os.environ.get("PATH", "")}']
    with busy_loops(mode == 'userload', duration + 30.0):
        return run(home / out.name, *args, prefix=[*prefix, *env])


def by_hand(out: Path, seconds: float, realtime: bool, shape: str) -> dict[str, Any]:
    """The executables of ``shape`` by hand, watched from outside (delay_control.testing.probe)."""
    env = ros_environ(claim_domain())
    env['PYTHONPATH'] = os.pathsep.join([str(ROOT), *filter(None, [env.get('PYTHONPATH')])])
    res = probe.by_hand(seconds, realtime=realtime, logs=out, env=env, shape=shape)
    return {'ratio_total': round(res.ratio_total, 4), 'ratio_min': round(res.ratio_min, 3),
            'ratio_median': round(res.ratio_median, 3), 'steal_ms': res.steal_ms, 'closed_s': round(res.closed_s, 2),
            'controller_rate_hz': res.controller.get('loop_rate_hz'),
            'controller_missed': res.controller.get('missed_deadlines'), 'aborted': res.aborted}


def _missed_pct(r: dict[str, Any]) -> dict[str, float]:
    ticks = r['duration_s'] * r['rate_hz']
    return {n: r['timing'][n]['missed_deadlines'] / ticks * 100 for n in NODES if n in r.get('timing', {})}


def _host(r: dict[str, Any]) -> str:
    """A run's time held off by the machine, and its longest stall with the share of it each CPU lost."""
    h = r.get('host')
    if not h:
        return '-'
    share = '/'.join(f'{x * 100:.0f}' for x in h.get('gap_lost', [])) or '?'
    m = h.get('missed_held') or {}
    held = (f'; controller missed {m["missed"]:.0f}, {m["in_held"]:.0f} in the {m["held_windows"]} of {m["windows"]} '
            'windows held' if m else '')
    return f'{h["lost_ms"]:.0f}; gap {h.get("gap_ms", math.nan):.0f} ms ({share} %){held}'


def report(mode: str, shape: str, runs: list[dict[str, Any]], lock_rms: list[float], fl: dict[str, Any]) -> None:
    """One row of figures for ``mode`` and ``shape``."""
    done = [r for r in runs if r.get('status') == 'completed']
    fails = [f'{r.get("status")}: {r.get("failed_node")}: {str(r.get("reason") or r.get("text", ""))[:160]} '
             f'(host {_host(r)})' for r in runs if r.get('status') != 'completed']
    head = f'| {mode} | {shape} | {len(done)}/{len(runs)} |'
    if not done:
        print(head + ' - | - | - | - | - | - | - | - | - | - |' + (f'  {fails[0]}' if fails else ''))
        return
    missed = max(max(_missed_pct(r).values()) for r in done)
    period = _period_excess(done, fl.get('periods', {}))
    worst = max(done, key=lambda r: r['relay_error']['p99_ms'])['relay_error']
    re_p99, re_steal = worst['p99_ms'], worst.get('worst_steal_ms', math.nan)
    re_max = max(r['relay_error']['max_ms'] for r in done)
    # the windows without VM steal: what the relay holds where the hypervisor took nothing
    re_calm = max((r['relay_error'].get('p99_without_steal_ms', math.nan) for r in done), default=math.nan)
    calm_n = sum(r['relay_error'].get('windows_without_steal', 0) for r in done)
    all_n = sum(r['relay_error'].get('windows', 0) for r in done)
    rms = np.array([r['error_deg']['rms'] for r in done])
    dev = (np.abs(rms / np.asarray(lock_rms) - 1.0) * 100).max()
    cores = float(np.median([sum(r['cpu_us_per_tick'].values()) for r in done])) / 1000
    steal = ', '.join(f'{r.get("steal_ms", math.nan):.0f}' for r in runs)
    host = '; '.join(_host(r) for r in runs)
    free = max((r.get('host', {}).get('missed_held', {}).get('free_pct', math.nan) for r in done), default=math.nan)
    ffree = fl.get('missed_free_pct', math.nan)
    fm, fl_late = fl.get('missed_pct', math.nan), fl.get('lateness_p99_ms', math.nan)
    fl_late_w = fl.get('lateness_p99_worst_window_ms', math.nan)
    print(f'{head} {missed:.2f} % ({missed / fm:.1f}x floor {fm:.2f} %) | {free:.2f} % ({free / ffree:.1f}x floor '
          f'{ffree:.2f} %) | {period} | '
          f'{re_p99:.2f} / {re_max:.1f} ms (its steal {re_steal:.0f} ms) | {re_calm:.2f} ms ({calm_n}/{all_n}) | '
          f'{fl_late:.2f} / {fl_late_w:.2f} ms | '
          f'{rms[:, 0].min():.3f}-{rms[:, 0].max():.3f} / {rms[:, 1].min():.3f}-{rms[:, 1].max():.3f} '
          f'(worst {dev:.0f} %) | {cores:.2f} | {steal} | {host} |' + ('  ' + '; '.join(fails) if fails else ''))


def _period_excess(done: list[dict[str, Any]], floor_periods: dict[str, float]) -> str:
    """Each node's period p99 of its worst steady window against its floor role's: the worst excess.

    Like for like: a timer node against the floor's timer, the controller's and the relay's
    arrivals against the floor's; the run's start and stop windows left out (the floor has neither).
    """
    rows = []
    for n in NODES:
        ours = max((r['timing'][n].get('period_p99_steady_ms', math.nan) for r in done if n in r['timing']),
                   default=math.nan)
        rows.append((ours - floor_periods.get(n, math.nan), n, ours, floor_periods.get(n, math.nan)))
    rows = [row for row in rows if math.isfinite(row[0])]
    if not rows:
        return '-'
    excess, n, ours, base = max(rows)
    return f'{excess:+.2f} ms: {n} {ours:.2f} (floor {base:.2f})'


def floor_of(mode: str, shape: str, seconds: float) -> dict[str, Any]:
    """rclpy's floor in ``mode``'s conditions and ``shape``'s processes.

    Its worst role's missed deadlines (the controller's by the real one's rule: a state stepped more
    than a period after its stamp), and the worst timer's lateness p99 (plant, generator).
    """
    timing: dict[str, dict[str, float]] = {}
    watch = HostWatch() if not unavailable() else contextlib.nullcontext()
    with busy_loops(mode in ('load', 'userload'), seconds + 30.0), watch:
        floor('raw', seconds, rt=mode in ('root', 'load'), timing=timing, shape=shape)
    watched = isinstance(watch, HostWatch)
    lost = watch.summary()['lost_ms'] if watched else math.nan
    periods = {n: t['period_p99_worst_window_ms'] for n, t in timing.items() if 'period_p99_worst_window_ms' in t}
    roles = {n: t for n, t in timing.items() if t.get('samples')}
    if not roles:
        return {'periods': periods}
    free = max((floor_missed_in_held(t, watch) for t in roles.values()), default=math.nan) if watched else math.nan
    timers = [t for n, t in roles.items() if n != 'predictor_controller'] or list(roles.values())
    return {'missed_pct': max(t['missed'] / t['samples'] * 100 for t in roles.values()),
            'lateness_p99_ms': max(t['lateness_p99_ms'] for t in timers),
            'lateness_p99_worst_window_ms': max(t['lateness_p99_worst_window_ms'] for t in timers),
            'periods': periods, 'host_lost_ms': lost, 'missed_free_pct': free}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split('\n')[0])
    p.add_argument('--runs', type=int, default=3, help='repetitions of every mode and shape')
    p.add_argument('--duration', type=float, default=30.0)
    p.add_argument('--floor-duration', type=float, default=15.0)
    p.add_argument('--hand-duration', type=float, default=10.0)
    p.add_argument('--modes', nargs='+', choices=MODES, default=list(MODES))
    p.add_argument('--shapes', nargs='+', choices=PROCESS_SHAPES, default=list(PROCESS_SHAPES))
    p.add_argument('--out', type=Path)
    args = p.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix='bench_shapes_'))
    out.mkdir(parents=True, exist_ok=True)
    out.chmod(0o755)
    print(f'# bench_shapes: {os.cpu_count()} CPUs, load {os.getloadavg()[0]:.2f}, '
          f'{time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())}, output in {out}')
    lock = run(out / 'lockstep_ref', '--clock', 'lockstep', '--processes', 'one', '--duration', f'{args.duration:g}',
               '--realtime', 'off')
    lock_rms = lock['error_deg']['rms']
    print(f'lockstep reference ({args.duration:g} s): RMS {lock_rms[0]:.4f} / {lock_rms[1]:.4f} deg')
    run_modes = [m for m in args.modes if m != 'hand']
    floors = {(m, shape): floor_of(m, shape, args.floor_duration) for m in run_modes for shape in args.shapes}
    results: dict[tuple[str, str], list[dict[str, Any]]] = {}
    hands: list[tuple[str, bool, dict[str, Any]]] = []
    for i in range(args.runs):
        for mode in run_modes:
            for shape in args.shapes:
                s = watched(out / f'{mode}_{shape}_{i}', mode, shape, args.duration)
                results.setdefault((mode, shape), []).append(s)
                print(f'  [{i}] {mode} {shape}: {s.get("status")}', file=sys.stderr, flush=True)
        if 'hand' in args.modes:
            for shape in args.shapes:
                for rt in (False, True):
                    hands.append((shape, rt, by_hand(out / f'hand_{shape}_{i}_{"rt" if rt else "nort"}',
                                                     args.hand_duration, rt, shape)))
    print('\nfloor (raw minimal nodes, same mode and shape): ' + '; '.join(
        f'{m} {shape} missed {f.get("missed_pct", math.nan):.2f} %, timer lateness p99 '
        f'{f.get("lateness_p99_ms", math.nan):.2f} ms, machine held off {f.get("host_lost_ms", math.nan):.0f} ms'
        for (m, shape), f in floors.items()))
    print('\n| mode | shape | completed | missed deadlines, worst node | missed outside the windows the machine held '
          '(controller; floor: worst role) | period p99 of the worst steady window, the node most above its floor role '
          '| relay error p99 / '
          'max, worst window | relay error p99, worst window without steal (windows) | floor timer late p99: run / '
          'worst window | RMS deg link1 / link2 (vs lockstep) | cores | steal ms per run | held off by the machine, '
          'ms; longest joint-state gap (share of it each CPU\'s probe was held off), per run |')
    print('|---|---|---|---|---|---|---|---|---|---|---|---|---|')
    for (mode, shape), runs in results.items():
        report(mode, shape, runs, lock_rms, floors.get((mode, shape), {}))
    print('\nby hand (the executables of each shape, defaults and remaps only; commands per joint state in 1 s '
          'windows, seen from outside):')
    for shape, rt, h in hands:
        print(f'  {shape}, real-time defaults {"on " if rt else "off"}: ' + json.dumps(h))
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
