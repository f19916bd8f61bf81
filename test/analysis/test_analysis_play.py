"""play: the recorded messages come back into ROS in order, with their timing, and /clock on request.

A subscriber node lives in this process, on an executor spun here and shut down
explicitly; ``play`` runs as a child process on this session's ROS domain and is
stopped by its pid whatever happens.
"""

from __future__ import annotations

import io
import re
import signal
import subprocess
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from analysis_bags import FMA, JS, joint_state, multi_array
from analysis_procs import Procs, start_cli

from delay_control.bag import BagWriter

rclpy = pytest.importorskip('rclpy')
from rclpy.context import Context  # noqa: E402 -- after the importorskip
from rclpy.executors import SingleThreadedExecutor  # noqa: E402 -- after the importorskip
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402 -- after the importorskip
from rclpy.signals import SignalHandlerOptions  # noqa: E402 -- after the importorskip
from rosgraph_msgs.msg import Clock  # noqa: E402 -- after the importorskip
from sensor_msgs.msg import JointState  # noqa: E402 -- after the importorskip
from std_msgs.msg import Float64MultiArray  # noqa: E402 -- after the importorskip

from delay_control.analysis.play import _Count  # noqa: E402 -- imports rclpy: after the importorskip
from delay_control.progress import Progress  # noqa: E402 -- after the importorskip

N = 100  # per topic: 200 messages at 100 Hz
T0 = 1_700_000_000_000_000_000


def _bag(path: Path, prefix: str) -> tuple[str, str]:
    js, cmd = f'{prefix}/joint_states', f'{prefix}/effort_command'
    with BagWriter(path) as bag:
        bag.add_topic(js, JS)
        bag.add_topic(cmd, FMA)
        for i in range(N):
            t = T0 + i * 10_000_000
            bag.write(js, t, joint_state(t, ['joint1', 'joint2'], [float(i), -float(i)], [0, 0], [0, 0]))
            bag.write(cmd, t + 3_000_000, multi_array([float(i), 0.5]))
    return js, cmd


class Listener:
    """Subscribes to the played topics and notes the arrival time of each message."""

    def __init__(self, topics: dict[str, type]) -> None:
        self.context = Context()
        rclpy.init(context=self.context, signal_handler_options=SignalHandlerOptions.NO)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.node = rclpy.create_node('analysis_listener', context=self.context)
        self.executor.add_node(self.node)
        self.got: dict[str, list[tuple[float, Any]]] = {t: [] for t in topics}
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        for topic, cls in topics.items():
            self.node.create_subscription(cls, topic, self._callback(topic), qos)

    def _callback(self, topic: str) -> Any:
        # With two parameters rclpy passes the message info too: its receive time is taken by
        # the middleware, so how late this test's executor runs the callback does not count.
        def on_message(msg: Any, info: Any) -> None:
            stamp = info.get('received_timestamp') if isinstance(info, dict) else None
            self.got[topic].append((stamp * 1e-9 if stamp else time.time(), msg))

        return on_message

    def spin_while(self, proc: subprocess.Popen[bytes], done: Any, timeout: float) -> None:
        end = time.monotonic() + timeout
        while time.monotonic() < end and not done():
            self.executor.spin_once(timeout_sec=0.002)
            if proc.poll() is not None:
                self.spin_for(0.3)  # what is still in flight
                return

    def spin_for(self, seconds: float) -> None:
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            self.executor.spin_once(timeout_sec=0.005)

    def close(self) -> None:
        self.executor.remove_node(self.node)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.context)


#: The ``listener_factory`` fixture: a subscriber node on the given topics, closed at the end.
ListenerFactory = Callable[[dict[str, type]], Listener]


@pytest.fixture
def listener_factory() -> Iterator[ListenerFactory]:
    made: list[Listener] = []

    def make(topics: dict[str, type]) -> Listener:
        made.append(Listener(topics))
        return made[-1]

    yield make
    for lis in made:
        lis.close()


def test_play_publishes_in_order_with_timing_and_clock(tmp_path: Path, processes: Procs,
                                                       listener_factory: ListenerFactory) -> None:
    js, cmd = _bag(tmp_path / 'small', '/play_a')
    lis = listener_factory({js: JointState, cmd: Float64MultiArray, '/clock': Clock})
    proc = start_cli(['play', str(tmp_path / 'small'), '--clock', '50', '--wait-for-subscribers', '15'],
                     tmp_path / 'play.log')
    processes.append(proc)
    lis.spin_while(proc, lambda: len(lis.got[cmd]) >= N and len(lis.got[js]) >= N, timeout=30)
    proc.wait(timeout=10)
    log = (tmp_path / 'play.log').read_text()
    assert proc.returncode == 0, log
    assert 'play: done, 200 messages published' in log

    states, cmds = lis.got[js], lis.got[cmd]
    assert [m.position[0] for _, m in states] == [float(i) for i in range(N)]  # everything, in order
    assert [m.data[0] for _, m in cmds] == [float(i) for i in range(N)]
    assert [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec for _, m in states] == [
        T0 + i * 10_000_000 for i in range(N)]
    # timing: arrival intervals follow the recorded ones (10 ms), and the interleaving (3 ms)
    arrivals = np.array([t for t, _ in states])
    assert np.median(np.abs(np.diff(arrivals) - 0.010)) < 0.005
    assert abs((arrivals[-1] - arrivals[0]) - 0.99) < 0.25
    offsets = np.array([c[0] - s[0] for s, c in zip(states, cmds)])
    assert np.median(np.abs(offsets - 0.003)) < 0.005
    # /clock: playback time, within the bag's span, never going back
    clocks = [m.clock.sec * 10**9 + m.clock.nanosec for _, m in lis.got['/clock']]
    assert len(clocks) >= 20
    assert T0 <= min(clocks) and max(clocks) <= T0 + (N - 1) * 10_000_000 + 3_000_000
    assert all(b >= a for a, b in zip(clocks, clocks[1:]))


