"""Every node's parameters, declared once (name, default, description, range), and the core objects they build.

This module has no rclpy import.  The nodes declare their ROS parameters from these tables (and
validate every change with :func:`check`); the offline tools read the same ROS parameter files
through :func:`load_params_file` (rcl's rules: :mod:`delay_control.param_files`) and turn them into
core objects, so one file drives a run offline, through ROS, and in the bag.  Angles are radians,
times seconds, torques N m.
"""

from __future__ import annotations

import functools
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core.arm import ArmParams, Disturbance
from delay_control.core.controllers import POLICIES, ControllerSpec
from delay_control.core.delay_estimator import EstimatorConfig
from delay_control.core.delay_line import DelaySchedule
from delay_control.core.laws import G_K1, G_SCHED_WIDTH, GAIN_NAMES, KINDS, LAWS
from delay_control.core import sensing as sensing_model
from delay_control.core.errors import ConfigError
from delay_control.core.simulate import Experiment
from delay_control.core.trajectory import SineProfile
from delay_control import param_files, realtime, sources
from delay_control.param_spec import INF, Param

#: Parameters every rclpy node declares itself (a file may set them for any node).
_BUILTIN = frozenset({'use_sim_time', 'start_type_description_service'})


def _pair(name: str, default: list[float], description: str, lo: float = 0.0, hi: float = INF) -> Param:
    return Param(name, default, description, lo=lo, hi=hi, length=2)


JOINTS = Param('joint_names', ['joint1', 'joint2'], 'joint names, in the order of the arrays on the wire', length=2,
               read_only=True)
RATE = Param('rate_hz', 1000.0, 'loop rate, Hz', lo=1.0, hi=10000.0, read_only=True)
DIAG = Param('diagnostics_period', 1.0, 'period of /diagnostics messages, s', lo=0.05, hi=60.0)
#: Orchestrated runs: publish nothing until ~/start (see nodes.gate.RunGate).
PAUSED = Param('start_paused', False, 'publish nothing (no timer output, no diagnostics) until a ~/start request',
               read_only=True)

#: Real time by role, what a node started by hand asks for (as ros2_control's controller_manager asks
#: SCHED_FIFO 50) and ``run --realtime on`` gives it: the loop at 50, the generator below it.
REALTIME_PRIORITY = {'plant_sim': 50, 'delay_relay': 50, 'predictor_controller': 50, 'trajectory_generator': 45}
#: ``off`` in the environment when a process starts: every node's defaults are the default scheduler
#: and nothing locked (the test suite sets it: no SCHED_FIFO loops on its 2 cores); ``run`` reads it too.
REALTIME_ENV = 'DELAY_CONTROL_REALTIME'


def realtime_values(node: str, on: bool = True) -> dict[str, Any]:
    """``node``'s ``realtime.*`` by role (``on``: SCHED_FIFO, memory locked, gc frozen, CPU latency 0), or none."""
    if on:
        return {'realtime.policy': 'fifo', 'realtime.priority': REALTIME_PRIORITY[node], 'realtime.lock_memory': True,
                'realtime.gc': 'freeze', 'realtime.cpu_latency': 0}
    return {'realtime.policy': 'other', 'realtime.lock_memory': False, 'realtime.gc': 'default',
            'realtime.cpu_latency': -1}


def realtime_by_default() -> bool:
    """Whether nodes default to real time: unless :data:`REALTIME_ENV` is ``off``."""
    return os.environ.get(REALTIME_ENV, '').strip().lower() != 'off'


def _source_params(node: str) -> tuple[Param, ...]:
    """The expected publisher of each subscription ``node`` watches (delay_control.sources)."""
    return tuple(
        Param(w.param, w.default, f'the only node that may publish on {w.topic.name} (a node name, in this '
              'node\'s namespace, or fully qualified); another publisher there is refused and stops the loop '
              "safely; empty: any publisher (as ros2_control)", pattern=sources.NAME_PATTERN,
              pattern_help='empty, a node name or a fully qualified node name')
        for w in sources.watched(node))


