"""Real-time scheduling of a node process: what it asks for and what it got (:mod:`delay_control.realtime`)."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from delay_control import realtime

#: What this process got (set by :func:`go_realtime`; shown in every node's diagnostics).
APPLIED: dict[str, object] = {}
#: What the system refused this process, one line each (set by :func:`go_realtime`).
REFUSED: list[str] = []


def realtime_settings(values: Mapping[str, Any]) -> realtime.Settings:
    """A node's ``realtime.*`` parameter values as :class:`delay_control.realtime.Settings`.

    A node's process spins its loop in the calling thread: at the default scheduler its other
    threads run SCHED_BATCH (``batch: others``), whatever the parameters.
    """
    return realtime.Settings(policy=values['realtime.policy'], priority=int(values['realtime.priority']),
                             cpus=values['realtime.cpus'], lock_memory=bool(values['realtime.lock_memory']),
                             gc=values['realtime.gc'], cpu_latency=int(values['realtime.cpu_latency']), batch='others')


def go_realtime(settings: realtime.Settings, logger: Any) -> dict[str, object]:
    """Apply ``settings`` to this process (every thread it has now), logging once what holds.

    A refusal is one warning naming what to configure; the node runs on without it.
    """
    applied, problems = realtime.apply(settings)
    if problems:
        logger.warning(realtime.refusal_warning(problems))
    if (settings.realtime or settings.lock_memory or settings.cpus or settings.gc != 'default'
            or settings.cpu_latency >= 0):
        logger.info(f'real time: {realtime.describe(applied)}')
    APPLIED.clear()
    APPLIED.update(applied)
    REFUSED[:] = problems
    return applied


def granted() -> dict[str, object] | None:
    """What this process got and what was refused, for a ``~/status`` reply (``None``: not applied yet).

    An orchestrator says it at start-up, before the experiment, and keeps it in the run's outcome.
    """
    return {**APPLIED, 'refused': list(REFUSED)} if APPLIED else None


def strongest(all_settings: list[realtime.Settings]) -> realtime.Settings:
    """One process for several nodes: the highest priority any of them asks for, every lock, the lowest latency."""
    rt = [s for s in all_settings if s.realtime]
    best = max(rt, key=lambda s: s.priority) if rt else (all_settings[0] if all_settings else realtime.Settings())
    return realtime.Settings(policy=best.policy, priority=best.priority,
                             cpus=next((s.cpus for s in all_settings if s.cpus), ''),
                             lock_memory=any(s.lock_memory for s in all_settings),
                             gc=best.gc, cpu_latency=min((s.cpu_latency for s in all_settings if s.cpu_latency >= 0),
                                                         default=-1),
                             batch=next((s.batch for s in all_settings if s.batch), ''))


def node_settings(nodes: list[Any]) -> realtime.Settings:
    """What the nodes of this process ask for (nodes without ``realtime.*`` parameters ask for nothing)."""
    values = [getattr(getattr(n, 'params', None), 'values', None) for n in nodes]
    return strongest([realtime_settings(v) for v in values if isinstance(v, dict) and 'realtime.policy' in v])

