"""What the whole machine did during a run, and the summary's verdict when the loop fell behind."""

from __future__ import annotations

import os
import re

import pytest

from delay_control.realtime import cpu_account
from delay_control.run.outcome import Outcome
from delay_control.run.summary import behind, machine, steal_text
from delay_control.testing.load import busy_loops

from run_procs import clamp_config, orchestrate  # noqa: F401 - fixtures


def test_the_cpu_account_counts_this_process_s_own_work() -> None:
    """/proc/stat's busy time grows by at least the CPU time this process spent (its 10 ms ticks aside)."""
    a, own0 = cpu_account(), os.times()
    x = 0
    while os.times().user - own0.user < 0.3:
        x += 1
    b, own1 = cpu_account(), os.times()
    own_ms = (own1.user + own1.system - own0.user - own0.system) * 1e3
    assert b.busy_ms - a.busy_ms >= own_ms - 30.0, (a, b, own_ms)
    assert b.steal_ms >= a.steal_ms and b.cpus == os.cpu_count()


def _outcome(busy_s: float, steal_s: float, run_cpu: float, own: float = 0.1, span: float = 10.0) -> Outcome:
    o = Outcome(status='failed')
    o.machine = {'span_s': span, 'cpus': 2.0, 'busy_s': busy_s, 'steal_s': steal_s, 'own_cpu_s': own}
    o.cpu_run_s = {'loop': run_cpu * 0.7, 'recorder': run_cpu * 0.3}
    return o


def test_machine_figures_are_the_run_s_share_of_the_machine() -> None:
    diag = {'plant_sim': [{'steal_ms': '120'}, {'steal_ms': '840'}], 'delay_relay': [{'steal_ms': 'nan'}]}
    m = machine(_outcome(busy_s=17.1, steal_s=3.0, run_cpu=11.0), diag, 2)
    assert m['run_cores'] == pytest.approx(1.11) and m['other_cores'] == pytest.approx(0.6)
    assert m['steal_share'] == pytest.approx(0.15) and m['steal_window_max_ms'] == 840.0
    assert machine(Outcome(), diag, 2) is None  # a run that never started has no span
    # a process that died before its CPU time was read: its time is nobody's to name
    m = machine(_outcome(busy_s=17.1, steal_s=3.0, run_cpu=11.0), diag, 3)
    assert m['run_cores'] is None and m['other_cores'] is None and m['steal_share'] == pytest.approx(0.15)
    assert behind(_summary(2000, machine=m))['causes'] == [f'the hypervisor held the VM\'s CPUs: {steal_text(m)}']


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
    mc = machine(_outcome(busy_s=17.1, steal_s=3.0, run_cpu=11.0), {}, 2)
    arm = {'applied_delay': {'measured': {'per_command': {'p99_ms': 157.0, 'max_ms': 192.0}}}}
    late = behind(_summary(2000, machine=mc, **arm))
    assert late['node'] == 'predictor_controller' and late['missed_share'] == pytest.approx(0.2)
    v = late['verdict']
    assert v.startswith('the torque limit was reached while the loop was behind the wall clock: predictor_controller '
                        'missed 20% of its deadlines; the command in effect at the arm was p99 157 ms old'), v
    assert 'VM steal 3.00 s (15%' in v and 'other processes used 0.60 of the 2 cores' in v
    assert 'real time was refused' not in v
    refused = {'plant_sim': {'applied': {'refused': 'SCHED_FIFO 50'}}}
    quiet = machine(_outcome(busy_s=11.2, steal_s=0.01, run_cpu=11.0), {}, 2)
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
    assert f'other processes {m["other_cores"]:.2f}, VM steal {m["steal_s"]:.2f} s' in text, text
    assert re.search(r'missed \d+, steal \d+%', text), text  # the progress line shows it as it happens
