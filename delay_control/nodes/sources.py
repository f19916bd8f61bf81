"""A node's watch over the publishers of the subscriptions it takes commands or state from.

The verdict is :class:`delay_control.sources.SourceCheck`'s; this is the rclpy side.  A graph query
(``get_publishers_info_by_topic``, about 50 us) runs when the subscription's matched-publisher count
changes (read before every message: under 1 us; a writer is matched before its first message can
arrive), when rmw reports a match (a publisher replaced by another keeps the count), and every
:data:`PERIOD` as a backstop.  Once a foreign publisher is found every message is refused: nothing
tells its messages from the source's (:mod:`delay_control.sources`).  The block holds until the
source parameter changes to one under which no publisher is foreign.

While the verdict is open (a writer is matched that the graph does not name yet, for the short
time between a DDS match and the graph's news of it), a best-effort subscription's messages are
refused: on the wall clock the next one comes a period later, and a late one would be stale.  A
reliable subscription's (lockstep: every message is a step of the loop, and a late joiner's
first ones arrive at the match, before the graph names their writer) wait for the verdict and
are passed on in order once no publisher is foreign; refused if one is.  Dropping them stalled a
lockstep loop at sample 0 for good (CI, 2026-12-21).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable
from typing import Any

from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node
from rclpy.qos import ReliabilityPolicy

from delay_control import sources
from delay_control.nodes.stamps import steady_clock

#: Backstop graph query period, s.  Each query held the loop's thread 0.2-0.3 ms in a running loop
#: (cold caches; 50 us in a tight loop); every 0.5 s on four watches they were 8 late ticks a second,
#: a window's p99.  The count and the match events find a new writer at once; this is for what they miss.
PERIOD = 2.0


class SourceWatch:
    """Watches one subscription's publishers against the parameter ``watched.param`` names.

    Args:
        node: The subscribing node (its ``params`` hold the source).
        watched: Which subscription (:data:`delay_control.sources.WATCHED`).
        on_block: Called once with the reason when messages start being refused.
        source: Returns the source (default: the node's parameter); the test drive's is an option.
        hold: Messages that arrive while the verdict is open wait for it (at most this many, the oldest
            refused first), not refused: 0 for a best-effort subscription.
    """

    def __init__(self, node: Any, watched: sources.Watched, on_block: Callable[[str], None] | None = None,
                 source: Callable[[], str] | None = None, hold: int = 0) -> None:
        self.node = node
        self.watched = watched
        self._given = source
        self.on_block = on_block
        self.sub: Any = None
        self.refused = 0
        self.waited = 0  # messages that waited for the verdict, then passed on
        self.checks = 0
        self.blocked: str | None = None  # the reason, while refusing
        self._known = -1  # matched publishers at the last check
        self._unsettled = False  # messages wait or are refused until a check settles it (SourceCheck.pending, unseen)
        self._callback: Callable[[Any], None] | None = None
        self._held: deque[Any] = deque()
        self._hold = hold
        self._check = sources.SourceCheck(self._source())
        self._timer = node.create_timer(PERIOD, self.check, clock=steady_clock())

    def _source(self) -> str:
        value = self._given() if self._given is not None else self.node.params[self.watched.param]
        return sources.qualify(value, self.node.get_namespace())

    def events(self) -> SubscriptionEventCallbacks:
        """The subscription's event callbacks: a match re-checks at once."""
        return SubscriptionEventCallbacks(matched=lambda _event: self.check())

    def guard(self, callback: Callable[[Any], None]) -> Callable[[Any], None]:
        """``callback`` behind the watch: a message is passed on only while no foreign publisher is known."""

        self._callback = callback

        def guarded(data: Any) -> None:
            sub = self.sub
            # the handle's own count: rclpy's wrapper (a context manager around it) costs 2.4 us against 0.5
            if sub is not None and (sub.handle.get_publisher_count() != self._known or self._unsettled):
                self.check()  # passes on what waited, if this settles it
            if self.blocked is not None:
                self.refused += 1
            elif not self._unsettled:
                callback(data)
            elif self._hold:
                if len(self._held) == self._hold:
                    self._held.popleft()
                    self.refused += 1
                self._held.append(data)
            else:
                self.refused += 1

        return guarded

    def check(self) -> None:
        """Query the graph and judge the subscription's publishers now."""
        sub = self.sub
        if sub is None:
            return
        try:
            # the count first: a writer matched after it changes it again, and the next message checks anew
            matched = sub.get_publisher_count()
            infos = self.node.get_publishers_info_by_topic(sub.topic_name)
        except Exception:  # noqa: BLE001 - the context is shutting down: nothing to judge
            return
        self._known = matched
        self.checks += 1
        found = self._check.update([sources.endpoint(i.node_name, i.node_namespace, i.endpoint_gid) for i in infos])
        # a source is named and a writer is matched that the graph does not show yet: its messages wait for it
        self._unsettled = self._check.pending or bool(self._check.source and matched > len(infos))
        if found and self.blocked is None:
            self.blocked = sources.describe(sub.topic_name, self._check.source, found)
            self.node.get_logger().error(f'{self.blocked}: its messages cannot be told from the source\'s, '
                                         'refusing every message on the topic')
            if self.on_block is not None:
                self.on_block(self.blocked)
        if self._held and (self.blocked is not None or not self._unsettled):
            self._settle()

    def _settle(self) -> None:
        """The verdict on what waited: refused under a block, else passed on in order."""
        held, self._held = self._held, deque()
        if self.blocked is not None or self._callback is None:
            self.refused += len(held)
            return
        self.waited += len(held)
        for data in held:
            self._callback(data)

    def source_changed(self) -> None:
        """The parameter changed: judge afresh; the block lifts if nothing is foreign now."""
        self._check = sources.SourceCheck(self._source())
        self.blocked = None
        self._known = -1
        self.check()
        if self.blocked is None:
            self.node.get_logger().info(f'{self.watched.param} = {self._check.source or "any"}: no foreign '
                                        f'publisher on {self.sub.topic_name if self.sub else self.watched.topic.name}')

    def values(self) -> dict[str, Any]:
        """Diagnostics values, keyed by the parameter."""
        key = self.watched.param
        return {key: self._check.source or 'any',
                f'{key}.foreign': '; '.join(map(str, self._check.foreign)) or 'none',
                f'{key}.refused': self.refused, f'{key}.waited': self.waited}


class Sources:
    """Every watch of one node (``node.sources``): subscriptions made through :meth:`subscription`."""

    def __init__(self, node: Node) -> None:
        self.node = node
        self.watches: dict[str, SourceWatch] = {}
        #: Why messages are refused (the first watch that refused), or ``None``: read on the hot path.
        self.blocked: str | None = None

    def subscription(self, watched: sources.Watched, msg_type: Any, topic: str, callback: Callable[[Any], None],
                     qos: Any, on_block: Callable[[str], None] | None = None, source: Callable[[], str] | None = None,
                     **kwargs: Any) -> Any:
        """``create_subscription`` with its publishers watched (``topic``: as the node names it)."""
        def block(reason: str) -> None:
            if self.blocked is None:
                self.blocked = reason
            if on_block is not None:
                on_block(reason)

        # a reliable reader's messages wait for the verdict (SourceWatch): as many as its history keeps
        hold = max(1, qos.depth) if qos.reliability == ReliabilityPolicy.RELIABLE else 0
        watch = SourceWatch(self.node, watched, block, source, hold)
        sub = self.node.create_subscription(msg_type, topic, watch.guard(callback), qos,
                                            event_callbacks=watch.events(), **kwargs)
        watch.sub = sub
        watch.check()
        self.watches[watched.param] = watch
        return sub

    @property
    def refused(self) -> int:
        """Messages refused, all watches."""
        return sum(w.refused for w in self.watches.values())

    def changed(self, params: set[str]) -> None:
        """Accepted parameter changes: a watch whose source changed judges afresh."""
        for name in params & set(self.watches):
            self.watches[name].source_changed()
        self.blocked = next((w.blocked for w in self.watches.values() if w.blocked), None)

    def values(self) -> dict[str, Any]:
        """Every watch's diagnostics values."""
        out: dict[str, Any] = {}
        for w in self.watches.values():
            out.update(w.values())
        return out
