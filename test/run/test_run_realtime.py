"""Real time and faults of the wall-clock loop, a process per node: priorities by role, a dead orchestrator, a stall."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_msgs.msg import Float64MultiArray

from delay_control.bag import open_bag, recover_bag
from delay_control.run import procs
from delay_control.run.procs import running
from delay_control.run.summary import diagnostics_by_node

from run_procs import AS_USER, clamp_config, normal_user, orchestrate, user_dir  # noqa: F401 - fixtures


@pytest.mark.skipif(os.geteuid() != 0, reason='SCHED_FIFO needs root or an rtprio limit')
def test_realtime_on_gives_fifo_by_role_and_records_it(orchestrate, clamp_config) -> None:
    """3 s of SCHED_FIFO (bounded: the run ends itself), a process per node."""
    o = orchestrate('rt', '--config', str(clamp_config), '--duration', '3', '--realtime', 'on', '--processes', 'node')
    assert o.wait(timeout=120) == 0, o.text()
    text = o.text()
    assert 'run: real time granted: plant_sim SCHED_FIFO 50 memory locked' in text
    assert 'orchestrator not real-time' in text and 'REFUSED' not in text
    s = o.summary()
    got = {n: v['applied'] for n, v in s['realtime'].items()}
    want = {'plant_sim': 50, 'delay_relay': 50, 'predictor_controller': 50, 'trajectory_generator': 45,
            'delay_control_recorder': 40}
    assert {n: (g['policy'], g['priority'], g['memory_locked']) for n, g in got.items()} == {
        n: ('fifo', p, True) for n, p in want.items()}, got
    # the orchestrator itself stays on the default scheduler
    assert os.sched_getscheduler(0) == os.SCHED_OTHER
    # the bag holds what was asked (the stored config) and what each node got (its diagnostics)
    bag = open_bag(o.out / 'bag')
    diag = diagnostics_by_node(bag)
    assert {diag[n][-1]['sched_policy'] for n in want if n in diag} == {'fifo'}
    assert diag['trajectory_generator'][-1]['sched_priority'] == '45'
    assert bag.config['predictor_controller']['realtime.policy'] == 'fifo'
    assert 'real time       plant_sim SCHED_FIFO 50 memory locked' in text  # the summary says it as the start did


@pytest.mark.skipif(os.geteuid() != 0, reason='SCHED_FIFO needs root or an rtprio limit')
def test_what_was_granted_is_said_before_the_experiment_starts(orchestrate, clamp_config) -> None:
    """0.5 s of lockstep in one process at SCHED_FIFO (as root: granted)."""
    o = orchestrate('granted', '--config', str(clamp_config), '--realtime', 'on', '--clock', 'lockstep',
                    '--duration', '0.5', '--single-process')
    assert o.wait(timeout=120) == 0, o.text()
    text = o.text()
    line = next((x for x in text.splitlines() if x.startswith('run: real time granted: ')), '')
    assert line == ('run: real time granted: ' + ', '.join(
        f'{n} SCHED_FIFO {p} memory locked cpu latency 0 us' for n, p in (
            ('plant_sim', 50), ('delay_relay', 50), ('predictor_controller', 50), ('trajectory_generator', 50),
            ('delay_control_recorder', 40))) + '; orchestrator not real-time'), text  # one process: its strongest
    assert text.index(line) < text.index('starting 500 lockstep steps')
    assert 'WARNING' not in text
    got = o.summary()['realtime']
    assert got['trajectory_generator']['asked']['priority'] == 45  # asked by role, granted as the process's
    assert got['delay_control_recorder']['applied']['refused'] == []


def test_a_node_started_by_a_normal_user_warns_once_how_to_permit_real_time_and_runs_on(normal_user, tmp_path) -> None:
    import shutil
    import sys

    from delay_control.ros_env import ros_environ
    from run_procs import ROOT

    home = user_dir('dcrt_home_')  # the user's: logs of rcl
    env = ros_environ(int(os.environ['ROS_DOMAIN_ID']))
    env.pop('DELAY_CONTROL_REALTIME')  # the node's own defaults: SCHED_FIFO 45, memory locked
    env.update(HOME=str(home), ROS_LOG_DIR=str(home), PYTHONPATH=str(ROOT))
    log_path = tmp_path / 'generator.log'
    prefix = [a.format(user=normal_user) for a in AS_USER]
    try:
        node = procs.start('trajectory_generator',
                           [*prefix, sys.executable, '-m', 'delay_control.nodes.trajectory_generator'], env, log_path)
        try:
            end = time.monotonic() + 60
            while 'real time: ' not in log_path.read_text(errors='replace'):
                assert node.alive(), log_path.read_text(errors='replace')
                assert time.monotonic() < end, log_path.read_text(errors='replace')
                time.sleep(0.05)
            assert node.alive()  # it runs on
        finally:
            procs.stop([node], (10.0, 2.0))
    finally:
        shutil.rmtree(home, ignore_errors=True)
    text = log_path.read_text(errors='replace')
    warnings = [x for x in text.splitlines() if '[WARN]' in x]
    assert len(warnings) == 1, text  # one warning for all three refusals
    w = warnings[0]
    assert 'SCHED_FIFO priority 45 not permitted' in w and 'mlockall' in w
    assert 'CPU wake-up latency 0 us (/dev/cpu_dma_latency) refused' in w and 'KERNEL=="cpu_dma_latency"' in w
    assert '"<user> - rtprio 99"' in w and '"<user> - memlock unlimited"' in w and '/etc/security/limits.conf' in w
    assert 'docker run --ulimit rtprio=99 --ulimit memlock=-1 --cap-add=sys_nice' in w
    assert 'real time: default scheduler, other threads SCHED_BATCH, all cpus, memory not locked, gc freeze' in text
    assert node.proc.returncode == 0 and node.how_stopped == 'SIGINT', text


def test_realtime_off_keeps_the_default_scheduler(orchestrate, clamp_config) -> None:
    o = orchestrate('nort', '--config', str(clamp_config), '--duration', '1', '--realtime', 'off', '--single-process')
    assert o.wait(timeout=120) == 0, o.text()
    got = o.summary()['realtime']
    assert {v['applied']['policy'] for v in got.values()} == {'other'}, got
    # below the loop's thread as at real time: the recorder's threads at batch, the loop process's others too
    assert got['delay_control_recorder']['applied']['batch'] == 'all', got['delay_control_recorder']
    assert {v['applied']['batch'] for n, v in got.items() if n != 'delay_control_recorder'} == {'others'}, got
    # the recorder times every message: its collector is frozen even so (a privilege it does not need)
    assert got['delay_control_recorder']['applied']['gc'] == 'freeze', got['delay_control_recorder']
    assert {v['applied']['gc'] for n, v in got.items() if n != 'delay_control_recorder'} == {'default'}, got


class _Probe:
    """An rclpy subscriber to /effort_command in the test run's domain."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node('probe_effort', context=self.context)
        self.got: list[tuple[float, ...]] = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(Float64MultiArray, '/effort_command', lambda m: self.got.append(tuple(m.data)),
                                      qos)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def spin(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.01)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


