"""Bags for the analysis tests, made in the tests: a lockstep-equivalent recorded run, foreign bags.

:func:`recorded_run` simulates a configuration offline (the core) and writes what a
lockstep recording of the ROS loop holds, message for message, with this project's
conventions: for step ``k`` at ``t_k``, in this order and all logged at ``t_k``,

* ``joint_states``: position ``q_k``, velocity ``dq_k``, effort = the torque applied
  over the period that ended at ``t_k`` (the plant node's rule: ``u_applied_{k-1}``,
  zero at ``k = 0``);
* ``reference``: ``q_d, dq_d, ddq_d`` at ``t_k``;
* ``effort_command``: ``u_k``;
* ``effort_controller/commands``: the lockstep relay's output ``u_{k-d}`` (an empty
  placeholder while ``k < d``).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from delay_control import configs, params
from delay_control.bag import BagWriter, jazzy_typestore, serialize
from delay_control.core.simulate import Experiment, RunResult, simulate

STORE = jazzy_typestore()
T = STORE.types
JS = 'sensor_msgs/msg/JointState'
FMA = 'std_msgs/msg/Float64MultiArray'
JT = 'trajectory_msgs/msg/JointTrajectory'
NS = 1_000_000_000


def header(stamp_ns: int) -> Any:
    """std_msgs/Header stamped ``stamp_ns``."""
    return T['std_msgs/msg/Header'](
        stamp=T['builtin_interfaces/msg/Time'](sec=stamp_ns // NS, nanosec=stamp_ns % NS), frame_id='')


def joint_state(stamp_ns: int, names: list[str], q: Any, dq: Any, effort: Any) -> bytes:
    """Serialised sensor_msgs/JointState."""
    msg = T[JS](header=header(stamp_ns), name=names, position=np.array(q, dtype=float),
                velocity=np.array(dq, dtype=float), effort=np.array(effort, dtype=float))
    return serialize(JS, msg)


def reference(stamp_ns: int, names: list[str], q: Any, dq: Any, ddq: Any) -> bytes:
    """Serialised trajectory_msgs/JointTrajectory with one point."""
    point = T['trajectory_msgs/msg/JointTrajectoryPoint'](
        positions=np.array(q, dtype=float), velocities=np.array(dq, dtype=float),
        accelerations=np.array(ddq, dtype=float), effort=np.zeros(0),
        time_from_start=T['builtin_interfaces/msg/Duration'](sec=0, nanosec=0))
    return serialize(JT, T[JT](header=header(stamp_ns), joint_names=names, points=[point]))


def multi_array(data: Any) -> bytes:
    """Serialised std_msgs/Float64MultiArray."""
    layout = T['std_msgs/msg/MultiArrayLayout'](dim=[], data_offset=0)
    return serialize(FMA, T[FMA](layout=layout, data=np.array(data, dtype=float)))


def run_config(duration: float = 2.0, **controller: Any) -> dict[str, dict[str, Any]]:
    """The default configuration as a lockstep run of ``duration`` s (controller overrides)."""
    cfg = configs.override(configs.load(configs.default_config()), 'experiment', duration=duration, clock='lockstep')
    if controller:
        cfg = configs.override(cfg, 'predictor_controller', **controller)
    return cfg


@dataclass
class RecordedRun:
    """What was simulated and written."""

    path: Path
    config: dict[str, dict[str, Any]]
    experiment: Experiment
    result: RunResult
    stamps: np.ndarray
    q: np.ndarray
    dq: np.ndarray
    q_ref: np.ndarray
    dq_ref: np.ndarray
    u: np.ndarray
    effort: np.ndarray
    delay_samples: int


def recorded_run(
    path: Path,
    config: dict[str, dict[str, Any]] | None = None,
    *,
    t0_ns: int = 0,
    chunk_size: int = 1 << 20,
    topics: tuple[str, str, str, str] = ('joint_states', 'reference', 'effort_command', 'effort_controller/commands'),
    stored_config: dict[str, dict[str, Any]] | None = None,
    log_lag_ns: np.ndarray | None = None,
) -> RecordedRun:
    """Simulate ``config`` (default :func:`run_config`) and write it as a recorded lockstep run.

    ``stored_config`` is stored in the bag instead of ``config`` (a bag that lies about its run);
    ``log_lag_ns`` (one per step) is added to the log time of every message of that step (a
    recorder that fell behind).
    """
    cfg = config or run_config()
    exp = params.experiment(cfg)
    res = simulate(exp, record=True)[0]
    tr = res.trace
    assert tr is not None
    n = tr['t'].size
    k = np.arange(n)
    stamps = t0_ns + np.rint(k * NS / exp.rate_hz).astype(np.int64)  # the plant's sample_time_ns(k)
    ref = exp.trajectory.evaluate(np.arange(n) * exp.period)
    effort = np.zeros((n, 2))
    effort[1:] = tr['u_applied'][:-1]
    d = int(round(exp.delay * exp.rate_hz))
    names = list(cfg['predictor_controller']['joint_names'])
    with BagWriter(path, config=stored_config or cfg, chunk_size=chunk_size) as bag:
        ids = [bag.add_topic(topics[0], JS), bag.add_topic(topics[1], JT), bag.add_topic(topics[2], FMA),
               bag.add_topic(topics[3], FMA)]
        for i in range(n):
            t = int(stamps[i])
            log = t + (0 if log_lag_ns is None else int(log_lag_ns[i]))
            bag.write(ids[0], log, joint_state(t, names, tr['q'][i], tr['dq'][i], effort[i]))
            bag.write(ids[1], log, reference(t, names, ref.q[i], ref.dq[i], ref.ddq[i]))
            bag.write(ids[2], log, multi_array(tr['u'][i]))
            bag.write(ids[3], log, multi_array(tr['u'][i - d] if i >= d else []))
    return RecordedRun(path, cfg, exp, res, stamps, tr['q'], tr['dq'], ref.q, ref.dq, tr['u'], effort, d)
