"""Wall-clock runs: one that completes, and the ways one ends early (a node killed, Ctrl-C)."""

from __future__ import annotations

import math
import os
import signal
import time
from pathlib import Path

import numpy as np

from delay_control.analysis import replay
from delay_control.analysis.recording import load_recording
from delay_control.bag import open_bag, recover_bag
from delay_control.realtime import steal_ms

from run_procs import clamp_config, orchestrate, worst_period_p99_ms  # noqa: F401 - fixtures

#: A run that outlasts every test below (each ends it early).
LONG = '60'


def test_wall_run_of_3_s_completes_with_a_summary(orchestrate, clamp_config) -> None:
    """One process for the nodes (the cheaper mode on a busy machine); torques clamped, not aborted."""
    o = orchestrate('wall', '--config', str(clamp_config), '--duration', '3', '--single-process')
    code = o.wait(timeout=120)
    text = o.text()
    assert code == 0, text
    s = o.summary()
    assert s['status'] == 'completed' and s['clock'] == 'wall' and s['single_process'] is True
    assert 2.9 < s['run_s'] < 4.0
    assert s['lossless'] is True, s['messages']
    assert len(s['error_deg']['rms']) == 2 and all(np.isfinite(s['error_deg']['rms']))
    assert abs(s['tau_hat_ms'] - 51.0) < 1e-9  # assumed delay + the config's loop_delay of 1 ms
    assert s['applied_delay']['relay_diagnostics']['mean_ms'] >= 50.0
    # the age of the command in effect at the arm, from the bag's stamps: the relay's 50 ms, plus the
    # loop's own sample or two (read, compute, latch), more where the run's own periods were longer
    # (CI in a slow period: p50 55 ms); set beside the relay's own figure
    arm = s['applied_delay']['measured']['per_command']
    late = worst_period_p99_ms(s)
    assert 50.0 <= arm['p50_ms'] <= 50.0 + max(4.0, late) and arm['commands_applied'] > 1000, (arm, late)
    assert s['applied_delay']['agreement']['verdict'] and 'relay vs arm' in text
    assert s['messages']['/joint_states']['recorded'] > 1000
    assert 'RMS error' in text and 'delay applied' in text and 'loop timing' in text
    assert 'longest stall' in text and 'after a stall' not in text and s['stall']['ms'] > 0.5
    assert 'stall_before_end' not in s  # it completed
    assert (o.out / 'run_error.png').is_file() and (o.out / 'logs' / 'loop.log').is_file()
    bag = open_bag(o.out / 'bag')
    assert not bag.truncated and (o.out / 'bag' / 'metadata.yaml').is_file()
    # the recording starts together with the trajectory: its first reference is t = 0 ...
    ref = bag.joint_trajectory('/reference', ['joint1', 'joint2'])
    assert np.all(ref.positions[0] == 0.0)
    # ... a few ms at most after the plant's first sample
    js = bag.joint_states('/joint_states')
    assert 0 <= ref.stamp.min() - js.stamp.min() < 200_000_000
    _replays_exactly(o)


def _replays_exactly(o) -> None:
    """Every command again from the recorded inputs by the node's rules (late ticks, stale inputs, restarts)."""
    rec = load_recording(o.out / 'bag', need=('joint_states', 'reference', 'command'), want=())
    res = replay.replay(rec)
    assert res.source.startswith('step records') and not res.unreproduced, res.unreproduced
    assert res.compared == len(rec.command) > 100
    assert res.max_abs_diff <= 1e-9, (res.max_abs_diff, res.first_mismatch, replay.format_result(res))
    # the zeros it sent without a step are the node's own count of them
    zeros = int(((res.status == replay.NO_INPUT) | (res.status == replay.FAULT_ZERO)).sum())
    assert zeros == o.summary()['dropped']['predictor_controller']['zero_commands']


def _running(o) -> None:
    o.wait_for('starting')
    time.sleep(1.0)


def test_a_run_that_ends_after_a_stall_of_its_loop_says_so(orchestrate, clamp_config) -> None:
    """The loop process held (SIGSTOP, as a machine that does not run it holds it) for 0.3 s, then killed."""
    o = orchestrate('stalled', '--config', str(clamp_config), '--duration', LONG, '--processes', 'one')
    _running(o)
    time.sleep(1.0)
    loop = o.pids()['loop']
    stopped_at = time.time_ns()
    os.kill(loop, signal.SIGSTOP)
    time.sleep(0.3)
    os.kill(loop, signal.SIGCONT)
    time.sleep(0.3)
    os.kill(loop, signal.SIGKILL)
    code, text = o.finish(timeout=30)
    assert code not in (0, 130), text
    s = o.summary()
    st = s['stall_before_end']
    assert 290.0 <= st['ms'] < 1000.0, st
    # the longest of the run too
    assert st['ms'] == s['stall']['ms'] and abs(st['start_s'] - s['stall']['start_s']) < 1e-6, s['stall']
    first = open_bag(o.out / 'bag').joint_states('/joint_states').log_time.min()
    # it began when the process was stopped (the last state before it, received a little later)
    assert abs(first + st['start_s'] * 1e9 - stopped_at) < 100e6, (st, (stopped_at - first) / 1e9)
    assert st['to_last_s'] <= 0.4, st
    assert 'after a stall' in text and f'{st["ms"]:.0f} ms without a joint state' in text, text


