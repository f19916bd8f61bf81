"""Fixtures for the node tests: an rclpy context and one executor per test, child processes.

The session conftest (test/conftest.py) has already put this run on a ROS domain of its
own with localhost-only discovery; every child process gets the same through
``ros_environ``.  Each test's nodes live in a namespace of their own, and everything a
test starts is destroyed or killed when it ends.
"""

from __future__ import annotations

import itertools
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
import rclpy
from rclpy.context import Context
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from delay_control.nodes.parameters import overrides
from delay_control.nodes.process import make_executor
from delay_control.ros_env import ros_environ
from delay_control.sources import watched

ROOT = Path(__file__).resolve().parents[2]
_counter = itertools.count()


class Ros:
    """One test's ROS world: a context, an executor, the nodes made, a probe node."""

    def __init__(self) -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = make_executor(self.context)
        self.namespace = f'/t{os.getpid()}_{next(_counter)}'
        self.nodes: list[Node] = []
        self.probe = self.add(Node('probe', namespace=self.namespace, context=self.context))

    def add(self, node: Node) -> Node:
        """Put ``node`` on the executor (and destroy it at the end)."""
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, cls: Callable[..., Node], params: dict[str, Any] | None = None, *, any_source: bool = True,
             **kwargs: Any) -> Any:
        """Make a node of ``cls`` in this test's namespace with parameter ``params``.

        ``any_source``: the probe feeds it, so every watched subscription takes any publisher (its
        ``*_source`` parameters empty, unless ``params`` sets them); test_sources.py tests the watch.
        """
        kwargs.setdefault('namespace', self.namespace)
        values = dict(params or {})
        if any_source:
            for w in watched(getattr(cls, 'kind', '')):
                values.setdefault(w.param, '')
        return self.add(cls(context=self.context, parameter_overrides=overrides(values), **kwargs))

    def spin_until(self, predicate: Callable[[], bool], timeout: float = 10.0) -> bool:
        """Spin until ``predicate()``; False if ``timeout`` wall seconds pass first."""
        end = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() > end:
                return False
            self.executor.spin_once(timeout_sec=0.01)
        return True

    def spin_for(self, seconds: float) -> None:
        """Spin for ``seconds`` of wall time."""
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        """Shut the executor down explicitly, destroy every node, shut the context down."""
        for node in self.nodes:
            self.executor.remove_node(node)
        self.executor.shutdown()
        for node in reversed(self.nodes):
            node.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros() -> Iterator[Ros]:
    """A fresh ROS world for one test."""
    world = Ros()
    try:
        yield world
    finally:
        world.close()


class Processes:
    """Child processes of one test; each is stopped (SIGINT, SIGTERM, SIGKILL) at the end."""

    def __init__(self, tmp: Path) -> None:
        self.tmp = tmp
        self.procs: list[tuple[subprocess.Popen[bytes], Path]] = []

    def start(self, argv: list[str], *, module: bool = True) -> subprocess.Popen[bytes]:
        """Start ``python -m argv[0] argv[1:]`` (``module=False``: ``argv`` as is) from the checkout."""
        cmd = [sys.executable, '-m', *argv] if module else argv
        log = self.tmp / f'proc{len(self.procs)}.log'
        with open(log, 'wb') as out:
            proc = subprocess.Popen(cmd, cwd=ROOT, env=ros_environ(int(os.environ['ROS_DOMAIN_ID'])), stdout=out,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs.append((proc, log))
        return proc

    def log(self, proc: subprocess.Popen[bytes]) -> str:
        """Everything ``proc`` printed so far."""
        for p, log in self.procs:
            if p is proc:
                return log.read_text(errors='replace')
        return ''

    @staticmethod
    def stop(proc: subprocess.Popen[bytes], grace: float = 5.0) -> str:
        """Stop ``proc``: SIGINT, then SIGTERM, then SIGKILL; return which one ended it."""
        for sig, name in ((signal.SIGINT, 'SIGINT'), (signal.SIGTERM, 'SIGTERM'), (signal.SIGKILL, 'SIGKILL')):
            if proc.poll() is not None:
                return 'exited'
            proc.send_signal(sig)
            try:
                proc.wait(timeout=grace)
                return name
            except subprocess.TimeoutExpired:
                continue
        proc.wait()
        return 'SIGKILL'

    def close(self) -> None:
        """Stop everything still running."""
        for proc, _ in self.procs:
            self.stop(proc, grace=3.0)


@pytest.fixture
def procs(tmp_path: Path) -> Iterator[Processes]:
    """Start child processes; all are stopped and reaped when the test ends."""
    p = Processes(tmp_path)
    try:
        yield p
    finally:
        p.close()
