"""The recorder: every topic of a run into a rosbag2 MCAP bag, in a process of its own.

``python -m delay_control.run.recorder --spec SPEC.json [--ros-args ...]``: the spec (written by
the orchestrator) names the bag, the topics with their publishers' QoS, the configuration, the
recorder's real-time settings and whether log time is the sim time of the ``/clock`` it records.
Subscriptions are raw and deep (:data:`DEPTH`), with the spec's reliability and durability
(:meth:`delay_control.topics.Topic.record_qos`: best effort for the loop's 1 kHz wall-clock streams);
a topic's channel is registered, with the QoS its publishers offer, once all are matched.
Its behaviour (crash safety, ``~/status``, log times) is in doc/run.md.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from delay_control import realtime, sources, topics
from delay_control.bag import BagWriter, Qos
from delay_control.nodes.logs import Throttled
from delay_control.nodes.qos import profile
from delay_control.nodes.messages import message_class
from delay_control.nodes.process import make_executor, spin, stop_on_signals
from delay_control.nodes.scheduling import go_realtime, granted
from delay_control.wire import WireError, decode_stamp

#: Subscription queue per topic: 10 s at 1 kHz of slack before anything is lost.
DEPTH = 10000
NODE_NAME = 'delay_control_recorder'
#: Once the bag is closed, the ROS shutdown gets this long before the process exits regardless, s.
SHUTDOWN_GRACE = 1.5
#: How often topics not yet registered are checked for their matched publishers, s (steady clock).
REGISTER_PERIOD = 0.1
#: How often the loop topics' publishers are read from the graph for the bag's record of them, s.
PUBLISHERS_PERIOD = 0.2


def topic_spec(name: str, msgtype: str, qos: topics.Qos, publishers: int = 1) -> dict[str, Any]:
    """One entry of the spec's ``topics``: the topic, the QoS to subscribe with, and how many publishers the run has."""
    return {'name': name, 'type': msgtype, 'reliable': qos.reliable, 'transient_local': qos.transient_local,
            'depth': qos.depth, 'publishers': publishers}


