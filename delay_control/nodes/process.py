"""One ROS process of nodes: init, signals, real time, one executor spun in this thread, orderly shutdown.

:func:`run_nodes` is the one ``main()`` path, for a node alone (:func:`run`) and for the
composed loop (:mod:`delay_control.nodes.compose`).
"""

from __future__ import annotations

import signal
import threading
import traceback
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

from delay_control import failures, realtime
from delay_control.core.errors import ConfigError
from delay_control.nodes.scheduling import go_realtime, node_settings

#: A node to make: ``factory(**kwargs)``.
NodeSpec = tuple[Callable[..., Node], dict[str, Any]]


def make_executor(context: Any = None) -> Any:
    """Return an ``EventsExecutor`` where rclpy has one, else a ``SingleThreadedExecutor``."""
    try:
        from rclpy.experimental import EventsExecutor  # noqa: PLC0415 -- experimental, absent from older rclpy
    except ImportError:  # pragma: no cover - older rclpy
        return SingleThreadedExecutor(context=context)
    return EventsExecutor(context=context)


def stop_on_signals() -> threading.Event:
    """Make SIGINT and SIGTERM set the returned event (a second one raises KeyboardInterrupt).

    The parent-death signal sets it too (:func:`delay_control.realtime.orphaned`: the process
    ends after a grace period if the orderly shutdown hangs); pass ``stop.set`` to
    :func:`delay_control.realtime.die_with_parent`, whose watchdog does the same without the main thread.

    Used with ``rclpy.init(signal_handler_options=SignalHandlerOptions.NO)``: rclpy's own
    handler shuts the context down at once, in the middle of callbacks that then fail;
    with the event the loop finishes its callback, and main() shuts down in order.
    """
    stop = threading.Event()

    def handler(signum: int, frame: Any) -> None:  # noqa: ARG001 -- the signature signal.signal calls
        if stop.is_set():
            raise KeyboardInterrupt
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    signal.signal(realtime.PARENT_DEATH_SIGNAL, realtime.on_parent_death_signal(stop.set))
    return stop


def make_threads(executor: Any) -> None:
    """Have the executor make its own threads now, so that the real-time settings cover them.

    rclpy's ``EventsExecutor`` makes a timer thread per clock at its first spin, from the calling
    thread: made after :func:`~delay_control.nodes.scheduling.go_realtime`, at the default scheduler
    they would stay SCHED_OTHER and preempt the loop's thread about 2000 times a second
    (``realtime.Settings.batch``).  A zero-timeout ``spin_once`` runs at most one ready callback.
    """
    executor.spin_once(timeout_sec=0)


def spin(executor: Any, context: Any = None, stop: threading.Event | None = None) -> None:
    """Spin in this thread until ``stop`` is set or the context shuts down.

    In slices of 0.1 s, not ``spin()``: the EventsExecutor's ``spin()`` does not return on a
    signal.  A slice (``spin_until_future_complete`` on a future that never completes) runs its
    events in rclpy's C++ loop; ``spin_once`` in a Python loop cost each event its own call
    (the main job as root, four interleaved pairs: the loop's CPU per tick 11 % lower, missed
    deadlines 20-25 % fewer; README, *Process shapes*).
    """
    ctx = context or rclpy.get_default_context()
    never = Future()
    while ctx.ok() and not (stop is not None and stop.is_set()):
        executor.spin_until_future_complete(never, timeout_sec=0.1)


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



def add_nodes(executor: Any, specs: Iterable[NodeSpec]) -> list[Node]:
    """Create each ``factory(**kwargs)`` and add it to ``executor``; return the nodes.

    If one fails to start, the ones already made are removed and destroyed (the executor
    is left as it was) and the error is raised.
    """
    nodes: list[Node] = []
    try:
        for factory, kwargs in specs:
            node = factory(**kwargs)
            nodes.append(node)
            executor.add_node(node)
    except BaseException:
        for node in nodes:
            executor.remove_node(node)
            node.destroy_node()
        raise
    return nodes


def run_nodes(specs: Callable[[], Iterable[NodeSpec]], args: list[str] | None = None) -> int:
    """The Jazzy ``main()`` pattern (ros2/demos talker) with an explicit executor, for one node or several.

    ``specs()`` is called once rclpy is up.  Runs until SIGINT/SIGTERM (or the parent's death).
    Returns the process exit code: 0 after a clean stop, 1 if a node refused to start or one of
    its callbacks raised (logged with the node's name: :mod:`delay_control.failures`).
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    realtime.die_with_parent(stop.set)
    executor = make_executor()
    nodes: list[Node] = []
    code = 0
    try:
        nodes = add_nodes(executor, specs())
        logger = nodes[0].get_logger() if len(nodes) == 1 else rclpy.logging.get_logger('delay_control')
        make_threads(executor)
        go_realtime(node_settings(nodes), logger)
        spin(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger('delay_control').fatal(f'cannot start: {err}')
        code = 1
    except Exception as err:  # noqa: BLE001 -- a node's callback raised: the process ends, naming the node
        node = failures.culprit(err.__traceback__, nodes) or (nodes[0] if len(nodes) == 1 else None)
        what = failures.line(node.get_name(), err) if node is not None else f'{type(err).__name__}: {err}'
        rclpy.logging.get_logger('delay_control').fatal(f'{what}\n{traceback.format_exc()}')
        code = 1
    finally:
        shutdown_executor(executor, nodes)
        rclpy.try_shutdown()
    return code


def run(node: Callable[..., Node], args: list[str] | None = None) -> int:
    """``main()`` of a node alone (``--ros-args`` as usual)."""
    return run_nodes(lambda: [(node, {})], args)
