"""Child processes of the analysis tests: started with this session's ROS environment, stopped by pid."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

from delay_control.ros_env import ros_environ

ROOT = Path(__file__).resolve().parents[2]


@dataclass
class CliResult:
    """Exit code and output of one CLI call."""

    code: int
    out: str
    err: str


#: The ``cli`` fixture: ``cli(*argv)`` runs a subcommand in this process.
Cli = Callable[..., CliResult]
#: The ``processes`` fixture: children stopped at the end of the test.
Procs = list[subprocess.Popen[bytes]]


def start_cli(argv: Sequence[str], log: Path, err: Path | None = None) -> subprocess.Popen[bytes]:
    """Start ``python -m delay_control.cli argv`` with this session's ROS environment (stderr: ``err`` or ``log``)."""
    with open(log, 'wb') as out, open(err or os.devnull, 'wb') as errors:
        return subprocess.Popen([sys.executable, '-m', 'delay_control.cli', *argv], cwd=ROOT,
                                env=ros_environ(int(os.environ['ROS_DOMAIN_ID'])), stdout=out,
                                stderr=errors if err else subprocess.STDOUT, stdin=subprocess.DEVNULL)


def stop(proc: subprocess.Popen[bytes], grace: float = 5.0) -> None:
    """Stop ``proc`` by its pid: SIGINT, then SIGTERM, then SIGKILL, waiting for it each time."""
    for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
        if proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout=grace)
            return
        except subprocess.TimeoutExpired:
            continue
    proc.wait()
