"""A 2 s lockstep run, a process per node: exact counts, the offline core's numbers, a standard bag."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from delay_control import params, step_log, topics
from delay_control.analysis import replay
from delay_control.analysis.recording import load_recording
from delay_control.bag import open_bag
from delay_control.core.simulate import simulate

from run_procs import Orchestration, write_config

STEPS = 2000
EXACT = ('/joint_states', '/reference', '/effort_command', '/effort_controller/commands', '/clock')


@pytest.fixture(scope='module')
def lockstep(tmp_path_factory):
    """One run: (orchestrator exit status, out dir, its printed text)."""

    out = tmp_path_factory.mktemp('lockstep') / 'run'
    o = Orchestration(out, ['--clock', 'lockstep', '--duration', str(STEPS / 1000.0), '--processes', 'node'])
    try:
        code = o.wait(timeout=180)
        return code, out, o.text()
    finally:
        o.close()


def test_completes_and_records_exactly_one_message_per_step(lockstep) -> None:
    code, out, text = lockstep
    assert code == 0, text
    bag = open_bag(out / 'bag')
    assert not bag.truncated
    counts = {t: i.message_count for t, i in bag.topics.items()}
    for topic in EXACT:
        assert counts[topic] == STEPS, (topic, counts)
    summary = json.loads((out / 'summary.json').read_text())
    assert summary['status'] == 'completed' and summary['lossless'] is True
    for topic, m in summary['messages'].items():
        assert m['published'] == m['recorded'] == counts[topic], topic
    assert counts['/diagnostics'] == summary['messages']['/diagnostics']['published'] > 0
    shift = summary['applied_delay']['lockstep_shift']
    assert shift['samples'] == 50 and shift['ms'] == 50.0 and shift['effort_matches'] is True
    assert 'no message lost' in text and 'RMS error' in text
    assert (out / 'run_error.png').is_file() and (out / 'run_torque.png').is_file()
    assert sorted(p.name for p in (out / 'logs').iterdir()) == [
        'delay_relay.log', 'plant_sim.log', 'predictor_controller.log', 'recorder.log', 'trajectory_generator.log']


def test_positions_equal_the_offline_core_at_every_step(lockstep) -> None:
    code, out, text = lockstep
    assert code == 0, text
    config = params.load_params_file(out / 'params.yaml')  # the very file the nodes ran with
    res = simulate(params.experiment(config), record=True)[0]
    bag = open_bag(out / 'bag')
    js = bag.joint_states('/joint_states', ['joint1', 'joint2'])
    assert np.array_equal(js.stamp, np.arange(STEPS) * 1_000_000)
    np.testing.assert_allclose(js.position, res.trace['q'], rtol=0, atol=1e-9)
    assert np.abs(js.position).max() > 0.005  # it moved (the paper's trajectory starts slowly)
    summary = json.loads((out / 'summary.json').read_text())
    np.testing.assert_allclose(summary['error_deg']['rms'], res.rms_deg, rtol=1e-9)
    np.testing.assert_allclose(summary['error_deg']['max'], res.max_deg, rtol=1e-9)


def test_the_bag_is_in_sim_time_though_no_node_uses_sim_time(lockstep) -> None:
    """Log times follow the recorded /clock; every node stamps its diagnostics with its data's sim time."""
    code, out, text = lockstep
    assert code == 0, text
    assert not any(v.get('use_sim_time') for v in yaml.safe_load((out / 'params.yaml').read_text()).values()
                   if isinstance(v, dict) for v in [v.get('ros__parameters', {})])
    end = STEPS * 1_000_000
    stamps: dict[str, list[int]] = {}

    def ns(t) -> int:
        return t.sec * 10**9 + t.nanosec

    with open(out / 'bag' / 'bag_0.mcap', 'rb') as f:
        for _, channel, message, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            assert 0 <= message.log_time <= end, (channel.topic, message.log_time)
            if channel.topic == '/clock':
                assert message.log_time == ns(msg.clock)
            elif channel.topic == '/joint_states':  # the /clock of its step, or the one before
                assert abs(message.log_time - ns(msg.header.stamp)) <= 50e6
            elif channel.topic == '/diagnostics':
                for st in msg.status:
                    stamps.setdefault(st.hardware_id, []).append(ns(msg.header.stamp))
    assert len(stamps) == 4, stamps
    for node, got in stamps.items():
        assert all(0 <= s <= end for s in got) and max(got) > 0, (node, got)


