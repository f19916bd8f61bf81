"""The relay's release (nodes/release.py), native and Python, against a real subscriber in a private domain."""

from __future__ import annotations

import os
import time
from collections.abc import Iterator

import pytest
from rclpy.serialization import serialize_message
from std_msgs.msg import Float64MultiArray

from delay_control.core import _native
from delay_control.nodes import release
from delay_control.nodes.gate import CountedPublisher

KINDS = ('native', 'thread')


def _make(kind: str, counted: CountedPublisher) -> release.Release:
    if kind == 'thread':
        return release.ThreadRelease(counted)
    lib, publish = release.library(), release.rcl_publish_serialized()
    if lib is None and _native.library_path() is None:
        pytest.skip('no C compiler: neither the kernels nor the release are built')
    assert lib is not None, 'the kernels are built but the release library is not (setup.py)'
    assert publish is not None, "rcl_publish_serialized_message not found in rclpy's librcl"
    return release.NativeRelease(counted, lib, publish)


@pytest.fixture(params=KINDS)
def wired(request, ros) -> Iterator[tuple[release.Release, CountedPublisher, list[tuple[int, float]]]]:
    """A release publishing on ``out``, a subscriber taking what comes with its arrival time (ns)."""
    got: list[tuple[int, float]] = []
    ros.probe.create_subscription(Float64MultiArray, 'out', lambda m: got.append((time.time_ns(), m.data[0])), 1000)
    counted = CountedPublisher(ros.probe.create_publisher(Float64MultiArray, 'out', 1000))
    assert ros.spin_until(lambda: counted.get_subscription_count() >= 1, 5.0)
    rel = _make(request.param, counted)
    try:
        yield rel, counted, got
    finally:
        rel.close()  # before the publisher is destroyed


def _thread_names() -> list[str]:
    return [open(f'/proc/self/task/{t}/comm', encoding='utf-8').read().strip() for t in os.listdir('/proc/self/task')]


def _data(x: float) -> bytes:
    return serialize_message(Float64MultiArray(data=[x]))


def test_each_message_goes_out_at_its_time_in_order_counted(ros, wired) -> None:
    rel, counted, got = wired
    now = time.time_ns()
    due = [now + 20_000_000 + i * 1_000_000 for i in range(50)] + [now - 1]  # the last one is due already
    due[-1] = due[-2]  # releases never reorder: a later put is never due before an earlier one
    for i, d in enumerate(due):
        assert rel.put(d, now, d - now, _data(float(i)), capacity=1000)
    assert ros.spin_until(lambda: len(got) == len(due), 10.0)
    assert [x for _, x in got] == [float(i) for i in range(len(due))]
    assert all(t >= d for (t, _), d in zip(got, due, strict=True))  # none before its time
    # its thread is named a thread of the loop: at the default scheduler it is not batched (realtime.apply)
    assert 'dc_loop_release' in _thread_names()
    out = rel.collect()
    assert len(out.held) == len(due) and out.failed == 0
    assert all(e >= 0 for e in out.errors)  # hold time minus delay: never early
    assert [h - e for h, e in zip(out.held, out.errors, strict=True)] == [d - now for d in due]
    assert counted.count == len(due) and rel.buffered == 0
    assert len(rel.collect().held) == 0  # each release is collected once


def test_capacity_refuses_the_newest_and_the_buffer_grows_to_it(ros, wired) -> None:
    rel, counted, got = wired
    later = time.time_ns() + 60_000_000_000
    # past the native ring's first 256 slots
    assert all(rel.put(later, 0, 0, _data(float(i)), capacity=600) for i in range(600))
    assert not rel.put(later, 0, 0, _data(600.0), capacity=600)
    assert rel.buffered == 600
    ros.spin_for(0.1)
    assert got == [] and counted.count == 0


def test_halt_releases_nothing_more_and_refuses_new_messages(ros, wired) -> None:
    rel, counted, got = wired
    now = time.time_ns()
    assert rel.put(now, now, 0, _data(0.0), capacity=10)
    assert ros.spin_until(lambda: len(got) == 1, 5.0)
    assert rel.put(now + 100_000_000, now, 100_000_000, _data(1.0), capacity=10)
    rel.halt()
    assert not rel.put(now, now, 0, _data(2.0), capacity=10)
    ros.spin_for(0.3)
    assert [x for _, x in got] == [0.0]
    assert len(rel.collect().held) == 1 and counted.count == 1 and rel.buffered == 1


def test_a_built_install_releases_natively_on_the_system_clock(ros) -> None:
    """Where the kernels are built the release is too, and make() picks it for a node on the system clock."""
    if _native.library_path() is None:
        pytest.skip('no C compiler: neither the kernels nor the release are built')
    counted = CountedPublisher(ros.probe.create_publisher(Float64MultiArray, 'out', 10))
    rel = release.make(counted)
    try:
        assert rel.kind == 'native'
    finally:
        rel.close()
    # a node on ROS time releases on its own clock: the C thread sleeps on the system's
    on_ros_time = release.make(counted, lambda: 0)
    try:
        assert on_ros_time.kind == 'thread'
    finally:
        on_ros_time.close()
