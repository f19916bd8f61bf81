"""The orchestrator's hold on a node (``~/start``, ``~/stop``, ``~/status``) and exact publication counts."""

from __future__ import annotations

import json
from collections.abc import Callable, Mapping
from typing import Any

from rclpy.node import Node
from std_srvs.srv import Trigger

from delay_control.nodes.scheduling import granted


class CountedPublisher:
    """A publisher that counts what it published (every other attribute is the publisher's)."""

    __slots__ = ('_pub', 'count')

    def __init__(self, pub: Any) -> None:
        self._pub = pub
        self.count = 0

    def publish(self, msg: Any) -> None:
        """Publish ``msg`` (a message or serialized bytes) and count it."""
        self._pub.publish(msg)
        self.count += 1

    def __getattr__(self, name: str) -> Any:
        return getattr(self._pub, name)


class RunGate:
    """The orchestrator's hold on a node: ``~/start``, ``~/stop`` and exact publication counts.

    With ``paused`` (the ``start_paused`` parameter) the node publishes nothing - no
    timer-driven output, no diagnostics - until a ``~/start`` request (std_srvs/Trigger),
    so that a recorder connected beforehand gets every message the node ever sends.
    Message-driven (lockstep) outputs are not held: they only flow once the loop runs,
    and holding one would stall the loop.  ``~/stop`` publishes the last diagnostics window
    (:meth:`before_stop`), then ends all publishing for good and replies (``message``, JSON) with
    ``{"node", "published": {topic: count}, "counters"}``: the counts are final, and a recorder
    can be drained until it holds them.  (Waiting for acknowledgements here would cost up to a
    heartbeat period, seconds, per node.)
    ``~/status`` replies with ``{"node", "running", "published", "matched": {topic:
    matched subscriptions}, "realtime"}``: an orchestrator starts the node once every subscriber it
    sees in the graph is matched, so that no first message is lost; ``realtime`` is what the
    process got (:func:`delay_control.nodes.scheduling.granted`: policy, priority, cpus,
    memory locked, gc, and ``refused``, the system's refusals), ``null`` before it applied any.

    Args:
        node: The node.
        paused: Wait for ``~/start``.
        counters: Returns the node's own counters for the stop reply.
        lock: Held while stopping (a node that publishes from another thread).
        on_stop: Called once stopped, before the counts are taken (to publish what a node batches).

    """

    def __init__(self, node: Node, paused: bool, counters: Callable[[], Mapping[str, Any]] | None = None,
                 lock: Any = None, on_stop: Callable[[], None] | None = None) -> None:
        self._node = node
        self._counters = counters
        self._lock = lock
        self._on_stopped = on_stop
        self.started = not paused
        self.stopped = False
        self._pubs: list[CountedPublisher] = []
        self._last_words: list[Callable[[], None]] = []
        node.create_service(Trigger, '~/start', self._on_start)
        node.create_service(Trigger, '~/stop', self._on_stop)
        node.create_service(Trigger, '~/status', self._on_status)

    @property
    def running(self) -> bool:
        """Whether the node may publish now (started and not stopped)."""
        return self.started and not self.stopped

    def before_stop(self, publish: Callable[[], None]) -> None:
        """Call ``publish`` on ``~/stop`` while the node may still publish (its last diagnostics window).

        Without it a run's last window, up to a diagnostics period, would be in no status: a
        run shorter than the period had none at all, or one of the few ticks before the start.
        """
        self._last_words.append(publish)

    def publisher(self, pub: Any) -> CountedPublisher:
        """Wrap ``pub`` so that what it publishes is counted."""
        counted = CountedPublisher(pub)
        self._pubs.append(counted)
        return counted

    def counts(self) -> dict[str, int]:
        """Messages published so far, by resolved topic name."""
        out: dict[str, int] = {}
        for p in self._pubs:
            out[p.topic_name] = out.get(p.topic_name, 0) + p.count
        return out

    def _on_status(self, request: Any, response: Any) -> Any:  # noqa: ARG002 -- rclpy's service callback signature
        body = {'node': self._node.get_fully_qualified_name(), 'running': self.running, 'published': self.counts(),
                'matched': {p.topic_name: p.get_subscription_count() for p in self._pubs}, 'realtime': granted()}
        response.success, response.message = True, json.dumps(body)
        return response

    def _on_start(self, request: Any, response: Any) -> Any:  # noqa: ARG002 -- rclpy's service callback signature
        if self.stopped:
            response.success, response.message = False, 'stopped: a node is not restarted'
            return response
        self.started = True
        response.success, response.message = True, 'started'
        return response

    def _on_stop(self, request: Any, response: Any) -> Any:  # noqa: ARG002 -- rclpy's service callback signature
        if self.running:
            for publish in self._last_words:
                publish()
        if self._lock is not None:
            with self._lock:
                self.stopped = True
        else:
            self.stopped = True
        if self._on_stopped is not None:
            self._on_stopped()
        body = {'node': self._node.get_fully_qualified_name(), 'published': self.counts(),
                'counters': dict(self._counters()) if self._counters is not None else {}}
        response.success, response.message = True, json.dumps(body, default=str)
        return response

