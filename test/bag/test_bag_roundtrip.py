"""BagWriter round trips: this reader, rosbags and the mcap library agree on the contents."""

from __future__ import annotations

import json
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml
from bag_testdata import CONFIG, DIAG, FMA, JS, JT, STORE, by_name, joint_state, ser, stamp_ns, write_sample_bag
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import Reader as Rosbag2Reader

from delay_control.bag import (
    BagWriteError, BagWriter, CorruptBagError, Qos, bag_info, format_info, message_definition, open_bag,
)
from delay_control.bag.storage.qos import INFINITE, qos_from_yaml, qos_to_yaml


@pytest.fixture(scope='module')
def sample(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    path = tmp_path_factory.mktemp('bags') / 'run1'
    return path, write_sample_bag(path)


def test_layout_on_disk(sample: tuple[Path, dict]) -> None:
    path, _ = sample
    assert sorted(p.name for p in path.iterdir()) == ['metadata.yaml', 'run1_0.mcap']


def test_own_reader(sample: tuple[Path, dict]) -> None:
    path, written = sample
    bag = open_bag(path)
    assert not bag.truncated
    assert {t: i.msgtype for t, i in bag.topics.items()} == {
        '/joint_states': JS, '/command': FMA, '/trajectory': JT, '/diagnostics': DIAG,
    }
    assert {t: i.message_count for t, i in bag.topics.items()} == {t: len(v) for t, v in written.items()}
    logs = [log for v in written.values() for log, _, _ in v]
    assert (bag.start_ns, bag.end_ns) == (min(logs), max(logs))
    assert bag.config == CONFIG

    msgs = [m for _, _, m in written['/joint_states']]
    js = bag.joint_states('/joint_states', joints=['joint1', 'joint2'])
    ref = by_name(msgs, ['joint1', 'joint2'], 'name', ('position', 'velocity', 'effort'))
    for key in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(getattr(js, key), ref[key])
    np.testing.assert_array_equal(js.log_time, [log for log, _, _ in written['/joint_states']])
    np.testing.assert_array_equal(js.publish_time, [pub for _, pub, _ in written['/joint_states']])
    np.testing.assert_array_equal(js.stamp, [stamp_ns(m) for m in msgs])

    cmd = bag.multi_array('/command')
    np.testing.assert_array_equal(cmd.data, np.stack([m.data for _, _, m in written['/command']]))
    assert cmd.dims == [('joints', 2, 2)]

    traj = bag.joint_trajectory('/trajectory')
    assert traj.joints == ['joint1', 'joint2']
    want = np.stack([m.points[0].positions for _, _, m in written['/trajectory']])
    np.testing.assert_array_equal(traj.positions, want)
    assert (traj.time_from_start == 2_000_000).all() and (traj.n_points == 1).all()

    diags = bag.diagnostics('/diagnostics')
    assert [d.status[0].values for d in diags] == [{'delay_ms': str(i)} for i in range(0, 300, 100)]
    assert diags[0].status[1].level == 1 and diags[0].status[1].message == 'slow'

    via_generic = bag.decode('/joint_states', joints=['joint2'])
    np.testing.assert_array_equal(via_generic.position[:, 0], js.position[:, 1])


def test_metadata_yaml_agrees(sample: tuple[Path, dict]) -> None:
    path, written = sample
    info = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    logs = [log for v in written.values() for log, _, _ in v]
    assert info['version'] == 9
    assert info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['run1_0.mcap']
    assert info['message_count'] == sum(len(v) for v in written.values())
    assert info['starting_time']['nanoseconds_since_epoch'] == min(logs)
    assert info['duration']['nanoseconds'] == max(logs) - min(logs)
    assert info['compression_format'] == '' and info['compression_mode'] == ''
    assert info['ros_distro'] == 'jazzy'
    assert json.loads(info['custom_data']['delay_control.config']) == CONFIG
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {n: t['message_count'] for n, t in topics.items()} == {n: len(v) for n, v in written.items()}
    meta = topics['/joint_states']['topic_metadata']
    assert meta['type'] == JS and meta['serialization_format'] == 'cdr'
    assert meta['type_description_hash'] == STORE.hash_rihs01(JS)
    qos = meta['offered_qos_profiles'][0]
    assert qos['reliability'] == 'reliable' and qos['durability'] == 'volatile' and qos['history'] == 'keep_last'
    assert qos['deadline'] == {'sec': 9223372036, 'nsec': 854775807}
    assert info['files'][0]['message_count'] == info['message_count']


def test_rosbags_readers(sample: tuple[Path, dict]) -> None:
    path, written = sample
    with AnyReader([path]) as reader:
        assert reader.duration == max(log for v in written.values() for log, _, _ in v) - reader.start_time + 1
        got: dict[str, list] = {}
        for conn, log, raw in reader.messages():
            got.setdefault(conn.topic, []).append((log, reader.deserialize(raw, conn.msgtype)))
    for topic, items in written.items():
        assert [log for log, _ in got[topic]] == [log for log, _, _ in items]
    for (_, a), (_, _, b) in zip(got['/joint_states'], written['/joint_states']):
        assert a.name == b.name and a.header.frame_id == b.header.frame_id
        np.testing.assert_array_equal(a.position, b.position)
        np.testing.assert_array_equal(a.effort, b.effort)
    with Rosbag2Reader(path) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        assert counts == {t: len(v) for t, v in written.items()}
        assert reader.storage.metadata.custom['delay_control.config'] == json.dumps(CONFIG, sort_keys=True)
        assert reader.ros_distro == 'jazzy'
        assert reader.message_count == sum(len(v) for v in written.values())


def test_mcap_library_view(sample: tuple[Path, dict]) -> None:
    path, written = sample
    with (path / 'run1_0.mcap').open('rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        header = reader.get_header()
        assert header.profile == 'ros2' and header.library.startswith('delay_control.bag')
        summary = reader.get_summary()
        assert summary is not None
        assert {c.compression for c in summary.chunk_indexes} == {'zstd'}
        schemas = {s.name: s for s in summary.schemas.values()}
        assert all(s.encoding == 'ros2msg' for s in schemas.values())
        text = schemas[JS].data.decode()
        assert text.startswith('std_msgs/Header header\n')
        # sections headed by the type as the field names it (rosbag2_cpp, rosbags; what Foxglove looks up)
        assert '\n' + '=' * 80 + '\nMSG: std_msgs/Header\n' in text and 'MSG: std_msgs/msg/' not in text
        assert '=' * 80 + '\nMSG: builtin_interfaces/Time\n' in text
        assert text == message_definition(JS)
        for channel in summary.channels.values():
            assert channel.message_encoding == 'cdr'
            qos = yaml.safe_load(channel.metadata['offered_qos_profiles'])
            assert qos[0]['reliability'] == 'reliable' and qos[0]['depth'] == 10
            assert channel.metadata['topic_type_hash'] == STORE.hash_rihs01(schemas_by_id(summary)[channel.schema_id])
        records = {m.name: m.metadata for m in reader.iter_metadata()}
        assert records['rosbag2']['ROS_DISTRO'] == 'jazzy'  # the key rosbag2_storage_mcap writes
        serialized = yaml.safe_load(records['rosbag2']['serialized_metadata'])
        on_disk = yaml.safe_load((path / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
        assert serialized == on_disk
        assert json.loads(records['delay_control']['delay_control.config']) == CONFIG
        decoded: dict[str, list] = {}
        for _, channel, message, msg in reader.iter_decoded_messages(log_time_order=False):
            decoded.setdefault(channel.topic, []).append((message.log_time, message.publish_time, msg))
    for (log, pub, a), (wlog, wpub, b) in zip(decoded['/joint_states'], written['/joint_states']):
        assert (log, pub) == (wlog, wpub)
        assert list(a.name) == b.name
        np.testing.assert_array_equal(np.asarray(a.position), b.position)
        np.testing.assert_array_equal(np.asarray(a.effort), b.effort)
    cmds = [list(m.data) for _, _, m in decoded['/command']]
    assert cmds == [list(m.data) for _, _, m in written['/command']]


def schemas_by_id(summary) -> dict[int, str]:
    return {sid: s.name for sid, s in summary.schemas.items()}


@pytest.mark.parametrize('compression', [None, 'lz4'])
def test_other_compressions(tmp_path: Path, compression: str | None) -> None:
    written = write_sample_bag(tmp_path / 'bag', n=50, compression=compression)
    bag = open_bag(tmp_path / 'bag')
    assert bag.files[0].compressions == {compression or ''}
    cmd = bag.multi_array('/command')
    np.testing.assert_array_equal(cmd.data, np.stack([m.data for _, _, m in written['/command']]))
    with AnyReader([tmp_path / 'bag']) as reader:
        assert sum(1 for _ in reader.messages()) == sum(len(v) for v in written.values())


def test_info(sample: tuple[Path, dict]) -> None:
    path, written = sample
    info = bag_info(path)
    assert info['message_count'] == sum(len(v) for v in written.values())
    assert {t['name']: t['count'] for t in info['topics']} == {t: len(v) for t, v in written.items()}
    assert info['config'] == CONFIG and not info['truncated'] and info['recovered'] is None
    assert info['compression'] == ['zstd'] and info['ros_distro'] == 'jazzy'
    text = format_info(info)
    assert '/joint_states' in text and 'sensor_msgs/msg/JointState' in text and 'complete' in text
    assert '"delay_s": 0.125' in text


def test_writer_rules(tmp_path: Path) -> None:
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagWriteError, match='exists'):
        BagWriter(tmp_path / 'full')
    with pytest.raises(BagWriteError, match='compression'):
        BagWriter(tmp_path / 'bad', compression='gzip')
    bag = BagWriter(tmp_path / 'ok')
    cid = bag.add_topic('/a', JS, Qos(reliability='best_effort', depth=1))
    assert bag.add_topic('/a', JS) == cid
    with pytest.raises(BagWriteError, match='already has type'):
        bag.add_topic('/a', FMA)
    with pytest.raises(BagWriteError, match='not added'):
        bag.write('/b', 1, b'')
    bag.write(cid, 5, ser(JS, joint_state(5, ['j'], [1.0])))
    assert bag.counts == {'/a': 1}
    bag.close()
    bag.close()
    with pytest.raises(BagWriteError, match='closed'):
        bag.write('/a', 1, b'')
    reread = open_bag(tmp_path / 'ok')
    assert reread.topics['/a'].qos == [Qos(reliability='best_effort', depth=1)]
    assert reread.config is None


def test_idle_topics_are_flushed(tmp_path: Path) -> None:
    # Nothing is written after the first message: the background thread must still flush it.
    bag = BagWriter(tmp_path / 'idle', flush_interval=0.2)
    try:
        bag.add_topic('/a', JS)
        bag.write('/a', 7, ser(JS, joint_state(7, ['j'], [1.0])))
        deadline = time.monotonic() + 5.0
        while time.monotonic() < deadline:
            partial = open_bag(tmp_path / 'idle')
            if partial.message_count == 1:
                break
            time.sleep(0.05)
        assert partial.truncated and partial.message_count == 1
        np.testing.assert_array_equal(partial.joint_states('/a').position, [[1.0]])
    finally:
        bag.close()
    assert not open_bag(tmp_path / 'idle').truncated


def test_write_only_queues_the_writer_thread_compresses_and_writes(tmp_path: Path) -> None:
    """A caller is never held while a chunk is compressed: every MCAP call of the messages is the thread's."""
    import threading

    bag = BagWriter(tmp_path / 'threads', chunk_size=8192)
    calls: list[str] = []
    for name in ('add_message', 'flush'):
        real = getattr(bag._mcap, name)

        def traced(*a, __real=real, **k):
            calls.append(threading.current_thread().name)
            return __real(*a, **k)

        setattr(bag._mcap, name, traced)
    bag.add_topic('/a', JS)
    for i in range(2000):
        bag.write('/a', 10**9 + i * 10**6, ser(JS, joint_state(10**9 + i * 10**6, ['j'], [float(i)])))
    deadline = time.monotonic() + 5.0
    while len(calls) < 2000 + 2 and time.monotonic() < deadline:  # every message, and a chunk flushed or two
        time.sleep(0.01)
    assert not bag._queue and len(calls) >= 2002 and set(calls) == {'bag-write:threads'}, set(calls)
    bag.close()
    back = open_bag(tmp_path / 'threads')
    assert not back.truncated and back.message_count == 2000
    np.testing.assert_array_equal(back.joint_states('/a').position[:, 0], np.arange(2000.0))  # in order


def test_a_producer_faster_than_the_writer_thread_is_held_back(tmp_path: Path) -> None:
    """Offline writers (bench_report's hour) outpace the thread: write() then writes the queue itself."""
    from delay_control.bag.storage import writer

    data = ser(JS, joint_state(1, ['j'], [1.0])) + bytes(4000)  # trailing bytes: the bag stores them as they are
    with BagWriter(tmp_path / 'fast') as bag:
        bag.add_topic('/a', JS)
        most = 0
        for i in range(6 * writer._QUEUE_LIMIT // len(data)):
            bag.write('/a', i + 1, data)
            most = max(most, bag._queued)
    assert most < writer._QUEUE_LIMIT
    assert open_bag(tmp_path / 'fast').message_count == 6 * writer._QUEUE_LIMIT // len(data)


def test_a_failure_of_the_writer_thread_is_raised_by_the_next_call(tmp_path: Path) -> None:
    bag = BagWriter(tmp_path / 'full')
    bag.add_topic('/a', JS)

    def no_space(*_a: object, **_k: object) -> None:
        raise OSError(28, 'No space left on device')

    bag._mcap.add_message = no_space
    bag.write('/a', 1, ser(JS, joint_state(1, ['j'], [1.0])))
    deadline = time.monotonic() + 5.0
    while bag._error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    with pytest.raises(BagWriteError, match='writing failed: OSError.*No space left'):
        bag.write('/a', 2, ser(JS, joint_state(2, ['j'], [2.0])))
    with pytest.raises(BagWriteError, match='No space left'):
        bag.close()


def test_damaged_chunk_in_complete_file(tmp_path: Path) -> None:
    write_sample_bag(tmp_path / 'raw', n=200, compression=None, chunk_size=4096)
    mcap = tmp_path / 'raw' / 'raw_0.mcap'
    with mcap.open('rb') as f:
        chunk = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)[1]
    data = bytearray(mcap.read_bytes())
    data[chunk.chunk_start_offset + chunk.chunk_length - 20] ^= 0xFF  # inside a float of the last message
    mcap.write_bytes(bytes(data))
    open_bag(tmp_path / 'raw').raw('/joint_states')  # not checked by default (like the mcap library)
    with pytest.raises(CorruptBagError, match='CRC'):
        open_bag(tmp_path / 'raw', validate_crcs=True).read_raw(list(open_bag(tmp_path / 'raw').topics))


def test_qos_conversions() -> None:
    v8 = '- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n  deadline: {sec: 0, nsec: 0}\n' \
         '  lifespan: {sec: 1, nsec: 2}\n  liveliness: 1\n  liveliness_lease_duration: {sec: 0, nsec: 0}\n' \
         '  avoid_ros_namespace_conventions: false\n'
    (qos,) = qos_from_yaml(v8)
    want = ('keep_last', 5, 'best_effort', 'transient_local')
    assert (qos.history, qos.depth, qos.reliability, qos.durability) == want
    assert qos.lifespan == (1, 2) and qos.liveliness == 'automatic'
    assert qos_from_yaml(qos_to_yaml([qos])) == [qos]
    assert qos_from_yaml('{not yaml: [') == []

    enum = lambda name: SimpleNamespace(name=name)  # noqa: E731 -- a one-line stand-in for rclpy's objects
    dur = lambda ns: SimpleNamespace(nanoseconds=ns)  # noqa: E731 -- a one-line stand-in for rclpy's objects
    profile = SimpleNamespace(
        history=enum('KEEP_LAST'), depth=3, reliability=enum('BEST_EFFORT'), durability=enum('VOLATILE'),
        deadline=dur(0), lifespan=dur(1_500_000_000), liveliness=enum('AUTOMATIC'),
        liveliness_lease_duration=dur(0), avoid_ros_namespace_conventions=False,
    )
    got = Qos.from_rclpy(profile)
    assert got == Qos(depth=3, reliability='best_effort', lifespan=(1, 500_000_000))
    assert got.deadline == INFINITE