def test_bag_stores_the_configuration_and_the_flags(lockstep) -> None:
    _, out, _ = lockstep
    config = open_bag(out / 'bag').config
    assert config['plant_sim']['clock_mode'] == 'lockstep' and config['plant_sim']['max_steps'] == STEPS
    assert config['predictor_controller']['loop_delay'] == 0.0
    assert config['predictor_controller']['trigger'] == 'joint_states'
    assert config['run']['clock'] == 'lockstep' and config['run']['flags']['duration'] == STEPS / 1000.0
    stored = {k: v for k, v in config.items() if k != 'run'}
    assert stored == json.loads(json.dumps(params.load_params_file(out / 'params.yaml')))


def test_bag_reads_back_with_rosbags_and_mcap_ros2(lockstep) -> None:
    _, out, _ = lockstep
    with AnyReader([out / 'bag']) as reader:
        seen = Counter()
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            seen[conn.topic] += 1
    for topic in EXACT:
        assert seen[topic] == STEPS
    mcap_file = out / 'bag' / 'bag_0.mcap'
    with open(mcap_file, 'rb') as f:
        seen2 = Counter()
        last = {}
        mcap_reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message, decoded in mcap_reader.iter_decoded_messages():
            seen2[channel.topic] += 1
            last[channel.topic] = decoded
    assert seen2 == seen
    assert list(last['/joint_states'].name) == ['joint1', 'joint2']
    assert len(last['/effort_command'].data) == 2


def test_topics_types_and_offered_qos_are_the_registry_s(lockstep) -> None:
    _, out, _ = lockstep
    bag = open_bag(out / 'bag')
    expected = {t.resolved: t for t in topics.of_run(lockstep=True)}
    assert set(bag.topics) == set(expected)
    for name, t in expected.items():
        info = bag.topics[name]
        assert info.msgtype == t.type, name
        assert info.qos, name  # as rmw reported the publishers' profiles
        want = t.qos(lockstep=True)
        for q in info.qos:  # (rmw does not learn a remote publisher's depth)
            assert (q.reliability, q.durability) == (
                'reliable' if want.reliable else 'best_effort',
                'transient_local' if want.transient_local else 'volatile'), name


