"""How a node's ``/diagnostics`` status is named, and how a reader maps a status back to its node.

As ``diagnostic_updater`` names it (what rqt_robot_monitor and diagnostic_aggregator expect):
``name`` is ``"<node>: <task>"`` (the fully qualified node name without the leading slash), and
``hardware_id`` is ``delay_control/<node>``, one device per node.  Bags recorded before used the
node name (``/plant_sim``): :func:`node_of` reads both, and every reader goes through it.
"""

from __future__ import annotations

#: The task each node reports (its one diagnostic task), by node kind.
TASKS = {
    'plant_sim': 'arm simulation',
    'delay_relay': 'delay channel',
    'predictor_controller': 'control loop',
    'trajectory_generator': 'reference generator',
}
#: Prefix of every node's hardware_id.
HARDWARE_PREFIX = 'delay_control'


def status_name(fully_qualified: str, task: str) -> str:
    """``diagnostic_updater``'s status name: the node without the leading slash, ``': '``, the task."""
    return f'{fully_qualified.lstrip("/")}: {task}'


def hardware_id(fully_qualified: str) -> str:
    """The device a node's status is about: ``delay_control/<node>`` (namespace included)."""
    return f'{HARDWARE_PREFIX}/{fully_qualified.lstrip("/")}'


def node_of(name: str) -> str:
    """The node (namespace-qualified, no leading slash) a status name belongs to.

    ``'plant_sim: arm simulation'`` and the old ``'/plant_sim'`` both give ``'plant_sim'``.
    """
    node, sep, _ = name.partition(': ')
    return (node if sep else name).strip().lstrip('/')
