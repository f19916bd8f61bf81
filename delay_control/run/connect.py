"""When a run is *connected*, read from the ROS graph (never from a fixed sleep).

Every node is in the graph once, every edge of :mod:`delay_control.topics` has its
publishers and subscribers, every node's publishers have matched every subscriber the
graph shows (``~/status``), and the recorder has matched every publisher it records.
"""

from __future__ import annotations

from typing import Any

from delay_control import topics
from delay_control.run.plan import RunPlan
from delay_control.run.recorder import NODE_NAME as RECORDER


def edges(plan: RunPlan) -> dict[str, tuple[list[str], list[str]]]:
    """``topic: (publishing nodes, subscribing nodes)`` the run needs (names, for the messages)."""

    def name(kind: str) -> str:
        return 'the external drive' if kind == 'plant_sim' and plan.plant == 'external' else kind

    return {t.resolved: (list(plan.nodes) if t.publisher == '*' else [name(t.publisher)],
                         [*map(name, t.subscribers), *([] if t.resolved in plan.exclude_topics else [RECORDER])])
            for t in topics.of_run(plan.lockstep)}


def missing(sup: Any, plan: RunPlan, alive: dict[str, Any], domain_id: int) -> list[str]:
    """What keeps the run from being connected, in words (empty: connected).

    Args:
        sup: The orchestrator's :class:`~delay_control.run.supervisor.Supervisor`.
        plan: The run.
        alive: Per node name (the recorder's included), whether its process still runs.
        domain_id: The run's ROS domain (named when another run shares it).
    """
    names = sup.node_names()
    out: list[str] = []
    for n in (*plan.nodes, RECORDER):
        k = names.count(n)
        if k == 0:
            out.append(f'node {n} is not in the graph')
        elif k > 1:
            out.append(f'{k} nodes are called {n}: another run is on ROS domain {domain_id}')
    for topic, (pubs, subs) in edges(plan).items():
        np_, ns = sup.count_publishers(topic), sup.count_subscribers(topic)
        if np_ < len(pubs):
            out.append(f'{topic} has {np_} of {len(pubs)} publishers ({", ".join(pubs)})')
        if ns < len(subs):
            out.append(f'{topic} has {ns} of {len(subs)} subscribers ({", ".join(subs)})')
    if out:
        return out
    # every service the run will call is discovered now: no call waits for discovery later
    for service in [f'/{n}/{what}' for n in plan.nodes for what in ('status', 'start', 'stop')]:
        if not sup.ready(service):
            out.append(f'service {service} is not available yet')
    if out:
        return out
    for n in plan.nodes:
        reply = sup.call(f'/{n}/status', 1.0, alive[n])
        if reply is None:
            out.append(f'node {n} does not answer /{n}/status')
            continue
        for topic, matched in reply.get('matched', {}).items():
            seen = sup.count_subscribers(topic)
            if matched < seen:
                out.append(f'{n}: its {topic} publisher has matched {matched} of the {seen} subscribers')
    reply = sup.call(f'/{RECORDER}/status', 1.0, alive[RECORDER])
    if reply is None:
        out.append(f'{RECORDER} does not answer')
    else:
        for topic, matched in reply.get('matched', {}).items():
            seen = sup.count_publishers(topic)
            if matched < seen:
                out.append(f'recorder: {topic} has matched {matched} of the {seen} publishers')
    return out
