"""Errors of ``delay-control run``; each names the node or setting it is about."""

from __future__ import annotations

from delay_control.core.errors import ConfigError, DelayControlError

__all__ = ['ConfigError', 'NodeFailed', 'RunError', 'RunInterrupted', 'RunSetupError']


class RunSetupError(DelayControlError):
    """The run cannot be set up (output directory taken, bad environment); nothing was started."""


class RunError(DelayControlError):
    """A started run failed; the bag keeps everything recorded up to then.

    Attributes:
        node: The node (or process) it is about, if one.
        reason: What happened.
        log_tail: The last lines of that node's log.

    """

    def __init__(self, node: str | None, reason: str, log_tail: str = '') -> None:
        self.node = node
        self.reason = reason
        self.log_tail = log_tail
        text = f'{node}: {reason}' if node else reason
        if log_tail:
            text += f'\n--- last lines of its log ---\n{log_tail.rstrip()}'
        super().__init__(text)


class NodeFailed(RunError):
    """A node died, did not come up in time, or aborted the run (torque limit)."""


class RunInterrupted(RunError):
    """The user stopped the run (SIGINT / Ctrl-C); it was shut down cleanly."""

    def __init__(self) -> None:
        super().__init__(None, 'interrupted (SIGINT)')
