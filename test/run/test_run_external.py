"""``--plant external``: the loop against a drive it did not start; a drive that never comes."""

from __future__ import annotations

import os
import subprocess
import sys
import time

from delay_control.bag import open_bag
from delay_control.ros_env import ros_environ

from run_procs import ROOT, clamp_config, orchestrate  # noqa: F401 - fixtures


def test_external_drive_is_waited_for_and_controlled(orchestrate, clamp_config, tmp_path) -> None:
    """A plain plant_sim (wall clock, not paused) stands in for ros2_control's broadcaster and controller."""
    with open(tmp_path / 'drive.log', 'wb') as log:
        drive = subprocess.Popen([sys.executable, '-m', 'delay_control.nodes.plant_sim', '--ros-args',
                                  '-p', 'command_timeout:=1.0'], cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                                 env=ros_environ(int(os.environ['ROS_DOMAIN_ID'])), start_new_session=True)
    try:
        o = orchestrate('external', '--config', str(clamp_config), '--plant', 'external', '--duration', '2',
                        '--single-process')
        code = o.wait(timeout=120)
        text = o.text()
        assert code == 0, text
        assert 'plant_sim' not in o.pids()
        s = o.summary()
        assert s['plant'] == 'external' and s['status'] == 'completed'
        assert s['messages']['/joint_states']['published'] is None  # the drive's own count is not known
        assert s['lossless'] is True, s['messages']
        bag = open_bag(o.out / 'bag')
        eff = bag.joint_states('/joint_states').effort
        assert abs(eff).max() > 0  # the drive applied our commands
        assert drive.poll() is None  # the run leaves the drive alone
    finally:
        drive.terminate()
        try:
            drive.wait(timeout=10)
        except subprocess.TimeoutExpired:
            drive.kill()
            drive.wait()


def test_a_drive_that_never_comes_ends_the_run_after_the_startup_timeout(orchestrate) -> None:
    o = orchestrate('nodrive', '--plant', 'external', '--startup-timeout', '4', '--single-process')
    t = time.monotonic()
    code = o.wait(timeout=60)
    text = o.text()
    assert code == 1, text
    assert 'not up and connected after 4 s' in text and '/joint_states has 0 of 1 publishers' in text, text
    assert time.monotonic() - t < 30
    assert o.summary()['status'] == 'failed'
