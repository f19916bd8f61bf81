"""What a run did (:class:`Outcome`: the summary adds the bag's numbers), a process's CPU time, the machine's."""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from typing import Any

from delay_control.realtime import CpuAccount, cpu_account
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


def machine_now() -> tuple[CpuAccount, float, float]:
    """The machine's CPU account, the monotonic time and this process's own CPU time, s, now."""
    t = os.times()
    return cpu_account(), time.monotonic(), t.user + t.system


def machine_between(start: tuple[CpuAccount, float, float], end: tuple[CpuAccount, float, float]) -> dict[str, float]:
    """What the whole machine did between two :func:`machine_now`: ``span_s``, ``cpus``, ``busy_s``,
    ``steal_s`` (all CPUs) and ``own_cpu_s`` (the orchestrator's; its children's are per process)."""
    (a, t0, own0), (b, t1, own1) = start, end
    return {'span_s': t1 - t0, 'cpus': float(b.cpus), 'busy_s': (b.busy_ms - a.busy_ms) * 1e-3,
            'steal_s': (b.steal_ms - a.steal_ms) * 1e-3, 'own_cpu_s': own1 - own0}
