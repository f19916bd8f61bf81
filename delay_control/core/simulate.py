"""The closed loop offline: arm, delay line and controller, many runs at once.

:func:`simulate` advances every run of a batch in one compiled loop over time
(``for run (over the cores): for k: law_step, delay, advance``); the controller step is the very
:func:`~delay_control.core.controllers.law_step` the ROS node calls, so offline
and online numbers agree.  Runs that share duration, rate and trajectory are
batched together; the rest are grouped automatically.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING, Any

import numpy as np

from delay_control.core.backend import jit, kernel, prange
from delay_control.core.arm import ArmParams, Disturbance
from delay_control.core.controllers import NS, S_ABORT_T, S_ABORTED, S_HITS, Controller, ControllerSpec, law_step
from delay_control.core.controllers import set_window
from delay_control.core.delay_estimator import ES_DELAY, ES_HAVE, NE, NEB, NES, DelayEstimator, EstimatorConfig
from delay_control.core.delay_estimator import estimator_step
from delay_control.core.delay_line import SNAP, DelaySchedule, ring_get, ring_push, split_delay, split_samples
from delay_control.core.errors import ConfigError
from delay_control.core.integrate import advance
from delay_control.core.sensing import NNS, Sensing, sensed, to_arm
from delay_control.core.trajectory import SineProfile

if TYPE_CHECKING:
    from numpy.typing import NDArray

RAD2DEG = 180.0 / math.pi


@dataclass(frozen=True)
class Experiment:
    """One closed-loop run.

    Attributes:
        controller: The controller (its ``assumed_delay`` is ``tau_hat``).
        delay: The actual input delay ``tau``, s.
        duration: s.
        rate_hz: Control rate.
        arm: The simulated plant.
        trajectory: The desired trajectory.
        disturbance: Additive disturbance on the plant.
        substeps: RK4 steps per control period.
        initial_state: ``[q1, q2, dq1, dq2]`` at ``t = 0`` (rad, rad/s).
        label: Free text carried into the result.
        sensing: What the controller sees and the motors add (off: the ideal plant).
        estimation: The online delay estimator the predictor follows (``None``: ``tau_hat`` fixed;
            ``assumed_delay`` is then where it starts).
        delay_schedule: The actual delay changes at set times (``delay`` before the first); whole
            samples, released as the lockstep relay releases them.

    """

    controller: ControllerSpec
    delay: float = 0.0
    duration: float = 20.0
    rate_hz: float = 1000.0
    arm: ArmParams = field(default_factory=ArmParams)
    trajectory: SineProfile = field(default_factory=SineProfile)
    disturbance: Disturbance = field(default_factory=Disturbance)
    substeps: int = 1
    initial_state: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 0.0)
    label: str = ''
    sensing: Sensing = field(default_factory=Sensing)
    estimation: EstimatorConfig | None = None
    delay_schedule: DelaySchedule | None = None

    def __post_init__(self) -> None:
        """Validate the run's settings."""
        if self.estimation is not None and not isinstance(self.estimation, EstimatorConfig):
            raise ConfigError(f'estimation must be an EstimatorConfig or None, got {self.estimation!r}')
        if self.delay_schedule is not None and not isinstance(self.delay_schedule, DelaySchedule):
            raise ConfigError(f'delay_schedule must be a DelaySchedule or None, got {self.delay_schedule!r}')
        if not isinstance(self.controller, ControllerSpec):
            raise ConfigError(f'controller must be a ControllerSpec, got {type(self.controller).__name__}')
        if not (math.isfinite(self.rate_hz) and self.rate_hz > 0):
            raise ConfigError(f'rate_hz must be positive, got {self.rate_hz!r}')
        if not (math.isfinite(self.duration) and self.duration > 0):
            raise ConfigError(f'duration must be positive, got {self.duration!r}')
        split_delay(self.delay, self.period, name='delay')
        if not (isinstance(self.substeps, int) and 1 <= self.substeps <= 1000):
            raise ConfigError(f'substeps must be an integer in [1, 1000], got {self.substeps!r}')
        x0 = tuple(float(v) for v in self.initial_state)
        if len(x0) != 4 or not all(math.isfinite(v) for v in x0):
            raise ConfigError(f'initial_state must be 4 finite numbers, got {self.initial_state!r}')
        object.__setattr__(self, 'initial_state', x0)

    @property
    def period(self) -> float:
        """Control period, s."""
        return 1.0 / self.rate_hz

    @property
    def steps(self) -> int:
        """Number of control steps."""
        return int(round(self.duration * self.rate_hz))

    def with_controller(self, **changes: Any) -> Experiment:
        """Return a copy whose controller spec has ``changes``."""
        return replace(self, controller=replace(self.controller, **changes))


