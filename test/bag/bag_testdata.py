"""Message builders and reference decoders for the bag tests (all data made in the tests)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.bag import BagWriter, jazzy_typestore, serialize

STORE = jazzy_typestore()
T = STORE.types
JS = 'sensor_msgs/msg/JointState'
FMA = 'std_msgs/msg/Float64MultiArray'
JT = 'trajectory_msgs/msg/JointTrajectory'
DIAG = 'diagnostic_msgs/msg/DiagnosticArray'
T0 = 1_700_000_000_000_000_000


def header(stamp_ns: int, frame_id: str = '') -> Any:
    """std_msgs/Header with a stamp in ns."""
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9), frame_id=frame_id
    )


def joint_state(
    stamp_ns: int,
    names: Sequence[str],
    position: Sequence[float],
    velocity: Sequence[float] = (),
    effort: Sequence[float] = (),
    frame_id: str = '',
) -> Any:
    """sensor_msgs/JointState."""
    return T[JS](
        header=header(stamp_ns, frame_id),
        name=list(names),
        position=np.asarray(position, dtype=np.float64),
        velocity=np.asarray(velocity, dtype=np.float64),
        effort=np.asarray(effort, dtype=np.float64),
    )


def multi_array(data: Sequence[float], dims: Sequence[tuple[str, int, int]] = (), offset: int = 0) -> Any:
    """std_msgs/Float64MultiArray."""
    layout = T['std_msgs/msg/MultiArrayLayout'](
        dim=[T['std_msgs/msg/MultiArrayDimension'](label=lab, size=s, stride=st) for lab, s, st in dims],
        data_offset=offset,
    )
    return T[FMA](layout=layout, data=np.asarray(data, dtype=np.float64))


def trajectory(stamp_ns: int, names: Sequence[str], points: Sequence[dict[str, Any]], frame_id: str = '') -> Any:
    """trajectory_msgs/JointTrajectory; points given as dicts of arrays and 'tfs' (ns)."""
    pts = [
        T['trajectory_msgs/msg/JointTrajectoryPoint'](
            positions=np.asarray(p.get('positions', ()), dtype=np.float64),
            velocities=np.asarray(p.get('velocities', ()), dtype=np.float64),
            accelerations=np.asarray(p.get('accelerations', ()), dtype=np.float64),
            effort=np.asarray(p.get('effort', ()), dtype=np.float64),
            time_from_start=T['builtin_interfaces/msg/Duration'](
                sec=p.get('tfs', 0) // 10**9, nanosec=p.get('tfs', 0) % 10**9
            ),
        )
        for p in points
    ]
    return T[JT](header=header(stamp_ns, frame_id), joint_names=list(names), points=pts)


def diagnostics(stamp_ns: int, statuses: Sequence[tuple[int, str, str, dict[str, str]]]) -> Any:
    """diagnostic_msgs/DiagnosticArray from (level, name, message, values)."""
    status = [
        T['diagnostic_msgs/msg/DiagnosticStatus'](
            level=level, name=name, message=message, hardware_id='hw',
            values=[T['diagnostic_msgs/msg/KeyValue'](key=k, value=v) for k, v in values.items()],
        )
        for level, name, message, values in statuses
    ]
    return T[DIAG](header=header(stamp_ns), status=status)


def ser(msgtype: str, msg: Any, *, little_endian: bool = True) -> bytes:
    """Serialise with rosbags (optionally big-endian, to exercise the fallback)."""
    if little_endian:
        return serialize(msgtype, msg)
    return bytes(STORE.serialize_cdr(msg, msgtype, little_endian=False))


def by_name(
    msgs: Sequence[Any], joints: Sequence[str], names_attr: str, arrays: Sequence[str], point: bool = False
) -> dict[str, np.ndarray]:
    """Reference: resolve per-message arrays to columns by joint name, written independently."""
    out = {a: np.full((len(msgs), len(joints)), np.nan) for a in arrays}
    for i, msg in enumerate(msgs):
        names = list(getattr(msg, names_attr))
        if point and not msg.points:
            continue
        src = msg.points[0] if point else msg
        for j, joint in enumerate(joints):
            if joint not in names:
                continue
            k = names.index(joint)
            for a in arrays:
                values = getattr(src, a)
                if k < len(values):
                    out[a][i, j] = values[k]
    return out


def stamp_ns(msg: Any) -> int:
    """Header stamp in ns."""
    return int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)


def js_messages(n: int = 300) -> list[tuple[int, Any]]:
    """A varied JointState stream: reorders, an extra joint with NaN effort, frame_ids, gaps."""
    out = []
    for i in range(n):
        t = T0 + i * 1_000_000
        q = [math.sin(i / 10), math.cos(i / 10)]
        if i % 7 == 3:
            msg = joint_state(t, ['joint2', 'joint1'], q[::-1], [0.2, 0.1], [2.0, 1.0])
        elif i % 11 == 5:
            names = ['joint1', 'gripper', 'joint2']
            msg = joint_state(t, names, [q[0], 0.5, q[1]], [0.1, 0.0, 0.2], [1.0, np.nan, 2.0])
        elif i % 13 == 6:
            msg = joint_state(t, ['joint1', 'joint2'], q, frame_id='a_rather_long_frame_identifier/base_link')
        elif i % 17 == 8:
            msg = joint_state(t, ['joint1', 'joint2'], q, [], [])  # no velocity/effort
        else:
            msg = joint_state(t, ['joint1', 'joint2'], q, [0.1 * i, 0.2], [1.0, 2.0])
        out.append((t, msg))
    return out


CONFIG = {'experiment': 'unit-test', 'delay_s': 0.125, 'gains': {'kp': [10.0, 12.5], 'kd': 1.5}}


def write_sample_bag(
    path: Path, *, n: int = 300, compression: str | None = 'zstd', chunk_size: int = 1 << 20
) -> dict[str, list[tuple[int, int, Any]]]:
    """Write a bag with four topics; return topic -> [(log_ns, publish_ns, msg)]."""
    topics = ('/joint_states', '/command', '/trajectory', '/diagnostics')
    written: dict[str, list[tuple[int, int, Any]]] = {t: [] for t in topics}
    with BagWriter(path, config=CONFIG, compression=compression, chunk_size=chunk_size) as bag:
        bag.add_topic('/joint_states', JS)
        bag.add_topic('/command', FMA)
        bag.add_topic('/trajectory', JT)
        bag.add_topic('/diagnostics', DIAG)
        for i, (t, msg) in enumerate(js_messages(n)):
            pub = t - 50_000
            bag.write('/joint_states', t + 100_000, ser(JS, msg), publish_time_ns=pub)
            written['/joint_states'].append((t + 100_000, pub, msg))
            cmd = multi_array([i * 0.5, -i * 0.25], dims=[('joints', 2, 2)])
            bag.write('/command', t + 200_000, ser(FMA, cmd))
            written['/command'].append((t + 200_000, t + 200_000, cmd))
            if i % 3 == 0:
                point = {'positions': [i, -i], 'velocities': [1.0, 2.0], 'tfs': 2_000_000}
                traj = trajectory(t, ['joint1', 'joint2'], [point])
                bag.write('/trajectory', t + 300_000, ser(JT, traj))
                written['/trajectory'].append((t + 300_000, t + 300_000, traj))
            if i % 100 == 0:
                diag = diagnostics(t, [(0, 'delay', 'ok', {'delay_ms': str(i)}), (1, 'plant', 'slow', {})])
                bag.write('/diagnostics', t + 400_000, ser(DIAG, diag))
                written['/diagnostics'].append((t + 400_000, t + 400_000, diag))
    return written
