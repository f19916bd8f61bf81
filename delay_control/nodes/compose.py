"""Several node instances in one process, on one executor.

``EventsExecutor`` (rclpy.experimental) where it exists - about ten times faster than the
``SingleThreadedExecutor`` - else the latter.  The executor spins in the calling thread
and is shut down explicitly (an EventsExecutor left spinning in a background thread makes
``rclpy.shutdown()`` hang).

In code::

    executor = make_executor(context)
    nodes = add_nodes(executor, [(PlantSim, {'parameter_overrides': [...]}), ...])
    try:
        spin_until(executor, lambda: nodes[0].k >= 2000, timeout=30.0)
    finally:
        shutdown(executor, nodes)

From the shell, the whole loop in one process (a parameter file's ``node_name:``
sections reach each node, ``/**:`` all of them; remaps apply to every node)::

    python -m delay_control.nodes.compose --ros-args --params-file loop.yaml

``--without plant_sim`` (before ``--ros-args``; repeatable) leaves a node out, e.g. to
run the loop against an external drive.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

import rclpy
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from delay_control import realtime
from delay_control.core.errors import ConfigError
from delay_control.nodes._common import (
    go_realtime,
    make_executor,
    node_settings,
    shutdown_executor,
    spin,
    stop_on_signals,
)

__all__ = ['add_nodes', 'loop_specs', 'main', 'make_executor', 'shutdown', 'spin_until']

NodeSpec = tuple[Callable[..., Node], dict[str, Any]]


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


def spin_until(executor: Any, predicate: Callable[[], bool], timeout: float, step: float = 0.05) -> bool:
    """Spin until ``predicate()`` is true (True) or ``timeout`` wall seconds pass (False)."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=step)
    return True


def shutdown(executor: Any, nodes: list[Node]) -> None:
    """Remove and destroy the nodes and shut the executor down."""
    shutdown_executor(executor, nodes)


#: The relay's remaps that close the loop: controller -> relay -> plant.
RELAY_REMAPS = ['--ros-args', '-r', 'input:=effort_command', '-r', 'output:=effort_controller/commands']


def loop_specs(overrides: dict[str, dict[str, Any]] | None = None, without: Iterable[str] = (),
               **common: Any) -> list[NodeSpec]:
    """The four nodes of the closed loop, wired: generator, controller, relay, plant.

    Args:
        overrides: ``{node_kind: {parameter: value}}`` per node (e.g. ``{'plant_sim': {...}}``).
        without: Node kinds to leave out (e.g. ``['plant_sim']`` for an external drive).
        **common: Node keyword arguments for all four (``namespace``, ``context``, ...).

    """
    from delay_control.nodes._common import overrides as to_params  # noqa: PLC0415
    from delay_control.nodes.delay_relay import DelayRelay  # noqa: PLC0415
    from delay_control.nodes.plant_sim import PlantSim  # noqa: PLC0415
    from delay_control.nodes.predictor_controller import PredictorController  # noqa: PLC0415
    from delay_control.nodes.trajectory_generator import TrajectoryGenerator  # noqa: PLC0415

    overrides = overrides or {}
    skip = set(without)
    kinds = ((TrajectoryGenerator, 'trajectory_generator'), (PredictorController, 'predictor_controller'),
             (DelayRelay, 'delay_relay'), (PlantSim, 'plant_sim'))
    unknown = skip - {kind for _, kind in kinds}
    if unknown:
        raise ConfigError(f'--without: no node {", ".join(sorted(unknown))} (known: {", ".join(k for _, k in kinds)})')
    specs: list[NodeSpec] = []
    for cls, kind in kinds:
        if kind in skip:
            continue
        kwargs = dict(common)
        if kind in overrides:
            kwargs['parameter_overrides'] = to_params(overrides[kind])
        if kind == 'delay_relay':
            kwargs['cli_args'] = RELAY_REMAPS + list(kwargs.get('cli_args', []))
        specs.append((cls, kwargs))
    return specs


def main(args: list[str] | None = None) -> int:
    """Run the closed loop (generator, controller, relay, plant) in one process.

    The relay is wired between the controller's ``effort_command`` and the plant's
    ``effort_controller/commands``; parameters come from ``--ros-args --params-file``
    as for separate processes (lockstep: set the plant's ``clock_mode``, the relay's
    ``lockstep``, the controller's ``trigger`` and the generator's ``clock_mode``, and
    ``use_sim_time`` for the controller and generator).  Runs until SIGINT/SIGTERM.
    ``--without NAME`` (not a ROS argument) leaves a node out.
    """
    # as rclpy.init would: sys.argv (program name first) unless given
    without, rest = _without(list(sys.argv if args is None else args))
    rclpy.init(args=rest, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    realtime.die_with_parent()
    executor = make_executor()
    nodes: list[Node] = []
    code = 0
    try:
        nodes = add_nodes(executor, loop_specs(without=without))
        go_realtime(node_settings(nodes), rclpy.logging.get_logger('delay_control'))
        spin(executor, stop=stop)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except ConfigError as err:
        rclpy.logging.get_logger('delay_control').fatal(f'cannot start: {err}')
        code = 1
    finally:
        shutdown(executor, nodes)
        rclpy.try_shutdown()
    return code


def _without(argv: list[str]) -> tuple[list[str], list[str]]:
    """Split ``--without NAME`` pairs (before ``--ros-args``) from the other arguments."""
    without: list[str] = []
    rest: list[str] = []
    it = iter(argv)
    in_ros = False
    for a in it:
        if a == '--ros-args':
            in_ros = True
        if not in_ros and a == '--without':
            without.append(next(it, ''))
            continue
        rest.append(a)
    return without, rest


if __name__ == '__main__':
    raise SystemExit(main())