def test_metadata_yaml_agrees_with_the_contents(lockstep) -> None:
    _, out, _ = lockstep
    meta = yaml.safe_load((out / 'bag' / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    with open(out / 'bag' / 'bag_0.mcap', 'rb') as f:
        reader = make_reader(f)
        counts = Counter()
        times = []
        for _, channel, message in reader.iter_messages():
            counts[channel.topic] += 1
            times.append(message.log_time)
        summary = reader.get_summary()
        types = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    assert meta['relative_file_paths'] == ['bag_0.mcap']
    assert meta['message_count'] == sum(counts.values())
    listed = {t['topic_metadata']['name']: t for t in meta['topics_with_message_count']}
    assert set(listed) == set(counts)
    for topic, entry in listed.items():
        assert entry['message_count'] == counts[topic], topic
        assert entry['topic_metadata']['type'] == types[topic]
    assert meta['starting_time']['nanoseconds_since_epoch'] == min(times)
    assert meta['duration']['nanoseconds'] == max(times) - min(times)
    assert Path(out / 'bag' / meta['relative_file_paths'][0]).is_file()


def _replayed(bag: Path, **kw) -> replay.ReplayResult:
    return replay.replay(load_recording(bag, need=('joint_states', 'reference', 'command'), want=()), **kw)


def test_replay_recomputes_every_command_of_the_run(lockstep) -> None:
    """A process per node: the recorded commands again, from the recorded inputs, to the last bit."""
    code, out, text = lockstep
    assert code == 0, text
    res = _replayed(out / 'bag')
    assert res.source.startswith('step records') and not res.unreproduced
    assert res.compared == STEPS and (res.status == replay.COMPUTED).all()
    assert res.max_abs_diff <= 1e-9
    # the lockstep rule alone (k-th command from the k-th state) gives the same, and the node's
    # own records say the same pairing
    bare = _replayed(out / 'bag', use_records=False)
    assert bare.source.startswith('lockstep') and bare.max_abs_diff <= 1e-9
    states = open_bag(out / 'bag').joint_states('/joint_states')
    records = replay.step_records(load_recording(out / 'bag'))
    assert records is not None and records.shape == (STEPS, len(step_log.FIELDS))
    np.testing.assert_array_equal(records[:, 1], states.stamp)
    np.testing.assert_array_equal(records[:, 2], states.stamp)  # the reference stamped like its state


def test_one_process_pid_ctr_run_replays_exactly(tmp_path) -> None:
    """All nodes in one process (the README's main job), PID+CTR: it integrates over the stamps."""
    o = Orchestration(tmp_path / 'run', ['--clock', 'lockstep', '--duration', '1.5', '--single-process',
                                         '--controller', 'pid_ctr', '--no-figures'])
    code, text = o.finish(timeout=120)
    assert code == 0, text
    for use_records in (True, False):
        res = _replayed(o.out / 'bag', use_records=use_records)
        assert res.spec.kind == 'pid_ctr' and res.compared == 1500
        assert res.max_abs_diff <= 1e-9, (use_records, res.max_abs_diff, res.first_mismatch)


def test_a_run_can_leave_the_relay_output_out_of_its_bag(tmp_path) -> None:
    """--exclude-topics: the bag lacks the topic, the run still connects, ends lossless and says so."""
    o = Orchestration(tmp_path / 'run', ['--clock', 'lockstep', '--duration', '0.5', '--no-figures',
                                         '--exclude-topics', 'effort_controller/commands'])
    code, text = o.finish(timeout=120)
    assert code == 0, text
    assert '/effort_controller/commands not recorded (--exclude-topics)' in text and 'no message lost' in text
    bag = open_bag(o.out / 'bag')
    assert '/effort_controller/commands' not in bag.topics
    assert {t: i.message_count for t, i in bag.topics.items() if t in EXACT} == {
        t: 500 for t in EXACT if t != '/effort_controller/commands'}
    s = json.loads((o.out / 'summary.json').read_text())
    assert s['lossless'] is True and s['messages']['/effort_controller/commands']['excluded'] is True
    assert s['messages']['/effort_controller/commands']['published'] == 500  # the relay still ran


def test_a_torque_abort_ends_the_run_naming_the_controller(tmp_path) -> None:
    """A limit the first commands exceed: the controller aborts (torque_policy=abort), the run fails at once."""

    cfg = write_config(tmp_path / 'tight.yaml', predictor_controller={'torque_limit': [0.05, 0.01]})
    o = Orchestration(tmp_path / 'run', ['--config', str(cfg), '--clock', 'lockstep', '--duration', '20',
                                         '--single-process'])
    code, text = o.finish(timeout=120)
    assert code == 1, text
    assert 'predictor_controller: aborted the run' in text and 'torque limit' in text, text
    s = o.summary()
    assert s['failed_node'] == 'predictor_controller'
    res = simulate(params.experiment(params.load_params_file(o.out / 'params.yaml')))[0]
    assert res.aborted  # the offline core aborts too
    # the run ended at the abort, not after 20 s of sim time
    assert open_bag(o.out / 'bag').topics['/joint_states'].message_count < 20000
    # the aborted controller's zeros replay too
    res = _replayed(o.out / 'bag')
    assert res.compared > 0 and res.max_abs_diff <= 1e-9 and (res.recorded == 0.0).any()
