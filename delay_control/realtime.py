"""Real-time execution of a process: scheduling, CPU affinity, locked memory, the garbage collector,
the CPUs' wake-up latency.

As ros2_control's controller_manager and realtime_tools (``configure_sched_fifo``,
``lock_memory``) do it: ask for SCHED_FIFO and locked memory, and when the system refuses,
say so once - naming the ``limits.conf`` entries (or a container's options) to add - and run on.  No rclpy here: a
node applies its settings once it is built (:func:`apply` covers every thread the process
has by then; threads made later inherit from their creator).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import functools
import gc
import math
import os
import select
import signal
import struct
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

#: Python's GIL switch interval in a process whose loop shares the GIL with a thread of its own, s:
#: the loop's thread waits at most about this long for the GIL (Python's default: 5 ms).
GIL_SWITCH_S = 1e-4
POLICIES = ('other', 'fifo', 'rr')
GC_MODES = ('default', 'freeze', 'manual')
#: Which threads run SCHED_BATCH when the process runs at the default scheduler (:attr:`Settings.batch`).
BATCH_MODES = ('', 'others', 'all')
#: A thread of the loop besides the one that spins it (the relay's release) names itself so
#: (``pthread_setname_np``, :func:`name_this_thread`): ``batch: others`` leaves it SCHED_OTHER.
LOOP_THREAD_PREFIX = 'dc_loop'
_POLICY = {'other': os.SCHED_OTHER, 'fifo': os.SCHED_FIFO, 'rr': os.SCHED_RR}
_MCL_CURRENT, _MCL_FUTURE = 1, 2
_PR_SET_PDEATHSIG = 1
_PR_SET_NAME = 15
#: What to configure when the kernel refuses, said once per warning (ros2_control's controller_manager
#: documentation: the limits, or a container's ulimits and capability).
HOW_TO_PERMIT = ('add "<user> - rtprio 99" and "<user> - memlock unlimited" to /etc/security/limits.conf '
                 '(or, for a "realtime" group, "@realtime - rtprio 99" and "@realtime - memlock unlimited" in a '
                 'file in /etc/security/limits.d/), then log in again; in a container: '
                 'docker run --ulimit rtprio=99 --ulimit memlock=-1 --cap-add=sys_nice; for the CPU wake-up latency, '
                 'a udev rule such as KERNEL=="cpu_dma_latency", GROUP="realtime", MODE="0660" in '
                 '/etc/udev/rules.d/ (in a container: --device /dev/cpu_dma_latency)')
#: The kernel's PM QoS request for the CPUs' wake-up latency: a process writes a 32-bit number of
#: microseconds and the request holds while the file is open (Documentation/power/pm_qos_interface.rst).
PM_QOS_DEVICE = '/dev/cpu_dma_latency'
#: The longest latency a request may name, us: the kernel's default, no constraint (PM_QOS_CPU_LATENCY_DEFAULT_VALUE).
CPU_LATENCY_MAX = 2_000_000_000
#: This process's open request (one at a time: a new one replaces it; it ends with the process).
_pm_qos_fd: int | None = None


@dataclass(frozen=True)
class Settings:
    """What a process asks for.

    Attributes:
        policy: ``other`` (the default scheduler), ``fifo`` or ``rr``.
        priority: Real-time priority, 1-99 (``fifo``/``rr`` only).
        cpus: CPUs to run on, as ``taskset -c`` takes them (``0``, ``0-1``, ``0,2``); empty: all.
        lock_memory: ``mlockall`` (current and future pages): no page faults in the loop.
        gc: ``default`` (Python's automatic collector), ``freeze`` (collect and freeze what
            start-up made, so that later collections scan only new objects) or ``manual``
            (freeze, then no automatic collection: the node collects young objects where a
            collection cannot delay a tick, see :func:`collect_young`).
        cpu_latency: The longest wake-up latency the CPUs may have while the process runs, us
            (:data:`PM_QOS_DEVICE`, as cyclictest holds it): 0 keeps them out of idle states a
            timer's wake-up must leave first; -1 asks nothing.
        batch: At the default scheduler (asked, or real time refused), which threads run
            SCHED_BATCH, which any user may set: a batch thread does not preempt the one running
            when it wakes.  ``others``: all but the calling thread (the loop's) and those named
            :data:`LOOP_THREAD_PREFIX`, so DDS's, rclpy's timers' and the diagnostics' threads wait
            for the loop's to block instead of interrupting its callbacks, as they do at a lower
            SCHED_FIFO priority when real time is granted; ``all``: every thread (a process beside
            the loop, the recorder); empty: none.

    """

    policy: str = 'other'
    priority: int = 50
    cpus: str = ''
    lock_memory: bool = False
    gc: str = 'default'
    cpu_latency: int = -1
    batch: str = ''

    @property
    def realtime(self) -> bool:
        """Whether a real-time policy is asked for."""
        return self.policy in ('fifo', 'rr')


def parse_cpus(text: str) -> set[int]:
    """Parse ``taskset -c`` syntax (``0-1,3``) into CPU numbers.

    Raises:
        ValueError: Malformed, or a CPU this machine does not have.

    """
    out: set[int] = set()
    for part in filter(None, (p.strip() for p in text.split(','))):
        lo, _, hi = part.partition('-')
        try:
            a, b = int(lo), int(hi or lo)
        except ValueError:
            raise ValueError(f'CPU list {text!r}: {part!r} is not a number or a range') from None
        if a < 0 or b < a:
            raise ValueError(f'CPU list {text!r}: bad range {part!r}')
        out.update(range(a, b + 1))
    have = os.sched_getaffinity(0) | set(range(os.cpu_count() or 1))
    missing = sorted(out - have)
    if missing:
        raise ValueError(f'CPU list {text!r}: this machine has no CPU {missing[0]} (it has {sorted(have)})')
    return out


def check(settings: Settings) -> str | None:
    """Return why ``settings`` is refused, or ``None``."""
    if settings.policy not in POLICIES:
        return f'realtime.policy must be one of {", ".join(POLICIES)}, got {settings.policy!r}'
    if settings.gc not in GC_MODES:
        return f'realtime.gc must be one of {", ".join(GC_MODES)}, got {settings.gc!r}'
    if settings.batch not in BATCH_MODES:
        return f'batch must be one of {BATCH_MODES}, got {settings.batch!r}'
    if settings.realtime and not 1 <= settings.priority <= 99:
        return f'realtime.priority must be in [1, 99], got {settings.priority}'
    if not -1 <= settings.cpu_latency <= CPU_LATENCY_MAX:
        return f'realtime.cpu_latency must be -1 (leave it) or in [0, {CPU_LATENCY_MAX}] us, got {settings.cpu_latency}'
    try:
        parse_cpus(settings.cpus)
    except ValueError as err:
        return f'realtime.cpus: {err}'
    return None


def _libc() -> ctypes.CDLL:
    return ctypes.CDLL(ctypes.util.find_library('c') or 'libc.so.6', use_errno=True)


def _threads() -> Iterable[int]:
    try:
        return [int(t) for t in os.listdir('/proc/self/task')]
    except OSError:  # not Linux: this thread only
        return [0]


def _comm(tid: int) -> str:
    try:
        with open(f'/proc/self/task/{tid}/comm', encoding='utf-8') as f:
            return f.read().strip()
    except OSError:
        return ''


def _batch(keep_loop: bool) -> int:
    """SCHED_BATCH for this process's threads (``keep_loop``: not the caller's, nor the loop's named ones).

    Measured as a normal user, the composed loop, interleaved 20 s runs (README, *At the default
    scheduler, the loop's thread first*): the loop's thread was preempted about 3000 times a second
    by the threads of its own process and the recorder's, and 3-10 times with them at batch.
    Returns how many threads were set.
    """
    if not hasattr(os, 'SCHED_BATCH'):  # not Linux
        return 0
    me = threading.get_native_id()
    n = 0
    for tid in _threads():
        if keep_loop and (tid == me or _comm(tid).startswith(LOOP_THREAD_PREFIX)):
            continue
        try:
            os.sched_setscheduler(tid, os.SCHED_BATCH, os.sched_param(0))
            n += 1
        except (ProcessLookupError, PermissionError):  # a thread that just ended; one at SCHED_IDLE
            pass
    return n


def name_this_thread(name: str) -> None:
    """Name the calling thread for the kernel (``top -H``, ``perf``; :data:`LOOP_THREAD_PREFIX`), 15 bytes."""
    _libc().prctl(_PR_SET_NAME, name.encode()[:15], 0, 0, 0)


def apply(settings: Settings) -> tuple[dict[str, object], list[str]]:
    """Apply ``settings`` to every thread of this process.

    Returns ``(applied, problems)``: what holds now (policy, priority, cpus, memory locked,
    gc), and one line per request the system refused (:func:`refusal_warning` makes them one
    warning that says what to configure).
    Never raises for a refusal: the process runs on without it.
    """
    problems: list[str] = []
    applied: dict[str, object] = {'policy': 'other', 'priority': 0, 'cpus': '', 'memory_locked': False,
                                  'gc': settings.gc, 'cpu_latency_us': None, 'batch': ''}
    if settings.cpus:
        cpus = parse_cpus(settings.cpus)
        try:
            for tid in _threads():
                os.sched_setaffinity(tid, cpus)
            applied['cpus'] = ','.join(map(str, sorted(cpus)))
        except OSError as err:
            problems.append(f'CPU affinity {settings.cpus!r} refused: {err.strerror}')
    if settings.realtime:
        param = os.sched_param(settings.priority)
        try:
            for tid in _threads():
                try:
                    os.sched_setscheduler(tid, _POLICY[settings.policy], param)
                except ProcessLookupError:  # a thread that just ended
                    pass
            applied['policy'], applied['priority'] = settings.policy, settings.priority
        except PermissionError:
            problems.append(f'SCHED_{settings.policy.upper()} priority {settings.priority} not permitted '
                            '(running with the default scheduler)')
    if settings.batch and applied['policy'] == 'other' and _batch(keep_loop=settings.batch == 'others'):
        applied['batch'] = settings.batch
    if settings.lock_memory:
        libc = _libc()
        if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
            applied['memory_locked'] = True
        else:
            err = ctypes.get_errno()
            problems.append(f'memory locking (mlockall) refused: {os.strerror(err)}')
    if settings.cpu_latency >= 0:
        try:
            hold_cpu_latency(settings.cpu_latency)
            applied['cpu_latency_us'] = settings.cpu_latency
        except OSError as err:
            problems.append(f'CPU wake-up latency {settings.cpu_latency} us ({PM_QOS_DEVICE}) refused: '
                            f'{err.strerror or err}')
    if settings.gc in ('freeze', 'manual'):
        gc.collect()
        gc.freeze()  # start-up's objects are never scanned again
        if settings.gc == 'manual':
            gc.disable()
    return applied, problems


def steal_ms() -> float:
    """CPU time the hypervisor took from this machine's CPUs so far (``/proc/stat`` steal), ms; NaN if unknown.

    On a virtual machine a stalled vCPU looks, from inside, like a task that ran that long: the
    worst periods of a run are to be read beside it.
    """
    try:
        fd, ms_per_tick = _proc_stat()
        fields = os.pread(fd, 256, 0).split(b'\n', 1)[0].split()
        return int(fields[8]) * ms_per_tick
    except (OSError, IndexError, ValueError):
        return math.nan


@functools.cache
def _proc_stat() -> tuple[int, float]:
    """``/proc/stat`` kept open, and ms per clock tick: each node's report reads it in the loop's thread."""
    return os.open('/proc/stat', os.O_RDONLY | os.O_CLOEXEC), 1000.0 / os.sysconf('SC_CLK_TCK')


def hold_cpu_latency(us: int) -> None:
    """Ask the kernel to keep the CPUs' wake-up latency at most ``us`` while this process lives.

    The request replaces this process's previous one and ends when the process does (the
    kernel drops it as the file closes), so nothing outlives the run.

    Raises:
        OSError: The device is missing or not writable (root's by default).

    """
    global _pm_qos_fd  # the request lives as long as its file is open
    fd = os.open(PM_QOS_DEVICE, os.O_WRONLY | os.O_CLOEXEC)
    try:
        os.write(fd, struct.pack('=i', us))
    except OSError:
        os.close(fd)
        raise
    if _pm_qos_fd is not None:
        os.close(_pm_qos_fd)
    _pm_qos_fd = fd


def refusal_warning(problems: Sequence[str]) -> str:
    """One warning for all that was refused, ending with how to permit it (:data:`HOW_TO_PERMIT`)."""
    return '; '.join(problems) + f'. To permit real time: {HOW_TO_PERMIT}'


def granted_text(applied: Mapping[str, Any] | None, asked: Mapping[str, Any] | None = None) -> str:
    """What a process got, short: ``SCHED_FIFO 50 memory locked``; what it asked and was refused, in brackets.

    ``applied`` as :func:`apply` returns it (``None``: not reported); ``asked`` as :class:`Settings`' fields.
    """
    if not applied:
        return 'not reported'
    asked = asked or {}
    got = (f'SCHED_{str(applied["policy"]).upper()} {applied["priority"]}' if applied['policy'] != 'other'
           else 'default scheduler')
    got = _batch_text(got, applied)
    refused = []
    if asked.get('policy', 'other') != 'other' and applied['policy'] == 'other':
        refused.append(f'SCHED_{str(asked["policy"]).upper()} {asked.get("priority", 50)}')
    if applied.get('memory_locked'):
        got += ' memory locked'
    elif asked.get('lock_memory'):
        refused.append('memory locking')
    if applied.get('cpu_latency_us') is not None:
        got += f' cpu latency {applied["cpu_latency_us"]} us'
    elif asked.get('cpu_latency', -1) >= 0:
        refused.append('cpu latency')
    listed = ', '.join(refused[:-1]) + ' and ' + refused[-1] if len(refused) > 1 else ''.join(refused)
    return got + (f' ({listed} REFUSED)' if refused else '')


def _batch_text(sched: str, applied: Mapping[str, Any]) -> str:
    batch = applied.get('batch')
    return 'SCHED_BATCH' if batch == 'all' else f'{sched}, other threads SCHED_BATCH' if batch == 'others' else sched


def collect_young() -> int:
    """Collect the youngest generation (for ``gc: manual``, where a tick has time to spare).

    A generation-0 pass over the few objects made since the last one takes tens of
    microseconds; the automatic collector instead runs a full pass at unpredictable ticks.
    """
    return gc.collect(0)


def describe(applied: dict[str, object]) -> str:
    """One line for a log: ``SCHED_FIFO 50, cpus 1, memory locked, gc freeze``."""
    sched = (f'SCHED_{str(applied["policy"]).upper()} {applied["priority"]}' if applied['policy'] != 'other'
             else 'default scheduler')
    sched = _batch_text(sched, applied)
    parts = [sched, f'cpus {applied["cpus"]}' if applied['cpus'] else 'all cpus',
             'memory locked' if applied['memory_locked'] else 'memory not locked', f'gc {applied["gc"]}']
    if applied.get('cpu_latency_us') is not None:
        parts.append(f'cpu latency {applied["cpu_latency_us"]} us')
    return ', '.join(parts)


#: Set by an orchestrator in its children's environment: the pid whose death ends them.
PARENT_ENV = 'DELAY_CONTROL_PARENT_PID'
#: What the kernel sends a child when its orchestrator dies (SIGHUP: its controlling process is gone).
PARENT_DEATH_SIGNAL = signal.SIGHUP
#: An orphaned process stops in order within this time, or exits regardless, s.
ORPHAN_GRACE = 0.8


_orphan_once = threading.Lock()


def _parent() -> int | None:
    given = os.environ.get(PARENT_ENV, '')
    return int(given) if given.isdigit() else None


def orphaned(stop: Callable[[], None]) -> None:
    """The orchestrator died: ``stop()`` (the orderly stop), and end regardless :data:`ORPHAN_GRACE` later.

    The deadline is a kernel timer (``ITIMER_REAL``; SIGALRM's default action ends the process), not a
    Python one: a thread needs the GIL to run ``os._exit``, and a main thread stuck in C (a DDS call in
    the ROS shutdown) may hold it.  Once per process: the signal and the watchdog both come here.
    """
    if not _orphan_once.acquire(blocking=False):
        return
    signal.setitimer(signal.ITIMER_REAL, ORPHAN_GRACE)
    stop()


def on_parent_death_signal(stop: Callable[[], None]) -> Callable[[int, Any], None]:
    """A handler of :data:`PARENT_DEATH_SIGNAL` for ``signal.signal``: :func:`orphaned`, if the parent is gone.

    The kernel also sends it when the parent *thread* that started us ends while its process lives
    (we are then handed to another thread of it, and ``getppid`` is unchanged): that is ignored.
    """
    def handler(signum: int, frame: Any) -> None:  # noqa: ARG001 -- the signature signal.signal calls
        parent = _parent()
        if parent is None or os.getppid() != parent:
            orphaned(stop)

    return handler


def _watch(parent: int, stop: Callable[[], None]) -> None:
    """Wait in C (no GIL) for ``parent`` to end, then :func:`orphaned`: no main thread needed."""
    try:
        fd = os.pidfd_open(parent)
    except OSError:  # gone already, or a kernel without pidfd: poll the parent
        fd = None
    try:
        if fd is not None and os.getppid() == parent:  # the pidfd is of our parent, not of a reused pid
            poller = select.poll()
            poller.register(fd, select.POLLIN)
            poller.poll()  # readable once the process has ended
        while os.getppid() == parent:
            time.sleep(0.1)
    finally:
        if fd is not None:
            os.close(fd)
    orphaned(stop)


def die_with_parent(stop: Callable[[], None] | None = None, sig: int = PARENT_DEATH_SIGNAL) -> bool:
    """End this process when the orchestrator that started it dies; ``stop()`` asks for the orderly stop first.

    ``PR_SET_PDEATHSIG``, set by the child itself (a ``preexec_fn`` is not safe in a parent
    that runs DDS threads): an orchestrator killed by SIGKILL or the OOM killer takes its
    nodes with it instead of leaving them commanding a drive.  The signal's Python handler
    (:func:`on_parent_death_signal`) runs only when the main thread gets to bytecode, so with
    ``stop`` a watchdog thread also waits for the parent's end; either calls :func:`orphaned`,
    whose deadline needs no Python at all.  Call from the main thread, after the handler is
    installed.  The parent may have died before this runs (the watchdog then sees at once that
    its parent is not the one named in :data:`PARENT_ENV`).  Returns whether a parent is watched.
    """
    parent = _parent()
    if parent is None:
        return False
    # inherited dispositions and masks (a parent's nohup, a blocked SIGHUP) must not stop the signals
    signal.signal(signal.SIGALRM, signal.SIG_DFL)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, {sig, signal.SIGALRM})
    if _libc().prctl(_PR_SET_PDEATHSIG, int(sig), 0, 0, 0) != 0:
        return False
    if stop is not None:
        threading.Thread(target=_watch, args=(parent, stop), name='parent_watchdog', daemon=True).start()
    elif os.getppid() != parent:
        os.kill(os.getpid(), sig)
    return True


def short_gil_switch() -> None:
    """Make the GIL change hands within :data:`GIL_SWITCH_S` (never longer than it is now).

    A thread beside the loop's (a Python release, the diagnostics) takes the GIL while it runs; at
    Python's default the loop's thread, woken by its timer, could wait 5 ms for it.
    """
    sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_S))
