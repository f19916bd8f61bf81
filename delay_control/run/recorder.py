"""The recorder: every topic of a run into a rosbag2 MCAP bag, in a process of its own.

``python -m delay_control.run.recorder --spec SPEC.json [--ros-args ...]``

``SPEC.json`` (written by the orchestrator)::

    {"bag": "<out>/bag", "compression": "zstd", "config": {...},
     "topics": [{"name": "/joint_states", "type": "sensor_msgs/msg/JointState",
                 "reliable": true, "transient_local": true, "depth": 100}, ...]}

* Subscriptions are ``raw=True``: the serialized bytes go straight into
  :class:`~delay_control.bag.BagWriter`, nothing is deserialized on the hot path.
* QoS: reliable with a deep queue (:data:`DEPTH` per topic), so a recorder that falls
  behind for a few seconds loses nothing; transient local where the publishers are
  (lockstep topics), so the publishers' history reaches it too.
* Log time = this node's clock (``use_sim_time`` in lockstep runs: the sim time).
* The run's configuration (``config``) is stored in the bag.
* Crash-safe: the writer flushes at least every second, so a SIGKILL loses at most the
  last second and :func:`delay_control.bag.recover_bag` repairs the file.
* ``~/status`` (std_srvs/Trigger) replies with JSON ``{"counts": {topic: recorded},
  "matched": {topic: matched publishers}}``; SIGINT/SIGTERM close the bag and exit 0.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from delay_control.bag import BagWriter, Qos
from delay_control import realtime
from delay_control.nodes._common import APPLIED, go_realtime, make_executor, message_class, spin, stop_on_signals

#: Subscription queue per topic: 10 s at 1 kHz of slack before anything is lost.
DEPTH = 10000
NODE_NAME = 'delay_control_recorder'


def topic_spec(name: str, msgtype: str, *, transient_local: bool = False, depth: int = 10) -> dict[str, Any]:
    """One entry of the spec's ``topics``: the topic and the QoS its publishers offer."""
    return {'name': name, 'type': msgtype, 'reliable': True, 'transient_local': transient_local, 'depth': depth}


class Recorder(Node):
    """Records the spec's topics into a bag."""

    def __init__(self, spec: Mapping[str, Any], **kwargs: Any) -> None:
        super().__init__(NODE_NAME, **kwargs)
        self.bag = BagWriter(spec['bag'], compression=spec.get('compression', 'zstd'), flush_interval=1.0,
                             config=spec.get('config'))
        self._subs: dict[str, Any] = {}
        clock = self.get_clock()
        for t in spec['topics']:
            offered = Qos(depth=int(t['depth']), reliability='reliable' if t['reliable'] else 'best_effort',
                          durability='transient_local' if t['transient_local'] else 'volatile')
            cid = self.bag.add_topic(t['name'], t['type'], qos=offered)
            qos = QoSProfile(
                depth=DEPTH, history=HistoryPolicy.KEEP_LAST,
                reliability=ReliabilityPolicy.RELIABLE if t['reliable'] else ReliabilityPolicy.BEST_EFFORT,
                durability=DurabilityPolicy.TRANSIENT_LOCAL if t['transient_local'] else DurabilityPolicy.VOLATILE)
            self._subs[t['name']] = self.create_subscription(
                message_class(t['type']), t['name'], self._writer(cid, clock), qos, raw=True)
        self.create_service(Trigger, '~/status', self._on_status)

    def _writer(self, cid: int, clock: Any) -> Callable[[bytes], None]:
        write = self.bag.write

        def on_message(data: bytes) -> None:
            write(cid, clock.now().nanoseconds, data)

        return on_message

    def status(self) -> dict[str, Any]:
        """Recorded messages and matched publishers per topic."""
        counts = self.bag.counts
        return {'counts': {t: counts.get(t, 0) for t in self._subs},
                'matched': {t: s.get_publisher_count() for t, s in self._subs.items()},
                'realtime': dict(APPLIED) or None}

    def _on_status(self, request: Any, response: Any) -> Any:  # noqa: ARG002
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
    realtime.die_with_parent()  # an orchestrator's death closes the bag (SIGTERM) instead of orphaning us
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
            node.bag.close()  # first: the bag is complete even if the ROS shutdown below hangs
            print(f'recorder: bag closed: {json.dumps(node.bag.counts)}', flush=True)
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
