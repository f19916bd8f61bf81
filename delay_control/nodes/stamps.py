"""Time in the nodes: ``builtin_interfaces/Time`` as integer ns, and cheap clock reads."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

from rclpy.clock import Clock, ClockType
from rclpy.node import Node

_NS = 1_000_000_000


def stamp_ns(stamp: Any) -> int:
    """Return a ``builtin_interfaces/Time`` as integer nanoseconds."""
    return stamp.sec * _NS + stamp.nanosec


def set_stamp(stamp: Any, ns: int) -> None:
    """Write integer nanoseconds into a ``builtin_interfaces/Time`` (non-negative)."""
    stamp.sec, stamp.nanosec = divmod(int(ns), _NS)


def now_ns(node: Node) -> Callable[[], int]:
    """The node clock's ``now()`` in ns, cheaply: ``time.time_ns`` itself on system time.

    rclpy's ``Clock.now()`` builds a Time object (about 10 us); a node on ROS time without
    an active sim time reads the system clock, as ``time.time_ns`` does.
    """
    clock = node.get_clock()
    if clock.clock_type == ClockType.ROS_TIME and not clock.ros_time_is_active:
        return time.time_ns
    return lambda: clock.now().nanoseconds


def steady_clock() -> Clock:
    """A monotonic clock (diagnostics and watchdogs run on it, also under sim time)."""
    return Clock(clock_type=ClockType.STEADY_TIME)