@dataclass
class RunResult:
    """Metrics of one run (errors in degrees, as the paper's tables).

    Attributes:
        experiment: What was run.
        rms_deg: RMS tracking error per link.
        max_deg: Maximum absolute tracking error per link.
        peak_torque: Largest commanded torque magnitude per link, N m.
        aborted: Whether a torque limit ended the run.
        aborted_at: Time of the abort, s.
        limit_hits: Steps at which a command reached a limit (clamp policy keeps going).
        steps: Steps completed.
        trace: With ``record=True``: ``t``, ``q``, ``q_ref``, ``u`` (sent), ``u_applied`` arrays; with
            estimation also ``tau_hat``, ``estimate`` (NaN before the first) and ``delay`` (the actual one), s.

    """

    experiment: Experiment
    rms_deg: tuple[float, float]
    max_deg: tuple[float, float]
    peak_torque: tuple[float, float]
    aborted: bool
    aborted_at: float | None
    limit_hits: int
    steps: int
    trace: dict[str, NDArray[np.float64]] | None = None
    tau_hat_final: float | None = None

    @property
    def ok(self) -> bool:
        """A run counts as good only if it never touched a torque limit."""
        return not self.aborted and self.limit_hits == 0

    def to_row(self) -> dict[str, Any]:
        """Return the documented JSON row (see README, "JSON output")."""
        exp = self.experiment
        spec = exp.controller
        return {
            'controller': spec.kind,
            'delay_ms': round(exp.delay * 1000.0, 6),
            'assumed_delay_ms': round(spec.assumed_delay * 1000.0, 6),
            'b_scale_percent': spec.b_scale_percent,
            'rms_deg': list(self.rms_deg),
            'max_deg': list(self.max_deg),
            'peak_torque': list(self.peak_torque),
            'aborted': self.aborted,
            'aborted_at': self.aborted_at,
            'limit_hits': self.limit_hits,
            'ok': self.ok,
            'steps': self.steps,
            'duration': exp.duration,
            'rate_hz': exp.rate_hz,
            'gains': {k: list(v) for k, v in spec.gains.items()},
            'torque_policy': spec.torque_policy,
            'label': exp.label,
            'sensing': exp.sensing.to_row(),
            'delay_estimation': 'off' if exp.estimation is None else 'auto',
            'tau_hat_final_ms': None if self.tau_hat_final is None else round(self.tau_hat_final * 1e3, 6),
        }


# metrics columns
M_SQ1, M_SQ2, M_MAX1, M_MAX2, M_PK1, M_PK2, M_N = range(7)
NM = 7


