"""Helpers and fixtures of the orchestrator tests: ``python -m delay_control.cli run`` as a child, cleaned up.

Not a conftest.py: the node tests import their conftest by the name ``conftest``, and a
second one here would shadow it when both directories are collected.  Test modules
import the fixtures from here.

The session conftest has put this test run on a ROS domain of its own (localhost
discovery); the orchestrator takes that domain (``ROS_DOMAIN_ID`` is set), so its nodes
stay private.  Every orchestrator a test starts, and every process it started (listed in
``<out>/pids.json``), is stopped when the test ends.
"""

from __future__ import annotations

import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import yaml

from delay_control import configs
from delay_control.ros_env import ros_environ

ROOT = Path(__file__).resolve().parents[2]


def _ours(pid: int) -> bool:
    try:
        return b'delay_control' in Path(f'/proc/{pid}/cmdline').read_bytes()
    except OSError:
        return False


def kill_runs(under: Path) -> None:
    """SIGKILL every process listed in a ``pids.json`` under ``under`` that is still ours."""
    for path in under.rglob('pids.json'):
        try:
            pids = json.loads(path.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            continue
        for pid in pids.values():
            if _ours(pid):
                try:
                    os.killpg(pid, signal.SIGKILL)
                except OSError:
                    pass


class Orchestration:
    """One ``python -m delay_control.cli run ...`` child of a test."""

    def __init__(self, out: Path, args: list[str], prefix: list[str] | None = None,
                 env: dict[str, str] | None = None) -> None:
        self.out = out
        self.log_path = out.parent / f'{out.name}.orchestrator.log'
        env = dict(os.environ if env is None else env)
        env['PYTHONUNBUFFERED'] = '1'
        cmd = [*(prefix or []), sys.executable, '-m', 'delay_control.cli', 'run', *args, '--out', str(out)]
        with open(self.log_path, 'wb') as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)

    def text(self) -> str:
        """What the orchestrator printed so far."""
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def wait_for(self, needle: str, timeout: float = 90.0) -> None:
        """Wait until the orchestrator printed ``needle``."""
        end = time.monotonic() + timeout
        while needle not in self.text():
            if self.proc.poll() is not None:
                raise AssertionError(f'orchestrator ended (status {self.proc.returncode}) before {needle!r}:\n'
                                     + self.text())
            if time.monotonic() > end:
                raise AssertionError(f'no {needle!r} after {timeout} s:\n' + self.text())
            time.sleep(0.05)

    def pids(self) -> dict[str, int]:
        """The run's processes by name."""
        return json.loads((self.out / 'pids.json').read_text(encoding='utf-8'))

    def wait(self, timeout: float = 120.0) -> int:
        """Wait for the orchestrator to end; its exit status."""
        return self.proc.wait(timeout=timeout)

    def finish(self, timeout: float = 120.0) -> tuple[int, str]:
        """Wait for the orchestrator to end, then stop whatever is left; its exit status and output."""
        try:
            code = self.wait(timeout=timeout)
            text = self.text()
        finally:
            self.close()
        return code, text

    def summary(self) -> dict:
        """Its summary.json."""
        return json.loads((self.out / 'summary.json').read_text(encoding='utf-8'))

    def close(self) -> None:
        """Stop the orchestrator (SIGINT, SIGTERM, SIGKILL), then anything of the run still alive."""
        for sig in (signal.SIGINT, signal.SIGTERM, signal.SIGKILL):
            if self.proc.poll() is not None:
                break
            self.proc.send_signal(sig)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                continue
        kill_runs(self.out)


@pytest.fixture
def orchestrate(tmp_path: Path) -> Iterator[Callable[..., Orchestration]]:
    """Start orchestrators: ``orchestrate(name, *args[, prefix=, env=])``; all are stopped at the end.

    ``prefix`` goes before the command (e.g. ``ip netns exec NS``); ``env`` replaces the environment.
    """
    started: list[Orchestration] = []

    def start(name: str, *args: str, prefix: list[str] | None = None,
              env: dict[str, str] | None = None) -> Orchestration:
        o = Orchestration(tmp_path / name, list(args), prefix, env)
        started.append(o)
        return o

    try:
        yield start
    finally:
        for o in started:
            o.close()


