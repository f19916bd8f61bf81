"""The loop as a user starts it by hand, measured from outside: :func:`by_hand`.

The four executables as ``ros2 run delay_control <node>`` starts them (``python -m
delay_control.nodes.<node>``, default parameters, only the relay's remaps), each in a process
group of its own; an rclpy node of this process in the same domain counts ``/joint_states``,
``/effort_command`` and ``/effort_controller/commands`` in windows of 1 s, as ``ros2 topic hz``
would, and keeps the controller's newest diagnostics; ``/proc/stat`` gives the VM's steal over the
same span.  Then every node is stopped as ``run`` stops its children (:func:`delay_control.run.procs.stop`).
For a test and ``bench/bench_by_hand.py``.

The defaults that make the by-hand loop close: every node starts unpaused (``start_paused``
false), on the wall clock (``clock_mode: wall``) at 1 kHz, the controller stepping on each joint
state as it arrives (``trigger: arrival``); ``realtime.*`` by role unless
``DELAY_CONTROL_REALTIME=off`` (``realtime=False`` here).
"""

from __future__ import annotations

import os
import statistics
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from delay_control import params, topics
from delay_control.run import procs
from delay_control.realtime import steal_ms

#: The loop's executables, in the order they are started.
NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')
#: What is counted: the plant's states, the controller's commands, the relay's delayed commands.
COUNTED = (topics.JOINT_STATES.resolved, topics.COMMAND.resolved, topics.APPLIED.resolved)
CONTROLLER = 'predictor_controller'


@dataclass
class ProbeResult:
    """What :func:`by_hand` saw.

    Attributes:
        windows: One per window: ``{"t": start s, "counts": {topic: messages}, "ratio": commands per
            joint state, "relayed_ratio": relay outputs per joint state}`` (``ratio`` NaN without states).
        ratio_min: Lowest ``ratio`` of the windows after the first (the first holds the start-up).
        ratio_median: Median ``ratio`` of those windows.
        ratio_total: Commands per joint state over all those windows together (the rate over the span).
        steal_ms: VM steal over the windows, ms (NaN if unknown).
        controller: The controller's newest diagnostics (``level``, ``message`` and its values), or ``{}``.
        exit_codes: How each node ended (its return code; negative: the signal that killed it).
        logs: Each node's log file.
        realtime: Whether the nodes ran with their real-time defaults.
        started: When the nodes were started (UTC).
        closed_s: From the start to the loop's closing (every counted topic seen), s: discovery's share.

    """

    windows: list[dict[str, Any]]
    ratio_min: float
    ratio_median: float
    ratio_total: float
    steal_ms: float
    controller: dict[str, str]
    exit_codes: dict[str, int | None]
    logs: dict[str, Path]
    realtime: bool
    started: str
    closed_s: float

    @property
    def aborted(self) -> bool:
        """Whether the controller reported an abort (ERROR level, ``abort`` in its message)."""
        return self.controller.get('level') == '2' and 'abort' in self.controller.get('message', '').lower()


def command(node: str) -> list[str]:
    """``node``'s command line as ``ros2 run`` gives it: no parameters, the relay's remaps."""
    remaps = ['--ros-args', *topics.RELAY_REMAPS] if node == 'delay_relay' else []
    return [sys.executable, '-m', f'delay_control.nodes.{node}', *remaps]


def processes(shape: str = 'node') -> dict[str, list[str]]:
    """The command lines of a by-hand loop of ``shape`` (``run --processes``'s names), by process name.

    ``node``: the four executables; ``one``: ``ros2 run delay_control loop``; ``control``: the plant
    alone and ``loop --without plant_sim`` (the composed process wires the relay itself).
    """
    loop = [sys.executable, '-m', 'delay_control.nodes.compose']
    if shape == 'node':
        return {n: command(n) for n in NODES}
    if shape == 'one':
        return {'loop': loop}
    if shape == 'control':
        return {'plant_sim': command('plant_sim'), 'control': [*loop, '--without', 'plant_sim']}
    raise ValueError(f'shape must be one, control or node, got {shape!r}')


def node_env(base: Mapping[str, str], realtime: bool) -> dict[str, str]:
    """The nodes' environment: ``base`` (its ROS domain and discovery), this checkout importable, real time or not."""
    env = dict(base)
    root = str(Path(__file__).resolve().parents[2])
    env['PYTHONPATH'] = os.pathsep.join([root, *filter(None, [env.get('PYTHONPATH')])])
    env['PYTHONUNBUFFERED'] = '1'
    if realtime:
        env.pop(params.REALTIME_ENV, None)
    else:
        env[params.REALTIME_ENV] = 'off'
    return env