def _realtime_params(node: str) -> tuple[Param, ...]:
    """Real-time execution (delay_control.realtime): read once, when the node starts; defaults by role."""
    v = {'realtime.priority': REALTIME_PRIORITY[node], **realtime_values(node, realtime_by_default())}
    return (
        Param('realtime.policy', v['realtime.policy'], 'scheduling policy: other (default scheduler), fifo or rr '
              f'(SCHED_FIFO/RR; default fifo, other when {REALTIME_ENV}=off; refused without the rtprio limit: the '
              'node warns once and runs on; at the default scheduler the process\'s threads but the loop\'s run '
              'SCHED_BATCH, which any user may set)', choices=('other', 'fifo', 'rr'), read_only=True),
        Param('realtime.priority', v['realtime.priority'], 'real-time priority for fifo/rr (ros2_control uses 50; '
              'the generator 45, below the loop)', lo=1, hi=99, read_only=True),
        Param('realtime.cpus', '', 'CPUs to run on, as taskset -c takes them (e.g. "1" or "0-1"); empty: all',
              read_only=True),
        Param('realtime.lock_memory', v['realtime.lock_memory'], 'mlockall: lock current and future pages (no page '
              f'faults in the loop; default true, false when {REALTIME_ENV}=off)', read_only=True),
        Param('realtime.gc', v['realtime.gc'], "Python's garbage collector: default, freeze (start-up's objects "
              'frozen) or manual (frozen, and young objects collected where a tick has time to spare); default '
              f'freeze, default when {REALTIME_ENV}=off', choices=('default', 'freeze', 'manual'), read_only=True),
        Param('realtime.cpu_latency', v['realtime.cpu_latency'], 'longest CPU wake-up latency while the node runs, '
              'us (/dev/cpu_dma_latency, as cyclictest holds it: 0 keeps the CPUs out of idle states a timer must '
              f'wake them from); -1: leave it; default 0, -1 when {REALTIME_ENV}=off; refused without write access '
              'to the device (root\'s): the node warns once and runs on', lo=-1, hi=realtime.CPU_LATENCY_MAX,
              read_only=True),
    )


#: Default gains by law and name (per link), from the law table (delay_control/core/laws.py).
DEFAULT_GAINS: dict[str, dict[str, list[float]]] = {
    kind: {g.name: list(g.default) for g in law.gains} for kind, law in LAWS.items()
}

