"""The controller node's own cost per step with and without delay estimation, in process, no transport.

A lockstep ``predictor_controller`` (real rclpy node, its publishers on a private ROS domain) is fed
serialized joint states and references by calling its subscription callbacks directly, so the figure
is the node's Python and the core's work per step, without DDS and without the wall clock's noise:
``--steps`` steps per run, ``--repeats`` runs each way interleaved, median us per step, on the wall clock
and in the thread's CPU time (``time.thread_time``: what the steps cost without the time other processes
took the core from them, the figure that holds on a shared machine).  The efforts
are the node's own commands 51 samples late (a 50 ms delay and the report lag; read from its history),
the states a paper-like sine.

    .venv/bin/python bench/bench_controller_node.py [--steps 20000] [--repeats 5]

The machine may be shared: the figures are only comparable within one run.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402 -- after sys.path is set


def _one(auto: bool, steps: int) -> tuple[float, float]:
    import rclpy  # noqa: PLC0415 -- after the environment is set
    from rclpy.executors import SingleThreadedExecutor  # noqa: PLC0415 -- after the environment is set

    from delay_control.nodes.parameters import overrides  # noqa: PLC0415 -- after the environment is set
    from delay_control.nodes.predictor_controller import PredictorController  # noqa: PLC0415 -- after the environment is set
    from delay_control.wire import JointStateEncoder, TrajectoryEncoder  # noqa: PLC0415 -- after the environment is set
    from delay_control.core.delay_line import ring_get  # noqa: PLC0415 -- after the environment is set
    from delay_control.core.laws import S_COUNT  # noqa: PLC0415 -- after the environment is set

    ctx = rclpy.Context()
    rclpy.init(context=ctx)
    try:
        values = {'trigger': 'joint_states', 'delay_estimation': 'auto' if auto else 'off', 'assumed_delay': 0.05}
        node = PredictorController(context=ctx, parameter_overrides=overrides(values))
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(node)
        states, refs = JointStateEncoder(['joint1', 'joint2']), TrajectoryEncoder(['joint1', 'joint2'])
        hist, count = node.controller.history[0], node.controller.state[0][S_COUNT:]
        t_all = cpu_all = 0.0
        for k in range(steps):
            t = k * 1e-3
            q = 0.35 * math.sin(1.5 * t) * (1 - math.exp(-0.01 * t ** 3))
            eff = ring_get(hist, count, 50)  # u_{k-51}: the newest in the history is u_{k-1}
            ref = refs.encode(k * 1_000_000, (q, q), (0.0, 0.0), (0.0, 0.0))
            st = states.encode(k * 1_000_000, (0.98 * q, 0.97 * q), (0.0, 0.0), eff)
            t0, c0 = time.perf_counter(), time.thread_time()
            node._on_reference(ref)  # noqa: SLF001 -- the subscription callbacks, without DDS
            node._on_state(st)  # noqa: SLF001 -- as above
            t_all += time.perf_counter() - t0
            cpu_all += time.thread_time() - c0
        assert node.counters['steps'] == steps, node.counters
        if auto:
            got = node._status()[2]  # noqa: SLF001 -- the node's diagnostics values
            assert got['delay_estimation'] == 'auto' and abs(got['tau_hat_s'] - 0.05) < 1e-5, got
        node.destroy_node()
        return t_all / steps * 1e6, cpu_all / steps * 1e6
    finally:
        rclpy.shutdown(context=ctx)


def main() -> None:
    """Print the figures."""
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument('--steps', type=int, default=20000)
    ap.add_argument('--repeats', type=int, default=5)
    a = ap.parse_args()
    from delay_control.ros_env import claim_domain, ros_environ  # noqa: PLC0415 -- after the environment is set

    os.environ.update(ros_environ(claim_domain()))
    off, on = [], []
    for _ in range(a.repeats):
        off.append(_one(False, a.steps))
        on.append(_one(True, a.steps))
    for i, what in ((0, 'wall'), (1, 'thread CPU')):
        vo, va = [r[i] for r in off], [r[i] for r in on]
        mo, ma = float(np.median(vo)), float(np.median(va))
        print(f'controller node, lockstep, {a.steps} steps x {a.repeats}, {what} time: estimation off median '
              f'{mo:.1f} us/step ({", ".join(f"{v:.1f}" for v in vo)}); auto {ma:.1f} us/step '
              f'({", ".join(f"{v:.1f}" for v in va)}): +{ma - mo:.1f} us')


if __name__ == '__main__':
    main()
