"""The paper's injected input delay: a timestamped buffer between ``input`` and ``output``.

Messages are relayed serialized, so any ``message_type`` works.  Wall clock: a release
(:mod:`delay_control.nodes.release`, a thread that needs no GIL) publishes each message at its
arrival plus its drawn delay, never reordered; lockstep: a pure sample shift, one output per input.
Delay models, parameters and faults: doc/delay_relay.md.
"""

from __future__ import annotations

import math
from collections import deque
from typing import Any

import numpy as np
from rclpy.serialization import deserialize_message, serialize_message

from delay_control import params as schema
from delay_control import sources, topics
from delay_control.core.delay_line import DelaySchedule
from delay_control.nodes.base import LoopNode
from delay_control.nodes.diagnostics import OK, WARN
from delay_control.nodes.messages import message_class
from delay_control.nodes.pacing import Percentiles, window
from delay_control.nodes.process import run
from delay_control.nodes import release
from delay_control.nodes.qos import profile

_MARGIN = 100
_MODEL = {'delay', 'delay_model', 'jitter', 'delay_trace', 'delay_schedule'}


def placeholder(msg_type: type) -> bytes:
    """The zero-initialised ``msg_type``, serialized without trailing alignment padding.

    Fast CDR aligns an empty float64 sequence even at the end of a message (an empty
    Float64MultiArray is 20 bytes, 4 of them padding); readers that follow the CDR rule
    (rosbags) refuse such a recording.  The shortest prefix that still deserializes to
    the same message is read alike by rclpy, rosbags and mcap_ros2.
    """
    full = serialize_message(msg_type())
    empty = msg_type()
    best = full
    for cut in range(1, 8):
        if len(full) - cut < 4:
            break
        try:
            if deserialize_message(full[:-cut], msg_type) != empty:
                break
        except Exception:  # noqa: BLE001 - too short: the previous one was the shortest
            break
        best = full[:-cut]
    return best


