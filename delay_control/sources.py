"""Who may publish on the loop's topics: the expected source of each watched subscription, and the verdict.

Pure (no rclpy): the nodes (:mod:`delay_control.nodes.sources`), the orchestrator, the recorder and
``report`` all judge a topic's publishers here.  A publisher is an :class:`Endpoint` (its node's fully
qualified name and its endpoint GID, as ``get_publishers_info_by_topic`` gives them).  The expected
source of a topic is one node; it may own one endpoint there (the first seen, kept while it lasts);
every other endpoint, of another node or a second one of the same name, is *foreign*.  An empty source
accepts any publisher (as ros2_control's controllers do).

Why a foreign publisher's messages cannot be told from the source's here: rclpy's ``MessageInfo`` has
no publisher GID, and under the ``EventsExecutor`` the nodes spin, a callback that takes it at all fails
(``SystemError: null argument to internal routine``, rclpy 7.1.6).  So a subscriber that finds a foreign
publisher refuses every message from then on and makes its side of the loop safe (README: "Who may
command the arm").
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from delay_control import topics

#: What rmw reports for an endpoint whose node is not known yet (its ``ros_discovery_info`` is late).
UNKNOWN_NODE = '_NODE_NAME_UNKNOWN_'
UNKNOWN_NAMESPACE = '_NODE_NAMESPACE_UNKNOWN_'
#: A source parameter's value: empty, a node name (in the subscriber's namespace) or a fully qualified one.
NAME_PATTERN = r'(/?([A-Za-z_][A-Za-z0-9_]*/)*[A-Za-z_][A-Za-z0-9_]*)?'
_NAME = re.compile(NAME_PATTERN)


@dataclass(frozen=True)
class Watched:
    """One subscription a node watches: the parameter naming its source, the topic, the default source."""

    node: str
    param: str
    topic: topics.Topic

    @property
    def default(self) -> str:
        """The registry's publisher of the topic."""
        return self.topic.publisher


#: Every watched subscription (with ``--plant external`` the drive is the source of ``joint_states``).
WATCHED = (
    Watched('plant_sim', 'command_source', topics.APPLIED),
    Watched('delay_relay', 'input_source', topics.COMMAND),
    Watched('predictor_controller', 'state_source', topics.JOINT_STATES),
    Watched('predictor_controller', 'reference_source', topics.REFERENCE),
)
#: The topics that command or feed the arm (a foreign publisher there is reported by ``run``).
LOOP_TOPICS = (topics.JOINT_STATES, topics.REFERENCE, topics.COMMAND, topics.APPLIED, topics.CLOCK)


def watched(node: str) -> tuple[Watched, ...]:
    """The subscriptions ``node`` watches."""
    return tuple(w for w in WATCHED if w.node == node)


@dataclass(frozen=True)
class Endpoint:
    """One publisher: its node's fully qualified name and its endpoint GID (hex)."""

    node: str
    gid: str

    @property
    def known(self) -> bool:
        """Whether the graph names its node yet."""
        return UNKNOWN_NODE not in self.node

    def __str__(self) -> str:
        return f'{self.node if self.known else "a node not named yet"} (gid {self.gid})'

    def as_dict(self) -> dict[str, str]:
        """For JSON (summary, bag metadata)."""
        return {'node': self.node, 'gid': self.gid}


def qualify(name: str, namespace: str = '/') -> str:
    """``name`` as a fully qualified node name (relative names are in ``namespace``)."""
    if not name or name.startswith('/'):
        return name
    return f'{namespace.rstrip("/")}/{name}'


def endpoint(node_name: str, namespace: str, gid: Iterable[int] | bytes) -> Endpoint:
    """An :class:`Endpoint` from what ``get_publishers_info_by_topic`` gives (GID bytes or a list of ints)."""
    ns = '' if namespace == UNKNOWN_NAMESPACE else namespace
    return Endpoint(qualify(node_name, ns or '/'), bytes(gid).hex())


def check_name(value: str) -> str | None:
    """Why ``value`` is not a source (empty, a node name or a fully qualified one), or ``None``."""
    if _NAME.fullmatch(value):
        return None
    return f'not a node name (letters, digits, _; namespaces with /): {value!r}'


class SourceCheck:
    """The verdict on one topic's publishers, kept over the graph's changes.

    Args:
        source: The expected node's fully qualified name; ``''``: any publisher is accepted.

    ``update`` takes the topic's publishers now; ``foreign`` keeps every foreign one ever seen
    (in order; named once the graph names it), ``pending`` says an endpoint's node is not known yet
    while no source is accepted (judged at the next update).
    """

    def __init__(self, source: str) -> None:
        self.source = source
        self.accepted: Endpoint | None = None
        self.foreign: list[Endpoint] = []
        self.pending = False

    def update(self, endpoints: Sequence[Endpoint]) -> list[Endpoint]:
        """Judge ``endpoints``; return those found foreign now (not before)."""
        self.pending = False
        if not self.source:
            return []
        if self.accepted is not None and self.accepted not in endpoints:
            self.accepted = None  # the source left (a restart): its next endpoint is accepted
        new: list[Endpoint] = []
        known = {f.gid: i for i, f in enumerate(self.foreign)}
        for ep in endpoints:
            if ep == self.accepted or ep in self.foreign:
                continue
            if ep.gid in known:  # a foreign one the graph names now
                if ep.known:
                    self.foreign[known[ep.gid]] = ep
                continue
            if not ep.known and self.accepted is not None:
                self.foreign.append(ep)  # the source owns one endpoint: a second one is foreign, named or not
                new.append(ep)
            elif not ep.known:
                self.pending = True
            elif ep.node == self.source and self.accepted is None:
                self.accepted = ep
            else:
                self.foreign.append(ep)
                new.append(ep)
        return new


