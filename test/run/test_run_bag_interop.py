"""A bag recorded by ``delay-control run`` read by the tools users open it with.

* Foxglove's own TypeScript parsers (``test/js``: ``@mcap/core``, ``@foxglove/rosmsg``
  with ``{ros2: true}``, ``@foxglove/rosmsg2-serialization``), installed with ``npm ci``
  from the committed lock file into ``test/js/node_modules`` (again only when the lock
  changes); skipped with the reason where node or npm is missing.
* ``mcap_ros2`` (mcap-ros2-support), the Python decoder of the MCAP project.
* The schema of every recorded type against what rosbags' typestore generates for Jazzy.
* The shipped layouts: every topic and field they name is in the bag; the Foxglove layout's
  user script (compiled with tsc, fed the bag as Foxglove plays it) gives report's errors.

Each must decode every message: its count per topic equals ``metadata.yaml``'s.
"""

from __future__ import annotations

import hashlib
import json
import shutil
import subprocess
from collections import Counter
from pathlib import Path

import pytest
import yaml
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.typesys import Stores, get_typestore

from run_procs import Orchestration

JS_DIR = Path(__file__).resolve().parents[1] / 'js'
STEPS = 1000


@pytest.fixture(scope='module')
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The main job's path (lockstep, one process), 1 s: the bag directory."""
    out = tmp_path_factory.mktemp('interop') / 'run'
    o = Orchestration(out, ['--clock', 'lockstep', '--single-process', '--duration', str(STEPS / 1000.0)])
    try:
        code = o.wait(timeout=180)
    finally:
        o.close()
    assert code == 0, o.text()
    return out / 'bag'


def _metadata_counts(bag: Path) -> dict[str, int]:
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    return {t['topic_metadata']['name']: t['message_count'] for t in info['topics_with_message_count']}


def _npm_ci() -> Path:
    """``test/js/node_modules`` from the lock file (``npm ci``), reused while the lock is unchanged."""
    node, npm = shutil.which('node'), shutil.which('npm')
    if node is None or npm is None:
        pytest.skip(f'Foxglove parsers need Node.js and npm: {"node" if node is None else "npm"} not found on PATH')
    lock = hashlib.sha256((JS_DIR / 'package-lock.json').read_bytes()).hexdigest()
    stamp = JS_DIR / 'node_modules' / '.delay_control-lock'
    if not stamp.is_file() or stamp.read_text() != lock:
        res = subprocess.run([npm, 'ci', '--no-audit', '--no-fund', '--loglevel=error'], cwd=JS_DIR,
                             capture_output=True, text=True, timeout=600)
        assert res.returncode == 0, f'npm ci in {JS_DIR} failed:\n{res.stdout}{res.stderr}'
        stamp.write_text(lock)
    return Path(node)


def test_foxglove_parsers_decode_every_message(recorded: Path) -> None:
    node = _npm_ci()
    res = subprocess.run([str(node), str(JS_DIR / 'decode_bag.js'), str(recorded / 'bag_0.mcap')],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout)
    assert out['profile'] == 'ros2' and 'rosbag2' in out['metadata']
    expected = _metadata_counts(recorded)
    assert set(out['topics']) == set(expected)
    for topic, entry in out['topics'].items():
        assert entry['errors'] == 0 and entry['first_error'] is None, (topic, entry['first_error'])
        assert entry['count'] == expected[topic], topic
    for topic in ('/joint_states', '/reference', '/effort_command', '/effort_controller/commands', '/clock'):
        assert expected[topic] == STEPS, topic
    assert expected['/diagnostics'] > 0
    # decoded values, not only counts: the field layout Foxglove plots
    js = out['topics']['/joint_states']['first']
    assert js['name'] == ['joint1', 'joint2'] and len(js['position']) == 2
    assert js['header']['stamp'] == {'sec': 0, 'nanosec': 0}
    assert out['topics']['/reference']['first']['joint_names'] == ['joint1', 'joint2']
    assert len(out['topics']['/effort_command']['first']['data']) == 2
    assert out['topics']['/diagnostics']['first']['status'][0]['values']


def test_mcap_ros2_decodes_every_message(recorded: Path) -> None:
    seen: Counter[str] = Counter()
    with (recorded / 'bag_0.mcap').open('rb') as f:
        for _, channel, _, _ in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
            seen[channel.topic] += 1
    assert dict(seen) == _metadata_counts(recorded)