NODE_PARAMS: dict[str, tuple[Param, ...]] = {
    'plant_sim': (
        JOINTS,
        RATE,
        DIAG,
        Param('p1', 3.473, 'inertia constant p1, kg m^2', lo=1e-6, hi=1e4, read_only=True),
        Param('p2', 0.196, 'inertia constant p2, kg m^2', lo=1e-6, hi=1e4, read_only=True),
        Param('p3', 0.242, 'inertia coupling constant p3, kg m^2', lo=0.0, hi=1e4, read_only=True),
        _pair('fd', [5.3, 1.1], 'viscous friction per link, N m s'),
        _pair('fs', [8.45, 2.35], 'Coulomb-like friction per link (times tanh(dq)), N m'),
        _pair('torque_limit', [240.0, 20.0], 'actuator torque limit per link, N m', lo=1e-6),
        Param('torque_policy', 'clamp', 'what a command beyond the limits does: clamp it, or abort the run',
              choices=POLICIES),
        _pair('initial_position', [0.0, 0.0], 'joint positions at t = 0, rad', lo=-100.0, hi=100.0),
        _pair('initial_velocity', [0.0, 0.0], 'joint velocities at t = 0, rad/s', lo=-100.0, hi=100.0),
        _pair('disturbance_amplitude', [0.0, 0.0], 'additive disturbance amplitude per link, N m', lo=-1e4, hi=1e4),
        _pair('disturbance_frequency', [0.0, 0.0], 'disturbance frequency per link, Hz', lo=0.0, hi=1e3),
        _pair('disturbance_phase', [0.0, 0.0], 'disturbance phase per link, rad', lo=-100.0, hi=100.0),
        Param('substeps', 1, 'RK4 steps per control period', lo=1, hi=1000, read_only=True),
        Param('command_timeout', 0.05, 'a command older than this gives zero torque, s', lo=1e-4, hi=60.0),
        Param('clock_mode', 'wall', 'wall: timers on the node clock; lockstep: own /clock, one step per command',
              choices=('wall', 'lockstep'), read_only=True),
        Param('lockstep_timeout', 5.0, 'lockstep: warn when no command came back for this long (wall time), s',
              lo=0.01, hi=3600.0),
        Param('max_steps', 0, 'lockstep: stop stepping after this many samples (0: no limit)', lo=0, hi=2**62,
              read_only=True),
        # the sensing model (delay_control/core/sensing.py); off: the controller sees the exact state
        Param('sensing.enabled', False, 'sensing model on: quantised positions, backward-difference velocity, '
              'torque ripple and noise (below)', read_only=True),
        Param('sensing.counts_per_rev', 614400.0, 'position counts per revolution (the paper\'s resolvers: 614400; '
              '0: exact)', lo=0.0, hi=1e12, read_only=True),
        Param('sensing.velocity_filter', 0.0, 'time constant of the first-order filter on the backward-difference '
              'velocity, s (0: none)', lo=0.0, hi=10.0, read_only=True),
        _pair('sensing.torque_noise', [0.0, 0.0], 'standard deviation of white torque noise per link, N m', hi=1e4),
        _pair('sensing.ripple_amplitude', [0.0, 0.0], 'torque ripple amplitude per link (A sin(n q)), N m',
              lo=-1e4, hi=1e4),
        _pair('sensing.ripple_cycles', [0.0, 0.0], 'torque ripple cycles per revolution per link (n)', lo=-1e6, hi=1e6),
        Param('sensing.seed', 0, 'seed of the torque noise', lo=0, hi=2**31 - 1, read_only=True),
        PAUSED,
        *_source_params('plant_sim'),
        *_realtime_params('plant_sim'),
    ),
    'delay_relay': (
        DIAG,
        Param('delay', 0.05, 'injected input delay (the paper\'s software delay), s', lo=0.0, hi=10.0),
        Param('message_type', 'std_msgs/msg/Float64MultiArray', 'type of the relayed messages (relayed serialized)',
              read_only=True),
        Param('delay_model', 'constant', 'delay model (steps, drift: delay_schedule)',
              choices=('constant', 'uniform', 'gaussian', 'trace', 'steps', 'drift')),
        Param('delay_schedule', [0.0, 0.05], 'steps/drift models: [t0, d0, t1, d1, ...], s: from t_i (since the first '
              'input; lockstep: sample / rate_hz) the delay is d_i (steps), or runs linearly through the points from '
              '(0, delay) (drift)', lo=0.0, hi=86400.0),
        Param('jitter', 0.0, 'uniform: half-width; gaussian: standard deviation of the added delay, s', lo=0.0,
              hi=10.0),
        Param('delay_trace', [0.0], 'trace model: delays replayed in a loop, s', lo=0.0, hi=10.0),
        Param('drop_probability', 0.0, 'probability that a message is dropped', lo=0.0, hi=1.0),
        Param('seed', 0, 'random seed of the delay model and drops', lo=0, hi=2**31 - 1),
        Param('max_rate_hz', 2000.0, 'highest input rate the buffer is sized for, Hz', lo=1.0, hi=1e5, read_only=True),
        Param('lockstep', False, 'sample-shift mode for lockstep runs: one output per input (see README)',
              read_only=True),
        Param('rate_hz', 1000.0, 'lockstep: sample rate that turns delay into samples, Hz', lo=1.0, hi=10000.0,
              read_only=True),
        PAUSED,
        *_source_params('delay_relay'),
        *_realtime_params('delay_relay'),
    ),
    'predictor_controller': (
        JOINTS,
        RATE,
        DIAG,
        Param('controller', 'pd_ctr', 'control law', choices=KINDS),
        *(
            _pair(f'{kind}.{g.name}', list(g.default), f'{kind}: {g.description}', lo=g.lo, hi=g.hi)
            for kind, law in LAWS.items()
            for g in law.gains
        ),
        Param('assumed_delay', 0.05, 'tau_hat: the injected delay the predictor assumes, s', lo=0.0, hi=10.0),
        Param('loop_delay', 0.0, 'delay the ROS loop adds beyond the relay (added to assumed_delay), s: on the '
              'wall clock one sample of read-compute-write (the configs set 0.001 at 1 kHz); lockstep: 0', lo=0.0,
              hi=1.0),
        Param('delay_estimation', 'off', 'auto: measure the input delay online (commands sent against the effort '
              'joint_states reports applied) and move tau_hat towards it, starting from assumed_delay + loop_delay; '
              'off: tau_hat stays', choices=('off', 'auto')),
        Param('gain_schedule', 'off', "table1: the compensated law's gains follow tau_hat as Table 1's tuned gains "
              'follow the delay (config/table1_*.yaml): each gain times its Table 1 value at tau_hat over that at '
              'gain_schedule_delay, linear between Table 1\'s delays (with delay_estimation auto, where tau_hat '
              'moves); off: the gains stay as configured', choices=('off', 'table1')),
        Param('gain_schedule_delay', 0.05, 'the delay the configured gains are tuned for, s: there the gain schedule '
              'leaves them as configured', lo=0.0, hi=10.0),
        Param('estimator.window', 400, 'samples of commands and efforts per delay estimate', lo=20, hi=100000),
        Param('estimator.every', 25, 'samples between delay estimates', lo=1, hi=100000),
        Param('estimator.min_delay', 0.0, 'lowest delay searched and lowest tau_hat, s', lo=0.0, hi=10.0),
        Param('estimator.max_delay', 0.3, 'highest delay searched and highest tau_hat, s', lo=1e-3, hi=10.0,
              read_only=True),
        Param('estimator.min_confidence', 0.5, 'an estimate below this confidence (0..1) is not followed', lo=0.0,
              hi=1.0),
        Param('estimator.min_excitation', 1e-6, 'a joint whose command changes less than this per sample (RMS, '
              'N m) is not used for the estimate', lo=0.0, hi=1e6),
        Param('estimator.rate', 0.5, 'largest change of tau_hat, s per s', lo=1e-6, hi=100.0),
        Param('estimator.track', 20, 'search radius around the last confident estimate, samples (0: whole range)',
              lo=0, hi=100000),
        Param('b_matrix', [0.0], 'pd_ctr B, row-major 2x2; [] or [0.0]: M^-1 of the inertia model at q2 = 0', lo=-1e6,
              hi=1e6),
        Param('b_scale_percent', 0.0, 'elementwise change of B, % (Table 2)', lo=-99.0, hi=1000.0),
        Param('model.p1', 3.473, 'pid_ctr inertia model p1, kg m^2', lo=1e-6, hi=1e4),
        Param('model.p2', 0.196, 'pid_ctr inertia model p2, kg m^2', lo=1e-6, hi=1e4),
        Param('model.p3', 0.242, 'pid_ctr inertia model p3, kg m^2', lo=0.0, hi=1e4),
        _pair('torque_limit', [240.0, 20.0], 'command limit per link, N m', lo=1e-6),
        Param('torque_policy', 'abort', 'at a limit: abort (command zero from then on, as the paper) or clamp',
              choices=POLICIES),
        Param('state_timeout', 0.02, 'joint_states older than this: skipped on arrival (the previous command holds), '
              'zero command on a timer step; none for this long: zero command, s', lo=1e-4, hi=60.0),
        Param('reference_timeout', 0.05, 'a reference older than this: command zero, s', lo=1e-4, hi=60.0),
        Param('input_loss_abort', 1.0, 'wall clock: once the loop has closed, zero commands for a stale input for '
              'longer than this abort the run (zero from then on, diagnostics ERROR), s (0: never)', lo=0.0, hi=3600.0),
        Param('trigger', 'arrival', 'wall clock: arrival (one step per joint state as it arrives) or timer (a step at '
              'rate_hz on the newest inputs); joint_states: one step per state, with the reference of its stamp '
              '(lockstep)', choices=('arrival', 'timer', 'joint_states'), read_only=True),
        PAUSED,
        *_source_params('predictor_controller'),
        *_realtime_params('predictor_controller'),
    ),
    'trajectory_generator': (
        JOINTS,
        RATE,
        DIAG,
        Param('profile', 'paper', 'paper: 20 sin(1.5 t)(1 - exp(-0.01 t^3)) deg; sine: the parameters below',
              choices=('paper', 'sine')),
        _pair('amplitude', [0.3490658503988659, 0.3490658503988659], 'sine amplitude per joint, rad', lo=-100.0,
              hi=100.0),
        _pair('omega', [1.5, 1.5], 'sine angular frequency per joint, rad/s', lo=0.0, hi=1e4),
        _pair('ramp', [0.01, 0.01], 'smooth start c of 1 - exp(-c t^3) per joint, 1/s^3 (0: none)', lo=0.0, hi=1e6),
        _pair('offset', [0.0, 0.0], 'offset per joint, rad', lo=-100.0, hi=100.0),
        _pair('phase', [0.0, 0.0], 'phase per joint, rad', lo=-100.0, hi=100.0),
        Param('clock_mode', 'wall', 'wall: timer; lockstep: one reference per /clock tick',
              choices=('wall', 'lockstep'), read_only=True),
        Param('lead', 0.001, 'wall clock: publish each sample this long before its time, s (rounded to whole '
              'periods; the controller steps on each joint state at once with the reference of its time, where a '
              'generator on its own timer phase would make it wait for up to a period); lockstep: unused',
              lo=0.0, hi=1.0, read_only=True),
        PAUSED,
        *_realtime_params('trajectory_generator'),
    ),
    # Not a node: settings of a whole run (the orchestrator and the offline tools).
    'experiment': (
        Param('duration', 20.0, 'length of the run, s', lo=1e-3, hi=86400.0),
        Param('clock', 'wall', 'wall or lockstep', choices=('wall', 'lockstep')),
        Param('label', '', 'free text stored with the results'),
    ),
}


