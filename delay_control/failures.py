"""How a process of several nodes names the one that failed (no rclpy import).

A crash in one node's callback ends its whole process, so every node of a composed process
(``run --processes one|control``) goes down with it.  The process logs one line that names the
node whose code raised (:func:`line`), and the orchestrator reads it back from the log
(:func:`node_in`), so the run still says which node failed, as it does with a process per node.
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from types import TracebackType
from typing import Any

_LINE = 'node {node} failed: {what}'
_PATTERN = re.compile(r'node (\S+) failed: ')


def culprit(tb: TracebackType | None, nodes: Iterable[Any]) -> Any | None:
    """The innermost of ``nodes`` whose method is on the traceback ``tb`` (``None``: none of them).

    A node's callbacks are its own methods, so the frame's ``self`` names it; the innermost
    one wins (a node calling into another's code is the other's failure).
    """
    ours = {id(n): n for n in nodes}
    found = None
    while tb is not None:
        owner = tb.tb_frame.f_locals.get('self')
        if id(owner) in ours:
            found = ours[id(owner)]
        tb = tb.tb_next
    return found


def line(node: str, err: BaseException) -> str:
    """The log line that names the failed node."""
    return _LINE.format(node=node, what=f'{type(err).__name__}: {err}')


def node_in(log: str) -> str | None:
    """The node a process's log names as failed (the last such line), else ``None``."""
    found = _PATTERN.findall(log)
    return found[-1] if found else None
