"""Vectorised decoding gives exactly what rosbags' per-message deserialisation gives."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from bag_testdata import (
    DIAG, FMA, JS, JT, STORE, T0, by_name, diagnostics, joint_state, js_messages, multi_array, ser, stamp_ns,
    trajectory,
)

from delay_control.bag import BagWriter, jazzy_typestore, message_definition, open_bag
from delay_control.bag.messages.cdr import group_layouts
from delay_control.bag.messages.decoders import decode_joint_states, decode_multi_array
from delay_control.bag.messages.schemas import typestore_from_schemas


class CountingStore:
    """Typestore proxy counting per-message fallbacks."""

    def __init__(self, store: Any) -> None:
        self.store = store
        self.fielddefs = store.fielddefs
        self.fallbacks = 0

    def deserialize_cdr(self, data: bytes, msgtype: str) -> Any:
        self.fallbacks += 1
        return self.store.deserialize_cdr(data, msgtype)


def _write(path: Path, topic: str, msgtype: str, items: list[tuple[int, bytes]]) -> None:
    with BagWriter(path, chunk_size=4096) as bag:
        bag.add_topic(topic, msgtype)
        for t, data in items:
            bag.write(topic, t, data)


def _rosbags(raw: Any) -> list[Any]:
    return [STORE.deserialize_cdr(p, raw.msgtype) for p in raw.payloads()]


def test_joint_state_cases(tmp_path: Path) -> None:
    msgs = [m for _, m in js_messages(400)]
    extra = [
        joint_state(T0 + 10**9, ['joint1', 'joint1', 'joint2'], [9.0, 8.0, 7.0]),  # duplicate: first counts
        joint_state(T0 + 2 * 10**9, ['joint2'], [5.0], [6.0], [7.0]),  # joint1 missing
        joint_state(T0 + 3 * 10**9, ['joint1', 'joint2'], [1.0]),  # short position array
        joint_state(T0 + 4 * 10**9, [], []),
        joint_state(T0 + 5 * 10**9, ['jöint1', 'joint2'], [1.0, 2.0], frame_id='ünïcode'),
    ]
    msgs += extra
    _write(tmp_path / 'js', '/js', JS, [(T0 + i, ser(JS, m)) for i, m in enumerate(msgs)])
    bag = open_bag(tmp_path / 'js')
    raw = bag.raw('/js')
    store = CountingStore(bag.typestore)
    for joints in (['joint1', 'joint2'], ['joint2', 'joint1'], ['gripper', 'joint2', 'nope']):
        got = decode_joint_states(raw, store, joints)  # type: ignore[arg-type]
        ref_msgs = _rosbags(raw)
        ref = by_name(ref_msgs, joints, 'name', ('position', 'velocity', 'effort'))
        for key in ('position', 'velocity', 'effort'):
            np.testing.assert_array_equal(getattr(got, key), ref[key], err_msg=key)
        np.testing.assert_array_equal(got.stamp, [stamp_ns(m) for m in ref_msgs])
        assert got.joints == joints
    assert store.fallbacks == 0  # every message above went through the vectorised path
    default = bag.joint_states('/js')
    assert default.joints == ['joint1', 'joint2', 'gripper', 'jöint1']
    assert np.isnan(default.effort[5, 2]) and default.position[5, 2] == 0.5


def test_fallback_gives_identical_results(tmp_path: Path) -> None:
    msgs = [m for _, m in js_messages(120)]
    items = [(T0 + i, ser(JS, m, little_endian=i % 9 != 4)) for i, m in enumerate(msgs)]  # some big-endian
    # Same length, different frame_ids: more layouts than the vectorised path is allowed to try.
    items += [
        (T0 + 1000 + i, ser(JS, joint_state(T0 + i, ['joint1', 'joint2'], [i, -i], frame_id=f'f{i:03d}')))
        for i in range(80)
    ]
    _write(tmp_path / 'fb', '/js', JS, items)
    bag = open_bag(tmp_path / 'fb')
    raw = bag.raw('/js')
    store = CountingStore(bag.typestore)
    got = decode_joint_states(raw, store, ['joint1', 'joint2'])  # type: ignore[arg-type]
    assert store.fallbacks > 0
    ref = by_name(_rosbags(raw), ['joint1', 'joint2'], 'name', ('position', 'velocity', 'effort'))
    for key in ('position', 'velocity', 'effort'):
        np.testing.assert_array_equal(getattr(got, key), ref[key])
    groups = list(group_layouts(raw.data, raw.offsets, raw.lengths, JS, bag.typestore, max_layouts=4))
    assert sorted(np.concatenate([g.rows for g in groups]).tolist()) == list(range(len(raw)))


def test_multi_array(tmp_path: Path) -> None:
    msgs = [multi_array([i, 2 * i, 3 * i], dims=[('rows', 1, 3), ('cols', 3, 3)], offset=1) for i in range(50)]
    msgs += [multi_array([1.5]), multi_array([]), multi_array([np.nan, 4.0, 5.0, 6.0], dims=[('x', 4, 4)])]
    _write(tmp_path / 'ma', '/cmd', FMA, [(T0 + i, ser(FMA, m)) for i, m in enumerate(msgs)])
    bag = open_bag(tmp_path / 'ma')
    raw = bag.raw('/cmd')
    store = CountingStore(bag.typestore)
    got = decode_multi_array(raw, store)  # type: ignore[arg-type]
    assert store.fallbacks == 0
    ref = _rosbags(raw)
    assert got.data.shape == (53, 4)
    for i, m in enumerate(ref):
        np.testing.assert_array_equal(got.data[i, : len(m.data)], m.data)
        assert np.isnan(got.data[i, len(m.data) :]).all()
        assert got.size[i] == len(m.data)
    assert got.dims == [('rows', 1, 3), ('cols', 3, 3)] and got.data_offset == 1


def test_joint_trajectory(tmp_path: Path) -> None:
    names = ['joint1', 'joint2']
    msgs = [
        trajectory(T0 + i, names[::-1] if i % 5 == 0 else names, [{
            'positions': [i, -i], 'velocities': [0.5, 0.25], 'accelerations': [0.0, 1.0], 'tfs': 1_500_000 + i,
        }], frame_id='base' if i % 4 else '')
        for i in range(60)
    ]
    msgs.append(trajectory(T0 + 100, names, []))
    msgs.append(trajectory(T0 + 101, names, [{'positions': [1.0, 2.0], 'tfs': 7}, {'positions': [3.0, 4.0]}]))
    odd = {'positions': [2.0, 9.0, 1.0], 'effort': [0.1, np.nan, 0.3]}
    msgs.append(trajectory(T0 + 102, ['joint2', 'extra', 'joint1'], [odd]))
    _write(tmp_path / 'jt', '/traj', JT, [(T0 + i, ser(JT, m)) for i, m in enumerate(msgs)])
    bag = open_bag(tmp_path / 'jt')
    got = bag.joint_trajectory('/traj', names)
    ref_msgs = _rosbags(bag.raw('/traj'))
    ref = by_name(ref_msgs, names, 'joint_names', ('positions', 'velocities', 'accelerations', 'effort'), point=True)
    for key in ('positions', 'velocities', 'accelerations', 'effort'):
        np.testing.assert_array_equal(getattr(got, key), ref[key], err_msg=key)
    np.testing.assert_array_equal(got.n_points, [len(m.points) for m in ref_msgs])
    tfs = [
        int(m.points[0].time_from_start.sec) * 10**9 + int(m.points[0].time_from_start.nanosec) if m.points else 0
        for m in ref_msgs
    ]
    np.testing.assert_array_equal(got.time_from_start, tfs)
    np.testing.assert_array_equal(got.stamp, [stamp_ns(m) for m in ref_msgs])


def test_diagnostics_and_generic_messages(tmp_path: Path) -> None:
    msgs = [diagnostics(T0 + i, [(i % 3, f's{i}', 'msg', {'k': str(i)})]) for i in range(5)]
    _write(tmp_path / 'dg', '/diag', DIAG, [(T0 + i, ser(DIAG, m)) for i, m in enumerate(msgs)])
    bag = open_bag(tmp_path / 'dg')
    samples = bag.diagnostics('/diag')
    assert [s.status[0].level for s in samples] == [0, 1, 2, 0, 1]
    assert [s.status[0].values for s in samples] == [{'k': str(i)} for i in range(5)]
    generic = list(bag.messages('/diag'))
    assert [g[0] for g in generic] == ['/diag'] * 5 and [g[1] for g in generic] == [T0 + i for i in range(5)]
    assert generic[2][3].status[0].name == 's2'


def test_log_time_order_and_publish_time(tmp_path: Path) -> None:
    with BagWriter(tmp_path / 'ord', chunk_size=2048) as bag:
        bag.add_topic('/js', JS)
        order = [5, 1, 3, 2, 4, 0] * 20
        for k, i in enumerate(order):
            t = T0 + i * 10**6 + k
            bag.write('/js', t, ser(JS, joint_state(t, ['a'], [float(t - T0)])), publish_time_ns=t - 7)
    js = open_bag(tmp_path / 'ord').joint_states('/js')
    assert (np.diff(js.log_time) >= 0).all()
    np.testing.assert_array_equal(js.publish_time, js.log_time - 7)
    np.testing.assert_array_equal(js.position[:, 0], js.log_time - T0)


@pytest.mark.parametrize('n', [1, 2])
def test_tiny_topics(tmp_path: Path, n: int) -> None:
    _write(tmp_path / 't', '/js', JS, [(T0 + i, ser(JS, joint_state(T0, ['a', 'b'], [1.0, 2.0]))) for i in range(n)])
    js = open_bag(tmp_path / 't').joint_states('/js')
    np.testing.assert_array_equal(js.position, [[1.0, 2.0]] * n)


def test_bags_of_the_earlier_schema_form_still_decode() -> None:
    """Bags written before the schema fix head sections 'MSG: std_msgs/msg/Header' after a blank line."""
    js = 'sensor_msgs/msg/JointState'
    text = message_definition(js)
    assert 'MSG: std_msgs/Header\n' in text
    old = re.sub(r'^MSG: (\w+)/(\w+)$', r'MSG: \1/msg/\2', text, flags=re.MULTILINE).replace('\n===', '\n\n===')
    assert 'MSG: std_msgs/msg/Header' in old and old != text
    store = typestore_from_schemas([(js, 'ros2msg', old)])
    jazzy = jazzy_typestore()
    T = jazzy.types
    msg = T[js](header=T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](sec=1, nanosec=2), frame_id='f'),
                name=['a'], position=np.array([1.5]), velocity=np.array([0.0]), effort=np.array([0.0]))
    back = store.deserialize_cdr(jazzy.serialize_cdr(msg, js), js)
    assert back.name == ['a'] and back.position[0] == 1.5 and back.header.stamp.nanosec == 2