def write_config(path: Path, **node_values: dict) -> Path:
    """The default configuration with ``{node: {param: value}}`` changes, as a parameter file."""
    cfg = configs.load(configs.default_config())
    for node, values in node_values.items():
        cfg = configs.override(cfg, node, **values)
    configs.write(path, cfg, 'test configuration')
    yaml.safe_load(path.read_text())  # it is a YAML file
    return path


@pytest.fixture
def clamp_config(tmp_path: Path) -> Path:
    """The default configuration with torque_policy clamp: a busy machine's timing cannot abort the run."""
    return write_config(tmp_path / 'clamp.yaml', predictor_controller={'torque_policy': 'clamp'})


def interrupt(proc: subprocess.Popen, timeout: float = 10.0) -> None:
    """End a child as Ctrl-C would (SIGINT), SIGKILL if it is not gone within ``timeout`` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Drive:
    """The ros2_control test drive (delay_control.testing.drive) as a child of a test; :meth:`stop` ends it by pid."""

    def __init__(self, tmp: Path, *args: str, prefix: list[str] | None = None, env: dict[str, str] | None = None,
                 name: str = 'drive') -> None:
        self.report_path = tmp / f'{name}.json'
        self.log_path = tmp / f'{name}.log'
        env = dict(ros_environ(int(os.environ['ROS_DOMAIN_ID'])) if env is None else env)
        cmd = [*(prefix or []), sys.executable, '-m', 'delay_control.testing.drive', '--report', str(self.report_path),
               *args]
        with open(self.log_path, 'wb') as log:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
                                         stdin=subprocess.DEVNULL, start_new_session=True)

    def text(self) -> str:
        """What the drive printed so far."""
        return self.log_path.read_text(encoding='utf-8', errors='replace')

    def wait_up(self, timeout: float = 60.0) -> None:
        """Wait until the drive says it is up."""
        end = time.monotonic() + timeout
        while 'drive up' not in self.text():
            assert self.proc.poll() is None, f'drive ended ({self.proc.returncode}):\n{self.text()}'
            assert time.monotonic() < end, f'drive not up after {timeout} s:\n{self.text()}'
            time.sleep(0.05)

    def stop(self) -> dict:
        """SIGINT (SIGKILL after 10 s) by pid; the drive's report (empty if it wrote none)."""
        interrupt(self.proc)
        try:
            return json.loads(self.report_path.read_text(encoding='utf-8'))
        except (OSError, ValueError):
            return {}


#: argv prefix that runs a command as the account ``{user}``: setpriv keeps only CAP_DAC_READ_SEARCH (the
#: interpreter may live under /root, which the account could not read otherwise), so it has no real-time rights.
AS_USER = ['setpriv', '--reuid={user}', '--regid={user}', '--clear-groups', '--inh-caps=+dac_read_search',
           '--ambient-caps=+dac_read_search']


@pytest.fixture
def normal_user() -> Iterator[str]:
    """A second Unix account (no home, no login, no real-time rights), removed after the test; skips without root."""
    if os.geteuid() != 0:
        pytest.skip('making a user account needs root')
    if not (shutil.which('useradd') and shutil.which('setpriv')):
        pytest.skip('useradd and setpriv (util-linux) are needed')
    name = f'dcrt{os.getpid() % 100000}'
    subprocess.run(['useradd', '--no-create-home', '--shell', '/usr/sbin/nologin', name], check=True,
                   capture_output=True)
    try:
        yield name
    finally:
        subprocess.run(['userdel', name], check=False, capture_output=True)


def user_dir(prefix: str) -> Path:
    """A directory any account may write (a second user's home, logs and run output), removed by the caller."""
    path = Path(tempfile.mkdtemp(prefix=prefix))
    path.chmod(0o777)
    return path


def worst_period_p99_ms(summary: dict) -> float:
    """The run's worst node period p99, ms (0 if none): how late its own loop ran, for bounds that grow with it."""
    vals = [d['period_p99_ms'] for n, d in summary['timing'].items()
            if n != 'stamps_ms' and math.isfinite(d.get('period_p99_ms', math.nan))]
    return max(vals, default=0.0)