@jit
def _run_one(  # type: ignore[no-untyped-def]
    ref: np.ndarray, p: np.ndarray, dist: np.ndarray, plim: np.ndarray, x: np.ndarray, g: np.ndarray, s: np.ndarray,
    chist: np.ndarray, dstate: np.ndarray, dhist: np.ndarray, d: int, f: float, h: float, substeps: int, rec_every: int,
    rec: np.ndarray, m: np.ndarray, sp: np.ndarray, ss: np.ndarray, noise: np.ndarray,
) -> None:
    """Run one experiment to the end (or to its abort)."""
    for k in range(ref.shape[0]):
        t = k * h
        qd1, qd2 = ref[k, 0], ref[k, 1]
        e1 = qd1 - x[0]
        e2 = qd2 - x[1]
        y1, y2, v1, v2 = sensed(sp, ss, h, x)
        u1, u2 = law_step(g, s, chist, h, t, y1, y2, v1, v2, qd1, qd2, ref[k, 2], ref[k, 3])
        m[M_SQ1] += e1 * e1
        m[M_SQ2] += e2 * e2
        m[M_MAX1] = max(m[M_MAX1], abs(e1))
        m[M_MAX2] = max(m[M_MAX2], abs(e2))
        m[M_N] += 1.0
        if s[S_ABORTED] > 0.0:
            return
        m[M_PK1] = max(m[M_PK1], abs(u1))
        m[M_PK2] = max(m[M_PK2], abs(u2))
        ring_push(dhist, dstate, u1, u2)
        a1, a2 = ring_get(dhist, dstate, d)
        c1, c2 = ring_get(dhist, dstate, d + 1)
        a1, a2, c1, c2 = to_arm(plim, sp, noise, k, x, a1, a2, c1, c2)
        if rec_every > 0 and k % rec_every == 0:
            r = rec[k // rec_every]
            r[0], r[1], r[2], r[3] = x[0], x[1], x[2], x[3]
            r[4], r[5], r[6], r[7] = u1, u2, a1, a2
        advance(p, dist, x, t, h, f, c1, c2, a1, a2, substeps)


@partial(kernel, parallel=True)
def _loop(  # type: ignore[no-untyped-def]
    ref: np.ndarray, p: np.ndarray, dist: np.ndarray, plim: np.ndarray, x: np.ndarray, gains: np.ndarray,
    cstate: np.ndarray, chist: np.ndarray, dstate: np.ndarray, dhist: np.ndarray, dd: np.ndarray, df: np.ndarray,
    h: float, substeps: int, rec_every: int, rec: np.ndarray, metrics: np.ndarray, sense: np.ndarray,
    sstate: np.ndarray, noise: np.ndarray,
) -> None:
    # Runs are independent: one per thread at a time, each to its end.
    for b in prange(x.shape[0]):
        _run_one(
            ref, p[b], dist[b], plim[b], x[b], gains[b], cstate[b], chist[b], dstate[b], dhist[b],
            dd[b], df[b], h, substeps, rec_every, rec[b], metrics[b], sense[b], sstate[b], noise[b],
        )  # fmt: skip


@partial(kernel, numba=False)
def _run_auto(  # type: ignore[no-untyped-def]
    ref: np.ndarray, p: np.ndarray, dist: np.ndarray, plim: np.ndarray, x: np.ndarray, g: np.ndarray, s: np.ndarray,
    chist: np.ndarray, dstate: np.ndarray, dhist: np.ndarray, d: int, f: float, due: np.ndarray, sent: np.ndarray,
    h: float, substeps: int, rec: np.ndarray, m: np.ndarray, sp: np.ndarray, ss: np.ndarray, noise: np.ndarray,
    ep: np.ndarray, es: np.ndarray, eb: np.ndarray, tau_ns: int, estimating: bool, snap: float,
) -> int:
    """One run whose predictor follows the delay estimate, or whose delay follows a schedule; returns ``tau_hat``.

    :func:`_run_one` with the node's order per step (:mod:`delay_control.nodes.predictor_controller`):
    with ``estimating``, the window moved to ``tau_hat`` (``tau_ns``, whole ns; split as
    :func:`~delay_control.core.delay_line.split_delay` splits, ``snap`` its :data:`SNAP`), the law, then the
    command and the effort of the state it used (applied over the period before) into the estimator
    (``ep``, ``es``, ``eb``: :class:`~delay_control.core.delay_estimator.DelayEstimator`'s arrays) and
    ``tau_hat`` updated (:func:`~delay_control.core.delay_estimator.estimator_step`).  A schedule
    (``due`` not empty): input ``i`` is due at step ``due[i]`` (non-decreasing), the newest due one is
    applied whole, else the last (the lockstep relay's release); ``sent`` keeps the inputs.  Else the
    delay line ``(d, f)``.  ``rec`` gets a row per step: ``x``, ``u``, the applied command, ``tau_hat`` (s),
    the newest estimate (NaN: none).  The estimator's reference is numpy: C under the native backend, plain
    Python (calling the other kernels) else.
    """
    applied1, applied2, o1, o2 = 0.0, 0.0, 0.0, 0.0
    nxt = 0
    for k in range(ref.shape[0]):
        t = k * h
        qd1, qd2 = ref[k, 0], ref[k, 1]
        e1 = qd1 - x[0]
        e2 = qd2 - x[1]
        y1, y2, v1, v2 = sensed(sp, ss, h, x)
        rec[k, 8] = tau_ns * 1e-9  # the tau_hat of this step, as the node's step record has it
        if estimating:
            wd, wf = split_samples(tau_ns * 1e-9 / h, snap)
            set_window(g, s, chist, wd, wf)
        u1, u2 = law_step(g, s, chist, h, t, y1, y2, v1, v2, qd1, qd2, ref[k, 2], ref[k, 3])
        m[M_SQ1] += e1 * e1
        m[M_SQ2] += e2 * e2
        m[M_MAX1] = max(m[M_MAX1], abs(e1))
        m[M_MAX2] = max(m[M_MAX2], abs(e2))
        m[M_N] += 1.0
        if estimating:
            tau_ns = estimator_step(ep, es, eb, u1, u2, applied1, applied2, True, tau_ns, h)
        if s[S_ABORTED] > 0.0:
            return tau_ns
        m[M_PK1] = max(m[M_PK1], abs(u1))
        m[M_PK2] = max(m[M_PK2], abs(u2))
        if due.shape[0] == 0:
            ring_push(dhist, dstate, u1, u2)
            a1, a2 = ring_get(dhist, dstate, d)
            c1, c2 = ring_get(dhist, dstate, d + 1)
            frac = f
        else:
            sent[k, 0] = u1
            sent[k, 1] = u2
            while nxt <= k and due[nxt] <= k:
                o1, o2 = sent[nxt, 0], sent[nxt, 1]
                nxt += 1
            a1, a2, c1, c2, frac = o1, o2, o1, o2, 0.0
        a1, a2, c1, c2 = to_arm(plim, sp, noise, k, x, a1, a2, c1, c2)
        r = rec[k]
        r[0], r[1], r[2], r[3] = x[0], x[1], x[2], x[3]
        r[4], r[5], r[6], r[7] = u1, u2, a1, a2
        r[9] = es[ES_DELAY] if es[ES_HAVE] > 0.0 else math.nan
        advance(p, dist, x, t, h, frac, c1, c2, a1, a2, substeps)
        applied1 = frac * c1 + (1.0 - frac) * a1
        applied2 = frac * c2 + (1.0 - frac) * a2
    return tau_ns


def _simulate_estimating(exp: Experiment, rec_every: int) -> RunResult:
    """One run whose predictor follows the online delay estimate, or whose delay follows a schedule (:func:`_run_auto`).

    A schedule's delay is released as the lockstep relay does: input ``k`` due at
    ``k + round(delay_k / h)``, never before the one before, ``delay_k`` the delay at ``k / rate_hz``.
    """
    spec = exp.controller
    h, n = exp.period, exp.steps
    cfg = exp.estimation if spec.compensated else None
    traj = exp.trajectory.evaluate(np.arange(n) * h)
    ref = np.ascontiguousarray(np.concatenate([traj.q, traj.dq], axis=1))
    x = np.array(exp.initial_state, dtype=np.float64)
    ctrl = Controller(spec, h, max_assumed_delay=max(cfg.max_delay, spec.assumed_delay) if cfg else 0.0)
    est = DelayEstimator(h, cfg, limits=spec.torque_limit) if cfg else None
    ep, es, eb = (est.params, est.state, est.buffers) if est else (np.zeros(NE), np.zeros(NES), np.zeros((NEB, 1)))
    d, f = split_delay(exp.delay, h)
    if exp.delay_schedule is None:
        delays = np.full(n, exp.delay)
        due, sent = np.zeros(0, np.int64), np.zeros((1, 2))
    else:
        delays = np.array([exp.delay_schedule.at(k / exp.rate_hz) for k in range(n)])
        due = np.maximum.accumulate(np.arange(n) + np.round(delays * exp.rate_hz).astype(np.int64))
        sent = np.zeros((n, 2))
    noise = exp.sensing.noise(n) if exp.sensing.noisy else np.zeros((1, 2))
    m = np.zeros(NM)
    rec = np.full((n, 11), np.nan)
    tau_ns = _run_auto(ref, exp.arm.as_array(), exp.disturbance.as_array(), np.array(exp.arm.torque_limit), x,
                       ctrl.gains[0], ctrl.state[0], ctrl.history[0], np.zeros(1), np.zeros((d + 2, 2)), d, f, due,
                       sent, h, exp.substeps, rec, m, exp.sensing.as_array(h), np.zeros(NNS), noise, ep, es, eb,
                       round(spec.assumed_delay * 1e9), cfg is not None, SNAP)  # fmt: skip
    s = ctrl.state[0]
    aborted = bool(s[S_ABORTED] > 0)
    ran = int(m[M_N]) - int(aborted)  # the rows written whole (an aborted step has only its tau_hat)
    rec[:ran, 10] = delays[:ran]
    trace = None
    if rec_every > 0:
        k = np.arange(0, n, rec_every)
        r = rec[k]
        trace = {'t': k * h, 'q': r[:, 0:2], 'dq': r[:, 2:4], 'q_ref': traj.q[k], 'u': r[:, 4:6],
                 'u_applied': r[:, 6:8], 'tau_hat': r[:, 8], 'estimate': r[:, 9], 'delay': r[:, 10]}
    nn = max(m[M_N], 1.0)
    return RunResult(
        experiment=exp, rms_deg=(math.sqrt(m[M_SQ1] / nn) * RAD2DEG, math.sqrt(m[M_SQ2] / nn) * RAD2DEG),
        max_deg=(m[M_MAX1] * RAD2DEG, m[M_MAX2] * RAD2DEG), peak_torque=(float(m[M_PK1]), float(m[M_PK2])),
        aborted=aborted, aborted_at=float(s[S_ABORT_T]) if aborted else None, limit_hits=int(s[S_HITS]),
        steps=int(m[M_N]), trace=trace, tau_hat_final=tau_ns * 1e-9 if cfg is not None else None,
    )


def _group_key(exp: Experiment) -> tuple[Any, ...]:
    return (exp.steps, exp.rate_hz, exp.trajectory, exp.substeps)


def simulate(experiments: Experiment | Sequence[Experiment], *, record: bool | int = False) -> list[RunResult]:
    """Run experiments offline, batched; return one result per experiment, in order.

    Args:
        experiments: One or many runs.
        record: ``True`` (or a decimation ``n``) keeps a time series of every ``n``-th
            step in ``RunResult.trace``.

    """
    exps = [experiments] if isinstance(experiments, Experiment) else list(experiments)
    groups: dict[tuple[Any, ...], list[int]] = {}
    results: list[RunResult | None] = [None] * len(exps)
    for i, exp in enumerate(exps):
        if exp.estimation is not None or exp.delay_schedule is not None:
            results[i] = _simulate_estimating(exp, int(record))
        else:
            groups.setdefault(_group_key(exp), []).append(i)
    for idx in groups.values():
        for i, res in zip(idx, _simulate_group([exps[i] for i in idx], int(record))):
            results[i] = res
    return [r for r in results if r is not None]


def _simulate_group(exps: list[Experiment], rec_every: int) -> list[RunResult]:
    first = exps[0]
    h = first.period
    nsteps = first.steps
    nb = len(exps)
    t = np.arange(nsteps) * h
    traj = first.trajectory.evaluate(t)
    ref = np.ascontiguousarray(np.concatenate([traj.q, traj.dq], axis=1))
    p = np.stack([e.arm.as_array() for e in exps])
    dist = np.stack([e.disturbance.as_array() for e in exps])
    x = np.array([e.initial_state for e in exps], dtype=np.float64)
    gains = np.stack([e.controller.pack(h) for e in exps])
    # The actuator saturates at the arm's limits; the controller enforces its own.
    plim = np.array([e.arm.torque_limit for e in exps], dtype=np.float64)
    cstate = np.zeros((nb, NS))
    width = max(e.controller.window_samples(h) for e in exps)
    chist = np.zeros((nb, width, 2))
    splits = [split_delay(e.delay, h) for e in exps]
    dd = np.array([s[0] for s in splits], dtype=np.int64)
    df = np.array([s[1] for s in splits], dtype=np.float64)
    dhist = np.zeros((nb, int(dd.max()) + 2, 2))
    dstate = np.zeros((nb, 1))
    nrec = (nsteps + rec_every - 1) // rec_every if rec_every > 0 else 0
    rec = np.full((nb, max(nrec, 1), 8), np.nan)
    metrics = np.zeros((nb, NM))
    sense = np.stack([e.sensing.as_array(h) for e in exps])
    sstate = np.zeros((nb, NNS))
    noisy = any(e.sensing.noisy for e in exps)
    noise = np.stack([e.sensing.noise(nsteps) for e in exps]) if noisy else np.zeros((nb, 1, 2))
    _loop(ref, p, dist, plim, x, gains, cstate, chist, dstate, dhist, dd, df, h, first.substeps, rec_every, rec,
          metrics, sense, sstate, noise)  # fmt: skip
    out = []
    for b, exp in enumerate(exps):
        m = metrics[b]
        n = max(m[M_N], 1.0)
        aborted = bool(cstate[b, S_ABORTED] > 0)
        trace = None
        if rec_every > 0:
            k = np.arange(nrec) * rec_every
            r = rec[b, :nrec]
            trace = {
                't': k * h,
                'q': r[:, 0:2],
                'dq': r[:, 2:4],
                'q_ref': traj.q[k],
                'u': r[:, 4:6],
                'u_applied': r[:, 6:8],
            }
        out.append(
            RunResult(
                experiment=exp,
                rms_deg=(math.sqrt(m[M_SQ1] / n) * RAD2DEG, math.sqrt(m[M_SQ2] / n) * RAD2DEG),
                max_deg=(m[M_MAX1] * RAD2DEG, m[M_MAX2] * RAD2DEG),
                peak_torque=(float(m[M_PK1]), float(m[M_PK2])),
                aborted=aborted,
                aborted_at=float(cstate[b, S_ABORT_T]) if aborted else None,
                limit_hits=int(cstate[b, S_HITS]),
                steps=int(m[M_N]),
                trace=trace,
            )
        )
    return out
