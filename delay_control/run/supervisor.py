"""The orchestrator's own ROS node: the graph, the nodes' services, their diagnostics.

A hidden node (``_delay_control_run``) on a context of its own, spun in the calling thread only
and shut down explicitly.  It reads the ROS graph, calls the nodes' ``~/status``, ``~/start``,
``~/stop`` (std_srvs/Trigger, JSON replies: :class:`delay_control.nodes.gate.RunGate`) and the
recorder's ``~/status``, and watches ``/diagnostics`` (the newest status of every node; an ERROR
says a node aborted).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from delay_control import sources, topics
from delay_control.diagnostic_names import node_of
from delay_control.nodes.messages import message_class

NODE_NAME = '_delay_control_run'


@dataclass
class Status:
    """The newest diagnostics status of one node."""

    level: int
    message: str
    values: dict[str, str]
    received: float

    def value(self, key: str, default: str = '') -> str:
        """One value of the status."""
        return self.values.get(key, default)


class Supervisor:
    """The orchestrator's node (see module doc); :meth:`close` it."""

    def __init__(self, ros_args: Sequence[str] = ()) -> None:
        """``ros_args``: after ``--ros-args`` (an SROS2 enclave)."""
        self.context = Context()
        rclpy.init(args=['run', '--ros-args', *ros_args] if ros_args else None, context=self.context,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node(NODE_NAME, context=self.context, start_parameter_services=False)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.status: dict[str, Status] = {}
        self.aborts: list[tuple[str, str]] = []
        self._clients: dict[str, Any] = {}
        #: Per topic counted (:meth:`count`): the publication sequence numbers of its messages, in arrival order.
        self.seqs: dict[str, list[int]] = {}
        self._counting: dict[str, Any] = {}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, self._on_diagnostics, qos)

    # --- diagnostics -------------------------------------------------------------------

    def _on_diagnostics(self, msg: DiagnosticArray) -> None:
        now = time.monotonic()
        for st in msg.status:
            name = node_of(st.name)
            level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
            self.status[name] = Status(level, st.message, {kv.key: kv.value for kv in st.values}, now)
            if level == DiagnosticStatus.ERROR[0] and 'abort' in st.message.lower():
                self.aborts.append((name, st.message))

    # --- graph -------------------------------------------------------------------------

    def node_names(self) -> list[str]:
        """Names of the nodes in the graph (namespace-qualified without the leading /)."""
        out = []
        for name, ns in self.node.get_node_names_and_namespaces():
            out.append(f'{ns.rstrip("/")}/{name}'.lstrip('/'))
        return out

    def count_publishers(self, topic: str) -> int:
        """Publishers of ``topic`` in the graph."""
        return self.node.count_publishers(topic)

    def publishers(self, topic: str) -> list[sources.Endpoint]:
        """Every publisher of ``topic`` in the graph: node and endpoint GID."""
        return [sources.endpoint(i.node_name, i.node_namespace, i.endpoint_gid)
                for i in self.node.get_publishers_info_by_topic(topic)]

    def count(self, topic: str, msgtype: str) -> None:
        """From now on, keep the publication sequence number of every message on ``topic`` (best effort: any writer).

        This executor (SingleThreadedExecutor) passes rclpy's MessageInfo, which the nodes' EventsExecutor
        cannot: the numbers of two writers interleave (:func:`delay_control.sources.writer_chains` splits them).
        """
        if topic in self.seqs:
            return
        seqs: list[int] = []
        self.seqs[topic] = seqs
        self._counting[topic] = self.node.create_subscription(message_class(msgtype), topic,
                                      lambda _data, info: seqs.append(info['publication_sequence_number']),
                                      QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT), raw=True)

    def stop_counting(self) -> None:
        """End every :meth:`count` subscription (the counts stay): 1 kHz in this executor slows its service calls."""
        for sub in self._counting.values():
            self.node.destroy_subscription(sub)
        self._counting.clear()

    def count_subscribers(self, topic: str) -> int:
        """Subscribers of ``topic`` in the graph."""
        return self.node.count_subscribers(topic)

    # --- services ----------------------------------------------------------------------

    def _client(self, service: str) -> Any:
        if service not in self._clients:
            self._clients[service] = self.node.create_client(Trigger, service)
        return self._clients[service]

    def set_string(self, node: str, name: str, value: str, timeout: float) -> str | None:
        """Set ``node``'s string parameter ``name``; ``None`` when done, else why not."""
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue  # noqa: PLC0415 -- only when it runs
        from rcl_interfaces.srv import SetParameters  # noqa: PLC0415 -- only when it runs

        key = f'/{node}/set_parameters'
        if key not in self._clients:
            self._clients[key] = self.node.create_client(SetParameters, key)
        client = self._clients[key]
        end = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > end:
                return f'{key} is not available'
            self.spin(0.01)
        req = SetParameters.Request(parameters=[Parameter(name=name, value=ParameterValue(
            type=ParameterType.PARAMETER_STRING, string_value=value))])
        future = client.call_async(req)
        while not future.done():
            if time.monotonic() > end:
                client.remove_pending_request(future)
                return f'{key} did not answer in {timeout:g} s'
            self.spin(0.01)
        result = future.result().results[0]
        return None if result.successful else (result.reason or 'refused')

    def ready(self, service: str) -> bool:
        """Whether ``service`` has a server."""
        return bool(self._client(service).service_is_ready())

    def call(self, service: str, timeout: float, alive: Callable[[], bool] | None = None) -> dict[str, Any] | None:
        """Call a Trigger service; return its JSON reply (``{}`` if not JSON), ``None`` on timeout.

        ``alive()`` false (the server's process died) ends the wait early.
        """
        client = self._client(service)
        end = time.monotonic() + timeout
        while not client.service_is_ready():
            if time.monotonic() > end or (alive is not None and not alive()):
                return None
            self.spin(0.01)
        future = client.call_async(Trigger.Request())
        while not future.done():
            if time.monotonic() > end or (alive is not None and not alive()):
                client.remove_pending_request(future)
                return None
            self.spin(0.01)
        res = future.result()
        if res is None:
            return None
        try:
            body = json.loads(res.message)
        except ValueError:
            body = {'message': res.message}
        if not isinstance(body, dict):
            body = {'message': res.message}
        body.setdefault('success', bool(res.success))
        return body

    # --- spinning ------------------------------------------------------------------------

    def spin(self, seconds: float) -> None:
        """Process callbacks for about ``seconds``."""
        end = time.monotonic() + seconds
        while True:
            left = end - time.monotonic()
            if left <= 0:
                return
            self.executor.spin_once(timeout_sec=left)

    def close(self) -> None:
        """Shut the executor down explicitly, destroy the node, shut the context down."""
        try:
            self.executor.remove_node(self.node)
        except Exception:  # noqa: BLE001 - already gone
            pass
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)
