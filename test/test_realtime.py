"""Real-time settings: what is granted holds, what is refused is said once and the process runs on (no ROS)."""

from __future__ import annotations

import json
import os
import resource
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

from delay_control import realtime
from delay_control.run.procs import running

ROOT = Path(__file__).resolve().parents[1]

_CHILD = r'''
import gc, json, os, sys, threading, time
sys.path.insert(0, sys.argv[1])
from delay_control import realtime
ev = threading.Event()
t = threading.Thread(target=ev.wait, daemon=True)
t.start()  # a thread that exists before: it must get the policy too
s = realtime.Settings(**json.loads(sys.argv[2]))
applied, problems = realtime.apply(s)
tids = [int(x) for x in os.listdir('/proc/self/task')]
print(json.dumps({'applied': applied, 'problems': problems, 'gc_enabled': gc.isenabled(),
                  'frozen': gc.get_freeze_count(),
                  'policies': sorted({os.sched_getscheduler(tid) for tid in tids}),
                  'prio': sorted({os.sched_getparam(tid).sched_priority for tid in tids}),
                  'affinity': sorted(os.sched_getaffinity(0)),
                  'locked_kb': int([l for l in open('/proc/self/status') if l.startswith('VmLck')][0].split()[1])}))
ev.set()
'''


#: Runs a command without the capabilities that let root ignore the rtprio and memlock limits.
UNPRIVILEGED = ['setpriv', '--bounding-set', '-sys_nice,-ipc_lock', '--inh-caps', '-sys_nice,-ipc_lock']


def _child(settings: dict, prefix: list[str] | None = None) -> dict:
    out = subprocess.run([*(prefix or []), sys.executable, '-c', _CHILD, str(ROOT), json.dumps(settings)],
                         capture_output=True, text=True, timeout=30, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


def test_bad_settings_are_refused_naming_the_parameter() -> None:
    assert 'realtime.policy' in realtime.check(realtime.Settings(policy='deadline'))
    assert 'realtime.priority' in realtime.check(realtime.Settings(policy='fifo', priority=0))
    assert 'realtime.gc' in realtime.check(realtime.Settings(gc='off'))
    assert 'no CPU 4096' in realtime.check(realtime.Settings(cpus='4096'))
    assert 'not a number' in realtime.check(realtime.Settings(cpus='0-x'))
    assert realtime.check(realtime.Settings(policy='fifo', priority=99, cpus='0')) is None
    assert realtime.parse_cpus('0,0-1') == {0, 1}


def test_default_settings_change_nothing() -> None:
    got = _child({})
    assert got['problems'] == [] and got['policies'] == [os.SCHED_OTHER] and got['gc_enabled']
    assert got['locked_kb'] == 0 and got['frozen'] == 0


@pytest.mark.skipif(os.geteuid() != 0, reason='granting SCHED_FIFO and mlockall needs root (or an rtprio limit)')
def test_granted_settings_hold_on_every_thread() -> None:
    # a child that ends at once: real time only for the few milliseconds it runs
    got = _child({'policy': 'fifo', 'priority': 7, 'cpus': '0', 'lock_memory': True, 'gc': 'manual'})
    assert got['problems'] == []
    assert got['policies'] == [os.SCHED_FIFO] and got['prio'] == [7]  # both threads
    assert got['affinity'] == [0] and got['locked_kb'] > 1000
    assert not got['gc_enabled'] and got['frozen'] > 1000
    assert got['applied'] == {'policy': 'fifo', 'priority': 7, 'cpus': '0', 'memory_locked': True, 'gc': 'manual',
                              'cpu_latency_us': None, 'batch': ''}


# Three threads besides the main one (a plain one, one named a thread of the loop, a plain one started after
# apply by a batched thread); prints each thread's policy by name (argv: root, settings as JSON).
_THREADS = r'''
import json, os, sys, threading
sys.path.insert(0, sys.argv[1])
from delay_control import realtime
named, go, later, done = threading.Semaphore(0), threading.Event(), threading.Event(), threading.Event()
def loop_thread():
    realtime.name_this_thread('dc_loop_test')
    named.release()
    done.wait()
def born_later():
    realtime.name_this_thread('born_later')
    later.set()
    done.wait()
def plain():
    realtime.name_this_thread('plain')
    named.release()
    go.wait()
    threading.Thread(target=born_later, daemon=True).start()
    done.wait()
for f in (loop_thread, plain):
    threading.Thread(target=f, daemon=True).start()
named.acquire(), named.acquire()
applied, problems = realtime.apply(realtime.Settings(**json.loads(sys.argv[2])))
go.set()
later.wait(10)
names = {t: open(f'/proc/self/task/{t}/comm').read().strip() for t in os.listdir('/proc/self/task')}
names[str(os.getpid())] = 'main'
print(json.dumps({'applied': applied, 'policy': {n: os.sched_getscheduler(int(t)) for t, n in names.items()}}))
done.set()
'''


def _threads(settings: dict, prefix: list[str] | None = None) -> dict:
    out = subprocess.run([*(prefix or []), sys.executable, '-c', _THREADS, str(ROOT), json.dumps(settings)],
                         capture_output=True, text=True, timeout=30, check=False)
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)


