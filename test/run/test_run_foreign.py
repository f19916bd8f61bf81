"""A foreign publisher on a loop topic during a run: found, named, counted, and kept from moving the arm."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from delay_control import sources
from delay_control.bag import open_bag
from delay_control.ros_env import ros_environ
from delay_control.testing.rogue import COMMAND

from run_procs import AS_USER, ROOT, Drive, clamp_config, interrupt, normal_user, orchestrate, user_dir  # noqa: F401 - fixtures

UNNAMED = sources.qualify(sources.UNKNOWN_NODE)
#: How late the recorder may get a message, and the relay and the plant act, on a loaded 2-core machine, ns
#: (seen: 280 ms; beside the relay's 50 ms and the plant's command_timeout of 50 ms).
RECORDER_LAG_NS = 400_000_000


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
        interrupt(self.proc)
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
    # long enough for a rogue that starts slowly on a loaded machine: the find ends the run at once
    o = orchestrate(name, '--config', str(clamp_config), '--duration', '40', '--single-process', '--no-figures')
    o.wait_for('starting')
    r = rogue(topic, '--rate', '1000', '--duration', '3')
    code = o.wait(timeout=120)
    sent = r.stop()
    text = o.text()
    return o, code, text, o.summary(), sent


def _named(s: dict, text: str, topic: str, node: str) -> dict:
    """The summary and the output name the intruder (node and GID) and count its messages."""
    assert s['status'] == 'failed' and s['failed_node'] == node, s['reason']
    found = [f for f in s['foreign']['publishers'] if f['topic'] == topic]
    # named as the graph names it; on a loaded machine the name can come after the run's end: the GID identifies it
    assert len(found) == 1 and found[0]['node'] in ('/rogue', UNNAMED) and len(found[0]['gid']) == 32, s['foreign']
    f = found[0]
    # the node names it as its graph did at the find (a node name can come late; the GID is there at once)
    assert f'(gid {f["gid"]})' in s['reason'] and 'foreign publisher' in s['reason']
    assert f'FOREIGN publisher on {topic}: ' in text and f'(gid {f["gid"]})' in text  # at once, as found
    assert f'FOREIGN         {f["node"]} (gid {f["gid"]}) published on {topic}' in text  # and in the summary
    assert f['messages'] > 0 and s['foreign']['by_topic'][topic]['writers'] >= 1, s['foreign']
    assert s['run_s'] < 30.0  # stopped by the find, not at the end
    return f


def _error_stamp(bag, node: str) -> int:
    """When ``node``'s first ERROR status (the find: it is published after it) was stamped, ns."""
    return min(d.stamp for d in bag.diagnostics('/diagnostics') for st in d.status
               if st.name.startswith(f'{node}:') and st.level == 2 and 'foreign publisher' in st.message)


