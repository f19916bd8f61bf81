"""Topic decoders: whole topics to numpy arrays.

Each decoder turns a group of alike messages (see :mod:`.cdr`) into a *part*; messages the vectorised
path does not take are deserialised one by one with rosbags and turned into parts of one row by the
same rules. The parts are then assembled, so both paths give identical results. Joint-indexed results
are resolved **by name**: column ``j`` of ``position`` is joint ``joints[j]`` whatever the order of names
in each message; joints a message does not list, or lists without a value (short or empty arrays), are
NaN; extra joints are ignored; of duplicate names the first counts.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from ..errors import DecodeError, UnknownTypeError
from .cdr import Group, Layout, group_layouts
from .results import (
    DiagnosticsSample,
    DiagnosticStatusRecord,
    JointStateArrays,
    JointTrajectoryArrays,
    MultiArrayArrays,
)

if TYPE_CHECKING:
    from collections.abc import Callable, Sequence

    from rosbags.typesys.store import Typestore

    from ..storage.records import RawMessages

JOINT_STATE = 'sensor_msgs/msg/JointState'
MULTI_ARRAY = 'std_msgs/msg/Float64MultiArray'
TRAJECTORY = 'trajectory_msgs/msg/JointTrajectory'
DIAGNOSTICS = 'diagnostic_msgs/msg/DiagnosticArray'
_NS = 1_000_000_000


@dataclass
class _Part:
    rows: np.ndarray
    names: list[str] = field(default_factory=list)
    arrays: dict[str, np.ndarray] = field(default_factory=dict)
    scalars: dict[str, np.ndarray] = field(default_factory=dict)
    extra: dict[str, Any] = field(default_factory=dict)


def _stamp(sec: np.ndarray, nanosec: np.ndarray) -> np.ndarray:
    return np.asarray(sec, dtype=np.int64) * _NS + np.asarray(nanosec, dtype=np.int64)


def _layout_time(layout: Layout, matrix: np.ndarray, path: str) -> np.ndarray:
    # A builtin_interfaces Time (or Duration) field of every message of a group, in int64 ns.
    return _stamp(layout.values(matrix, f'{path}.sec'), layout.values(matrix, f'{path}.nanosec'))


def _msg_time(t: Any) -> np.ndarray:
    # The same for one deserialised message: a one-element array.
    return _stamp(np.array([t.sec]), np.array([t.nanosec]))


def _group(g: Group) -> tuple[Layout, np.ndarray]:
    # The layout and byte matrix of a group that has a layout (the only ones the decoders get).
    assert g.layout is not None and g.matrix is not None
    return g.layout, g.matrix


def _leaf(layout: Layout, matrix: np.ndarray, path: str) -> np.ndarray:
    # A sequence that is absent in this layout (e.g. no trajectory point) has no columns.
    if path in layout.fields:
        return layout.values(matrix, path)
    return np.zeros((matrix.shape[0], 0))


def _parts(
    raw: RawMessages,
    typestore: Typestore,
    from_layout: Callable[[Group], _Part],
    from_msg: Callable[[Any], _Part],
) -> list[_Part]:
    parts: list[_Part] = []
    groups = group_layouts(raw.data, raw.offsets, raw.lengths, raw.msgtype, typestore)
    for group in groups:
        if group.layout is not None:
            parts.append(from_layout(group))
            continue
        for row in group.rows.tolist():
            try:
                msg = typestore.deserialize_cdr(raw.payload(row), raw.msgtype)
            except Exception as exc:
                msg = (
                    f'message {row} of topic {raw.topic} ({raw.msgtype}, log time {int(raw.log_time[row])} ns) '
                    f'does not deserialise: {exc}'
                )
                raise DecodeError(msg) from exc
            part = from_msg(msg)
            part.rows = np.array([row], dtype=np.int64)
            parts.append(part)
    return parts


def _joint_order(parts: Sequence[_Part], joints: Sequence[str] | None) -> list[str]:
    if joints is not None:
        return list(joints)
    order: dict[str, None] = {}
    for part in sorted(parts, key=lambda p: int(p.rows.min())):
        order.update(dict.fromkeys(part.names))
    return list(order)


def _by_name(parts: Sequence[_Part], n: int, joints: list[str], arrays: Sequence[str]) -> dict[str, np.ndarray]:
    column = {name: j for j, name in enumerate(joints)}
    out = {a: np.full((n, len(joints)), np.nan) for a in arrays}
    for part in parts:
        src: list[int] = []
        dst: list[int] = []
        seen: set[str] = set()
        for k, name in enumerate(part.names):
            if name in column and name not in seen:
                seen.add(name)
                src.append(k)
                dst.append(column[name])
        every_row = part.rows.size == n  # rows are unique, so this part is the whole topic
        for a in arrays:
            values = part.arrays[a]
            pairs = [(s, d) for s, d in zip(src, dst) if s < values.shape[1]]
            if not pairs:
                continue
            s_idx, d_idx = (list(x) for x in zip(*pairs))
            if every_row:
                out[a][:, d_idx] = values[:, s_idx]
            else:
                out[a][np.ix_(part.rows, d_idx)] = values[:, s_idx]
    return out


def _scalars(parts: Sequence[_Part], n: int, name: str, dtype: type = np.int64) -> np.ndarray:
    out = np.zeros(n, dtype=dtype)
    for part in parts:
        out[part.rows] = part.scalars[name]
    return out


def _check_type(raw: RawMessages, msgtype: str, typestore: Typestore) -> None:
    if raw.msgtype != msgtype:
        msg = f'topic {raw.topic} has type {raw.msgtype}, not {msgtype}'
        raise UnknownTypeError(msg)
    if msgtype not in typestore.fielddefs:
        msg = f'type {msgtype} of topic {raw.topic} has no definition (none in the bag, none in the typestore)'
        raise UnknownTypeError(msg)


# -- sensor_msgs/msg/JointState -------------------------------------------------

_JS_ARRAYS = ('position', 'velocity', 'effort')


def decode_joint_states(
    raw: RawMessages, typestore: Typestore, joints: Sequence[str] | None = None
) -> JointStateArrays:
    """Decode a JointState topic to ``(N, J)`` arrays with columns resolved by joint name.

    Args:
        raw: The topic's messages.
        typestore: Typestore holding the bag's definitions.
        joints: Joint names for the columns; default all, in order of first appearance.

    Raises:
        UnknownTypeError: The topic is not JointState.
        DecodeError: A message is malformed.
    """
    _check_type(raw, JOINT_STATE, typestore)

    def from_layout(g: Group) -> _Part:
        lay, m = _group(g)
        arrays = {a: _leaf(lay, m, a) for a in _JS_ARRAYS}
        return _Part(g.rows, lay.string_seqs.get('name', []), arrays, {'stamp': _layout_time(lay, m, 'header.stamp')})

    def from_msg(msg: Any) -> _Part:
        arrays = {a: np.asarray(getattr(msg, a), dtype=np.float64).reshape(1, -1) for a in _JS_ARRAYS}
        return _Part(np.zeros(0, dtype=np.int64), list(msg.name), arrays, {'stamp': _msg_time(msg.header.stamp)})

    parts = _parts(raw, typestore, from_layout, from_msg)
    names = _joint_order(parts, joints)
    n = len(raw)
    arrays = _by_name(parts, n, names, _JS_ARRAYS)
    return JointStateArrays(
        raw.topic, names, raw.log_time, raw.publish_time, _scalars(parts, n, 'stamp'), **arrays
    )


# -- trajectory_msgs/msg/JointTrajectory ------------------------------------------

_JT_ARRAYS = ('positions', 'velocities', 'accelerations', 'effort')


#: Name of column ``i`` of a JointTrajectory whose ``joint_names`` is empty; readers that know the
#: joints (a stored configuration's ``joint_names``) put the real names in their place.
POSITIONAL = '#{}'


def decode_joint_trajectory(
    raw: RawMessages, typestore: Typestore, joints: Sequence[str] | None = None
) -> JointTrajectoryArrays:
    """Decode the first point of each JointTrajectory message, columns by joint name.

    Raises:
        UnknownTypeError: The topic is not JointTrajectory.
        DecodeError: A message is malformed.
    """
    _check_type(raw, TRAJECTORY, typestore)

    def from_layout(g: Group) -> _Part:
        lay, m = _group(g)
        rows = m.shape[0]
        npts = lay.seq_counts.get('points', 0)
        tfs = _layout_time(lay, m, 'points[0].time_from_start') if npts else np.zeros(rows, dtype=np.int64)
        scalars = {
            'stamp': _layout_time(lay, m, 'header.stamp'),
            'time_from_start': tfs,
            'n_points': np.full(rows, npts, dtype=np.int64),
        }
        arrays = {a: _leaf(lay, m, f'points[0].{a}') for a in _JT_ARRAYS}
        return _Part(g.rows, lay.string_seqs.get('joint_names', []), arrays, scalars)

    def from_msg(msg: Any) -> _Part:
        point = msg.points[0] if msg.points else None
        arrays = {
            a: np.asarray(getattr(point, a) if point is not None else [], dtype=np.float64).reshape(1, -1)
            for a in _JT_ARRAYS
        }
        scalars = {
            'stamp': _msg_time(msg.header.stamp),
            'time_from_start': _msg_time(point.time_from_start) if point is not None else np.zeros(1, dtype=np.int64),
            'n_points': np.array([len(msg.points)], dtype=np.int64),
        }
        return _Part(np.zeros(0, dtype=np.int64), list(msg.joint_names), arrays, scalars)

    parts = _parts(raw, typestore, from_layout, from_msg)
    for part in parts:  # no joint_names: keep the columns, named by position (see POSITIONAL)
        width = part.arrays['positions'].shape[1] if part.arrays['positions'].ndim == 2 else 0
        if not part.names and width:
            part.names = [POSITIONAL.format(i) for i in range(width)]
    names = _joint_order(parts, joints)
    n = len(raw)
    arrays = _by_name(parts, n, names, _JT_ARRAYS)
    return JointTrajectoryArrays(
        raw.topic,
        names,
        raw.log_time,
        raw.publish_time,
        _scalars(parts, n, 'stamp'),
        time_from_start=_scalars(parts, n, 'time_from_start'),
        n_points=_scalars(parts, n, 'n_points'),
        **arrays,
    )


# -- std_msgs/msg/Float64MultiArray -----------------------------------------------


def decode_multi_array(raw: RawMessages, typestore: Typestore) -> MultiArrayArrays:
    """Decode a Float64MultiArray topic to ``(N, K)`` (NaN-padded if lengths differ).

    Raises:
        UnknownTypeError: The topic is not Float64MultiArray.
        DecodeError: A message is malformed.
    """
    _check_type(raw, MULTI_ARRAY, typestore)

    def from_layout(g: Group) -> _Part:
        lay, m = _group(g)
        ndim = lay.seq_counts.get('layout.dim', 0)
        first = m[:1]
        dims = [
            (
                lay.strings[f'layout.dim[{i}].label'],
                int(lay.values(first, f'layout.dim[{i}].size')[0]),
                int(lay.values(first, f'layout.dim[{i}].stride')[0]),
            )
            for i in range(ndim)
        ]
        return _Part(
            g.rows,
            arrays={'data': _leaf(lay, m, 'data')},
            extra={'dims': dims, 'data_offset': int(lay.values(first, 'layout.data_offset')[0])},
        )

    def from_msg(msg: Any) -> _Part:
        dims = [(d.label, int(d.size), int(d.stride)) for d in msg.layout.dim]
        return _Part(
            np.zeros(0, dtype=np.int64),
            arrays={'data': np.asarray(msg.data, dtype=np.float64).reshape(1, -1)},
            extra={'dims': dims, 'data_offset': int(msg.layout.data_offset)},
        )

    parts = _parts(raw, typestore, from_layout, from_msg)
    n = len(raw)
    width = max((p.arrays['data'].shape[1] for p in parts), default=0)
    data = np.full((n, width), np.nan)
    size = np.zeros(n, dtype=np.int64)
    head: dict[str, Any] = {'dims': [], 'data_offset': 0}
    for part in parts:
        values = part.arrays['data']
        data[part.rows, : values.shape[1]] = values
        size[part.rows] = values.shape[1]
        if n and 0 in part.rows:
            head = part.extra
    return MultiArrayArrays(raw.topic, raw.log_time, raw.publish_time, data, size, head['dims'], head['data_offset'])


# -- diagnostic_msgs/msg/DiagnosticArray (rare: per message) ----------------------


def decode_diagnostics(raw: RawMessages, typestore: Typestore) -> list[DiagnosticsSample]:
    """Decode a DiagnosticArray topic message by message.

    Raises:
        UnknownTypeError: The topic is not DiagnosticArray.
        DecodeError: A message is malformed.
    """
    _check_type(raw, DIAGNOSTICS, typestore)
    out: list[DiagnosticsSample] = []
    for i in range(len(raw)):
        try:
            msg = typestore.deserialize_cdr(raw.payload(i), raw.msgtype)
        except Exception as exc:
            text = f'message {i} of topic {raw.topic} ({raw.msgtype}) does not deserialise: {exc}'
            raise DecodeError(text) from exc
        status = [
            DiagnosticStatusRecord(
                int(s.level if not isinstance(s.level, bytes) else s.level[0]),
                s.name,
                s.message,
                s.hardware_id,
                {kv.key: kv.value for kv in s.values},
            )
            for s in msg.status
        ]
        stamp = int(msg.header.stamp.sec) * _NS + int(msg.header.stamp.nanosec)
        out.append(DiagnosticsSample(int(raw.log_time[i]), int(raw.publish_time[i]), stamp, status))
    return out


DECODERS: dict[str, Callable[..., Any]] = {
    JOINT_STATE: decode_joint_states,
    MULTI_ARRAY: decode_multi_array,
    TRAJECTORY: decode_joint_trajectory,
    DIAGNOSTICS: decode_diagnostics,
}


def decoder_for(msgtype: str, topic: str = '') -> Callable[..., Any]:
    """Return the decoder of a message type.

    Raises:
        UnknownTypeError: No decoder exists for the type.
    """
    try:
        return DECODERS[msgtype]
    except KeyError:
        where = f' (topic {topic})' if topic else ''
        msg = (
            f'no array decoder for message type {msgtype}{where}; decoders exist for: '
            f'{", ".join(sorted(DECODERS))}. Use Bag.messages() to deserialise any type one by one'
        )
        raise UnknownTypeError(msg) from None