def describe(topic: str, source: str, found: Sequence[Endpoint]) -> str:
    """One line naming the foreign publishers of ``topic``."""
    who = ', '.join(map(str, found))
    return f'foreign publisher on {topic}: {who} (expected {source or "any"})'


def expected_sources(config: Mapping[str, Mapping[str, Any]] | None, namespace: str = '/') -> dict[str, str]:
    """``{recorded topic: expected node}`` of a run's configuration (``{node: {param: value}}``).

    Every loop topic's source is the registry's publisher unless the subscriber's parameter names
    another (``''``: any).  ``/clock`` has no parameter: the plant.
    """
    config = config or {}
    out = {t.resolved: qualify(t.publisher, namespace) for t in LOOP_TOPICS}
    for w in WATCHED:
        value = (config.get(w.node) or {}).get(w.param, w.default)
        out[w.topic.resolved] = qualify(str(value), namespace)
    return out


def reported_sources(config: Mapping[str, Mapping[str, Any]] | None, namespace: str = '/') -> dict[str, str]:
    """:func:`expected_sources`, where an empty source (any accepted) is the registry's publisher: what a run
    reports as foreign is every publisher but the node it started (or was told of)."""
    defaults = {t.resolved: qualify(t.publisher, namespace) for t in LOOP_TOPICS}
    return {t: src or defaults[t] for t, src in expected_sources(config, namespace).items()}


def foreign_by_topic(publishers: Mapping[str, Sequence[Endpoint]], expected: Mapping[str, str]
                     ) -> dict[str, list[Endpoint]]:
    """The foreign publishers of each topic (those with any), all endpoints at once (a bag's record)."""
    out = {}
    for topic, eps in publishers.items():
        if topic not in expected:
            continue
        check = SourceCheck(expected[topic])
        found = check.update(list(eps))
        if found:
            out[topic] = found
    return out


def writer_chains(seqs: Iterable[int], gap: int = 1000) -> list[list[int]]:
    """Split publication sequence numbers (in arrival order) into one increasing chain per writer.

    Each writer numbers its messages 1, 2, 3, ...; two writers on one topic interleave (1..7, 1, 8,
    2, 9, ...).  A number joins the chain whose last number is the closest below it, within ``gap``
    (lost messages leave gaps); else it starts a chain.  Returns ``[first, last, count]`` per chain.
    """
    chains: list[list[int]] = []
    for s in seqs:
        best = None
        for c in chains:
            if c[1] < s <= c[1] + gap and (best is None or c[1] > best[1]):
                best = c
        if best is None:
            chains.append([s, s, 1])
        else:
            best[1] = s
            best[2] += 1
    return chains


#: The bag's ``custom_data`` key of the recorder's record of every publisher of the loop topics.
PUBLISHERS_KEY = 'delay_control.publishers'


def publishers_record(seen: Mapping[str, Mapping[str, tuple[str, int]]],
                      config: Mapping[str, Mapping[str, Any]] | None) -> str:
    """The bag's record (JSON) of every publisher seen: ``{topic: {gid: (node, first seen, ns)}}``, judged."""
    expected = reported_sources(config)
    out: dict[str, Any] = {}
    for topic, by_gid in seen.items():
        check = SourceCheck(expected.get(topic, ''))
        eps = [Endpoint(node, gid) for gid, (node, _) in sorted(by_gid.items(), key=lambda kv: kv[1][1])]
        foreign = set(check.update(eps))
        out[topic] = [{'node': ep.node, 'gid': ep.gid, 'first_seen_ns': by_gid[ep.gid][1], 'foreign': ep in foreign}
                      for ep in eps]
    return json.dumps({'expected': expected, 'topics': out}, sort_keys=True)


def foreign_in_record(text: str | None) -> list[dict[str, Any]] | None:
    """The foreign publishers a bag's record names (``None``: the bag has no record)."""
    if not text:
        return None
    try:
        record = json.loads(text)
        expected = record.get('expected', {})
        return [{'topic': topic, **{k: p[k] for k in ('node', 'gid', 'first_seen_ns')},
                 'expected': expected.get(topic, '')}
                for topic, pubs in record['topics'].items() for p in pubs if p.get('foreign')]
    except (ValueError, KeyError, TypeError, AttributeError):
        return None


def merged_record(text: str | None, found: Sequence[Mapping[str, Any]], expected: Mapping[str, str]) -> str:
    """The bag's record judged again against ``expected`` (what the run expected in the end: an external
    drive's source is found at start, after the recorder got its configuration), with the foreign
    publishers the run found added (``seen_by: run``) where the recorder had not seen them (its discovery
    may lag the run's end)."""
    try:
        record = json.loads(text) if text else None
    except ValueError:
        record = None
    if not isinstance(record, dict) or not isinstance(record.get('topics'), dict):
        record = {'topics': {}}
    record['expected'] = {**record.get('expected', {}), **expected}
    for topic, pubs in record['topics'].items():
        if topic in expected:
            order = sorted(pubs, key=lambda p: p.get('first_seen_ns') or 0)
            foreign = set(SourceCheck(expected[topic]).update([Endpoint(p['node'], p['gid']) for p in order]))
            for p in pubs:
                p['foreign'] = Endpoint(p['node'], p['gid']) in foreign
    for f in found:
        pubs = record['topics'].setdefault(f['topic'], [])
        if not any(p.get('gid') == f['gid'] for p in pubs):
            pubs.append({'node': f['node'], 'gid': f['gid'], 'first_seen_ns': None, 'foreign': True, 'seen_by': 'run'})
    return json.dumps(record, sort_keys=True)
