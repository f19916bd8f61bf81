"""What the four loop nodes share: schema parameters, the run gate, the paced timer, diagnostics."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rclpy.node import Node

from delay_control import topics
from delay_control.diagnostic_names import TASKS
from delay_control.nodes.diagnostics import ERROR, Diagnostics
from delay_control.nodes.gate import CountedPublisher, RunGate
from delay_control.nodes.logs import Throttled
from delay_control.nodes.pacing import LoopStats, Pacer
from delay_control.nodes.parameters import SchemaParams, accepted_by
from delay_control.nodes.qos import profile
from delay_control.nodes.sources import Sources
from delay_control.nodes.stamps import now_ns
from delay_control.nodes.worker import Worker


class LoopNode(Node):
    """A node of the loop (its parameters are ``NODE_PARAMS[kind]``, its diagnostic task ``TASKS[kind]``).

    A subclass sets :attr:`kind`, builds :attr:`gate` (:meth:`hold`) before its publishers and
    calls :meth:`start_diagnostics` last; ``_on_params`` gets the accepted changes.
    """

    kind = ''
    #: Message-driven (lockstep): the node's time is its data's, :attr:`sample_ns`.
    lockstep = False

    def __init__(self, node_name: str, *builders: Callable[[dict[str, Any]], Any], **kwargs: Any) -> None:
        """``builders``: what must accept the parameter values together (e.g. ``params.controller_spec``)."""
        super().__init__(node_name, **kwargs)
        validate = accepted_by(self.kind, *builders) if builders else None
        self.params = SchemaParams(self, self.kind, validate=validate, on_change=self._changed)
        self.rate_hz = float(self.params['rate_hz'])
        self.stats = LoopStats()
        self._now = now_ns(self)
        #: Lockstep: the sim time of the newest sample handled, ns (0 before the first, as sim time starts).
        self.sample_ns = 0
        #: The watched subscriptions (:meth:`Sources.subscription`): who may publish what this node takes.
        self.sources = Sources(self)
        #: Lines at most once per ``logs.THROTTLE`` each (``self.throttled('warning', key, text)``).
        self.throttled = Throttled(self.get_logger())

    def hold(self, counters: Callable[[], Mapping[str, Any]], **kwargs: Any) -> RunGate:
        """Make :attr:`gate`, paused as ``start_paused`` says (``kwargs``: :class:`RunGate`'s)."""
        self.gate = RunGate(self, bool(self.params['start_paused']),
                            counters=lambda: {**counters(), **self.sources.values()}, **kwargs)
        return self.gate

    def publisher(self, msg_type: Any, name: str, qos: topics.Qos) -> CountedPublisher:
        """A publisher whose messages the gate counts."""
        return self.gate.publisher(self.create_publisher(msg_type, name, profile(qos)))

    def pace(self, callback: Callable[[], None]) -> None:
        """Run ``callback`` on a timer at ``rate_hz``, paced by :attr:`pacer` (see :meth:`due`)."""
        self.pacer = Pacer(self.rate_hz)
        self._timer = self.create_timer(1.0 / self.rate_hz, callback)

    def due(self, now: int) -> range:
        """At the start of a paced tick at ``now`` (ns): count the tick, return the samples due."""
        self.stats.tick()
        return self.pacer.due(now, self._timer.time_until_next_call() if self.pacer.t0_ns is None else None)

    def loop_values(self, lockstep: bool) -> dict[str, Any]:
        """The loop statistics of the diagnostics window (computed as published) and the missed deadlines."""
        return {'loop': self.stats.take(), 'missed_deadlines': 0 if lockstep else self.pacer.missed}

    def start_diagnostics(self) -> None:
        """Make :attr:`worker`; publish ``_status()`` on ``/diagnostics`` every ``diagnostics_period``.

        Last in a node's ``__init__``: a node whose start is refused leaves no thread behind (one that
        held the node kept its participant alive in the process, and in its ROS domain).
        """
        logger = self.get_logger()  # a name, not the node: the thread must not hold the node
        #: The node's work off the loop's thread (its diagnostics, a generator's next chunk).
        self.worker = Worker(f'{self.get_name()}_worker', lambda text: logger.error(f'worker: {text}'))
        self.diag = Diagnostics(self, self.params['diagnostics_period'], self._watched_status, self.worker,
                                gate=self.gate, task=TASKS[self.kind], stamp=self._stamp_ns)

    def _stamp_ns(self) -> int:
        """The diagnostics' stamp: the node's clock, or in lockstep without ``use_sim_time`` its data's time.

        A lockstep run leaves ``use_sim_time`` off (rclpy's /clock subscription costs about 100 us a
        step per node), and the bag's time is the sim time, so the stamps follow the samples.
        """
        clock = self.get_clock()
        if self.lockstep and not clock.ros_time_is_active:
            return self.sample_ns
        return clock.now().nanoseconds

    def destroy_node(self) -> None:
        """End the worker (it runs what it was given first: the last diagnostics), then destroy the node."""
        worker = getattr(self, 'worker', None)
        if worker is not None:
            worker.close()
        super().destroy_node()

    def _watched_status(self) -> tuple[int, str, dict[str, Any]]:
        """``_status()`` with the watches' values; a foreign publisher is an ERROR that stops a run (its message)."""
        level, message, values = self._status()
        values = {**values, **self.sources.values()}
        if self.sources.blocked:
            level = ERROR
            message = f'aborted: {self.sources.blocked}; {self.sources.refused} messages refused'
        return level, message, values

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        """``(level, message, values)`` of the diagnostics."""
        raise NotImplementedError

    def _on_params(self, changed: set[str]) -> None:
        """Accepted parameter changes (``diagnostics_period`` is handled in the base)."""

    def _changed(self, changed: set[str]) -> None:
        self.sources.changed(changed)
        self._on_params(changed)
        if 'diagnostics_period' in changed:
            self.diag.set_period(self.params['diagnostics_period'])