def test_a_killed_orchestrator_takes_every_process_with_it_commanding_zero(orchestrate, clamp_config) -> None:
    probe = _Probe()
    try:
        o = orchestrate('orphan', '--config', str(clamp_config), '--duration', '60', '--processes', 'node')
        o.wait_for('starting')
        probe.spin(2.0)
        end = time.monotonic() + 15.0  # the probe, another participant, is found by discovery: a moment or seconds
        while len(probe.got) <= 200 and time.monotonic() < end:
            probe.spin(0.1)
        assert len(probe.got) > 200 and np.abs(np.array(probe.got)).max() > 0  # commanding
        pids = o.pids()
        os.kill(o.proc.pid, signal.SIGKILL)  # as the OOM killer would: no handler runs
        t0 = time.monotonic()
        while any(running(p) for p in pids.values()) and time.monotonic() - t0 < 5.0:
            probe.spin(0.02)
        gone = time.monotonic() - t0
        # every child ends by itself (issue 9's "within 1 s" is timed by bench/soak_orphans.py, 50 tries idle
        # and beside load: worst 0.45 s; not here, where CI's machine has taken twice the idle time to exit)
        assert not [n for n, p in pids.items() if running(p)], f'still running after {gone:.1f} s'
        probe.spin(0.3)
        assert probe.got[-1] == (0.0, 0.0), probe.got[-5:]  # the controller's last word is zero torque ...
        log = (o.out / 'logs' / 'predictor_controller.log').read_text(encoding='utf-8', errors='replace')
        assert 'stopping: commanded zero torque' in log  # ... sent as it stopped, not a stale-input zero
    finally:
        probe.close()
    rec = recover_bag(o.out / 'bag')
    bag = open_bag(o.out / 'bag')
    assert rec is not None and not bag.truncated
    assert bag.joint_states('/joint_states').stamp.size > 1000