def test_a_killed_node_ends_the_run_at_once_naming_it(orchestrate, clamp_config) -> None:
    """Noticed at once, the rest stopped by SIGINT, no timeout waited out (the time to exit: bench/soak_orphans.py)."""
    o = orchestrate('killed', '--config', str(clamp_config), '--duration', LONG, '--processes', 'node')
    _running(o)
    victim = o.pids()['predictor_controller']
    killed_at = time.time_ns()
    steal0 = steal_ms()
    os.kill(victim, signal.SIGKILL)
    code = o.wait(timeout=30)
    # the VM's own stalls are not the run's (CI once: 3.03 s to exit, the loop stalled 1 s then)
    stolen = (steal_ms() - steal0) / 1000
    stolen = stolen if math.isfinite(stolen) else 0.0
    text = o.text()
    assert code not in (0, 130), text
    s = o.summary()
    # the orchestrator looks every 20 ms; 0.5 s leaves a busy machine's scheduling room, not a missed death
    noticed = (s['ended_unix_ns'] - killed_at) / 1e9
    assert noticed > 0 and noticed - stolen < 0.5, f'noticed {noticed:.3f} s after the kill, VM steal {stolen:.2f} s'
    # every other process ended on its first signal, none on a timeout (a failed run waits 0.7 s for SIGINT)
    others = {n: how for n, how in s['stopped_by'].items() if n != 'predictor_controller'}
    assert set(others.values()) == {'SIGINT'} and s['stopped_by']['predictor_controller'] == 'killed by SIGKILL', s
    assert s['stop_s'] > 0 and f'stopped         in {s["stop_s"]:.2f} s' in text
    assert 'predictor_controller' in text and 'SIGKILL' in text and s['failed_node'] == 'predictor_controller'
    bag = open_bag(o.out / 'bag')
    assert not bag.truncated  # the recorder closed it
    cmd = bag.multi_array('/effort_command')
    # the controller's commands are there up to the kill
    assert cmd.log_time.max() > killed_at - 200_000_000
    js = bag.joint_states('/joint_states')
    # received up to the kill (log time: a plant that fell behind on a busy machine
    # stamps its samples on the sample grid, which then lags the wall clock)
    assert js.log_time.max() >= killed_at - 200_000_000
    for pid in o.pids().values():
        stat = Path(f'/proc/{pid}/stat')
        assert not stat.exists() or 'Z' in stat.read_text().split()[2]


def test_a_killed_recorder_leaves_a_bag_recover_bag_restores(orchestrate, clamp_config) -> None:
    o = orchestrate('recorder', '--config', str(clamp_config), '--duration', LONG)
    _running(o)
    time.sleep(1.0)
    killed_at = time.time_ns()
    os.kill(o.pids()['recorder'], signal.SIGKILL)
    code = o.wait(timeout=30)
    text = o.text()
    assert code not in (0, 130) and 'recorder' in text and 'SIGKILL' in text, text
    assert not (o.out / 'bag' / 'metadata.yaml').exists()
    assert open_bag(o.out / 'bag').truncated
    report = recover_bag(o.out / 'bag')
    assert report.messages > 0
    bag = open_bag(o.out / 'bag')
    assert not bag.truncated and (o.out / 'bag' / 'metadata.yaml').is_file()
    js = bag.joint_states('/joint_states')
    logged = np.sort(js.log_time)
    # all but at most the last second (the writer flushes every second); log time is
    # the recorder's clock, which is what its flushing follows
    assert logged.max() >= killed_at - 1_000_000_000 - 100_000_000, (killed_at - logged.max()) * 1e-9
    assert bag.topics['/reference'].message_count > 0 and bag.config['run']['clock'] == 'wall'


def test_sigint_stops_everything_cleanly_with_status_130(orchestrate, clamp_config) -> None:
    o = orchestrate('sigint', '--config', str(clamp_config), '--duration', LONG)
    _running(o)
    o.proc.send_signal(signal.SIGINT)
    code = o.wait(timeout=30)
    text = o.text()
    assert code == 130, text
    s = o.summary()
    assert s['status'] == 'interrupted'
    assert set(s['stopped_by'].values()) == {'SIGINT'}, s['stopped_by']
    assert s['lossless'] is True, s['messages']
    bag = open_bag(o.out / 'bag')
    assert not bag.truncated and (o.out / 'bag' / 'metadata.yaml').is_file()
    for topic, m in s['messages'].items():
        assert bag.topics[topic].message_count == m['published'], topic
    _replays_exactly(o)  # interrupted: the step records were flushed at the stop