def _bag_names_it(bag: Path, topic: str, f: dict) -> None:
    """The bag's metadata keeps every publisher's identity; ``report`` names the foreign one."""
    found = sources.foreign_in_record(open_bag(bag).custom(sources.PUBLISHERS_KEY))
    assert found is not None and [(x['topic'], x['gid']) for x in found] == [(topic, f['gid'])]
    assert sources.PUBLISHERS_KEY in yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information'][
        'custom_data']
    out = subprocess.run([sys.executable, '-m', 'delay_control.cli', 'report', str(bag), '--quiet'], cwd=ROOT,
                         capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert f'- FOREIGN publishers: {found[0]["node"]} (gid {f["gid"]}) on {topic}' in out.stdout


def test_foreign_commands_at_1_khz_stop_the_run_at_zero_torque_naming_the_intruder(orchestrate, rogue,
                                                                                    clamp_config) -> None:
    topic = '/effort_controller/commands'
    o, code, text, s, sent = _intruded_run(orchestrate, rogue, clamp_config, 'commands', topic)
    assert code == 1, text
    f = _named(s, text, topic, 'plant_sim')
    assert sent >= f['messages']
    assert s['foreign']['refused']['plant_sim']['command_source'] > 0
    # the topic's messages split by writer (the relay's told from the rogue's by their numbers)
    assert s['messages'][topic]['by_writer']['foreign'] == f['messages']
    # the arm never got the rogue's torque, and was at zero torque once the plant had found it
    bag = open_bag(o.out / 'bag')
    states = bag.joint_states('/joint_states', ['joint1', 'joint2'])
    assert states.effort.shape[0] > 0
    assert not np.any(np.all(np.isclose(states.effort, COMMAND), axis=1))
    after = states.effort[states.stamp > _error_stamp(bag, 'plant_sim') + 1_000_000]
    assert after.shape[0] > 0 and np.all(after == 0.0)
    _bag_names_it(o.out / 'bag', topic, f)


def test_foreign_joint_states_stop_the_run_at_the_controller_naming_the_intruder(orchestrate, rogue,
                                                                                  clamp_config) -> None:
    topic = '/joint_states'
    o, code, text, s, sent = _intruded_run(orchestrate, rogue, clamp_config, 'states', topic)
    assert code == 1, text
    f = _named(s, text, topic, 'predictor_controller')
    assert sent >= f['messages']
    assert s['foreign']['refused']['predictor_controller']['state_source'] > 0
    # once the controller had found the intruder it commanded zero (or nothing: a controller stepped by
    # arriving states gets none), and the arm was at zero torque; commands carry no stamp (their log time
    # is when the recorder got them, up to a few hundred ms late on a loaded machine), states do
    bag = open_bag(o.out / 'bag')
    late = _error_stamp(bag, 'predictor_controller') + RECORDER_LAG_NS
    cmd = bag.multi_array('/effort_command')
    assert np.all(cmd.data[cmd.log_time > late] == 0.0)
    states = bag.joint_states('/joint_states', ['joint1', 'joint2'])
    after = states.effort[states.stamp > late]
    assert after.shape[0] > 0 and np.all(after == 0.0)
    _bag_names_it(o.out / 'bag', topic, f)


def test_an_external_drive_s_publisher_is_found_at_start_and_a_second_one_is_foreign(orchestrate, rogue,
                                                                                      clamp_config, tmp_path) -> None:
    drive = Drive(tmp_path)
    try:
        drive.wait_up()
        o = orchestrate('external', '--config', str(clamp_config), '--plant', 'external', '--duration', '40',
                        '--single-process', '--no-figures')
        o.wait_for('run: /joint_states comes from /joint_state_broadcaster (found at start)')
        o.wait_for('starting')  # the rogue while the run runs (connecting takes seconds: it could be gone by then)
        rogue('/joint_states', '--rate', '1000', '--duration', '3')
        code = o.wait(timeout=120)
        text = o.text()
        assert code == 1, text
        s = o.summary()
        assert s['state_source'] == '/joint_state_broadcaster'
        f = _named(s, text, '/joint_states', 'predictor_controller')
        assert f['expected'] == '/joint_state_broadcaster'
        # the bag's record judges as the run did: the drive is the source, the rogue foreign
        found = sources.foreign_in_record(open_bag(o.out / 'bag').custom(sources.PUBLISHERS_KEY))
        assert [x['gid'] for x in found] == [f['gid']] and found[0]['node'] in ('/rogue', UNNAMED)
    finally:
        drive.stop()


def test_two_users_runs_at_once_each_on_its_own_domain_see_no_foreign_publisher(orchestrate, normal_user) -> None:
    """Two users' runs side by side, neither naming a ROS_DOMAIN_ID: the second by another Unix account.

    Each claims its own domain (the shared lock directory), and neither's graph shows a publisher of
    the other: no cross-talk.
    """
    env = {k: v for k, v in os.environ.items() if k != 'ROS_DOMAIN_ID'}
    home = user_dir('dc_other_home_')  # the other account's home, ROS logs and run output
    other = dict(env, HOME=str(home), ROS_HOME=str(home), ROS_LOG_DIR=str(home), PYTHONPATH=str(ROOT),
                 MPLCONFIGDIR=str(home))
    runs = []
    try:
        runs.append(orchestrate('first', '--clock', 'lockstep', '--duration', '1', '--single-process', '--no-figures',
                                env=env))
        runs.append(orchestrate(str(home / 'second'), '--clock', 'lockstep', '--duration', '1', '--single-process',
                                '--no-figures', env=other, prefix=[a.format(user=normal_user) for a in AS_USER]))
        codes = [o.wait(timeout=180) for o in runs]
        assert codes == [0, 0], [o.text() for o in runs]
        sums = [o.summary() for o in runs]
        assert (runs[1].out / 'summary.json').stat().st_uid != os.getuid()  # the second run was the other user's
        assert sums[0]['ros_domain_id'] != sums[1]['ros_domain_id']
        for o, s in zip(runs, sums):
            assert s['foreign']['publishers'] == [] and 'FOREIGN' not in o.text()
            record = json.loads(open_bag(o.out / 'bag').custom(sources.PUBLISHERS_KEY))
            # every loop topic had one publisher, the run's own node
            assert {t: [p['node'] for p in pubs] for t, pubs in record['topics'].items()} == {
                t: [record['expected'][t]] for t in record['topics']}
            assert '/effort_controller/commands' in record['topics'] and '/clock' in record['topics']
    finally:
        for o in runs:
            o.close()
        shutil.rmtree(home, ignore_errors=True)