class Recorder(Node):
    """Records the spec's topics into a bag."""

    def __init__(self, spec: Mapping[str, Any], **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self._throttled = Throttled(self.get_logger())
        self.bag = BagWriter(spec['bag'], compression=spec.get('compression', 'zstd'), flush_interval=1.0,
                             config=spec.get('config'))
        self._subs: dict[str, Any] = {}
        self._types: dict[str, str] = {}
        self._expected: dict[str, int] = {}
        self._cids: dict[str, int] = {}
        self._pending: dict[str, list[tuple[int, bytes]]] = {}
        self._lock = threading.Lock()
        #: Log time: the sim time of the newest ``/clock`` recorded (what rosbag2's ``--use-sim-time``
        #: gives, without a second /clock subscription), else the system clock, as rclpy reads it.
        self.sim_time = bool(spec.get('sim_time'))
        self._sim_ns = 0
        now = (lambda: self._sim_ns) if self.sim_time else time.time_ns
        for t in spec['topics']:
            self._types[t['name']] = t['type']
            self._expected[t['name']] = int(t.get('publishers', 1))
            self._pending[t['name']] = []
            qos = profile(topics.Qos(t['reliable'], t['transient_local']), depth=DEPTH)
            self._subs[t['name']] = self.create_subscription(
                message_class(t['type']), t['name'], self._writer(t['name'], now), qos, raw=True)
        #: Every publisher seen on a loop topic: ``{topic: {gid: (node, first seen, log-time ns)}}``.
        self.seen_publishers: dict[str, dict[str, tuple[str, int]]] = {}
        self._config = spec.get('config')
        self._now = now
        loop = {t.resolved for t in sources.LOOP_TOPICS}
        self._loop_topics = [t['name'] for t in spec['topics'] if t['name'] in loop]
        self.create_service(Trigger, '~/status', self._on_status)
        # steady: in lockstep the node's clock stands still until the run starts
        self._timer = self.create_timer(REGISTER_PERIOD, self.register_matched,
                                        clock=Clock(clock_type=ClockType.STEADY_TIME))
        self.create_timer(PUBLISHERS_PERIOD, self.note_publishers, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def note_publishers(self) -> None:
        """Keep the identity (node, endpoint GID) of every publisher the graph shows on a loop topic."""
        for topic in self._loop_topics:
            try:
                infos = self.get_publishers_info_by_topic(topic)
            except Exception:  # noqa: BLE001 - context shut down at exit
                return
            seen = self.seen_publishers.setdefault(topic, {})
            for i in infos:
                ep = sources.endpoint(i.node_name, i.node_namespace, i.endpoint_gid)
                old = seen.get(ep.gid)
                if old is None:
                    seen[ep.gid] = (ep.node, self._now())
                elif ep.known and not sources.Endpoint(old[0], ep.gid).known:  # named late by the graph
                    seen[ep.gid] = (ep.node, old[1])

    def publishers_record(self) -> str:
        """The bag's record of them (:func:`delay_control.sources.publishers_record`)."""
        return sources.publishers_record(self.seen_publishers, self._config)

    def offered_qos(self, topic: str) -> list[Qos]:
        """One profile per publisher of ``topic`` the graph shows, as rmw reports it (as rosbag2 stores them).

        None (an empty list) once the ROS context is gone: the bag must still close.
        """
        try:
            infos = self.get_publishers_info_by_topic(topic)
        except Exception:  # noqa: BLE001 - context shut down at exit
            return []
        return [Qos.from_rclpy(info.qos_profile) for info in infos]

    def register(self, topic: str) -> None:
        """Add ``topic``'s channel with its publishers' offered QoS; write the messages that waited for it."""
        with self._lock:
            if topic in self._cids:
                return
            cid = self.bag.add_topic(topic, self._types[topic], qos=self.offered_qos(topic))
            for stamp, data in self._pending[topic]:
                self.bag.write(cid, stamp, data)
            self._pending[topic] = []
            self._cids[topic] = cid

    def register_matched(self) -> None:
        """Register every topic whose publishers (all the graph shows, and as many as the run has) are matched.

        Waiting for the run's count matters for ``/diagnostics``, which every node publishes: the graph may
        show three of four for a while, and the bag would keep three offered profiles.
        """
        for topic, sub in self._subs.items():
            if topic not in self._cids:
                matched = sub.get_publisher_count()
                if matched and matched >= max(self.count_publishers(topic), self._expected[topic]):
                    self.register(topic)
        if len(self._cids) == len(self._subs):
            self._timer.cancel()

    def register_all(self) -> None:
        """Register the topics left (at the end): with the publishers known now, possibly none."""
        for topic in self._subs:
            self.register(topic)

    def _writer(self, topic: str, now: Callable[[], int]) -> Callable[[bytes], None]:
        write, cids, lock = self.bag.write, self._cids, self._lock
        clock = self.sim_time and topic == topics.CLOCK.name

        def on_message(data: bytes) -> None:
            if clock:
                self._tick(data)
            cid = cids.get(topic)
            if cid is None:
                with lock:
                    cid = cids.get(topic)
                    if cid is None:
                        self._pending[topic].append((now(), bytes(data)))
                        return
            write(cid, now(), data)

        return on_message

    def _tick(self, data: bytes) -> None:
        """A ``/clock`` message: the sim time from now on (it never goes back, as rcl's ROS time may not)."""
        try:
            self._sim_ns = max(self._sim_ns, decode_stamp(data))
        except WireError as exc:
            self._throttled('error', 'clock', f'/clock: {exc}: log time stays at {self._sim_ns} ns')

    def status(self) -> dict[str, Any]:
        """Recorded messages and matched publishers per topic, and what real time this process got."""
        self.register_matched()
        counts = self.bag.counts
        with self._lock:
            waiting = {t: len(p) for t, p in self._pending.items()}
        return {'counts': {t: counts.get(t, 0) + waiting[t] for t in self._subs},
                'matched': {t: s.get_publisher_count() for t, s in self._subs.items()},
                'realtime': granted()}

    def _on_status(self, request: Any, response: Any) -> Any:  # noqa: ARG002 -- rclpy's service callback signature
        response.success, response.message = True, json.dumps(self.status())
        return response


def main(argv: Sequence[str] | None = None) -> int:
    """Record until SIGINT/SIGTERM; the bag is closed (complete) before the process exits."""
    args = list(sys.argv[1:] if argv is None else argv)
    cut = args.index('--ros-args') if '--ros-args' in args else len(args)
    own, ros_args = args[:cut], args[cut:]
    parser = argparse.ArgumentParser(prog='python -m delay_control.run.recorder')
    parser.add_argument('--spec', type=Path, required=True, help='JSON: bag, topics, config (see module doc)')
    opts = parser.parse_args(own)
    spec = json.loads(opts.spec.read_text(encoding='utf-8'))
    rclpy.init(args=['recorder', *ros_args], signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    realtime.die_with_parent(stop.set)  # an orchestrator's death closes the bag (SIGTERM) instead of orphaning us
    node: Recorder | None = None
    executor = make_executor()
    try:
        node = Recorder(spec)
        executor.add_node(node)
        settings = realtime.Settings(**spec.get('realtime', {}))
        reason = realtime.check(settings)
        if reason:
            raise SystemExit(f'recorder: {reason}')
        go_realtime(settings, node.get_logger())
        node.get_logger().info(f'recording {len(spec["topics"])} topics into {spec["bag"]}')
        spin(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.register_all()
            node.note_publishers()
            node.bag.custom[sources.PUBLISHERS_KEY] = node.publishers_record()
            node.bag.close()  # first: the bag is complete even if the ROS shutdown below hangs
            print(f'recorder: bag closed: {json.dumps(node.bag.counts)}', flush=True)
            # the bag is complete: a ROS shutdown that hangs (seen once under load) must not make it a failure
            watchdog = threading.Timer(SHUTDOWN_GRACE, os._exit, (0,))
            watchdog.daemon = True
            watchdog.start()
        try:
            executor.remove_node(node) if node is not None else None
        except Exception:  # noqa: BLE001 - already gone
            pass
        executor.shutdown()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
