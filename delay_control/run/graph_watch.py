"""The orchestrator's watch over the run's graph: every publisher on a loop topic the plan did not expect.

Each loop topic of the run is judged by :class:`delay_control.sources.SourceCheck` against the plan's
expected source (the subscriber's ``*_source`` parameter, else the registry's publisher: the plan
started it).  A foreign publisher is logged at once, kept for the summary, and from then on the
orchestrator's own node counts the topic's messages by writer (:meth:`Supervisor.count`).  This only
reports; the nodes keep the intruder out (:mod:`delay_control.nodes.sources`).
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from typing import Any

from delay_control import sources, topics

#: Graph query period of the watch, s.
PERIOD = 0.2
#: After a node refused a foreign publisher, how long its messages are counted before the run stops, s.
COUNT_WINDOW = 0.5
#: How far below its published count the source's last counted number is, at most, for ``source_told_by`` to say
#: "its published count" (further: "closest below"; a loaded machine answered ~/status 0.6 s late).
SOURCE_GAP = 200


def expected(plan_config: Mapping[str, Mapping[str, Any]], lockstep: bool) -> dict[str, str]:
    """``{topic: expected node}`` of a run's loop topics (:func:`delay_control.sources.reported_sources`)."""
    names = {t.resolved for t in topics.of_run(lockstep)}
    return {t: src for t, src in sources.reported_sources(plan_config).items() if t in names}