class DelayRelay(LoopNode):
    """Relays ``input`` to ``output`` after the injected delay."""

    kind = 'delay_relay'

    def __init__(self, node_name: str = 'delay_relay', **kwargs: Any) -> None:
        super().__init__(node_name, schema.delay_schedule, **kwargs)
        self._schedule: DelaySchedule | None = None  # steps/drift models: built from the parameters
        self._t_first: int | None = None  # wall: the first input's arrival, ns (the schedule's t = 0)
        v = self.params.values
        self.msg_type = message_class(v['message_type'])
        self.lockstep = bool(v['lockstep'])
        self._rng = np.random.default_rng(v['seed'])
        self.counters = {'received': 0, 'relayed': 0, 'dropped': 0, 'overflow': 0, 'superseded': 0, 'failed': 0}
        self._index = 0  # inputs seen
        self._last_release = -(2**62)  # wall: ns; lockstep: input index
        self._errors = window()  # hold time minus delay_i, ns
        self._held = window()  # hold time (arrival to publication), ns
        self._new_overflow = 0
        self._queue: deque[tuple[int, int, int, bytes]] = deque()  # lockstep: (due, input index, 0, data)
        self.capacity = self._capacity()
        self._release: release.Release | None = None
        self.hold(self._counts, on_stop=self._halt)
        # the relay's own topics take the QoS of the loop's (topics.COMMAND in, topics.APPLIED out)
        self._pub = self.publisher(self.msg_type, topics.RELAY_OUTPUT, topics.APPLIED.qos(self.lockstep))
        self._sub = self.sources.subscription(sources.watched(self.kind)[0], self.msg_type, topics.RELAY_INPUT,
                                              self._on_input, profile(topics.COMMAND.sub_qos(self.lockstep)), raw=True)
        if self.lockstep:
            self._last_out = placeholder(self.msg_type)
        else:
            self._release = release.make(self._pub, self._now)
        self.start_diagnostics()

    # --- model ---------------------------------------------------------------------------

    def _max_delay(self) -> float:
        v = self.params.values
        model = v['delay_model']
        if model == 'trace':
            return max(v['delay_trace'])
        if model == 'uniform':
            return v['delay'] + v['jitter']
        if model == 'gaussian':
            return v['delay'] + 5.0 * v['jitter']
        if model in ('steps', 'drift'):
            return schema.delay_schedule(v).max_delay
        return v['delay']

    def _capacity(self) -> int:
        return int(math.ceil(self._max_delay() * self.params['max_rate_hz'] * 1.5)) + _MARGIN

    def _draw(self, i: int) -> tuple[bool, float]:
        """Return ``(dropped, delay_i)`` for input ``i``: one drop draw, then one delay draw."""
        v = self.params.values
        if self._t_first is None and not self.lockstep:
            self._t_first = self._now()  # the first input: the schedule's t = 0, whatever the model then
        dropped = bool(self._rng.random() < v['drop_probability'])
        model = v['delay_model']
        if model == 'uniform':
            d = v['delay'] + self._rng.uniform(-v['jitter'], v['jitter'])
        elif model == 'gaussian':
            d = v['delay'] + self._rng.normal(0.0, v['jitter'])
        elif model == 'trace':
            trace = v['delay_trace']
            d = trace[i % len(trace)]
        elif model in ('steps', 'drift'):
            if self._schedule is None:
                self._schedule = schema.delay_schedule(v)
            # the time since the first input
            t = i / self.rate_hz if self.lockstep else (self._now() - self._t_first) * 1e-9
            d = self._schedule.at(t)
        else:
            d = v['delay']
        return dropped, max(0.0, float(d))

    def _on_params(self, changed: set[str]) -> None:
        if changed & _MODEL:
            self._schedule = None  # built again at the next input
            self.capacity = self._capacity()
        if 'seed' in changed:
            self._rng = np.random.default_rng(self.params['seed'])

    # --- input ---------------------------------------------------------------------------

    def _on_input(self, data: bytes) -> None:
        if self.gate.stopped:
            return
        i = self._index
        self._index += 1
        self.counters['received'] += 1
        self.stats.tick()
        dropped, delay_i = self._draw(i)
        if self.lockstep:
            self._lockstep_input(i, dropped, delay_i, data)
            self.stats.done()
            return
        if dropped:
            self.counters['dropped'] += 1
            self.stats.done()
            return
        now = self._now()
        delay_ns = round(delay_i * 1e9)
        due = max(now + delay_ns, self._last_release)  # releases never reorder
        if self._release.put(due, now, delay_ns, data, self.capacity):
            self._last_release = due
        else:  # full (the release is halted only once the gate has stopped, and then no input gets here)
            self._overflow()
        self.stats.done()

    def _overflow(self) -> None:
        self.counters['overflow'] += 1
        self._new_overflow += 1
        self.throttled('warning', 'overflow', f'buffer full ({self.capacity} messages): newest message refused '
                       '(input faster than max_rate_hz?)')

    @property
    def buffered(self) -> int:
        """Messages held now."""
        return len(self._queue) if self._release is None else self._release.buffered

    def _collect(self) -> None:
        """Take the releases since the last call into the counters and the window's figures."""
        if self._release is None:
            return
        out = self._release.collect()
        self.counters['relayed'] += len(out.held)
        self.stats.steps(len(out.held))
        self._held.extend(out.held)
        self._errors.extend(out.errors)
        if out.failed:
            self.counters['failed'] += out.failed
            self.throttled('error', 'failed', f'{out.failed} releases refused by rcl')

    def _counts(self) -> dict[str, int]:
        self._collect()
        return dict(self.counters)

    def _halt(self) -> None:
        """The run stopped: release nothing more (what is held stays held), and count what was."""
        if self._release is not None:
            self._release.halt()
        self._collect()

    # --- lockstep --------------------------------------------------------------------------

    def _lockstep_input(self, i: int, dropped: bool, delay_i: float, data: bytes) -> None:
        q = self._queue
        self.sample_ns = round(i * 1e9 / self.rate_hz)  # input i is the command of sample i
        if dropped:
            self.counters['dropped'] += 1
        elif len(q) >= self.capacity:
            self._overflow()
        else:
            due = max(i + round(delay_i * self.rate_hz), self._last_release)
            self._last_release = due
            q.append((due, i, 0, data))
        released = None
        while q and q[0][0] <= i:
            if released is not None:
                self.counters['superseded'] += 1
            released = q.popleft()
        if released is not None:
            self._last_out = released[3]
            self.counters['relayed'] += 1
            self._errors.append(0)
            self._held.append(round((i - released[1]) * 1e9 / self.rate_hz))
        self.stats.steps()
        self._pub.publish(self._last_out)

    # --- diagnostics -------------------------------------------------------------------------

    def _status(self) -> tuple[int, str, dict[str, Any]]:
        values: dict[str, Any] = {'mode': 'lockstep' if self.lockstep else 'wall', 'delay_s': self.params['delay'],
                                  'delay_model': self.params['delay_model'],
                                  'release': 'lockstep' if self._release is None else self._release.kind}
        self._collect()
        values['loop'] = self.stats.take()
        errs, self._errors = self._errors, window()
        held, self._held = self._held, window()
        values['delay_error'] = Percentiles('delay_error', errs)
        values['applied_delay'] = Percentiles('applied_delay', held)
        values.update(self.counters)
        values['buffered'] = self.buffered
        values['capacity'] = self.capacity
        values['missed_deadlines'] = int(np.count_nonzero(np.asarray(errs) > 1e9 / self.rate_hz))
        level, message = OK, 'relaying'
        if self._new_overflow:
            level, message = WARN, f'{self._new_overflow} messages refused: buffer full'
            self._new_overflow = 0
        return level, message, values

    def destroy_node(self) -> None:
        """End the release (its thread publishes on this node's publisher), then destroy the node."""
        if getattr(self, '_release', None) is not None:
            self._release.close()
            self._release = None
        super().destroy_node()


def main(args: list[str] | None = None) -> int:
    """Run the node (``--ros-args`` as usual)."""
    return run(DelayRelay, args)


if __name__ == '__main__':
    raise SystemExit(main())
