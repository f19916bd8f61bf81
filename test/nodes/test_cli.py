"""Nodes as processes: parameter files, remaps, the installed console script, SIGINT."""

from __future__ import annotations

import sys
import time
from pathlib import Path

import pytest
from sensor_msgs.msg import JointState

from conftest import Processes, Ros


def _states(ros: Ros, topic: str) -> list[JointState]:
    got = []
    ros.probe.create_subscription(JointState, topic, got.append, 100)
    return got


def test_params_file_node_section_and_wildcard_and_remap(ros: Ros, procs: Processes, tmp_path: Path) -> None:
    path = tmp_path / 'plant.yaml'
    path.write_text(
        '/**:\n'
        '  ros__parameters:\n'
        '    joint_names: [shoulder, elbow]\n'
        '    rate_hz: 200\n'  # an integer for a float parameter, as the offline tools allow
        'plant_sim:\n'
        '  ros__parameters:\n'
        '    initial_position: [0.3, -0.2]\n'
        '    fd: [5.3, 1.1]\n'
    )
    got = _states(ros, '/arm/state')
    proc = procs.start(['delay_control.nodes.plant_sim', '--ros-args', '--params-file', str(path),
                        '-r', 'joint_states:=/arm/state'])
    assert ros.spin_until(lambda: len(got) >= 5 or proc.poll() is not None, 60.0) and len(got) >= 5, procs.log(proc)
    m = got[-1]
    assert list(m.name) == ['shoulder', 'elbow']
    assert list(m.position) == [0.3, -0.2] and list(m.velocity) == [0.0, 0.0]
    stamps = [s.header.stamp.sec * 10**9 + s.header.stamp.nanosec for s in got]
    assert all(b - a == 5_000_000 for a, b in zip(stamps, stamps[1:]))  # 200 Hz
    assert procs.stop(proc) == 'SIGINT' and proc.returncode == 0, procs.log(proc)


def test_installed_console_script_publishes_and_stops_on_sigint(ros: Ros, procs: Processes) -> None:
    script = Path(sys.executable).parent / 'plant_sim'
    if not script.exists():
        pytest.skip('the package is not installed in this interpreter\'s prefix')
    got = _states(ros, '/console/joint_states')
    proc = procs.start([str(script), '--ros-args', '-r', '__ns:=/console'], module=False)
    assert ros.spin_until(lambda: len(got) >= 5 or proc.poll() is not None, 60.0) and len(got) >= 5, procs.log(proc)
    t = time.monotonic()
    how = procs.stop(proc)
    assert how == 'SIGINT', f'needed {how}: {procs.log(proc)}'
    assert proc.returncode == 0 and time.monotonic() - t < 5.0


def test_bad_start_parameter_exits_naming_it(procs: Processes) -> None:
    proc = procs.start(['delay_control.nodes.predictor_controller', '--ros-args', '-p', 'pd_ctr.kb:=[-60.0, 6.0]'])
    assert proc.wait(timeout=60) == 1
    assert 'pd_ctr.kb' in procs.log(proc)
