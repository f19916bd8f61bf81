"""What a run did (:class:`Outcome`: the summary adds the bag's numbers), a process's CPU time, the machine's."""

from __future__ import annotations

import os
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

from delay_control.realtime import steal_ms
from delay_control.run.errors import RunError


@dataclass
class Outcome:
    """What a run did.

    Attributes:
        status: ``completed``, ``failed`` or ``interrupted``.
        error: Why it did not complete.
        domain_id: The ROS domain it ran on.
        connect_s: Wall time from the first process start to *connected*.
        run_s: Wall time from the start of the experiment to its stop.
        ended_ns: When the run's end began (it completed, a failure was noticed, the user interrupted), Unix ns.
        stop_s: Wall time from ``ended_ns`` until every process of the run was stopped and waited for.
        published: Exact messages published per topic (from the nodes' stop replies).
        recorded: Messages in the bag per topic.
        node_reports: Every node's stop reply (counters).
        diagnostics: The newest diagnostics values per node.
        cpu_s: CPU seconds per process, read just before stopping.
        cpu_run_s: CPU seconds per process from the start of the experiment to its stop.
        stopped_by: How each process ended (SIGINT, ...).
        realtime: Per process, what it asked for and what it got (``asked``, ``applied``).
        shm_removed: Fast DDS files in /dev/shm of the run's dead processes removed at its end.
        foreign: Every publisher on a loop topic the plan did not expect (run.graph_watch), as found.
        state_source: With ``--plant external``, the drive's joint_states publisher found at start.
        foreign_counts: Per topic with one, its messages by writer from the find on (``GraphWatch.counts``).
        machine: The whole machine over the experiment (:func:`machine_between`): what else ran, what the VM lost.

    """

    status: str = 'failed'
    error: RunError | None = None
    domain_id: int = 0
    connect_s: float = 0.0
    run_s: float = 0.0
    ended_ns: int = 0
    stop_s: float = 0.0
    published: dict[str, int] = field(default_factory=dict)
    recorded: dict[str, int] = field(default_factory=dict)
    node_reports: dict[str, dict[str, Any]] = field(default_factory=dict)
    diagnostics: dict[str, dict[str, str]] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    cpu_run_s: dict[str, float] = field(default_factory=dict)
    stopped_by: dict[str, str] = field(default_factory=dict)
    recorder_ok: bool = True
    realtime: dict[str, dict[str, Any]] = field(default_factory=dict)
    shm_removed: int = 0
    foreign: list[dict[str, Any]] = field(default_factory=list)
    foreign_counts: dict[str, dict[str, Any]] = field(default_factory=dict)
    state_source: str | None = None
    machine: dict[str, float] = field(default_factory=dict)

    @property
    def exit_code(self) -> int:
        """0 completed, 130 interrupted, 1 failed."""
        return {'completed': 0, 'interrupted': 130}.get(self.status, 1)


def cpu_seconds(pid: int) -> float | None:
    """utime + stime of ``pid`` from /proc, s (``None`` if it is gone)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            fields = f.read().rsplit(')', 1)[1].split()
    except OSError:
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


@dataclass(frozen=True)
class MachineSnapshot:
    """The machine at one moment: the VM's steal so far (ms), the monotonic time, every process's CPU time (s)."""

    steal_ms: float
    t: float
    processes: dict[int, float]


def machine_now() -> MachineSnapshot:
    """The machine now: :func:`~delay_control.realtime.steal_ms` and a pass over ``/proc`` (a few ms)."""
    procs = {}
    for name in os.listdir('/proc'):
        if name.isdigit() and (cpu := cpu_seconds(int(name))) is not None:
            procs[int(name)] = cpu
    return MachineSnapshot(steal_ms(), time.monotonic(), procs)


def machine_between(start: MachineSnapshot, end: MachineSnapshot, ours: Collection[int]) -> dict[str, float | None]:
    """What the whole machine did between two snapshots, ``ours`` the run's pids (the orchestrator's too).

    ``span_s``, ``cpus``, ``steal_s`` (all CPUs), ``run_cpu_s`` and ``other_cpu_s``: the CPU time of the
    run's processes and of every other process alive at the end, both by the same per-process count
    (``/proc/stat``'s busy time, counted otherwise, differed from their sum by a quarter of a core here).
    ``run_cpu_s`` is ``None`` where one of the run's had ended.
    """
    def used(pid: int) -> float:
        return end.processes[pid] - start.processes.get(pid, 0.0)

    ours = set(ours)
    run = sum(used(p) for p in ours) if ours <= end.processes.keys() else None
    return {'span_s': end.t - start.t, 'cpus': float(os.cpu_count() or 1),
            'steal_s': (end.steal_ms - start.steal_ms) * 1e-3, 'run_cpu_s': run,
            'other_cpu_s': sum(used(p) for p in end.processes if p not in ours)}
