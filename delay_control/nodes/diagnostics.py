"""A node's ``/diagnostics`` status, named as diagnostic_updater names it."""

from __future__ import annotations

import itertools
import threading
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node

from delay_control import diagnostic_names as diag_names
from delay_control import realtime, topics, wire
from delay_control.nodes.pacing import expand
from delay_control.nodes.qos import profile
from delay_control.nodes.scheduling import APPLIED
from delay_control.nodes.stamps import steady_clock
from delay_control.nodes.worker import Worker

if TYPE_CHECKING:
    from delay_control.nodes.gate import RunGate

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR

#: The nodes of a process take turns: the n-th status is published ``PHASES[n % 4]`` of a period late.
PHASES = (0.0, 0.5, 0.25, 0.75)
_made = itertools.count()


def _fmt(value: Any) -> str:
    if isinstance(value, float):
        return f'{value:.6g}'
    return str(value)


class Diagnostics:
    """Publishes one ``diagnostic_msgs/DiagnosticStatus`` on ``/diagnostics`` every period.

    ``build()`` returns ``(level, message, values)``; it runs on a steady-clock timer, so
    diagnostics keep coming under sim time and while a lockstep loop waits.  The status is
    named as diagnostic_updater names it (``"<node>: <task>"``, the node's hardware_id; see
    :mod:`delay_control.diagnostic_names`).

    ``build()`` runs in the loop's thread and only takes the window's samples (values may be
    :class:`delay_control.nodes.pacing.Deferred`); their figures, the text and the serialization,
    0.5-1 ms a status in a loop at 1 kHz, run on ``worker`` (:mod:`delay_control.nodes.worker`).
    Several nodes in one process (``loop``) still take turns, a quarter period apart.
    """

    def __init__(self, node: Node, period: float, build: Callable[[], tuple[int, str, Mapping[str, Any]]],
                 worker: Worker, gate: RunGate | None = None, task: str = '',
                 stamp: Callable[[], int] | None = None) -> None:
        """``worker``: where a status is published; ``stamp``: its header stamp, ns (default: the node clock's now)."""
        self._node = node
        self._stamp = stamp or (lambda: node.get_clock().now().nanoseconds)
        fqn = node.get_fully_qualified_name()
        self.name = diag_names.status_name(fqn, task or 'status')
        self.hardware_id = diag_names.hardware_id(fqn)
        self._build = build
        self._gate = gate
        pub = node.create_publisher(DiagnosticArray, topics.DIAGNOSTICS.name, profile(topics.DIAGNOSTICS.wall))
        self._pub = gate.publisher(pub) if gate is not None else pub
        if gate is not None:
            gate.before_stop(self.publish_now)  # the run's last window, in the bag too
        self._clock = steady_clock()
        self._phase = PHASES[next(_made) % len(PHASES)]
        self._timer = self._starter = None
        self.last: wire.DiagnosticStatusMsg | None = None
        self._worker = worker
        self._sending = threading.Lock()  # a run's last status is sent from the loop's thread
        self.set_period(period)

    def set_period(self, period: float) -> None:
        """Publish every ``period``, the first at this status's phase of a period from now."""
        for timer in (self._timer, self._starter):
            if timer is not None:
                self._node.destroy_timer(timer)
        self._timer = self._starter = None
        if not self._phase:
            self._timer = self._node.create_timer(period, self.publish, clock=self._clock)
            return

        def first() -> None:
            self._starter.cancel()  # not destroyed in its own callback: at the next set_period, or with the node
            self._timer = self._node.create_timer(period, self.publish, clock=self._clock)
            self.publish()

        self._starter = self._node.create_timer(period * self._phase, first, clock=self._clock)

    def publish(self) -> None:
        """Take the status now, for the worker to publish (not while a :class:`RunGate` holds the node)."""
        if self._gate is None or self._gate.running:
            self._worker.submit(self._send, self._take())

    def publish_now(self) -> None:
        """Take and publish the status in this thread, after every one taken before it: a run's last window."""
        if self._gate is None or self._gate.running:
            self._worker.join()
            self._send(self._take())

    def _take(self) -> tuple[int, int, str, dict[str, Any]]:
        if APPLIED.get('gc') == 'manual':
            realtime.collect_young()  # just after a tick, once a period: the collector's only turn
        level, message, values = self._build()
        if APPLIED:
            values = {**values, 'sched_policy': APPLIED['policy'], 'sched_priority': APPLIED['priority'],
                      'memory_locked': APPLIED['memory_locked'], 'gc': APPLIED['gc'],
                      'cpu_latency_us': APPLIED.get('cpu_latency_us')}
        return self._stamp(), level[0] if isinstance(level, bytes) else int(level), message, dict(values)

    def _send(self, taken: tuple[int, int, str, dict[str, Any]]) -> None:
        stamp, level, message, values = taken
        with self._sending:
            st = wire.DiagnosticStatusMsg(level, self.name, message, self.hardware_id,
                                          tuple(wire.KeyValue(k, _fmt(v)) for k, v in expand(values).items()))
            self.last = st
            self._pub.publish(wire.encode_diagnostics(stamp, (st,)))  # serialized (wire)
