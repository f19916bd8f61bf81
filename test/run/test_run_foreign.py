"""A foreign publisher on a loop topic during a run: found, named, counted, and kept from moving the arm."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from delay_control.bag import open_bag
from delay_control.ros_env import ros_environ
from delay_control.testing.rogue import COMMAND

from run_procs import ROOT, clamp_config, orchestrate  # noqa: F401 - fixtures


class Rogue:
    """``delay_control.testing.rogue`` as a child on the run's domain, ended by pid."""

    def __init__(self, tmp: Path, topic: str, *args: str) -> None:
        self.report = tmp / 'rogue.json'
        self.log = tmp / 'rogue.log'
        cmd = [sys.executable, '-m', 'delay_control.testing.rogue', '--topic', topic, '--report', str(self.report),
               *args]
        with open(self.log, 'wb') as out:
            self.proc = subprocess.Popen(cmd, cwd=ROOT, env=ros_environ(int(os.environ['ROS_DOMAIN_ID'])),
                                         stdout=out, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def stop(self) -> int:
        """End it (SIGINT, then SIGKILL); the messages it sent."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()
        try:
            return int(json.loads(self.report.read_text())['sent'])
        except (OSError, ValueError, KeyError):
            return 0


@pytest.fixture
def rogue(tmp_path: Path):
    started: list[Rogue] = []

    def start(topic: str, *args: str) -> Rogue:
        r = Rogue(tmp_path, topic, *args)
        started.append(r)
        return r

    try:
        yield start
    finally:
        for r in started:
            r.stop()


def _intruded_run(orchestrate, rogue, clamp_config, name: str, topic: str):
    o = orchestrate(name, '--config', str(clamp_config), '--duration', '6', '--single-process', '--no-figures')
    o.wait_for('starting')
    r = rogue(topic, '--rate', '1000', '--duration', '3', '--delay', '1.0')
    code = o.wait(timeout=120)
    sent = r.stop()
    text = o.text()
    return o, code, text, o.summary(), sent


def _named(s: dict, text: str, topic: str, node: str) -> dict:
    """The summary and the output name the intruder (node and GID) and count its messages."""
    assert s['status'] == 'failed' and s['failed_node'] == node, s['reason']
    found = [f for f in s['foreign']['publishers'] if f['topic'] == topic]
    assert len(found) == 1 and found[0]['node'] == '/rogue' and len(found[0]['gid']) == 32, s['foreign']
    f = found[0]
    assert f'/rogue (gid {f["gid"]})' in s['reason'] and 'foreign publisher' in s['reason']
    assert f'FOREIGN publisher on {topic}: /rogue (gid {f["gid"]})' in text  # at once, as found
    assert f'FOREIGN         /rogue (gid {f["gid"]}) published on {topic}' in text  # and in the summary
    assert f['messages'] > 0 and s['foreign']['by_topic'][topic]['writers'] >= 2, s['foreign']
    return f


def test_foreign_commands_at_1_khz_stop_the_run_at_zero_torque_naming_the_intruder(orchestrate, rogue,
                                                                                    clamp_config) -> None:
    topic = '/effort_controller/commands'
    o, code, text, s, sent = _intruded_run(orchestrate, rogue, clamp_config, 'commands', topic)
    assert code == 1, text
    f = _named(s, text, topic, 'plant_sim')
    assert sent >= f['messages']
    assert s['foreign']['refused']['plant_sim']['command_source'] > 0
    # the relay's own messages on the topic are told from the rogue's by their numbers
    assert s['messages'][topic]['by_writer']['source'] > 0
    # the arm never got the rogue's torque, and was left at zero torque
    states = open_bag(o.out / 'bag').joint_states('/joint_states', ['joint1', 'joint2'])
    assert states.effort.shape[0] > 500
    assert not np.any(np.all(np.isclose(states.effort, COMMAND), axis=1))
    assert np.all(states.effort[-5:] == 0.0)


def test_foreign_joint_states_stop_the_run_at_the_controller_naming_the_intruder(orchestrate, rogue,
                                                                                  clamp_config) -> None:
    topic = '/joint_states'
    o, code, text, s, sent = _intruded_run(orchestrate, rogue, clamp_config, 'states', topic)
    assert code == 1, text
    f = _named(s, text, topic, 'predictor_controller')
    assert sent >= f['messages']
    assert s['foreign']['refused']['predictor_controller']['state_source'] > 0
    # the controller commanded zero once it found the intruder: the last commands are zeros
    cmd = open_bag(o.out / 'bag').multi_array('/effort_command')
    assert cmd.data.shape[0] > 500 and np.all(cmd.data[-5:] == 0.0)