def test_play_rate_topics_and_ctrl_c(tmp_path: Path, processes: Procs, listener_factory: ListenerFactory) -> None:
    js, cmd = _bag(tmp_path / 'small', '/play_b')
    lis = listener_factory({js: JointState, cmd: Float64MultiArray})
    proc = start_cli(['play', str(tmp_path / 'small'), '--rate', '4', '--topics', js, '--loop',
                      '--wait-for-subscribers', '15'], tmp_path / 'play.log')
    processes.append(proc)
    lis.spin_while(proc, lambda: len(lis.got[js]) >= N + 10, timeout=30)  # into the second loop
    assert proc.poll() is None, (tmp_path / 'play.log').read_text()
    proc.send_signal(signal.SIGINT)
    proc.wait(timeout=10)
    lis.spin_for(0.3)
    log = (tmp_path / 'play.log').read_text()
    assert proc.returncode == 130, log
    assert 'interrupted' in log and 'Traceback' not in log
    # the count it prints is what it sent (more than one loop's worth): what arrived, give or take the
    # message being published when the signal came and the few in flight when the node went away
    sent, got = int(re.search(r'interrupted after (\d+) messages', log).group(1)), len(lis.got[js])
    assert sent > N and got - 1 <= sent <= got + 5, (sent, got)
    assert not lis.got[cmd]  # not chosen
    first = np.array([t for t, _ in lis.got[js][:N]])
    assert np.median(np.abs(np.diff(first) - 0.0025)) < 0.005  # 10 ms at rate 4
    assert 0.1 < first[-1] - first[0] < 0.7  # 0.99 s of bag in about 0.25 s
    assert [m.position[0] for _, m in lis.got[js][N : N + 10]] == [float(i) for i in range(10)]


def test_lockstep_bag_plays_by_its_stamps(
    tmp_path: Path, processes: Procs, listener_factory: ListenerFactory,
) -> None:
    """A lockstep bag of run logs what the recorder's simulated clock read on arrival (bursts); its stamps are
    the steps.  Here every 10th message is stamped on time but logged with the next nine (90 ms late)."""
    js = '/play_c/joint_states'
    cfg = {'experiment': {'clock': 'lockstep'}}
    with BagWriter(tmp_path / 'lock', config=cfg) as bag:
        bag.add_topic(js, JS)
        for i in range(N):
            t = T0 + i * 10_000_000
            log = T0 + (i // 10 * 10 + 9) * 10_000_000  # the burst at the end of each tenth
            bag.write(js, log, joint_state(t, ['joint1', 'joint2'], [float(i), 0.0], [0, 0], [0, 0]))
    lis = listener_factory({js: JointState})
    proc = start_cli(['play', str(tmp_path / 'lock'), '--wait-for-subscribers', '15'], tmp_path / 'play.log')
    processes.append(proc)
    lis.spin_while(proc, lambda: len(lis.got[js]) >= N, timeout=30)
    proc.wait(timeout=10)
    log = (tmp_path / 'play.log').read_text()
    assert proc.returncode == 0 and 'timed by stamps' in log and f'done, {N} messages published' in log, log
    got = lis.got[js]
    assert [m.position[0] for _, m in got] == [float(i) for i in range(N)]
    arrivals = np.array([t for t, _ in got])
    # 10 ms apart as stamped (by log time nine of ten would come together)
    assert np.median(np.abs(np.diff(arrivals) - 0.010)) < 0.005


@pytest.mark.parametrize('quiet', [False, True])
def test_play_shows_its_progress_on_stderr_only(
        tmp_path: Path, processes: Procs, quiet: bool) -> None:
    _bag(tmp_path / 'small', '/play_p')
    out, err = tmp_path / 'play.out', tmp_path / 'play.err'
    proc = start_cli(['play', str(tmp_path / 'small'), *(['--quiet'] if quiet else [])], out, err)
    processes.append(proc)
    proc.wait(timeout=60)
    stdout, stderr = out.read_text(), err.read_text()
    assert proc.returncode == 0, stdout + stderr
    assert 'play: done, 200 messages published' in stdout and 'msgs/s' not in stdout
    if quiet:
        assert stderr == ''
        return
    lines = stderr.splitlines()
    assert lines and all(line.startswith('play: ') for line in lines), stderr
    last = re.fullmatch(r'play: 200/200 msgs \(100 %\), 0:0\d elapsed, 0:00 left, [\d.]+ msgs/s, '
                        r'late max ([\d.]+) ms, (\d+) over 1 ms', lines[-1])
    assert last, lines[-1]
    assert 0 <= int(last.group(2)) <= 200 and float(last.group(1)) >= 0


def test_the_count_keeps_the_worst_lateness_and_how_many_were_over_1_ms() -> None:
    stream, now = io.StringIO(), [0.0]
    bar = Progress('play', total=4, unit='msgs', stream=stream, tty=False, interval=1.0, clock=lambda: now[0])
    count = _Count()
    for late in (0.0002, 0.004, 0.0011, 0.0009):
        now[0] += 0.5
        count.sent(late, bar)
    bar.close()
    assert (count.n, count.late_1ms) == (4, 2) and count.late_max == 0.004
    assert stream.getvalue().splitlines()[-1] == (
        'play: 4/4 msgs (100 %), 0:02 elapsed, 0:00 left, 2 msgs/s, late max 4.00 ms, 2 over 1 ms')
