"""Decoded topics: numpy arrays per topic, rows in log-time order."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


class Rows:
    """``len()`` of a decoded topic: its number of messages, one row each."""

    log_time: np.ndarray

    def __len__(self) -> int:
        """Number of messages."""
        return int(self.log_time.size)


@dataclass
class JointArrays(Rows):
    """What a topic of joint values shares; arrays are ``(N, J)`` float64, rows in log-time order.

    Attributes:
        topic: Topic name.
        joints: Column names (the requested joints, or all in order of first appearance).
        log_time: Receive times, int64 ns.
        publish_time: Send times, int64 ns.
        stamp: ``header.stamp`` in int64 ns.
    """

    topic: str
    joints: list[str]
    log_time: np.ndarray
    publish_time: np.ndarray
    stamp: np.ndarray


@dataclass
class JointStateArrays(JointArrays):
    """A ``sensor_msgs/msg/JointState`` topic (NaN where a joint is absent).

    Attributes:
        position: Positions by joint.
        velocity: Velocities by joint.
        effort: Efforts by joint.
    """

    position: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass
class JointTrajectoryArrays(JointArrays):
    """A ``trajectory_msgs/msg/JointTrajectory`` topic, first point of each message.

    Attributes:
        positions: ``points[0].positions`` by joint (NaN where absent or no point).
        velocities: ``points[0].velocities`` by joint.
        accelerations: ``points[0].accelerations`` by joint.
        effort: ``points[0].effort`` by joint.
        time_from_start: ``points[0].time_from_start`` in int64 ns (0 without points).
        n_points: Number of points in each message (only the first is decoded).
    """

    positions: np.ndarray
    velocities: np.ndarray
    accelerations: np.ndarray
    effort: np.ndarray
    time_from_start: np.ndarray
    n_points: np.ndarray


@dataclass
class MultiArrayArrays(Rows):
    """A ``std_msgs/msg/Float64MultiArray`` topic.

    Attributes:
        topic: Topic name.
        log_time: Receive times, int64 ns.
        publish_time: Send times, int64 ns.
        data: ``(N, K)`` with ``K`` the longest ``data``; shorter rows padded with NaN.
        size: ``len(data)`` of each message.
        dims: ``layout.dim`` of the first message as ``(label, size, stride)``.
        data_offset: ``layout.data_offset`` of the first message.
    """

    topic: str
    log_time: np.ndarray
    publish_time: np.ndarray
    data: np.ndarray
    size: np.ndarray
    dims: list[tuple[str, int, int]] = field(default_factory=list)
    data_offset: int = 0


@dataclass
class DiagnosticStatusRecord:
    """One ``diagnostic_msgs/msg/DiagnosticStatus``."""

    level: int
    name: str
    message: str
    hardware_id: str
    values: dict[str, str]


@dataclass
class DiagnosticsSample:
    """One ``diagnostic_msgs/msg/DiagnosticArray`` message."""

    log_time: int
    publish_time: int
    stamp: int
    status: list[DiagnosticStatusRecord]
