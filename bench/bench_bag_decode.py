#!/usr/bin/env python3
"""Benchmark: vectorised JointState decoding vs rosbags' per-message deserialisation.

Writes a 60 s, 1 kHz bag (``/joint_states``: JointState with 2 joints, and
``/command``: Float64MultiArray) into a temporary directory with
:class:`delay_control.bag.BagWriter`, then times, in the same run:

* the vectorised reader, end to end (open the bag, read the JointState topic
  from the MCAP chunks, decode to ``(N, J)`` arrays), and decode only (given
  the topic's raw payloads);
* ``rosbags`` ``typestore.deserialize_cdr`` of the very same payloads, one
  Python object per message (payloads already in memory, so this is the
  deserialisation alone).

Run: ``python bench/bench_bag_decode.py [--seconds 60] [--rate 1000] [--repeat 3]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

# Benchmark the checkout this script lives in, not an installed copy.
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from delay_control.bag import BagWriter, jazzy_typestore, open_bag, serialize
from delay_control.bag.messages.decoders import decode_joint_states


def _make_bag(path: Path, seconds: float, rate: float) -> int:
    store = jazzy_typestore()
    types = store.types
    n = int(seconds * rate)
    t0 = 1_700_000_000_000_000_000
    dt = int(1e9 / rate)
    rng = np.random.default_rng(0)
    q = np.cumsum(rng.normal(scale=1e-3, size=(n, 2)), axis=0)
    with BagWriter(path, config={'bench': 'bag_decode', 'seconds': seconds, 'rate': rate}) as bag:
        js = bag.add_topic('/joint_states', 'sensor_msgs/msg/JointState')
        cmd = bag.add_topic('/command', 'std_msgs/msg/Float64MultiArray')
        layout = types['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
        for i in range(n):
            stamp = t0 + i * dt
            header = types['std_msgs/msg/Header'](
                stamp=types['builtin_interfaces/msg/Time'](sec=stamp // 10**9, nanosec=stamp % 10**9),
                frame_id='',
            )
            state = types['sensor_msgs/msg/JointState'](
                header=header,
                name=['joint1', 'joint2'],
                position=q[i],
                velocity=q[i] * 0.5,
                effort=q[i] * 2.0,
            )
            bag.write(js, stamp, serialize('sensor_msgs/msg/JointState', state, store))
            command = types['std_msgs/msg/Float64MultiArray'](layout=layout, data=q[i] * -1.0)
            bag.write(cmd, stamp + 200_000, serialize('std_msgs/msg/Float64MultiArray', command, store))
    return n


def _best(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    best, out = float('inf'), None
    for _ in range(repeat):
        start = time.perf_counter()
        out = fn()
        best = min(best, time.perf_counter() - start)
    return best, out


def main() -> None:
    """Run the benchmark and print the figures."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--seconds', type=float, default=60.0)
    parser.add_argument('--rate', type=float, default=1000.0)
    parser.add_argument('--repeat', type=int, default=3)
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / 'bench_bag'
        start = time.perf_counter()
        n = _make_bag(path, args.seconds, args.rate)
        write_s = time.perf_counter() - start
        size = (path / f'{path.name}_0.mcap').stat().st_size
        print(f'bag: {n} JointState + {n} Float64MultiArray messages, {size / 2**20:.1f} MiB, '
              f'written in {write_s:.1f} s')

        bag = open_bag(path)
        store = bag.typestore  # built once from the bag's schemas, as any reader would

        def vectorised_end_to_end() -> object:
            return open_bag(path).joint_states('/joint_states')

        raw = bag.raw('/joint_states')
        payloads = list(raw.payloads())
        e2e_s, arrays = _best(vectorised_end_to_end, args.repeat)
        dec_s, _ = _best(lambda: decode_joint_states(raw, store), args.repeat)

        def rosbags_all() -> list[object]:
            return [store.deserialize_cdr(p, 'sensor_msgs/msg/JointState') for p in payloads]

        ros_s, msgs = _best(rosbags_all, max(1, args.repeat - 1))

        # Same numbers either way (the test suite checks this thoroughly).
        assert np.array_equal(arrays.position, np.stack([m.position for m in msgs]))

        rate_e2e, rate_dec, rate_ros = n / e2e_s, n / dec_s, n / ros_s
        print(f'vectorised reader, file -> arrays : {rate_e2e:12,.0f} msgs/s  ({e2e_s * 1e3:7.1f} ms)')
        print(f'vectorised decode only            : {rate_dec:12,.0f} msgs/s  ({dec_s * 1e3:7.1f} ms)')
        print(f'rosbags deserialize_cdr           : {rate_ros:12,.0f} msgs/s  ({ros_s * 1e3:7.1f} ms)')
        print(f'ratio file->arrays / rosbags      : {rate_e2e / rate_ros:8.1f} x')
        print(f'ratio decode only / rosbags       : {rate_dec / rate_ros:8.1f} x')


if __name__ == '__main__':
    main()
