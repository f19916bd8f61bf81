"""What every node shares: parameters from the schema, QoS, pacing, diagnostics, main().

Nothing here computes physics or control; it adapts ROS to the core.

* :class:`SchemaParams` declares a node's parameters exactly as
  :data:`delay_control.params.NODE_PARAMS` lists them (description, range, read-only,
  constraints text), checks them all on start (:class:`ConfigError` naming each bad
  one) and refuses a bad runtime change with a reason naming the parameter.
* QoS: :data:`QOS_SUB` (best effort) matches reliable *and* best-effort publishers;
  :data:`QOS_PUB` (reliable) matches both kinds of subscription.  Lockstep topics use
  :data:`QOS_LOCKSTEP` at both ends (reliable, transient local, keep_last 1000): a lost
  message would stall the loop, only one message is ever in flight per topic, and a
  node that joins late still gets the first messages (so the start cannot lose them).
  A lockstep subscription therefore needs a reliable, transient-local publisher (every
  lockstep publisher here is one; a volatile one is reported as incompatible QoS).
* :class:`Pacer` turns a periodic timer into an exact-rate loop: each tick runs every
  sample whose time has come (catching up after a late tick), so the long-run rate is
  the nominal one even though a lone timer fires slightly less often.
* :class:`LoopStats` and :class:`Diagnostics`: the ``/diagnostics`` status of a node.
* :class:`RunGate`: the orchestrator's hold on a node (``~/start``, ``~/stop``) and the
  exact count of every message the node published.
* :func:`run`: the Jazzy ``main()`` pattern with an explicit executor.
"""

from __future__ import annotations

import array
import importlib
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.signals import SignalHandlerOptions
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger

from delay_control import diagnostic_names as diag_names
from delay_control import params as schema
from delay_control import realtime
from delay_control.core.errors import ConfigError

QOS_SUB = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT, history=HistoryPolicy.KEEP_LAST)
# depth 1000 (1 s at 1 kHz): a reliable subscriber (a recorder) that stalls for a while
# gets the samples it missed resent from this history; with 10 it lost them after 10 ms.
QOS_PUB = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST)
# depth 1000: a reliable subscriber (a recorder) that falls behind the loop for a while
# still gets every sample resent; at 100 one was lost in 100000 on a busy machine.
QOS_LOCKSTEP = QoSProfile(
    depth=1000,
    reliability=ReliabilityPolicy.RELIABLE,
    history=HistoryPolicy.KEEP_LAST,
    durability=DurabilityPolicy.TRANSIENT_LOCAL,
)
#: How often the same warning may be logged, s.
THROTTLE = 2.0

OK, WARN, ERROR = DiagnosticStatus.OK, DiagnosticStatus.WARN, DiagnosticStatus.ERROR
_NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * _NS + stamp.nanosec


def set_stamp(stamp: Any, ns: int) -> None:
    """Write integer nanoseconds into a ``builtin_interfaces/Time`` (non-negative)."""
    stamp.sec, stamp.nanosec = divmod(int(ns), _NS)


def now_ns(node: Node) -> Callable[[], int]:
    """The node clock's ``now()`` in ns, cheaply: ``time.time_ns`` itself on system time.

    rclpy's ``Clock.now()`` builds a Time object (about 10 us); a node on ROS time without
    an active sim time reads the system clock, as ``time.time_ns`` does.
    """
    clock = node.get_clock()
    if clock.clock_type == ClockType.ROS_TIME and not clock.ros_time_is_active:
        return time.time_ns
    return lambda: clock.now().nanoseconds


def steady_clock() -> Clock:
    """A monotonic clock (diagnostics and watchdogs run on it, also under sim time)."""
    return Clock(clock_type=ClockType.STEADY_TIME)