#: A bench's part: start a run with procs.start, print its pid, wait to be killed.
_BENCH = """
import os, sys, time
from pathlib import Path
from delay_control.run import procs
out = Path(sys.argv[1])
argv = procs.python_module('delay_control.cli', 'run', '--config', sys.argv[2], '--duration', '60',
                           '--processes', 'node', '--realtime', 'off', '--no-figures', '--out', str(out / 'run'))
print(procs.start('run', argv, dict(os.environ), out / 'run.log').pid, flush=True)
time.sleep(120)
"""


def test_a_run_started_by_a_killed_bench_ends_with_every_node(tmp_path, clamp_config) -> None:
    """The bench (the run's starter, as under ``timeout``) is SIGKILLed: the orchestrator and its nodes end."""
    bench = subprocess.Popen([sys.executable, '-c', _BENCH, str(tmp_path), str(clamp_config)],
                             cwd=Path(__file__).parents[2], stdout=subprocess.PIPE, text=True)
    run, pids = 0, {}
    try:
        run = int(bench.stdout.readline())
        log = tmp_path / 'run.log'
        deadline = time.monotonic() + 90.0
        while 'starting' not in log.read_text(errors='replace') and time.monotonic() < deadline:
            assert running(run), log.read_text(errors='replace')
            time.sleep(0.1)
        pids = json.loads((tmp_path / 'run' / 'pids.json').read_text())
        assert all(running(p) for p in pids.values()) and running(run), pids
        bench.kill()
        bench.wait()
        t0 = time.monotonic()
        while (running(run) or any(running(p) for p in pids.values())) and time.monotonic() - t0 < 10.0:
            time.sleep(0.05)
        left = [n for n, p in {'run': run, **pids}.items() if running(p)]
        assert not left, f'still running {time.monotonic() - t0:.1f} s after the bench was killed: {left}'
    finally:
        bench.kill()
        bench.wait()
        for p in [run, *pids.values()]:
            if p and running(p):
                os.killpg(p, signal.SIGKILL)


def test_a_200_ms_stall_of_the_plant_shows_in_diagnostics_and_the_loop_goes_on(orchestrate, clamp_config) -> None:
    o = orchestrate('stall', '--config', str(clamp_config), '--duration', '6', '--processes', 'control')
    o.wait_for('starting')
    time.sleep(2.0)
    plant = o.pids()['plant_sim']
    os.kill(plant, signal.SIGSTOP)
    time.sleep(0.2)
    os.kill(plant, signal.SIGCONT)
    code = o.wait(timeout=120)
    text = o.text()
    s = o.summary()
    # the loop either recovered (completed) or ended safely at the torque limit, never in a crash
    assert code == 0 or 'torque limit' in (s.get('reason') or ''), text
    assert s['lossless'] is True, s['messages']
    diag = diagnostics_by_node(open_bag(o.out / 'bag'))
    plant_rows, ctrl_rows = diag['plant_sim'], diag['predictor_controller']
    assert max(float(r['period_max_ms']) for r in plant_rows) > 150  # the stall, seen by the plant
    assert max(float(r['missed_deadlines']) for r in plant_rows) >= 150
    assert any(int(r['stale_states']) > 0 for r in ctrl_rows)  # the controller saw its input go stale
    assert any(r['level'] != '0' for r in ctrl_rows)  # and said so
