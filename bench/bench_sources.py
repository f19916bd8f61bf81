"""Cost of the watch over who publishes what a node takes (delay_control.nodes.sources), per loop tick.

    .venv/bin/python bench/bench_sources.py [--calls 20000] [--repeat 7]

Each node is made for real (its watched subscriptions on a private ROS domain, a publisher of the
expected name matched to each), and the subscription's own callback is timed two ways on the same
message: the guarded callback the node runs (the watch's check before the node's code) and the
node's code alone, called directly: the loop without the watch.  Their difference is what the watch
adds per message.  The graph queries of the watch (``get_publishers_info_by_topic``: when the matched
count changes, on a match event, and every ``PERIOD``) are timed too and spread over the ticks of a
``PERIOD`` at 1 kHz.  Per tick: the plant and the relay take one message, the controller two (a state
and a reference).  Prints ns per message and us per tick, best of ``--repeat``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
os.environ.setdefault('DELAY_CONTROL_REALTIME', 'off')
os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] = 'LOCALHOST'

from delay_control.ros_env import apply_to_this_process, claim_domain

apply_to_this_process(claim_domain())

import rclpy  # noqa: E402 -- after the environment is set
from rclpy.node import Node  # noqa: E402 -- after the environment is set
from std_msgs.msg import Float64MultiArray  # noqa: E402 -- after the environment is set
from trajectory_msgs.msg import JointTrajectory  # noqa: E402 -- after the environment is set

from delay_control.nodes import sources as node_sources  # noqa: E402 -- after the environment is set
from delay_control.nodes.delay_relay import DelayRelay  # noqa: E402 -- after the environment is set
from delay_control.nodes.parameters import overrides  # noqa: E402 -- after the environment is set
from delay_control.nodes.plant_sim import PlantSim  # noqa: E402 -- after the environment is set
from delay_control.nodes.predictor_controller import PredictorController  # noqa: E402 -- after the environment is set
from delay_control.nodes.process import make_executor  # noqa: E402 -- after the environment is set
from delay_control.wire import Float64ArrayEncoder, JointStateEncoder, TrajectoryEncoder  # noqa: E402 -- after the environment is set

RATE_HZ = 1000.0


def noop(_data: Any) -> None:
    """The node's code, as cheap as it gets: what the watch adds is all that is timed."""


def best_ns(fn: Callable[[Any], Any], arg: Any, calls: int, repeat: int) -> float:
    """Best-of-``repeat`` ns per call of ``fn(arg)``."""
    best = float('inf')
    for _ in range(repeat):
        t0 = time.perf_counter_ns()
        for _ in range(calls):
            fn(arg)
        best = min(best, (time.perf_counter_ns() - t0) / calls)
    return best


def main() -> int:
    """Time it on each node; print the figures."""
    p = argparse.ArgumentParser()
    p.add_argument('--calls', type=int, default=20000)
    p.add_argument('--repeat', type=int, default=7)
    args = p.parse_args()
    rclpy.init()
    ex = make_executor()
    paused = {'start_paused': True}
    plant = PlantSim(parameter_overrides=overrides(paused))
    relay = DelayRelay(parameter_overrides=overrides(paused))
    ctrl = PredictorController(parameter_overrides=overrides(paused))
    # the expected sources, so that every watch has accepted its source and judged nothing foreign (the plant
    # is the controller's source of joint_states; the others are stand-ins named /feed/<source>)
    feeders = {}
    for name, topic, msg in (('delay_relay', 'effort_controller/commands', Float64MultiArray),
                             ('predictor_controller', 'input', Float64MultiArray),
                             ('trajectory_generator', 'reference', JointTrajectory)):
        n = Node(name, namespace='/feed')
        feeders[topic] = n.create_publisher(msg, f'/{topic}', 10)
        ex.add_node(n)
    for n in (plant, relay, ctrl):
        ex.add_node(n)
    end = time.monotonic() + 10.0
    while time.monotonic() < end and not all(w.sub.get_publisher_count() for n in (plant, relay, ctrl)
                                             for w in n.sources.watches.values()):
        ex.spin_once(timeout_sec=0.05)
    # the feeders are named /feed/...: make each watch accept them as its source
    for node, names in ((plant, {'command_source': '/feed/delay_relay'}), (relay, {'input_source': '/feed/'
                        'predictor_controller'}), (ctrl, {'reference_source': '/feed/trajectory_generator'})):
        from rclpy.parameter import Parameter  # noqa: PLC0415 -- only when it runs

        assert all(r.successful for r in node.set_parameters([Parameter(k, value=v) for k, v in names.items()]))
    assert not any(n.sources.blocked for n in (plant, relay, ctrl)), 'a watch judged a feeder foreign'

    cmd = Float64ArrayEncoder(2).encode((1.0, 2.0))
    state = JointStateEncoder(['joint1', 'joint2']).encode(1, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    ref = TrajectoryEncoder(['joint1', 'joint2']).encode(1, (0.0, 0.0), (0.0, 0.0), (0.0, 0.0))
    print(f'watch cost per message (ns, best of {args.repeat} x {args.calls}); graph query every '
          f'{node_sources.PERIOD:g} s spread over {node_sources.PERIOD * RATE_HZ:.0f} ticks at {RATE_HZ:g} Hz')
    rows = []
    for node, per_tick in ((plant, (('command_source', cmd),)), (relay, (('input_source', cmd),)),
                           (ctrl, (('state_source', state), ('reference_source', ref)))):
        tick_ns = 0.0
        for param, data in per_tick:
            watch = node.sources.watches[param]
            guarded = watch.guard(noop)
            bare = best_ns(noop, data, args.calls, args.repeat)
            with_watch = best_ns(guarded, data, args.calls, args.repeat)
            query_ns = best_ns(lambda _d: watch.check(), None, 200, args.repeat)
            amortised = query_ns / (node_sources.PERIOD * RATE_HZ)
            tick_ns += with_watch - bare + amortised
            rows.append(f'  {node.get_name():22s} {param:17s} guard {with_watch - bare:6.0f} ns/msg '
                        f'(bare callback {bare:.0f}, guarded {with_watch:.0f}); graph query {query_ns / 1e3:.1f} us '
                        f'= {amortised:.0f} ns/tick')
        if node is plant:  # the plant also reads sources.blocked once per tick (zero torque when blocked)
            blocked = best_ns(lambda _d: plant.aborted or plant.sources.blocked, None, args.calls, args.repeat)
            tick_ns += blocked
            rows.append(f'  {"plant_sim":22s} {"blocked check":17s} {blocked:6.0f} ns/tick')
        rows.append(f'  => {node.get_name()}: {tick_ns / 1e3:.2f} us per tick (target <= 5 us)')
    print('\n'.join(rows))
    for n in list(ex.get_nodes()):
        ex.remove_node(n)
        n.destroy_node()
    ex.shutdown()
    rclpy.try_shutdown()
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