def param(node: str, name: str) -> Param:
    """Return the declaration of ``node``'s parameter ``name``."""
    for p in NODE_PARAMS[node]:
        if p.name == name:
            return p
    raise ConfigError(f'{node} has no parameter {name!r}')


def defaults(node: str) -> dict[str, Any]:
    """Return ``node``'s default parameter values."""
    return {p.name: p.default for p in NODE_PARAMS[node]}


def check(node: str, values: Mapping[str, Any], *, unknown_ok: bool = False) -> list[str]:
    """Return every reason ``values`` (a subset of ``node``'s parameters) is refused."""
    table = {p.name: p for p in NODE_PARAMS[node]}
    n_joints = len(values.get('joint_names', JOINTS.default))
    errors = []
    for name, value in values.items():
        p = table.get(name)
        if p is None:
            if not unknown_ok and name not in _BUILTIN:
                errors.append(f'{node}: unknown parameter {name!r}')
            continue
        msg = p.check(value, n_joints)
        if msg:
            errors.append(f'{node}: {msg}')
    return errors


def _declared(node: str) -> frozenset[str]:
    return frozenset(p.name for p in NODE_PARAMS.get(node, ()))


def config_values(config: Mapping[str, Any] | None, node: str) -> dict[str, Any]:
    """``node``'s values in a configuration read back from elsewhere (a bag's), keys and order as rcl's.

    See :func:`delay_control.param_files.stored_sections`: keys rcl would not take are skipped,
    and the namespace is that of the named sections (the root when they disagree), never an error.
    """
    found = param_files.stored_sections(config)
    try:
        ns = param_files.namespace_of(found, NODE_PARAMS, 'configuration')
    except ConfigError:
        ns = ''
    return param_files.node_values(found, node, _declared(node), ns)