class GraphWatch:
    """Polls the loop topics' publishers (:meth:`poll`); :attr:`found` lists every foreign one."""

    def __init__(self, sup: Any, expected: Mapping[str, str], log: Callable[[str], None]) -> None:
        self.sup = sup
        self.log = log
        self.checks = {t: sources.SourceCheck(src) for t, src in expected.items()}
        self.types = {t.resolved: t.type for t in sources.LOOP_TOPICS}
        #: ``{"topic", "node", "gid", "expected", "found_s"}`` per foreign publisher, in the order found.
        self.found: list[dict[str, Any]] = []
        self.t0 = time.monotonic()
        self._last = -1e9
        self._at_stop: dict[str, int] = {}  # the sources' published counts when the counting ended

    def expect(self, topic: str, source: str) -> None:
        """Judge ``topic`` against ``source`` from now on."""
        self.checks[topic] = sources.SourceCheck(source)

    def started(self) -> None:
        """The experiment starts now: ``found_s`` counts from here (before it: negative)."""
        self.t0 = time.monotonic()

    def poll(self, force: bool = False) -> None:
        """Judge every loop topic's publishers, at most every :data:`PERIOD` unless ``force``."""
        now = time.monotonic()
        if not force and now - self._last < PERIOD:
            return
        self._last = now
        for topic, check in self.checks.items():
            try:
                eps = self.sup.publishers(topic)
            except Exception:  # noqa: BLE001 - the context is going: nothing to judge
                return
            new = check.update(eps)
            names = {f.gid: f.node for f in check.foreign}
            for entry in self.found:  # named late by the graph
                if entry['topic'] == topic and names.get(entry['gid'], entry['node']) != entry['node']:
                    entry['node'] = names[entry['gid']]
                    self.log(f'run: the foreign publisher on {topic} (gid {entry["gid"]}) is node {entry["node"]}')
            for ep in new:
                entry = {'topic': topic, **ep.as_dict(), 'expected': check.source, 'found_s': round(now - self.t0, 3)}
                self.found.append(entry)
                self.log(f'run: FOREIGN publisher on {topic}: {ep} (the run expects only {check.source}), '
                         f'{entry["found_s"]:.2f} s into the run')
                self.sup.count(topic, self.types[topic])

    def witness(self, spin: Callable[[float], None], window: float = COUNT_WINDOW, timeout: float = 3.0) -> None:
        """A node refused a foreign publisher: find it here too and count its messages for ``window`` s.

        The node's find may come before this process's graph shows the publisher, and its first message
        here later still; the arm is at zero torque meanwhile, so the stop can wait that long (``timeout``
        at most for each).
        """
        end = time.monotonic() + timeout
        while not self.found and time.monotonic() < end:
            self.poll(force=True)
            spin(0.02)
        topics_found = [t for t in dict.fromkeys(f['topic'] for f in self.found) if t in self.sup.seqs]
        # until a message of every writer the graph shows has come (the counting subscription matched is not
        # enough: a writer sends to it only once its side has matched it, seconds later on a loaded machine)
        heard = time.monotonic() + timeout
        while not all(self.heard_all(t) for t in topics_found) and time.monotonic() < heard:
            spin(0.1)
        t1 = time.monotonic() + window
        while time.monotonic() < t1:
            spin(0.02)
        self.stop_counting()

    def heard_all(self, topic: str) -> bool:
        """Whether the counted messages of ``topic`` come from as many writers as the graph shows publishers."""
        return len(sources.writer_chains(self.sup.seqs.get(topic, ()))) >= self.sup.count_publishers(topic)

    def stop_counting(self) -> None:
        """End the counting; ask each counted topic's source how many it has published by now (its ~/status).

        Its run of numbers ends just below that count (:meth:`counts`); the nodes go on publishing until
        stopped, so their final counts are later than the counting's end.
        """
        if not self.sup.seqs or self._at_stop:
            self.sup.stop_counting()
            return
        self.sup.stop_counting()
        for topic in self.sup.seqs:
            source = self.checks[topic].source if topic in self.checks else ''
            reply = self.sup.call(f'{source}/status', 1.0) if source else None
            count = ((reply or {}).get('published') or {}).get(topic)
            if count is not None:
                self._at_stop[topic] = int(count)

    def unnamed(self) -> bool:
        """Whether a foreign publisher found is not named by the graph yet."""
        return any(not sources.Endpoint(f['node'], f['gid']).known for f in self.found)

    def settle(self, spin: Callable[[float], None], timeout: float = 3.0) -> None:
        """Poll until no endpoint's node is still unknown to the graph (at most ``timeout``): before the end.

        The arm is safe meanwhile (a node that found a foreign publisher holds it at zero torque); a name
        can come seconds after the endpoint (``ros_discovery_info``), and a publisher is then named by GID.
        """
        end = time.monotonic() + timeout
        self.poll(force=True)
        while (any(c.pending for c in self.checks.values()) or self.unnamed()) and time.monotonic() < end:
            spin(0.05)
            self.poll(force=True)

    def counts(self, published: Mapping[str, int]) -> dict[str, dict[str, Any]]:
        """Per counted topic: messages by writer, and the foreign ones (``published``: the source's exact counts).

        A writer numbers its messages 1, 2, ...: the source's run of numbers ends at (or, when its count
        came a little after the counting ended, just below) its published count: the run closest below it
        is the source's, every other run a foreign writer's (a foreign writer numbering ahead of the source
        but below that count would be taken for it).  Without that count, the longest run is taken for the
        source's.  Counted from the first find on.
        """
        out: dict[str, dict[str, Any]] = {}
        for topic, seqs in self.sup.seqs.items():
            chains = sources.writer_chains(seqs)
            own = self._at_stop.get(topic, published.get(topic))
            if own is not None:
                below = [c for c in chains if c[1] <= own]
                mine = max(below, key=lambda c: c[1]) if below else None
                how = 'its published count' if mine is not None and own - mine[1] <= SOURCE_GAP else \
                    'the run of numbers closest below its published count'
            else:
                mine = max(chains, key=lambda c: c[2]) if chains else None
                how = 'the longest run of numbers (no published count)'
            foreign = sum(c[2] for c in chains if c is not mine)
            out[topic] = {'counted': len(seqs), 'writers': len(chains), 'source': mine[2] if mine else 0,
                          'foreign': foreign, 'source_told_by': how, 'source_published': own,
                          'chains': [{'first': c[0], 'last': c[1], 'messages': c[2]} for c in chains]}
        return out
