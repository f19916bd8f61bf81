"""What the whole machine did during a run, and the summary's verdict when the loop fell behind."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time

import pytest

from delay_control.run.outcome import Outcome, cpu_seconds, machine_between, machine_now
from delay_control.run.summary import behind, machine
from delay_control.testing.load import busy_loops

from run_procs import clamp_config, orchestrate  # noqa: F401 - fixtures


#: Busy for 5 s at most (killed sooner).
_BUSY = 'import time\nend = time.monotonic() + 5\nwhile time.monotonic() < end: pass'


def test_the_machine_s_snapshots_split_the_run_s_cpu_from_another_process_s() -> None:
    """A busy child that is not the run's is another process; this process, named the run, is the run."""
    busy = subprocess.Popen([sys.executable, '-c', _BUSY])
    try:
        start, own0 = machine_now(), os.times()
        t0 = time.monotonic()
        x = 0
        while time.monotonic() - t0 < 0.6:  # both busy: the child on a CPU, this process on another
            x += 1
        end, own1 = machine_now(), os.times()
        child = cpu_seconds(busy.pid) - start.processes[busy.pid]
    finally:
        busy.kill()
        busy.wait()
    m = machine_between(start, end, {os.getpid()})
    own = own1.user + own1.system - own0.user - own0.system
    assert abs(m['run_cpu_s'] - own) < 0.05, (m, own)
    assert m['other_cpu_s'] >= child - 0.02 and child > 0.2, (m, child)
    assert m['steal_s'] >= 0.0 and abs(m['span_s'] - 0.6) < 0.2 and m['cpus'] == os.cpu_count()
    # a pid of the run that ended before the stop: the run's own time is not known
    assert machine_between(start, end, {os.getpid(), 2**22 + 7})['run_cpu_s'] is None


def _outcome(other_s: float, steal_s: float, run_cpu: float | None, span: float = 10.0) -> Outcome:
    o = Outcome(status='failed')
    o.machine = {'span_s': span, 'cpus': 2.0, 'steal_s': steal_s, 'run_cpu_s': run_cpu, 'other_cpu_s': other_s}
    return o


def test_machine_figures_are_the_run_s_share_of_the_machine() -> None:
    diag = {'plant_sim': [{'steal_ms': '120'}, {'steal_ms': '840'}], 'delay_relay': [{'steal_ms': 'nan'}]}
    m = machine(_outcome(other_s=6.0, steal_s=3.0, run_cpu=11.1), diag)
    assert m['run_cores'] == pytest.approx(1.11) and m['other_cores'] == pytest.approx(0.6)
    assert m['steal_share'] == pytest.approx(0.15) and m['steal_window_max_ms'] == 840.0
    assert machine(Outcome(), diag) is None  # a run that never started has no span
    m = machine(_outcome(other_s=6.0, steal_s=3.0, run_cpu=None), diag)
    assert m['run_cores'] is None and m['other_cores'] == pytest.approx(0.6)


def _summary(missed: int, **extra) -> dict:
    s = {'clock': 'wall', 'run_s': 10.0, 'rate_hz': 1000.0, 'status': 'failed', 'tau_hat_ms': 51.0,
         'reason': 'aborted the run: aborted at t = 4.8 s: torque limit reached',
         'timing': {'plant_sim': {'missed_deadlines': 10.0},
                    'predictor_controller': {'missed_deadlines': float(missed)},
                    'delay_relay': {'missed_deadlines': 9000.0}, 'stamps_ms': {}},
         'realtime': {}, 'machine': None}
    s.update(extra)
    return s


def test_a_loop_behind_the_clock_is_said_so_with_the_causes_measured_in_the_run() -> None:
    mc = machine(_outcome(other_s=6.0, steal_s=3.0, run_cpu=11.1), {})
    arm = {'applied_delay': {'measured': {'per_command': {'p99_ms': 157.0, 'max_ms': 192.0}}}}
    late = behind(_summary(2000, machine=mc, **arm))
    assert late['node'] == 'predictor_controller' and late['missed_share'] == pytest.approx(0.2)
    v = late['verdict']
    assert v.startswith('the torque limit was reached while the loop was behind the wall clock: predictor_controller '
                        'missed 20% of its deadlines; the command in effect at the arm was p99 157 ms old'), v
    assert 'VM steal 3.00 s (15%' in v and 'other processes used 0.60 of the 2 cores' in v
    assert 'real time was refused' not in v
    refused = {'plant_sim': {'applied': {'refused': 'SCHED_FIFO 50'}}}
    quiet = machine(_outcome(other_s=0.1, steal_s=0.01, run_cpu=11.1), {})
    v = behind(_summary(2000, machine=quiet, realtime=refused, status='completed', reason=None))['verdict']
    assert v.startswith('the loop fell behind the wall clock') and 'real time was refused' in v and 'steal' not in v
    v = behind(_summary(2000, machine=quiet))['verdict']
    assert "no steal, other load or refused real time was measured" in v
    # the relay's own count (its release errors) is not a deadline of the loop; 1 % late is not behind
    assert behind(_summary(100, machine=mc)) is None
    assert behind(_summary(2000, machine=mc, clock='lockstep')) is None


def test_a_run_beside_a_busy_loop_counts_it_as_other_processes(orchestrate, clamp_config) -> None:
    """Measured from /proc/stat over the experiment: a busy loop on one CPU is another process's core."""
    with busy_loops(True, 60.0, n=1):
        o = orchestrate('beside', '--config', str(clamp_config), '--duration', '3', '--processes', 'one')
        code, text = o.finish(timeout=120)
    assert code == 0, text
    s = o.summary()
    m = s['machine']
    assert m['cpus'] == os.cpu_count() and abs(m['span_s'] - s['run_s']) < 0.5, m
    # the busy loop gets what the run leaves of its CPU: more than half of it on an idle machine
    assert m['other_cores'] > 0.5 and 0.2 < m['run_cores'] < m['cpus'], m
    assert 0.0 <= m['steal_s'] <= m['span_s'] * m['cpus'], m
    # the same snapshots give each process's CPU per tick: the run's cores less the orchestrator's own
    children = sum(s['cpu_us_per_tick'].values()) * s['rate_hz'] * 1e-6 * s['run_s'] / m['span_s']
    assert m['run_cores'] - 0.2 < children <= m['run_cores'] + 1e-9, (children, m)
    assert f'other processes {m["other_cores"]:.2f}, VM steal {m["steal_s"]:.2f} s' in text, text
    assert re.search(r'missed \d+, steal \d+%', text), text  # the progress line shows it as it happens