def message_class(name: str) -> type:
    """Resolve ``pkg/msg/Name`` (or ``pkg/Name``) to the message class.

    Raises:
        ConfigError: The string is malformed or the type is not installed.

    """
    try:
        from rosidl_runtime_py.utilities import get_message  # noqa: PLC0415
    except ImportError:  # not in the PyPI wheels: import the generated module directly
        get_message = None
    if get_message is not None:
        try:
            return get_message(name)  # type: ignore[no-any-return]
        except (AttributeError, ImportError, ValueError) as err:
            raise ConfigError(f'message_type {name!r}: {err}') from err
    parts = name.split('/')
    if len(parts) == 2:
        parts = [parts[0], 'msg', parts[1]]
    if len(parts) != 3 or parts[1] != 'msg' or not all(parts):
        raise ConfigError(f'message_type must look like "pkg/msg/Name", got {name!r}')
    try:
        cls = getattr(importlib.import_module(f'{parts[0]}.msg'), parts[2])
    except (ImportError, AttributeError) as err:
        raise ConfigError(f'message_type {name!r} is not installed: {err}') from err
    if not hasattr(cls, '_TYPE_SUPPORT') and not hasattr(type(cls), '_TYPE_SUPPORT'):
        raise ConfigError(f'message_type {name!r} is not a ROS message')
    return cls  # type: ignore[no-any-return]


# --- parameters ------------------------------------------------------------------------


def _plain(value: Any) -> Any:
    """rclpy hands arrays over as ``array.array``; the schema wants lists."""
    if isinstance(value, (array.array, tuple, np.ndarray)):
        return list(value)
    return value


def _descriptor(p: schema.Param) -> ParameterDescriptor:
    d = ParameterDescriptor(description=p.description, read_only=p.read_only)
    kind = p.kind
    notes = []
    if p.choices:
        notes.append(f'one of: {", ".join(p.choices)}')
    if kind in ('float[]', 'str[]'):
        length = 'as many as joint_names' if p.length == -1 else p.length
        if length is not None:
            notes.append(f'{length} elements' + (' (or empty)' if p.allow_empty else ''))
    bounded = math.isfinite(p.lo) or math.isfinite(p.hi)
    if kind == 'float[]' and bounded:
        notes.append(f'each in [{p.lo:g}, {p.hi:g}]')
    if kind == 'float' and math.isfinite(p.lo) and math.isfinite(p.hi):
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    if kind == 'int' and math.isfinite(p.lo) and math.isfinite(p.hi):
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
    d.additional_constraints = '; '.join(notes)
    return d