def load_params_file(path: str | Path, namespace: str | None = None) -> dict[str, dict[str, Any]]:
    """Read a ROS parameter file into ``{node: {name: value}}``, as rclpy gives each of our nodes its values.

    Node name keys follow rcl (see :class:`delay_control.param_files.Section`): ``predictor_controller``,
    ``/predictor_controller``, ``/arm/predictor_controller``, ``arm: predictor_controller:``,
    ``/**/predictor_controller``, ``/**``, ``/*``.  The nodes are taken in ``namespace``
    (default: the one the file's named sections are in, else the root).  Every value is
    checked; a section for a node this package does not have, or a parameter no node it
    applies to declares, is an error (a misspelling must not pass).

    Raises:
        ConfigError: The file is unreadable, not in ROS layout, or has a bad key or value.
    """
    where = str(path)
    found = param_files.file_sections(param_files.read_yaml(path), where)
    ns = param_files.namespace_of(found, NODE_PARAMS, where) if namespace is None else namespace.strip('/')
    errors = param_files.unknown_keys(found, {n: _declared(n) | _BUILTIN for n in NODE_PARAMS}, ns, where)
    out = {n: param_files.node_values(found, n, _declared(n), ns) for n in NODE_PARAMS}
    errors += [f'{where}: {e}' for n, values in out.items() for e in check(n, values)]
    if errors:
        raise ConfigError('\n'.join(dict.fromkeys(errors)))
    return out


