"""The hot path's CDR codecs against rosbags' serializer, the reference for rosbag2's encoding (no ROS)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from delay_control import wire

TS = get_typestore(Stores.ROS2_JAZZY)
JS, JT, FA = 'sensor_msgs/msg/JointState', 'trajectory_msgs/msg/JointTrajectory', 'std_msgs/msg/Float64MultiArray'


def _stamp(ns: int):
    return TS.types['builtin_interfaces/msg/Time'](sec=ns // 10**9, nanosec=ns % 10**9)


def _header(ns: int, frame: str = ''):
    return TS.types['std_msgs/msg/Header'](stamp=_stamp(ns), frame_id=frame)


def _joint_state(ns, names, pos, vel, eff, frame=''):
    return TS.types[JS](header=_header(ns, frame), name=list(names), position=np.array(pos, dtype=np.float64),
                        velocity=np.array(vel, dtype=np.float64), effort=np.array(eff, dtype=np.float64))


def test_joint_state_encoder_is_read_back_by_rosbags() -> None:
    enc = wire.JointStateEncoder(['joint1', 'joint2'])
    data = enc.encode(1_234_567_890_123, (0.1, -0.2), (1.5, 2.5), (3.0, -4.0))
    msg = TS.deserialize_cdr(data, JS)
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1234, 567_890_123)
    assert msg.header.frame_id == '' and list(msg.name) == ['joint1', 'joint2']
    assert msg.position.tolist() == [0.1, -0.2] and msg.velocity.tolist() == [1.5, 2.5]
    assert msg.effort.tolist() == [3.0, -4.0]
    # the encoder reuses its buffer: a second message does not alter the first's bytes
    enc.encode(5, (9.0, 9.0), (9.0, 9.0), (9.0, 9.0))
    assert TS.deserialize_cdr(data, JS).position.tolist() == [0.1, -0.2]


@pytest.mark.parametrize('names,vel', [(['joint2', 'gripper', 'joint1'], []), (['a'], [0.5]), ([], [])])
def test_joint_state_decoder_reads_what_rosbags_writes(names: list[str], vel: list[float]) -> None:
    pos = [0.25 * (i + 1) for i in range(len(names))]
    eff = [math.nan] * len(names)
    data = bytes(TS.serialize_cdr(_joint_state(7_000_000_042, names, pos, vel, eff, frame='base_link'), JS))
    got = wire.decode_joint_state(data)
    assert got.stamp_ns == 7_000_000_042 and got.name == tuple(names)
    assert got.position == tuple(pos) and got.velocity == tuple(vel)
    assert len(got.effort) == len(names) and all(math.isnan(e) for e in got.effort)


def test_trajectory_round_trip_through_rosbags() -> None:
    data = wire.TrajectoryEncoder(['joint1', 'joint2']).encode(3 * 10**9 + 5, (0.1, 0.2), (0.3, 0.4), (0.5, 0.6))
    msg = TS.deserialize_cdr(data, JT)
    assert list(msg.joint_names) == ['joint1', 'joint2'] and len(msg.points) == 1
    p = msg.points[0]
    assert p.positions.tolist() == [0.1, 0.2] and p.velocities.tolist() == [0.3, 0.4]
    assert p.accelerations.tolist() == [0.5, 0.6] and p.effort.tolist() == [0.0, 0.0]
    assert (p.time_from_start.sec, p.time_from_start.nanosec) == (0, 0)
    back = wire.decode_trajectory(bytes(TS.serialize_cdr(msg, JT)))
    assert back == wire.TrajectoryMsg(3 * 10**9 + 5, ('joint1', 'joint2'), 1, (0.1, 0.2), (0.3, 0.4))


def test_float64_array_round_trip_with_a_layout() -> None:
    data = wire.Float64ArrayEncoder(2).encode((1.5, -2.5))
    assert TS.deserialize_cdr(data, FA).data.tolist() == [1.5, -2.5]
    dim = TS.types['std_msgs/msg/MultiArrayDimension'](label='joints', size=3, stride=3)
    layout = TS.types['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    msg = TS.types[FA](layout=layout, data=np.array([1.0, 2.0, 3.0]))
    assert wire.decode_float64_array(bytes(TS.serialize_cdr(msg, FA))) == (1.0, 2.0, 3.0)
    empty = TS.types[FA](layout=TS.types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0),
                         data=np.array([], dtype=np.float64))
    assert wire.decode_float64_array(bytes(TS.serialize_cdr(empty, FA))) == ()


def test_decode_stamp_reads_a_clock_and_a_header_as_rosbags_writes_them() -> None:
    clock_type = 'rosgraph_msgs/msg/Clock'
    clock = TS.serialize_cdr(TS.types[clock_type](clock=_stamp(2_000_000_001)), clock_type)
    assert wire.decode_stamp(clock) == 2_000_000_001
    assert wire.encode_clock(2_000_000_001) == clock  # the plant's /clock, byte for byte rosbags'
    js = TS.serialize_cdr(_joint_state(987_654_321_012, ['a'], [1.0], [], []), JS)
    assert wire.decode_stamp(js) == 987_654_321_012
    with pytest.raises(wire.WireError):
        wire.decode_stamp(clock[:11])
    with pytest.raises(wire.WireError):
        wire.decode_stamp(TS.serialize_cdr(TS.types[clock_type](clock=_stamp(5)), clock_type, little_endian=False))


def test_malformed_bytes_are_refused_not_misread() -> None:
    good = bytes(TS.serialize_cdr(_joint_state(1, ['joint1', 'joint2'], [1.0, 2.0], [3.0, 4.0], [0.0, 0.0]), JS))
    for cut in range(len(good) - 1, 0, -7):  # every truncation is an error, never a short read
        with pytest.raises(wire.WireError):
            wire.decode_joint_state(good[:cut])
    with pytest.raises(wire.WireError, match='little-endian'):
        wire.decode_joint_state(bytes(TS.serialize_cdr(TS.deserialize_cdr(good, JS), JS, little_endian=False)))
    huge = bytearray(good)
    huge[20:24] = (2**31).to_bytes(4, 'little')  # name count far beyond the buffer
    with pytest.raises(wire.WireError):
        wire.decode_joint_state(bytes(huge))
    with pytest.raises(wire.WireError):
        wire.decode_float64_array(b'\x00\x01\x00\x00\x00\x00\x00\x00\x00\x00\x00\x00\x05\x00\x00\x00')


def test_the_stream_decoder_equals_the_full_decoder_whatever_the_stream_does() -> None:
    """The learnt layout is used only while the bytes before the numbers and the counts are the same."""
    rng = np.random.default_rng(1)
    dec = wire.JointStateDecoder()
    shapes = [(['joint1', 'joint2'], 2, 2), (['joint2', 'gripper', 'joint1'], 3, 0), (['joint1', 'joint2'], 2, 0),
              (['joint1', 'jointX'], 2, 2), (['a', 'b'], 1, 2)]
    for k in range(300):
        names, nv, ne = shapes[int(rng.integers(len(shapes)))] if k % 7 == 0 or k < 2 else shapes[0]
        pos = rng.normal(size=len(names)).tolist()
        data = bytes(TS.serialize_cdr(_joint_state(int(rng.integers(2**40)), names, pos, rng.normal(size=nv).tolist(),
                                                   rng.normal(size=ne).tolist()), JS))
        assert dec.decode(data) == wire.decode_joint_state(data)
    with pytest.raises(wire.WireError):
        dec.decode(data[:-9])



def _trajectory(ns, names, points):
    pt = TS.types['trajectory_msgs/msg/JointTrajectoryPoint']
    dur = TS.types['builtin_interfaces/msg/Duration']
    return TS.types[JT](header=_header(ns), joint_names=list(names), points=[
        pt(positions=np.array(p, dtype=np.float64), velocities=np.array(v, dtype=np.float64),
           accelerations=np.array(a, dtype=np.float64), effort=np.zeros(0), time_from_start=dur(sec=k, nanosec=0))
        for k, (p, v, a) in enumerate(points)])


def test_the_trajectory_stream_decoder_equals_the_full_decoder_whatever_the_stream_does() -> None:
    """As for joint states: other names, counts, point counts and lengths are each decoded in full."""
    rng = np.random.default_rng(2)
    dec = wire.TrajectoryDecoder()
    shapes = [(['joint1', 'joint2'], 2, 2, 1), (['joint2', 'joint1'], 2, 2, 1), (['joint1', 'joint2'], 2, 0, 1),
              (['joint1', 'joint2'], 2, 2, 3), (['joint1', 'joint2'], 2, 2, 0), (['a', 'bcdefghij', 'c'], 3, 1, 1)]
    for k in range(300):
        names, nv, na, npts = shapes[int(rng.integers(len(shapes)))] if k % 5 == 0 or k < 2 else shapes[0]
        points = [(rng.normal(size=len(names)).tolist(), rng.normal(size=nv).tolist(), rng.normal(size=na).tolist())
                  for _ in range(npts)]
        data = bytes(TS.serialize_cdr(_trajectory(int(rng.integers(2**40)), names, points), JT))
        assert dec.decode(data) == wire.decode_trajectory(data)
    with pytest.raises(wire.WireError):
        dec.decode(data[:20])

DA = 'diagnostic_msgs/msg/DiagnosticArray'


@pytest.mark.parametrize('statuses', [
    [wire.DiagnosticStatusMsg(0, 'plant_sim: arm simulation', 'running', '/plant_sim',
                              tuple(wire.KeyValue(f'key_{i}', f'{i * 1.25:.6g}') for i in range(37)))],
    [wire.DiagnosticStatusMsg(2, 'a', '', '', ()), wire.DiagnosticStatusMsg(3, 'bc', 'stale ü', 'x',
                                                                               (wire.KeyValue('', 'v'),))],
    [],
])
def test_diagnostics_encoder_writes_rosbags_bytes(statuses) -> None:
    """Byte for byte what rosbags serializes: every length and padding of its strings and sequences."""
    T = TS.types
    ref = T[DA](header=_header(1_797_000_000_123_456_789), status=[
        T['diagnostic_msgs/msg/DiagnosticStatus'](
            level=s.level, name=s.name, message=s.message, hardware_id=s.hardware_id,
            values=[T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in s.values]) for s in statuses])
    data = wire.encode_diagnostics(1_797_000_000_123_456_789, statuses)
    assert data == bytes(TS.serialize_cdr(ref, DA))
    back = TS.deserialize_cdr(data, DA)
    assert [(s.level, s.name, s.message, s.hardware_id, [(kv.key, kv.value) for kv in s.values])
            for s in back.status] == [(s.level, s.name, s.message, s.hardware_id, list(s.values)) for s in statuses]


def test_diagnostics_encoder_refuses_a_level_that_is_no_byte() -> None:
    with pytest.raises(ValueError, match='level 256'):
        wire.encode_diagnostics(0, [wire.DiagnosticStatusMsg(256, 'a', '', '', ())])