class _Observer:
    """An rclpy node on a context of its own: counts what each loop topic's writer sent, keeps the controller's status.

    The counts come from the publishers' sequence numbers, not from callbacks: each counted topic
    is a best-effort, keep-last-1 reader that no executor spins, and :meth:`sample` takes its
    newest message, whose ``publication_sequence_number`` says how many its writer has sent.  So
    the observer costs a few takes per window, not a Python callback per message (3000 a second at
    1 kHz, most of a core with rclpy's executors, which the loop it measures would lose), and a
    message the observer missed is still counted.
    """

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.signals import SignalHandlerOptions

        from delay_control.diagnostic_names import node_of
        from delay_control.nodes.messages import message_class
        from delay_control.nodes.qos import profile

        self._rclpy, self._node_of = rclpy, node_of
        self.context = Context()
        rclpy.init(context=self.context, domain_id=domain_id, signal_handler_options=SignalHandlerOptions.NO)
        self.node = Node('_delay_control_probe', context=self.context, start_parameter_services=False)
        # not added to the executor: only :meth:`sample` takes from them
        self._counting = Node('_delay_control_probe_counts', context=self.context, start_parameter_services=False)
        self.counts = dict.fromkeys(COUNTED, 0)
        self._first: dict[str, int] = {}  # each topic's first sequence number seen
        self.controller: dict[str, str] = {}
        # best effort, as ``ros2 topic hz`` subscribes: the probe never makes a publisher resend
        qos = profile(topics.SUBSCRIBE, depth=1)
        types = {t.resolved: t.type for t in topics.TOPICS}
        self._subs = {name: self._counting.create_subscription(message_class(types[name]), name, lambda _: None,
                                                               qos, raw=True) for name in COUNTED}
        self.node.create_subscription(DiagnosticArray, topics.DIAGNOSTICS.name, self._on_diagnostics,
                                      profile(topics.DEFAULT))
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)

    def sample(self) -> None:
        """Update :attr:`counts`: messages each topic's writer sent since it was first seen (one writer each)."""
        for name, sub in self._subs.items():
            got = sub.handle.take_message(sub.msg_type, True)
            if got is None:
                continue
            seq = got[1]['publication_sequence_number']
            first = self._first.setdefault(name, seq - 1)
            self.counts[name] = seq - first

    def _on_diagnostics(self, msg: Any) -> None:
        for st in msg.status:
            if self._node_of(st.name) == CONTROLLER:
                level = st.level[0] if isinstance(st.level, (bytes, bytearray)) else int(st.level)
                self.controller = {'level': str(level), 'message': st.message, **{kv.key: kv.value for kv in st.values}}

    def spin_until(self, t_end: float) -> None:
        """Spin (diagnostics) until ``t_end``, then take the counts as of then."""
        while time.monotonic() < t_end:
            self.executor.spin_once(timeout_sec=min(0.01, max(0.0, t_end - time.monotonic())))
        self.sample()

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self._counting.destroy_node()
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.context)


def by_hand(seconds: float = 3.0, *, realtime: bool = False, logs: Path, env: Mapping[str, str] | None = None,
            window: float = 1.0, startup_timeout: float = 30.0, stop_timeout: float = 5.0,
            shape: str = 'node') -> ProbeResult:
    """Start the four nodes by hand, count their topics from outside in ``window``-s windows for ``seconds``, stop them.

    The windows start once ``/joint_states``, ``/effort_command`` and the relay's output are all seen
    (the loop is closed).  Started together with ROS's default discovery (a participant announces
    itself every 3 s once its first few announcements are sent), a node can find another seconds
    after the rest of the loop (a 2-core VM, 30 starts of the four executables: the relay's output
    came 0.25 s, 0.75 s and over 3 s after the states and commands in three; with the run's 0.2 s
    announcements, :func:`delay_control.ros_env.dds_profile`, at once in all 30).  No window
    counts that wait.
    ``env`` (default this process's) must name the ROS domain and discovery range, as the
    nodes and the observer share them.  ``realtime``: the nodes keep their real-time defaults (else
    ``DELAY_CONTROL_REALTIME=off``).
    ``shape``: how the nodes share processes (:func:`processes`).

    Raises:
        RuntimeError: A counted topic unseen after ``startup_timeout`` s, or a node died (its log's tail).
    """
    base = dict(os.environ if env is None else env)
    node_environ = node_env(base, realtime)
    logs.mkdir(parents=True, exist_ok=True)
    argvs = processes(shape)
    log_paths = {n: logs / f'{n}.log' for n in argvs}
    children: list[procs.Child] = []
    observer = _Observer(int(base.get('ROS_DOMAIN_ID', '0') or 0))
    started = time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())
    try:
        for n, argv in argvs.items():
            children.append(procs.start(n, argv, node_environ, log_paths[n]))
        t_start = time.monotonic()
        end = t_start + startup_timeout
        while not all(observer.counts[t] for t in COUNTED):  # the loop is closed: the relay's output too
            _check_alive(children)
            if time.monotonic() > end:
                unseen = ', '.join(t for t in COUNTED if not observer.counts[t])
                raise RuntimeError(f'no {unseen} after {startup_timeout:g} s; '
                                   f'{children[0].name} log:\n{children[0].tail()}')
            observer.spin_until(time.monotonic() + 0.05)
        closed = time.monotonic() - t_start
        windows: list[dict[str, Any]] = []
        steal0, t0 = steal_ms(), time.monotonic()
        for i in range(max(1, round(seconds / window))):
            before = dict(observer.counts)
            observer.spin_until(t0 + (i + 1) * window)
            _check_alive(children)
            counts = {t: observer.counts[t] - before[t] for t in COUNTED}
            states = counts[COUNTED[0]]
            windows.append({'t': i * window, 'counts': counts,
                            'ratio': counts[COUNTED[1]] / states if states else float('nan'),
                            'relayed_ratio': counts[COUNTED[2]] / states if states else float('nan')})
        steal = steal_ms() - steal0
        controller = dict(observer.controller)
    finally:
        procs.stop(children, (stop_timeout, stop_timeout))  # SIGINT, then SIGTERM, then SIGKILL of the group
        codes = {c.name: c.proc.returncode for c in children}
        observer.close()
    steady = windows[1:] or windows
    later = [w['ratio'] for w in steady if w['ratio'] == w['ratio']] or [float('nan')]
    states = sum(w['counts'][COUNTED[0]] for w in steady)
    total = sum(w['counts'][COUNTED[1]] for w in steady) / states if states else float('nan')
    return ProbeResult(windows, min(later), statistics.median(later), total, steal, controller, codes, log_paths,
                       realtime, started, closed)


def _check_alive(children: list[procs.Child]) -> None:
    for c in children:
        if not c.alive():
            raise RuntimeError(f'{c.name} ended ({c.death()}); its log:\n{c.tail(20)}')