def merged(node: str, values: Mapping[str, Any]) -> dict[str, Any]:
    """Return ``node``'s defaults updated with ``values``."""
    out = defaults(node)
    out.update(values)
    return out


def controller_spec(values: Mapping[str, Any], *, include_loop_delay: bool = True) -> ControllerSpec:
    """Build the core controller from ``predictor_controller`` parameter values."""
    v = merged('predictor_controller', values)
    kind = v['controller']
    bmat = v['b_matrix']
    if list(bmat) in ([], [0.0]):
        b_matrix = None
    elif len(bmat) == 4:
        b_matrix = [[bmat[0], bmat[1]], [bmat[2], bmat[3]]]
    else:
        raise ConfigError(f'b_matrix must have 4 elements (row-major 2x2) or be empty, got {list(bmat)!r}')
    model = ArmParams(p1=v['model.p1'], p2=v['model.p2'], p3=v['model.p3'])
    tau_hat = v['assumed_delay'] + (v['loop_delay'] if include_loop_delay else 0.0)
    return ControllerSpec(
        kind=kind,
        gains={g: v[f'{kind}.{g}'] for g in GAIN_NAMES[kind]},
        assumed_delay=tau_hat,
        b_matrix=b_matrix,
        b_scale_percent=v['b_scale_percent'],
        inertia_model=model,
        torque_limit=tuple(v['torque_limit']),
        torque_policy=v['torque_policy'],
        gain_schedule=table1_schedule(kind, float(v['gain_schedule_delay'])) if v['gain_schedule'] == 'table1' else (),
    )


@functools.lru_cache(maxsize=32)
def table1_schedule(kind: str, tuned_at: float) -> tuple[tuple[float, ...], ...]:
    """``kind``'s gains scheduled on ``tau_hat`` from Table 1's tuned gains (``ControllerSpec.gain_schedule``).

    One point per Table 1 delay (``config/table1_<NNN>ms.yaml``): each gain slot's factor is its Table 1
    value there over Table 1's (linearly interpolated) at ``tuned_at``, the delay the configured gains
    are tuned for, so the configured gains hold at ``tuned_at`` and change with ``tau_hat`` as Table 1's
    change with the delay.  Bounded at 1: the schedule lowers gains for a longer delay and never raises
    them above the configured ones (a shorter delay keeps them).  Only compensated laws are scheduled.
    """
    from delay_control import configs  # noqa: PLC0415 -- configs imports this module

    law = LAWS[kind]
    if not law.compensated:
        return ()
    delays, rows = [], []
    for ms in configs.table1_delays_ms():
        v = merged('predictor_controller', configs.load(configs.table_config(1, ms)).get('predictor_controller', {}))
        row = [1.0] * (G_SCHED_WIDTH - 1)  # a slot the law has no gain in keeps factor 1
        for gain in law.gains:
            row[gain.slot - G_K1], row[gain.slot - G_K1 + 1] = (float(x) for x in v[f'{kind}.{gain.name}'])
        delays.append(ms * 1e-3)
        rows.append(row)
    table = np.array(rows)
    at = np.array([np.interp(tuned_at, delays, table[:, j]) for j in range(table.shape[1])])
    return tuple((d, *np.minimum(table[i] / at, 1.0).tolist()) for i, d in enumerate(delays))


def delay_schedule(values: Mapping[str, Any]) -> DelaySchedule:
    """Build the relay's steps/drift schedule from ``delay_relay`` parameter values (checked whatever the model)."""
    v = merged('delay_relay', values)
    return DelaySchedule(v['delay'], v['delay_schedule'], drift=v['delay_model'] == 'drift')