@pytest.mark.skipif(not hasattr(os, 'SCHED_BATCH'), reason='SCHED_BATCH is Linux')
def test_at_the_default_scheduler_only_the_loops_threads_preempt() -> None:
    other, batch = os.SCHED_OTHER, os.SCHED_BATCH
    got = _threads({'batch': 'others'})
    assert got['policy'] == {'main': other, 'dc_loop_test': other, 'plain': batch, 'born_later': batch}
    assert got['applied']['batch'] == 'others' and got['applied']['policy'] == 'other'
    assert realtime.describe(got['applied']).startswith('default scheduler, other threads SCHED_BATCH, all cpus')
    assert realtime.granted_text(got['applied']) == 'default scheduler, other threads SCHED_BATCH'
    got = _threads({'batch': 'all'})  # a process beside the loop: every thread
    assert set(got['policy'].values()) == {batch} and realtime.granted_text(got['applied']) == 'SCHED_BATCH'
    assert set(_threads({})['policy'].values()) == {other}  # asked for nothing: nothing changes
    assert 'batch' in realtime.check(realtime.Settings(batch='some'))


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='setpriv (util-linux) is needed to drop capabilities')
def test_a_normal_user_refused_real_time_gets_the_batch_others_and_root_gets_fifo() -> None:
    asked = {'policy': 'fifo', 'priority': 20, 'batch': 'others'}
    if not (os.geteuid() == 0 and (resource.getrlimit(resource.RLIMIT_RTPRIO)[0] or
                                   resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY)):
        got = _threads(asked, prefix=UNPRIVILEGED)
        assert got['policy'] == {'main': os.SCHED_OTHER, 'dc_loop_test': os.SCHED_OTHER, 'plain': os.SCHED_BATCH,
                                 'born_later': os.SCHED_BATCH}
    if os.geteuid() == 0:  # granted: every thread at the policy asked, none batched (a few ms of it)
        got = _threads(asked)
        assert set(got['policy'].values()) == {os.SCHED_FIFO} and got['applied']['batch'] == ''


# Holds a CPU latency request until stdin closes (argv: root, settings as JSON); prints what apply said.
_HOLDER = r'''
import json, sys
sys.path.insert(0, sys.argv[1])
from delay_control import realtime
applied, problems = realtime.apply(realtime.Settings(**json.loads(sys.argv[2])))
print(json.dumps({'applied': applied, 'problems': problems}), flush=True)
sys.stdin.read()
'''


def _pm_qos() -> int:
    # reading the device gives the kernel's current target over all requests, us
    with open(realtime.PM_QOS_DEVICE, 'rb') as f:
        return int.from_bytes(f.read(4), sys.byteorder, signed=True)


@pytest.mark.skipif(not os.access(realtime.PM_QOS_DEVICE, os.R_OK | os.W_OK),
                    reason=f'{realtime.PM_QOS_DEVICE} is not writable here (root\'s by default)')
