"""The closed loop's nodes in one process, on one executor (``run --processes one``; ``control``: all but the plant).

``python -m delay_control.nodes.compose [--without NAME] --ros-args --params-file loop.yaml``:
a parameter file's ``node_name:`` sections reach each node, ``/**:`` all of them; remaps apply to
every node.  In code: ``add_nodes(make_executor(), loop_specs(...))``, then :func:`spin_until`
and :func:`delay_control.nodes.process.shutdown_executor`.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Iterable
from typing import Any

from delay_control import topics
from delay_control.core.errors import ConfigError
from delay_control.nodes.delay_relay import DelayRelay
from delay_control.nodes.parameters import overrides as to_params
from delay_control.nodes.plant_sim import PlantSim
from delay_control.nodes.predictor_controller import PredictorController
from delay_control.nodes.process import NodeSpec, add_nodes, make_executor, run_nodes
from delay_control.nodes.trajectory_generator import TrajectoryGenerator

__all__ = ['add_nodes', 'loop_specs', 'main', 'make_executor', 'spin_until']


def spin_until(executor: Any, predicate: Callable[[], bool], timeout: float, step: float = 0.05) -> bool:
    """Spin until ``predicate()`` is true (True) or ``timeout`` wall seconds pass (False)."""
    end = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > end:
            return False
        executor.spin_once(timeout_sec=step)
    return True


def loop_specs(overrides: dict[str, dict[str, Any]] | None = None, without: Iterable[str] = (),
               **common: Any) -> list[NodeSpec]:
    """The four nodes of the closed loop, wired: generator, controller, relay, plant.

    Args:
        overrides: ``{node_kind: {parameter: value}}`` per node (e.g. ``{'plant_sim': {...}}``).
        without: Node kinds to leave out (e.g. ``['plant_sim']`` for an external drive).
        **common: Node keyword arguments for all four (``namespace``, ``context``, ...).

    """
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
            kwargs['cli_args'] = ['--ros-args', *topics.RELAY_REMAPS, *kwargs.get('cli_args', [])]
        specs.append((cls, kwargs))
    return specs


def main(args: list[str] | None = None) -> int:
    """Run the closed loop (generator, controller, relay, plant) in one process, until SIGINT/SIGTERM.

    The relay sits between the controller's ``effort_command`` and the plant's
    ``effort_controller/commands``; parameters come from ``--ros-args --params-file`` as for
    separate processes.  ``--without NAME`` (not a ROS argument) leaves a node out.
    """
    # as rclpy.init would: sys.argv (program name first) unless given
    without, rest = _without(list(sys.argv if args is None else args))
    return run_nodes(lambda: loop_specs(without=without), rest)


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
