"""Bad inputs give clear errors; bags written by rosbags read like our own."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from bag_testdata import FMA, JS, STORE, T0, joint_state, multi_array, ser
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as RosbagsWriter
from rosbags.typesys.stores.ros2_jazzy import std_msgs__msg__String as String

from delay_control.core.errors import DelayControlError

from delay_control.bag import (
    BagWriter, CorruptBagError, EmptyBagError, NotABagError, TopicNotFoundError,
    UnknownTypeError, UnsupportedBagError, bag_info, format_info, open_bag, recover_bag,
)


def test_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(NotABagError, match='does not exist'):
        open_bag(tmp_path / 'missing')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(NotABagError, match='no metadata.yaml and no .mcap'):
        open_bag(tmp_path / 'empty')
    fake = tmp_path / 'fake.mcap'
    fake.write_bytes(b'this is not mcap at all')
    with pytest.raises(NotABagError, match='bad magic'):
        open_bag(fake)
    (tmp_path / 'meta').mkdir()
    (tmp_path / 'meta' / 'metadata.yaml').write_text('just: text\n')
    with pytest.raises(NotABagError, match='rosbag2_bagfile_information'):
        open_bag(tmp_path / 'meta')
    (tmp_path / 'sql').mkdir()
    (tmp_path / 'sql' / 'sql_0.db3').write_bytes(b'')
    with pytest.raises(UnsupportedBagError, match='sqlite3'):
        open_bag(tmp_path / 'sql')
    assert issubclass(NotABagError, DelayControlError)


@pytest.fixture
def small_bag(tmp_path: Path) -> Path:
    path = tmp_path / 'small'
    with BagWriter(path) as bag:
        bag.add_topic('/js', JS)
        bag.add_topic('/chatter', 'std_msgs/msg/String')
        bag.add_topic('/cmd', FMA)
        bag.write('/js', T0, ser(JS, joint_state(T0, ['a'], [1.0])))
        bag.write('/chatter', T0 + 1, ser('std_msgs/msg/String', String(data='hi')))
        bag.write('/cmd', T0 + 2, ser(FMA, multi_array([1.0])))
    return path


def test_missing_topic_names_it_and_lists_topics(small_bag: Path) -> None:
    bag = open_bag(small_bag)
    with pytest.raises(TopicNotFoundError) as err:
        bag.joint_states('/joint_state')
    text = str(err.value)
    assert "'/joint_state'" in text and '/js (sensor_msgs/msg/JointState)' in text and '/chatter' in text
    assert isinstance(err.value, KeyError)


def test_unknown_type_for_decoder(small_bag: Path) -> None:
    bag = open_bag(small_bag)
    with pytest.raises(UnknownTypeError, match='no array decoder for message type std_msgs/msg/String'):
        bag.decode('/chatter')
    wrong = 'has type std_msgs/msg/Float64MultiArray, not sensor_msgs/msg/JointState'
    with pytest.raises(UnknownTypeError, match=wrong):
        bag.joint_states('/cmd')
    assert [m.data for _, _, _, m in bag.messages('/chatter')] == ['hi']
    with pytest.raises(UnknownTypeError, match='unknown to the typestore'):
        BagWriter(small_bag.parent / 'w').add_topic('/x', 'my_msgs/msg/Nope')


def test_empty_bag(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'empty') as bag:
        bag.add_topic('/js', JS)
    opened = open_bag(tmp_path / 'empty')
    assert opened.message_count == 0 and list(opened.topics) == ['/js'] and not opened.truncated
    with pytest.raises(EmptyBagError, match='holds no messages'):
        opened.joint_states('/js')
    assert 'Messages:          0' in format_info(bag_info(opened))


def test_replaced_file_is_detected(small_bag: Path) -> None:
    bag = open_bag(small_bag)
    mcap = small_bag / 'small_0.mcap'
    mcap.rename(small_bag / 'old.bin')
    mcap.write_bytes((small_bag / 'old.bin').read_bytes())
    with pytest.raises(CorruptBagError, match='open the bag again'):
        bag.raw('/js')


def _rosbags_bag(path: Path, n: int = 250) -> list[tuple[int, object]]:
    written = []
    with RosbagsWriter(path, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        js = writer.add_connection('/joint_states', JS, typestore=STORE)
        cmd = writer.add_connection('/cmd', FMA, typestore=STORE)
        for i in range(n):
            names = ['j2', 'j1'] if i % 4 == 0 else ['j1', 'j2']
            msg = joint_state(T0 + i, names, [i, -i] if names[0] == 'j1' else [-i, i], [0.5, 0.25])
            writer.write(js, T0 + i * 1000, ser(JS, msg))
            writer.write(cmd, T0 + i * 1000 + 1, ser(FMA, multi_array([i])))
            written.append((T0 + i * 1000, msg))
    return written


def test_rosbags_written_bag(tmp_path: Path) -> None:
    path = tmp_path / 'foreign'
    written = _rosbags_bag(path)
    bag = open_bag(path)
    assert bag.files[0].library.startswith('rosbags') and bag.files[0].profile == 'ros2'
    assert {t: i.message_count for t, i in bag.topics.items()} == {'/joint_states': 250, '/cmd': 250}
    assert bag.topics['/joint_states'].msgtype == JS
    js = bag.joint_states('/joint_states', ['j1', 'j2'])
    np.testing.assert_array_equal(js.position[:, 0], np.arange(250))
    np.testing.assert_array_equal(js.position[:, 1], -np.arange(250))
    np.testing.assert_array_equal(js.log_time, [t for t, _ in written])
    assert bag.config is None and not bag.truncated
    assert bag.start_ns == T0 and bag.end_ns == T0 + 249 * 1000 + 1

    # Without metadata.yaml, and as a single file, it reads the same.
    (path / 'metadata.yaml').unlink()
    for target in (path, path / 'foreign.mcap'):
        again = open_bag(target)
        np.testing.assert_array_equal(again.joint_states('/joint_states', ['j1', 'j2']).position, js.position)
    np.testing.assert_array_equal(open_bag(path, force_scan=True).multi_array('/cmd').data[:, 0], np.arange(250))


def test_rosbags_written_bag_cut_short(tmp_path: Path) -> None:
    path = tmp_path / 'foreign_cut'
    _rosbags_bag(path, n=12000)
    (path / 'metadata.yaml').unlink()
    mcap = path / 'foreign_cut.mcap'
    with mcap.open('r+b') as f:
        f.truncate(mcap.stat().st_size * 2 // 3)
    bag = open_bag(path)
    assert bag.truncated and 0 < bag.message_count < 24000
    js = bag.joint_states('/joint_states', ['j1', 'j2'])
    np.testing.assert_array_equal(js.position[:, 0], np.arange(len(js)))
    report = recover_bag(path)
    assert report.messages == bag.message_count
    assert not open_bag(path).truncated


NO_ROS = '''
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in {'rclpy', 'rosbag2_py', 'rclcpp'}:
            raise ImportError('ROS import attempted: ' + name)
sys.meta_path.insert(0, Block())
sys.path.insert(0, sys.argv[1])
from delay_control.bag import BagWriter, open_bag, recover_bag, serialize, new_message
with BagWriter(sys.argv[2]) as bag:
    bag.add_topic('/s', 'std_msgs/msg/Float64MultiArray')
    layout = new_message('std_msgs/msg/MultiArrayLayout', dim=[], data_offset=0)
    msg = new_message('std_msgs/msg/Float64MultiArray', layout=layout, data=__import__('numpy').ones(2))
    bag.write('/s', 1, serialize('std_msgs/msg/Float64MultiArray', msg))
print(open_bag(sys.argv[2]).multi_array('/s').data.tolist())
'''


def test_no_ros_needed(tmp_path: Path) -> None:
    repo = Path(__file__).resolve().parents[2]
    out = subprocess.run(
        [sys.executable, '-c', NO_ROS, str(repo), str(tmp_path / 'noros')], capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == '[[1.0, 1.0]]'