def estimator_config(values: Mapping[str, Any]) -> EstimatorConfig:
    """Build the online delay estimator's settings from ``predictor_controller`` parameter values."""
    v = merged('predictor_controller', values)
    cfg = EstimatorConfig(
        window=int(v['estimator.window']), every=int(v['estimator.every']), min_delay=float(v['estimator.min_delay']),
        max_delay=float(v['estimator.max_delay']), min_confidence=float(v['estimator.min_confidence']),
        min_excitation=float(v['estimator.min_excitation']), rate=float(v['estimator.rate']),
        track=int(v['estimator.track']),
    )
    start = v['assumed_delay'] + v['loop_delay']
    if v['delay_estimation'] == 'auto' and not cfg.min_delay <= v['assumed_delay'] <= start <= cfg.max_delay:
        # tau_hat starts there and is bounded by them: outside, the first period would jump it to a bound
        raise ConfigError(f'estimator.min_delay {cfg.min_delay:g} s and estimator.max_delay {cfg.max_delay:g} s must '
                          f'bound the delay tau_hat starts from (assumed_delay + loop_delay = {start:g} s)')
    return cfg


def arm_params(values: Mapping[str, Any]) -> ArmParams:
    """Build the simulated arm from ``plant_sim`` parameter values."""
    v = merged('plant_sim', values)
    return ArmParams(p1=v['p1'], p2=v['p2'], p3=v['p3'], fd=tuple(v['fd']), fs=tuple(v['fs']),
                     torque_limit=tuple(v['torque_limit']))


def disturbance(values: Mapping[str, Any]) -> Disturbance:
    """Build the plant's disturbance from ``plant_sim`` parameter values."""
    v = merged('plant_sim', values)
    return Disturbance(
        amplitude=tuple(v['disturbance_amplitude']),
        frequency=tuple(v['disturbance_frequency']),
        phase=tuple(v['disturbance_phase']),
    )


def trajectory(values: Mapping[str, Any]) -> SineProfile:
    """Build the desired trajectory from ``trajectory_generator`` parameter values."""
    v = merged('trajectory_generator', values)
    if v['profile'] == 'paper':
        return SineProfile.paper()
    return SineProfile(amplitude=v['amplitude'], omega=v['omega'], ramp=v['ramp'], offset=v['offset'], phase=v['phase'])


def experiment(config: Mapping[str, Mapping[str, Any]]) -> Experiment:
    """Build the offline experiment a parameter set describes.

    The offline loop has no transport: the total delay is exactly the relay's
    ``delay``, so ``loop_delay`` is left out of ``tau_hat`` (as in lockstep runs).
    Keys may be rcl's (``/**``, ``/ns/node``, ...; see :func:`config_values`), as in a
    configuration stored in a bag by another tool.  The plant's sensing model is
    ``plant_sim``'s ``sensing.*`` (off: the ideal plant, the default ``Sensing()``), so
    ``resim`` and ``sweep --through-ros`` compare with what the nodes ran.
    """
    return experiment_of({n: config_values(config, n) for n in OFFLINE_NODES})


#: The sections an offline experiment reads.
OFFLINE_NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator', 'experiment')


def experiment_of(values: Mapping[str, Mapping[str, Any]]) -> Experiment:
    """Build the offline experiment of per-node values already read (``{node: {name: value}}``, unchecked here).

    :func:`experiment` reads a configuration into this form; a study (:mod:`delay_control.study`) changes
    some values per run and builds each run's experiment here, so both build it one way.
    """
    plant = merged('plant_sim', values.get('plant_sim', {}))
    sensing = sensing_model.from_params(plant)
    relay = merged('delay_relay', values.get('delay_relay', {}))
    exp = merged('experiment', values.get('experiment', {}))
    if relay['delay_model'] not in ('constant', 'steps') or relay['drop_probability'] > 0:
        raise ConfigError('the offline simulator models a constant delay, or steps of it, without drops '
                          '(delay_relay.delay_model)')
    ctrl = values.get('predictor_controller', {})
    return Experiment(
        controller=controller_spec(ctrl, include_loop_delay=False),
        estimation=estimator_config(ctrl) if merged('predictor_controller', ctrl)['delay_estimation'] == 'auto'
        else None,
        delay_schedule=delay_schedule(relay) if relay['delay_model'] == 'steps' else None,
        delay=relay['delay'],
        duration=exp['duration'],
        rate_hz=plant['rate_hz'],
        arm=arm_params(plant),
        trajectory=trajectory(values.get('trajectory_generator', {})),
        disturbance=disturbance(plant),
        substeps=plant['substeps'],
        initial_state=(*plant['initial_position'], *plant['initial_velocity']),
        label=exp['label'],
        sensing=sensing if sensing.enabled else sensing_model.Sensing(),
    )