def test_a_cpu_latency_request_holds_while_the_process_lives_and_ends_with_it() -> None:
    before = _pm_qos()
    want = 7 if before != 7 else 8
    p = subprocess.Popen([sys.executable, '-c', _HOLDER, str(ROOT), json.dumps({'cpu_latency': want})],
                         stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        got = json.loads(p.stdout.readline())
        assert got['problems'] == [] and got['applied']['cpu_latency_us'] == want
        assert _pm_qos() == min(want, before)  # the kernel's target: the lowest request
        assert 'cpu latency 7 us' in realtime.describe({**got['applied'], 'cpu_latency_us': 7})
    finally:
        p.stdin.close()
        p.wait(timeout=10)
    assert _pm_qos() == before  # the request ended with its process


def test_a_refused_cpu_latency_is_said_once_with_how_to_permit_it(tmp_path, monkeypatch) -> None:
    monkeypatch.setattr(realtime, 'PM_QOS_DEVICE', str(tmp_path / 'missing' / 'cpu_dma_latency'))
    applied, problems = realtime.apply(realtime.Settings(cpu_latency=0))
    assert applied['cpu_latency_us'] is None and applied['policy'] == 'other'
    assert len(problems) == 1 and 'CPU wake-up latency 0 us' in problems[0] and 'cpu_dma_latency' in problems[0]
    warning = realtime.refusal_warning(problems)
    assert 'KERNEL=="cpu_dma_latency"' in warning and '--device /dev/cpu_dma_latency' in warning
    assert realtime.granted_text(applied, {'cpu_latency': 0}) == 'default scheduler (cpu latency REFUSED)'
    assert 'realtime.cpu_latency' in realtime.check(realtime.Settings(cpu_latency=-2))


@pytest.mark.skipif(shutil.which('setpriv') is None, reason='setpriv (util-linux) is needed to drop capabilities')
def test_refused_settings_warn_once_naming_limits_conf_and_run_on() -> None:
    if os.geteuid() == 0 and (resource.getrlimit(resource.RLIMIT_RTPRIO)[0] or
                              resource.getrlimit(resource.RLIMIT_MEMLOCK)[0] == resource.RLIM_INFINITY):
        pytest.skip('the rtprio/memlock limits here grant real time even without capabilities')
    got = _child({'policy': 'fifo', 'priority': 50, 'lock_memory': True}, prefix=UNPRIVILEGED)
    assert got['policies'] == [os.SCHED_OTHER] and got['applied']['policy'] == 'other'
    assert len(got['problems']) == 2  # one line per refusal ...
    assert 'SCHED_FIFO priority 50 not permitted' in got['problems'][0]
    assert 'mlockall' in got['problems'][1]
    warning = realtime.refusal_warning(got['problems'])  # ... said as one warning, how to permit it once
    assert warning.count('limits.conf') == 1 and '"<user> - rtprio 99"' in warning
    assert '"<user> - memlock unlimited"' in warning and 'limits.d' in warning
    assert 'docker run --ulimit rtprio=99 --ulimit memlock=-1 --cap-add=sys_nice' in warning


def test_granted_text_says_what_was_refused() -> None:
    asked = {'policy': 'fifo', 'priority': 50, 'lock_memory': True}
    got = {'policy': 'fifo', 'priority': 50, 'cpus': '', 'memory_locked': True, 'gc': 'freeze'}
    assert realtime.granted_text(got, asked) == 'SCHED_FIFO 50 memory locked'
    refused = dict(got, policy='other', priority=0, memory_locked=False)
    assert realtime.granted_text(refused, asked) == 'default scheduler (SCHED_FIFO 50 and memory locking REFUSED)'
    assert realtime.granted_text(refused, {'policy': 'other'}) == 'default scheduler'
    assert (realtime.granted_text(dict(refused, cpu_latency_us=None), {**asked, 'cpu_latency': 0})
            == 'default scheduler (SCHED_FIFO 50, memory locking and cpu latency REFUSED)')
    assert realtime.granted_text(None, asked) == 'not reported'


# --- an orphan ends without its main thread ---------------------------------------------------------------

# A parent that starts an orphan-to-be (argv: root, how the orphan's main thread is stuck) and prints its pid.
_PARENT = r'''
import os, subprocess, sys
env = dict(os.environ, DELAY_CONTROL_PARENT_PID=str(os.getpid()))
child = subprocess.Popen([sys.executable, '-c', sys.argv[3], sys.argv[1], sys.argv[2]], env=env,
                         stdout=subprocess.PIPE, text=True)
assert child.stdout.readline() == 'ready\n'
print(child.pid, flush=True)
sys.stdin.read()
'''
# The orphan-to-be: watched, then its main thread is where a Python handler never runs.
_ORPHAN = r'''
import ctypes, signal, sys, time
sys.path.insert(0, sys.argv[1])
from delay_control import realtime
stuck = sys.argv[2]
# 'gil': the orderly stop hangs in C holding the GIL (ctypes.PyDLL keeps it), as a DDS call may in a ROS shutdown
stop = (lambda: ctypes.PyDLL(None).sleep(60)) if stuck == 'gil' else (lambda: None)
signal.signal(realtime.PARENT_DEATH_SIGNAL, realtime.on_parent_death_signal(stop))
assert realtime.die_with_parent(stop)
if stuck == 'masked':  # the signal's handler never runs: only the watchdog sees the parent go
    signal.pthread_sigmask(signal.SIG_BLOCK, {realtime.PARENT_DEATH_SIGNAL})
print('ready', flush=True)
time.sleep(60)
'''


# A parent that starts a node-like child through procs.start (no pid set by hand) and prints its pid.
_STARTER = r'''
import sys, time
from pathlib import Path
sys.path.insert(0, sys.argv[1])
from delay_control.run import procs
log = Path(sys.argv[3])
child = procs.start('child', [sys.executable, '-c', sys.argv[2], sys.argv[1]], {}, log)
deadline = time.monotonic() + 30.0
while 'ready' not in log.read_text() and time.monotonic() < deadline:
    time.sleep(0.01)
print(child.pid, flush=True)
sys.stdin.read()
'''
# The child: as a node's process does (nodes/process.py), it ends with the parent its environment names.
_WATCHED = r'''
import signal, sys, time
sys.path.insert(0, sys.argv[1])
from delay_control import realtime
signal.signal(realtime.PARENT_DEATH_SIGNAL, realtime.on_parent_death_signal(lambda: None))
realtime.die_with_parent(lambda: None)
print('ready', flush=True)
time.sleep(60)
'''


def _parent_killed_then_orphan_ended(argv: list[str]) -> bool:
    """Run ``argv`` (a parent that prints its child's pid), SIGKILL it, and say whether the child ended by itself."""
    parent = subprocess.Popen(argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    orphan = 0
    try:
        orphan = int(parent.stdout.readline())
        parent.kill()
        parent.wait()
        deadline = time.monotonic() + 30.0  # far below the orphan's 60 s sleep: it did not just finish it
        while running(orphan) and time.monotonic() < deadline:
            time.sleep(0.05)
        return not running(orphan)
    finally:
        parent.kill()
        parent.wait()
        if orphan and running(orphan):
            os.kill(orphan, 9)


def test_a_process_started_by_procs_ends_with_its_starter(tmp_path) -> None:
    """Every starter of children (the orchestrator, a bench under ``timeout``) gets this without asking."""
    assert _parent_killed_then_orphan_ended([sys.executable, '-c', _STARTER, str(ROOT), _WATCHED,
                                             str(tmp_path / 'child.log')])


@pytest.mark.parametrize('stuck', ['masked', 'gil'])
def test_an_orphan_ends_whatever_its_main_thread_does(stuck) -> None:
    """The parent is SIGKILLed; the orphan, stuck for 60 s, ends long before (its deadline is ORPHAN_GRACE)."""
    assert _parent_killed_then_orphan_ended([sys.executable, '-c', _PARENT, str(ROOT), stuck, _ORPHAN])
