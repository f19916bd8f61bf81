"""Child processes of a run: started with their log files, watched, stopped by escalation.

Each child runs in a session of its own (``start_new_session``), so a Ctrl-C at the
terminal reaches only the orchestrator, which then shuts the children down in order, and
each is told the starter's pid (:data:`delay_control.realtime.PARENT_ENV`), so that a node
or a recorder ends with it even when the starter is killed (a bench under ``timeout``).
Stopping is SIGINT, then SIGTERM, then SIGKILL of the child's process group, each after
a timeout, always waiting for the pid: nothing is left running.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from delay_control import realtime

#: Lines of a log shown when its node fails.
TAIL_LINES = 25


@dataclass
class Child:
    """One started process.

    Attributes:
        name: What it is (a node name, ``recorder``, ``loop`` for the composed nodes).
        argv: Its command line.
        log: Where its stdout and stderr go (``None``: a pipe, ``proc.stdout``).
        proc: The process.
        how_stopped: Once stopped, the signal that ended it (``SIGINT``, ``SIGTERM``, ``SIGKILL``), or how it
            had ended before it was signalled (:meth:`death`: ``killed by SIGKILL``, ``exited with status 1``).

    """

    name: str
    argv: list[str]
    log: Path | None
    proc: subprocess.Popen[Any]
    how_stopped: str | None = None
    started: float = field(default_factory=time.monotonic)

    @property
    def pid(self) -> int:
        """Its pid."""
        return self.proc.pid

    def alive(self) -> bool:
        """Whether it still runs."""
        return self.proc.poll() is None

    def death(self) -> str:
        """How it ended, in words (for a process that has ended)."""
        code = self.proc.returncode
        if code is None:
            return 'still running'
        if code < 0:
            try:
                return f'killed by {signal.Signals(-code).name}'
            except ValueError:
                return f'killed by signal {-code}'
        return f'exited with status {code}'

    def tail(self, lines: int = TAIL_LINES) -> str:
        """The last ``lines`` lines of its log (none where it prints to a pipe)."""
        if self.log is None:
            return ''
        try:
            text = self.log.read_text(encoding='utf-8', errors='replace')
        except OSError:
            return ''
        return '\n'.join(text.splitlines()[-lines:])


def running(pid: int) -> bool:
    """Whether ``pid`` runs: it exists and is not a zombie (an ended child not yet waited for)."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as f:
            return f.read().rsplit(')', 1)[1].split()[0] != 'Z'
    except OSError:
        return False


def python_module(module: str, *args: str) -> list[str]:
    """``[python, -m, module, *args]`` with this interpreter (the checkout's package when run from it)."""
    return [sys.executable, '-m', module, *args]


def start(name: str, argv: Sequence[str], env: dict[str, str], log: Path | None, cwd: Path | None = None) -> Child:
    """Start ``argv`` with stdout and stderr to ``log``, in a new session, to end with this process.

    ``log=None``: to a text pipe (``child.proc.stdout``) instead, for a starter that reads what the
    child prints; it must keep reading, or the child blocks once the pipe is full.
    """
    env = {**env, realtime.PARENT_ENV: str(os.getpid())}  # PR_SET_PDEATHSIG in the child: no orphans
    common = {'env': env, 'stderr': subprocess.STDOUT, 'stdin': subprocess.DEVNULL, 'cwd': cwd,
              'start_new_session': True}
    if log is None:
        proc = subprocess.Popen(list(argv), stdout=subprocess.PIPE, text=True, **common)
    else:
        log.parent.mkdir(parents=True, exist_ok=True)
        with open(log, 'wb') as out:
            proc = subprocess.Popen(list(argv), stdout=out, **common)
    return Child(name, list(argv), log, proc)


def _signal(child: Child, sig: int) -> None:
    try:
        if sig == signal.SIGKILL:
            os.killpg(child.pid, sig)  # its whole group: nothing it started survives
        else:
            child.proc.send_signal(sig)
    except (ProcessLookupError, PermissionError):
        pass


def stop(children: Sequence[Child], timeouts: tuple[float, float] = (3.0, 2.0)) -> None:
    """Stop every child, in parallel: SIGINT, after ``timeouts[0]`` SIGTERM, after ``timeouts[1]`` SIGKILL.

    Returns once every pid has been waited for.
    """
    for sig, name, wait in ((signal.SIGINT, 'SIGINT', timeouts[0]), (signal.SIGTERM, 'SIGTERM', timeouts[1]),
                            (signal.SIGKILL, 'SIGKILL', None)):
        live = [c for c in children if c.alive()]
        for c in children:
            if c.how_stopped is None and not c.alive():
                c.how_stopped = c.death()
        if not live:
            return
        for c in live:
            _signal(c, sig)
        end = None if wait is None else time.monotonic() + wait
        for c in live:
            try:
                c.proc.wait(timeout=None if end is None else max(0.0, end - time.monotonic()))
                c.how_stopped = name
            except subprocess.TimeoutExpired:
                pass
    for c in children:
        if c.alive():  # pragma: no cover - SIGKILL cannot fail for our own children
            c.proc.wait()