def test_message_definitions_equal_rosbags_jazzy(recorded: Path) -> None:
    store = get_typestore(Stores.ROS2_JAZZY)
    with (recorded / 'bag_0.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    schemas = list(summary.schemas.values())
    assert {s.name for s in schemas} == {
        'sensor_msgs/msg/JointState', 'trajectory_msgs/msg/JointTrajectory', 'std_msgs/msg/Float64MultiArray',
        'diagnostic_msgs/msg/DiagnosticArray', 'rosgraph_msgs/msg/Clock',
        'std_msgs/msg/Int64MultiArray'}  # the controller's step records (/predictor_controller/step_info)
    for schema in schemas:
        assert schema.encoding == 'ros2msg'
        text, _ = store.generate_msgdef(schema.name, ros_version=2)
        assert schema.data == text.encode(), schema.name


# -- diagnostics ------------------------------------------------------------------------------

TASKS = {'plant_sim': 'arm simulation', 'delay_relay': 'delay channel', 'predictor_controller': 'control loop',
         'trajectory_generator': 'reference generator'}


def test_recorded_diagnostics_follow_diagnostic_updater_and_group_by_node(recorded: Path) -> None:
    from delay_control.bag import open_bag
    from delay_control.run.summary import diagnostics_by_node, timing

    bag = open_bag(recorded)
    seen = {(st.name, st.hardware_id) for sample in bag.diagnostics('/diagnostics') for st in sample.status}
    # '<node>: <task>' (rqt_robot_monitor, diagnostic_aggregator), one hardware_id per device
    assert seen == {(f'{n}: {task}', f'delay_control/{n}') for n, task in TASKS.items()}
    diag = diagnostics_by_node(bag)
    assert set(diag) == set(TASKS)
    cm = {f'{s}.{k}' for s in ('periodicity', 'execution_time')
          for k in ('average', 'standard_deviation', 'min', 'max')}
    for node, rows in diag.items():
        assert cm <= set(rows[-1]), node
        assert any(float(r['execution_time.average']) > 0 for r in rows), node
    for node, t in timing(diag).items():
        assert t['loop_rate_hz'] > 0 and 0 < t['execution_time_us'] <= t['execution_time_max_us'], node


# -- the shipped layouts -----------------------------------------------------------------------


@pytest.mark.parametrize('tool', ['foxglove', 'plotjuggler'])
def test_every_topic_and_field_a_layout_names_is_in_the_bag(recorded: Path, tool: str, tmp_path: Path) -> None:
    from delay_control import layouts

    path = layouts.layout_path(tool)
    names = layouts.foxglove_names(path) if tool == 'foxglove' else layouts.plotjuggler_names(path)
    assert len(names) >= 14  # positions and references, efforts, the error's inputs, diagnostics
    for needed in ('/joint_states', '/reference', '/effort_command', '/effort_controller/commands', '/diagnostics'):
        assert any(n.startswith(needed) for n in names), needed
    assert layouts.check(tool, recorded) == []
    # the check sees a name the bag lacks
    bad = tmp_path / path.name
    bad.write_text(path.read_text().replace('/joint_states', '/joint_state'))
    missing = layouts.check(tool, recorded, bad)
    assert missing and all('/joint_state' in n for n in missing)
    # and a diagnostics status named the old way ('/<node>', no task), which the bag no longer holds
    old = tmp_path / f'old_{path.name}'
    old.write_text(path.read_text().replace('predictor_controller: control loop', '/predictor_controller'))
    missing = layouts.check(tool, recorded, old)
    assert missing and all('/predictor_controller' in n for n in missing)


def test_layout_command_prints_the_path_or_refuses_in_one_line(recorded: Path, tmp_path: Path,
                                                              capsys: pytest.CaptureFixture[str]) -> None:
    from delay_control import layouts
    from delay_control.cli import main

    assert main(['layout', 'plotjuggler', str(recorded)]) == 0
    assert Path(capsys.readouterr().out.strip()) == layouts.layout_path('plotjuggler')
    # a bag without the run's topics: one clear line, exit 2
    from delay_control.bag import BagWriter

    other = tmp_path / 'other'
    with BagWriter(other) as bag:
        bag.add_topic('/chatter', 'std_msgs/msg/Float64MultiArray')
    assert main(['layout', 'foxglove', str(other)]) == 2
    err = capsys.readouterr().err
    assert 'does not match bag' in err and '/joint_states' in err and len(err.strip().splitlines()) == 1
    assert main(['layout', 'foxglove', str(tmp_path / 'nothing')]) == 2
    assert 'Traceback' not in capsys.readouterr().err


def test_type_hashes_are_those_rclpy_reports(recorded: Path) -> None:
    """metadata.yaml's type_description_hash and the channels' topic_type_hash: what a real publisher announces."""
    import importlib
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    info = yaml.safe_load((recorded / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    listed = {t['topic_metadata']['type']: t['topic_metadata']['type_description_hash']
              for t in info['topics_with_message_count']}
    with (recorded / 'bag_0.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
    for channel in summary.channels.values():
        assert channel.metadata['topic_type_hash'] == listed[summary.schemas[channel.schema_id].name]
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        node = rclpy.create_node('type_hash_probe', namespace='/type_hash_probe', context=context)
        for i, msgtype in enumerate(sorted(listed)):
            pkg, _, name = msgtype.split('/')
            node.create_publisher(getattr(importlib.import_module(f'{pkg}.msg'), name), f't{i}', 1)
        for i, msgtype in enumerate(sorted(listed)):
            for _ in range(50):
                found = node.get_publishers_info_by_topic(f'/type_hash_probe/t{i}')
                if found:
                    break
                time.sleep(0.05)
            assert found and found[0].topic_type == msgtype
            assert str(found[0].topic_type_hash) == listed[msgtype], msgtype
        node.destroy_node()
    finally:
        rclpy.shutdown(context=context)


QOS_KEYS = ['history', 'depth', 'reliability', 'durability', 'deadline', 'lifespan', 'liveliness',
            'liveliness_lease_duration', 'avoid_ros_namespace_conventions']  # rosbag2_storage qos.cpp, in order


def test_offered_qos_profiles_in_jazzys_form(recorded: Path) -> None:
    """Version 9: a YAML list of profiles, enums as rmw's strings, durations {sec, nsec}; the channel holds the same."""
    text = (recorded / 'metadata.yaml').read_text()
    info = yaml.safe_load(text)['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['ros_distro'] == 'jazzy'
    with (recorded / 'bag_0.mcap').open('rb') as f:
        summary = make_reader(f).get_summary()
    channels = {c.topic: c for c in summary.channels.values()}
    for entry in info['topics_with_message_count']:
        meta = entry['topic_metadata']
        profiles = meta['offered_qos_profiles']
        assert isinstance(profiles, list) and profiles, meta['name']
        for p in profiles:
            assert list(p) == QOS_KEYS
            assert p['history'] in ('keep_last', 'keep_all', 'system_default', 'unknown')
            assert p['reliability'] in ('reliable', 'best_effort', 'system_default', 'best_available', 'unknown')
            assert p['durability'] in ('volatile', 'transient_local', 'system_default', 'best_available', 'unknown')
            for key in ('deadline', 'lifespan', 'liveliness_lease_duration'):
                assert list(p[key]) == ['sec', 'nsec'] and all(isinstance(v, int) for v in p[key].values())
        assert yaml.safe_load(channels[meta['name']].metadata['offered_qos_profiles']) == profiles


def test_offered_qos_profiles_are_what_rclpy_reports_one_per_publisher(recorded: Path) -> None:
    """As rosbag2's recorder: a profile per publisher, as rmw reports it (/diagnostics: one per node).

    The reference: publishers made here with the QoS the nodes use in lockstep, as rclpy's
    ``get_publishers_info_by_topic`` reports them (history unknown, depth 0 for a remote publisher).
    """
    import time

    import rclpy
    from rclpy.context import Context
    from rclpy.signals import SignalHandlerOptions

    from delay_control.nodes.qos import QOS_LOCKSTEP
    from delay_control.run.plan import NODES
    from diagnostic_msgs.msg import DiagnosticArray

    info = yaml.safe_load((recorded / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    recorded_qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
                    for t in info['topics_with_message_count']}
    assert len(recorded_qos['/diagnostics']) == len(NODES)
    assert all(len(p) == 1 for t, p in recorded_qos.items() if t != '/diagnostics'), recorded_qos
    context = Context()
    rclpy.init(context=context, signal_handler_options=SignalHandlerOptions.NO)
    try:
        pubs = [rclpy.create_node(n, namespace='/qos_probe', context=context) for n in NODES]
        probe = rclpy.create_node('qos_probe', namespace='/qos_probe', context=context)
        for node in pubs:
            node.create_publisher(DiagnosticArray, '/qos_probe/diagnostics', 10)
        pubs[0].create_publisher(DiagnosticArray, '/qos_probe/lockstep', QOS_LOCKSTEP)
        for _ in range(100):
            diag = probe.get_publishers_info_by_topic('/qos_probe/diagnostics')
            lock = probe.get_publishers_info_by_topic('/qos_probe/lockstep')
            if len(diag) == len(NODES) and lock:
                break
            time.sleep(0.05)
        for node in [*pubs, probe]:
            node.destroy_node()
    finally:
        rclpy.shutdown(context=context)

    def as_rosbag2(q) -> dict:  # type: ignore[no-untyped-def]
        def dur(d) -> dict:  # type: ignore[no-untyped-def]
            ns = d.nanoseconds
            return {'sec': 9223372036, 'nsec': 854775807} if ns in (0, 2**63 - 1) else dict(
                zip(('sec', 'nsec'), divmod(ns, 10**9)))
        return {'history': q.history.name.lower(), 'depth': q.depth, 'reliability': q.reliability.name.lower(),
                'durability': q.durability.name.lower(), 'deadline': dur(q.deadline), 'lifespan': dur(q.lifespan),
                'liveliness': q.liveliness.name.lower(), 'liveliness_lease_duration': dur(q.liveliness_lease_duration),
                'avoid_ros_namespace_conventions': q.avoid_ros_namespace_conventions}

    assert len(diag) == len(NODES) and len(lock) == 1
    assert recorded_qos['/diagnostics'] == [as_rosbag2(i.qos_profile) for i in diag]
    assert recorded_qos['/diagnostics'][0]['history'] == 'unknown' and recorded_qos['/diagnostics'][0]['depth'] == 0
    for topic in ('/joint_states', '/reference', '/effort_command', '/effort_controller/commands', '/clock'):
        assert recorded_qos[topic] == [as_rosbag2(lock[0].qos_profile)], topic


def test_foxglove_tracking_error_script_pairs_by_stamp_like_report(recorded: Path) -> None:
    """The layout's user script, compiled with tsc and fed the bag as Foxglove plays it, gives report's errors."""
    import numpy as np

    from delay_control import layouts
    from delay_control.analysis import report
    from delay_control.analysis.recording import load_recording

    node = _npm_ci()
    res = subprocess.run([str(node), str(JS_DIR / 'run_user_script.js'), str(layouts.layout_path('foxglove')),
                          str(recorded / 'bag_0.mcap')], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    (script,) = json.loads(res.stdout).values()
    outs = [o['output'] for o in script['outputs']]
    assert script['output'] == '/studio_script/tracking_error' and len(outs) == STEPS  # one per joint state
    # every state paired with the reference of its own stamp (lockstep: one each)
    assert all(o['state_stamp'] == o['reference_stamp'] for o in outs)
    # the values: reference minus position by joint name, from mcap_ros2's decoding
    states, refs = {}, {}
    with (recorded / 'bag_0.mcap').open('rb') as f:
        for _, channel, _, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=['/joint_states', '/reference']):
            key = (msg.header.stamp.sec, msg.header.stamp.nanosec)
            (states if channel.topic == '/joint_states' else refs)[key] = msg
    got = np.array([[o['link1'], o['link2']] for o in outs])
    want = []
    for o in outs:
        s = states[(o['state_stamp']['sec'], o['state_stamp']['nanosec'])]
        r = refs[(o['reference_stamp']['sec'], o['reference_stamp']['nanosec'])]
        want.append([np.degrees(r.points[0].positions[i] - s.position[list(s.name).index(j)])
                     for i, j in enumerate(r.joint_names)])
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-15)
    # and report, which matches states to references by stamp, has the same RMS
    d = report.analyse(load_recording(recorded)).data
    np.testing.assert_allclose(np.sqrt(np.mean(got**2, axis=0)), d['error']['rms_deg'], rtol=1e-9)