class SchemaParams:
    """A node's parameters, declared and validated from :data:`delay_control.params.NODE_PARAMS`.

    Args:
        node: The node.
        kind: Its key in ``NODE_PARAMS`` (e.g. ``'plant_sim'``).
        validate: Optional cross-parameter check: ``validate(values) -> reason | None``
            over the full set of values a change would give.
        on_change: Called with the set of changed names after a change was accepted.

    ``values`` always holds the current values (lists, not arrays).  A value given as an
    integer for a floating-point parameter (``delay: 0``, ``kb: [60, 6]``) is taken as
    the float, as the offline tools read the same file.

    Raises:
        ConfigError: A start value is refused; the message names every bad parameter.

    """

    def __init__(
        self,
        node: Node,
        kind: str,
        *,
        validate: Callable[[dict[str, Any]], str | None] | None = None,
        on_change: Callable[[set[str]], None] | None = None,
    ) -> None:
        self._node = node
        self._kind = kind
        self._table = {p.name: p for p in schema.NODE_PARAMS[kind]}
        self._validate = validate
        self._on_change = on_change
        self._coerce_overrides()
        self.values: dict[str, Any] = {}
        for p in self._table.values():
            value = p.default if not isinstance(p.default, list) else list(p.default)
            try:
                got = node.declare_parameter(p.name, value, _descriptor(p))
            except Exception as err:  # rclpy raises several kinds; all mean "bad start value"
                raise ConfigError(f'{node.get_name()}: parameter {p.name}: {err}') from err
            self.values[p.name] = _plain(got.value)
        errors = schema.check(kind, self.values)
        if 'realtime.policy' in self.values:
            reason = realtime.check(realtime_settings(self.values))
            if reason:
                errors.append(f'{kind}: {reason}')
        if not errors and validate is not None:
            reason = validate(dict(self.values))
            if reason:
                errors.append(reason)
        if errors:
            raise ConfigError('; '.join(errors))
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, name: str) -> Any:
        """Return the current value of ``name``."""
        return self.values[name]

    def _coerce_overrides(self) -> None:
        # rclpy types a parameter by its default (float) and refuses an integer
        # override; the schema (and the offline tools) accept integers for floats.
        overrides = getattr(self._node, '_parameter_overrides', None)
        if not isinstance(overrides, dict):
            return
        for name, param in list(overrides.items()):
            p = self._table.get(name)
            value = _plain(param.value)
            if p is None:
                continue
            if p.kind == 'float' and isinstance(value, int) and not isinstance(value, bool):
                overrides[name] = Parameter(name, value=float(value))
            elif p.kind == 'float[]' and isinstance(value, list) and value and all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                overrides[name] = Parameter(name, value=[float(v) for v in value])

    def _on_set(self, changes: list[Parameter]) -> SetParametersResult:
        new = dict(self.values)
        mine = {}
        for change in changes:
            if change.name in self._table:
                mine[change.name] = _plain(change.value)
        new.update(mine)
        errors = schema.check(self._kind, mine)
        if not errors and mine and self._validate is not None:
            reason = self._validate(new)
            if reason:
                errors.append(reason)
        if errors:
            reason = '; '.join(errors)
            self._node.get_logger().warning(f'refused parameter change: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, changes: list[Parameter]) -> None:
        changed = set()
        for change in changes:
            if change.name in self._table:
                self.values[change.name] = _plain(change.value)
                changed.add(change.name)
        if changed and self._on_change is not None:
            self._on_change(changed)


def overrides(values: Mapping[str, Any]) -> list[Parameter]:
    """Return ``parameter_overrides`` for a node constructor from a plain dict."""
    return [Parameter(k, value=_plain(v)) for k, v in values.items()]


# --- pacing and statistics ---------------------------------------------------------------


class Pacer:
    """Exact-rate sampling driven by a timer that may fire late.

    Sample ``k`` is due at ``t0 + k / rate``.  :meth:`due` returns the samples whose time
    has come since the last call; a sample run more than one period after its time is a
    missed deadline.  After a stall longer than ``max_burst`` periods the pacer skips
    ahead (those samples are counted as missed and never run).
    """

    def __init__(self, rate_hz: float, max_burst: int = 20) -> None:
        self.rate_hz = float(rate_hz)
        self.period_ns = 1e9 / self.rate_hz
        self.max_burst = max_burst
        self.t0_ns: int | None = None
        self.next_k = 0
        self.missed = 0
        self.skipped = 0

    def start(self, now_ns: int) -> None:
        """Make ``now_ns`` the time of sample 0."""
        self.t0_ns = int(now_ns)
        self.next_k = 0

    def time_ns(self, k: int) -> int:
        """Time of sample ``k``."""
        assert self.t0_ns is not None
        return self.t0_ns + round(k * self.period_ns)

    def due(self, now_ns: int, until_next_ns: int | None = None) -> range:
        """Return the samples to run now.

        The first call starts the pacer.  Given the time to the timer's next tick, sample
        times are put on the timer's schedule (sample 0 = the tick being run), so each tick
        - never early, a little late - runs the one sample that just became due.
        """
        if self.t0_ns is None:
            if until_next_ns is not None and 0 < until_next_ns <= self.period_ns:
                self.start(round(now_ns + until_next_ns - self.period_ns))
            else:
                self.start(now_ns)
        last = math.floor((now_ns - self.t0_ns) / self.period_ns)
        if last < self.next_k:
            return range(0)
        if last - self.next_k + 1 > self.max_burst:
            skip = last - self.next_k + 1 - self.max_burst
            self.skipped += skip
            self.missed += skip
            self.next_k += skip
        first = self.next_k
        for k in range(first, last + 1):
            if now_ns - self.time_ns(k) > self.period_ns:
                self.missed += 1
        self.next_k = last + 1
        return range(first, last + 1)


class LoopStats:
    """Loop rate, period and execution time (wall, monotonic) over one diagnostics window.

    Two clock reads per tick: :meth:`tick` at the start of a loop callback, :meth:`done`
    at its end; the statistics are computed in :meth:`report` only (once a period).
    """

    def __init__(self) -> None:
        self._ticks: list[int] = []
        self._exec: list[int] = []
        self._last_tick: int | None = None
        self._started: int | None = None
        self._steps = 0
        self.total_steps = 0
        self._window_start = time.monotonic_ns()

    def tick(self) -> None:
        """Record the start of one run of the loop (a timer callback, or a lockstep step)."""
        now = time.monotonic_ns()
        if self._last_tick is not None:
            self._ticks.append(now - self._last_tick)
        self._last_tick = self._started = now

    def done(self) -> None:
        """Record the end of the run :meth:`tick` started (its execution time); no tick, nothing."""
        if self._started is not None:
            self._exec.append(time.monotonic_ns() - self._started)
            self._started = None

    def steps(self, n: int = 1) -> None:
        """Record ``n`` samples done."""
        self._steps += n
        self.total_steps += n

    def report(self) -> dict[str, Any]:
        """Return the window's numbers and start a new window.

        Besides this project's keys (``loop_rate_hz``, ``period_*_ms``), controller_manager's
        (``periodicity.*`` in Hz, one per period; ``execution_time.*`` in us).
        """
        now = time.monotonic_ns()
        elapsed = max(now - self._window_start, 1) * 1e-9
        out: dict[str, Any] = {'loop_rate_hz': self._steps / elapsed, 'steps': self.total_steps}
        if self._ticks:
            d = np.asarray(self._ticks, dtype=np.float64) * 1e-6
            out.update(period_p50_ms=float(np.percentile(d, 50)), period_p99_ms=float(np.percentile(d, 99)),
                       period_max_ms=float(d.max()))
        else:
            out.update(period_p50_ms=math.nan, period_p99_ms=math.nan, period_max_ms=math.nan)
        ticks = np.asarray(self._ticks, dtype=np.float64)
        out.update(_stats('periodicity', 1e9 / ticks[ticks > 0]))
        out.update(_stats('execution_time', np.asarray(self._exec, dtype=np.float64) * 1e-3))
        self._ticks = []
        self._exec = []
        self._steps = 0
        self._window_start = now
        return out


def _stats(name: str, values: np.ndarray) -> dict[str, float]:
    # controller_manager's statistics keys: <name>.average, .standard_deviation, .min, .max
    if not values.size:
        return {f'{name}.{k}': math.nan for k in ('average', 'standard_deviation', 'min', 'max')}
    return {f'{name}.average': float(values.mean()), f'{name}.standard_deviation': float(values.std()),
            f'{name}.min': float(values.min()), f'{name}.max': float(values.max())}


def percentiles_ms(values_ns: list[int] | list[float]) -> dict[str, float]:
    """Return mean, p99 and max of a list of nanosecond values, in ms (NaN when empty)."""
    if not values_ns:
        return {'mean_ms': math.nan, 'p99_ms': math.nan, 'max_ms': math.nan}
    d = np.asarray(values_ns, dtype=np.float64) * 1e-6
    return {'mean_ms': float(d.mean()), 'p99_ms': float(np.percentile(d, 99)), 'max_ms': float(d.max())}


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
    """

    def __init__(self, node: Node, period: float, build: Callable[[], tuple[int, str, Mapping[str, Any]]],
                 gate: RunGate | None = None, task: str = '') -> None:
        self._node = node
        fqn = node.get_fully_qualified_name()
        self.name = diag_names.status_name(fqn, task or 'status')
        self.hardware_id = diag_names.hardware_id(fqn)
        self._build = build
        self._gate = gate
        pub = node.create_publisher(DiagnosticArray, '/diagnostics', 10)
        self._pub = gate.publisher(pub) if gate is not None else pub
        self._clock = steady_clock()
        self._timer = node.create_timer(period, self.publish, clock=self._clock)
        self.last: DiagnosticStatus | None = None

    def set_period(self, period: float) -> None:
        """Change the publishing period."""
        self._node.destroy_timer(self._timer)
        self._timer = self._node.create_timer(period, self.publish, clock=self._clock)

    def publish(self) -> None:
        """Build and publish the status now (nothing while a :class:`RunGate` holds the node)."""
        if self._gate is not None and not self._gate.running:
            return
        if APPLIED.get('gc') == 'manual':
            realtime.collect_young()  # just after a tick, once a period: the collector's only turn
        level, message, values = self._build()
        if APPLIED:
            values = {**values, 'sched_policy': APPLIED['policy'], 'sched_priority': APPLIED['priority'],
                      'memory_locked': APPLIED['memory_locked'], 'gc': APPLIED['gc']}
        st = DiagnosticStatus(
            level=bytes([level]) if isinstance(level, int) else level,
            name=self.name,
            message=message,
            hardware_id=self.hardware_id,
            values=[KeyValue(key=k, value=_fmt(v)) for k, v in values.items()],
        )
        self.last = st
        arr = DiagnosticArray(status=[st])
        arr.header.stamp = self._node.get_clock().now().to_msg()
        self._pub.publish(arr)


# --- orchestration -----------------------------------------------------------------------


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
    and holding one would stall the loop.  ``~/stop`` ends all publishing for good and
    replies (``message``, JSON) with ``{"node", "published": {topic: count}, "counters"}``:
    the counts are final, and a recorder can be drained until it holds them.  (Waiting
    for acknowledgements here would cost up to a heartbeat period, seconds, per node.)
    ``~/status`` replies with ``{"node", "running", "published", "matched": {topic:
    matched subscriptions}}``: an orchestrator starts the node once every subscriber it
    sees in the graph is matched, so that no first message is lost.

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
        node.create_service(Trigger, '~/start', self._on_start)
        node.create_service(Trigger, '~/stop', self._on_stop)
        node.create_service(Trigger, '~/status', self._on_status)

    @property
    def running(self) -> bool:
        """Whether the node may publish now (started and not stopped)."""
        return self.started and not self.stopped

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

    def _on_status(self, request: Any, response: Any) -> Any:  # noqa: ARG002
        body = {'node': self._node.get_fully_qualified_name(), 'running': self.running, 'published': self.counts(),
                'matched': {p.topic_name: p.get_subscription_count() for p in self._pubs}}
        response.success, response.message = True, json.dumps(body)
        return response

    def _on_start(self, request: Any, response: Any) -> Any:  # noqa: ARG002
        if self.stopped:
            response.success, response.message = False, 'stopped: a node is not restarted'
            return response
        self.started = True
        response.success, response.message = True, 'started'
        return response

    def _on_stop(self, request: Any, response: Any) -> Any:  # noqa: ARG002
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


# --- real time ---------------------------------------------------------------------------

#: What this process got (set by :func:`go_realtime`; shown in every node's diagnostics).
APPLIED: dict[str, object] = {}


def realtime_settings(values: Mapping[str, Any]) -> realtime.Settings:
    """A node's ``realtime.*`` parameter values as :class:`delay_control.realtime.Settings`."""
    return realtime.Settings(policy=values['realtime.policy'], priority=int(values['realtime.priority']),
                             cpus=values['realtime.cpus'], lock_memory=bool(values['realtime.lock_memory']),
                             gc=values['realtime.gc'])


def go_realtime(settings: realtime.Settings, logger: Any) -> dict[str, object]:
    """Apply ``settings`` to this process (every thread it has now), logging once what holds.

    A refusal is one warning naming what to configure; the node runs on without it.
    """
    applied, problems = realtime.apply(settings)
    for problem in problems:
        logger.warning(problem)
    if settings.realtime or settings.lock_memory or settings.cpus or settings.gc != 'default':
        logger.info(f'real time: {realtime.describe(applied)}')
    APPLIED.clear()
    APPLIED.update(applied)
    return applied


def strongest(all_settings: list[realtime.Settings]) -> realtime.Settings:
    """One process for several nodes: the highest priority any of them asks for, and every lock."""
    rt = [s for s in all_settings if s.realtime]
    best = max(rt, key=lambda s: s.priority) if rt else (all_settings[0] if all_settings else realtime.Settings())
    return realtime.Settings(policy=best.policy, priority=best.priority,
                             cpus=next((s.cpus for s in all_settings if s.cpus), ''),
                             lock_memory=any(s.lock_memory for s in all_settings),
                             gc=best.gc)


def node_settings(nodes: list[Node]) -> realtime.Settings:
    """What the nodes of this process ask for (nodes without a schema ask for nothing)."""
    found = [realtime_settings(n.params.values) for n in nodes
             if isinstance(getattr(n, 'params', None), SchemaParams) and 'realtime.policy' in n.params.values]
    return strongest(found)


# --- executors and main ----------------------------------------------------------------


def make_executor(context: Any = None) -> Any:
    """Return an ``EventsExecutor`` where rclpy has one, else a ``SingleThreadedExecutor``."""
    try:
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415
    except ImportError:  # pragma: no cover - older rclpy
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def stop_on_signals() -> threading.Event:
    """Make SIGINT and SIGTERM set the returned event (a second one raises KeyboardInterrupt).

    The parent-death signal (:func:`delay_control.realtime.die_with_parent`) sets it too, and
    ends the process after a grace period if the orderly shutdown hangs.

    Used with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``: rclpy's own
    handler shuts the context down at once, in the middle of callbacks that then fail;
    with the event the loop finishes its callback, and main() shuts down in order.
    """
    stop = threading.Event()

    def handler(signum: int, frame: Any) -> None:  # noqa: ARG001
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    def orphaned(signum: int, frame: Any) -> None:  # noqa: ARG001
        # the orchestrator died: stop in order, but within realtime.ORPHAN_GRACE whatever hangs
        # (the kernel sends this once per exiting thread of the parent: repeats change nothing)
        if not stop.is_set():
            stop.set()
            timer = threading.Timer(realtime.ORPHAN_GRACE, os._exit, (1,))
            timer.daemon = True
            timer.start()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(realtime.PARENT_DEATH_SIGNAL, orphaned)
    return stop


def spin(executor: Any, context: Any = None, stop: threading.Event | None = None) -> None:
    """Spin in this thread until ``stop`` is set or the context shuts down.

    ``spin_once`` in a loop, not ``spin()``: the EventsExecutor's ``spin()`` does not
    return on a signal.
    """
    ctx = context or rclpy.get_default_context()
    while ctx.ok() and not (stop is not None and stop.is_set()):
        executor.spin_once(timeout_sec=0.1)


def shutdown_executor(executor: Any, nodes: list[Node]) -> None:
    """Shut the executor down explicitly, then destroy the nodes (never leave it spinning)."""
    for node in nodes:
        try:
            executor.remove_node(node)
        except Exception:  # noqa: BLE001 - already gone
            pass
    executor.shutdown()
    for node in nodes:
        node.destroy_node()


def run(node_factory: Callable[[], Node], args: list[str] | None = None) -> int:
    """The Jazzy ``main()`` pattern (ros2/demos talker) with an explicit executor.

    Returns the process exit code: 0 after a clean stop, 1 if the node refused to start.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    realtime.die_with_parent()
    node = None
    executor = None
    code = 0
    try:
        node = node_factory()
        executor = make_executor()
        executor.add_node(node)
        go_realtime(node_settings([node]), node.get_logger())
        spin(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger('delay_control').fatal(f'cannot start: {err}')
        code = 1
    finally:
        if executor is not None:
            executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return code
