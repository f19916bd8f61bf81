"""What one run will do: the merged, checked configuration and the mode's settings.

:func:`make_plan` turns a parameter file plus command-line overrides into a :class:`RunPlan`, every
value checked before anything starts; :func:`write_params` writes the file every node is started
with.  Wall clock: the predictor assumes ``assumed_delay + loop_delay``; lockstep: ``loop_delay = 0``,
each node in its lockstep mode, ``max_steps = duration * rate``, sim time for all but the plant.
Every node starts paused; discovery is the user's with ``--plant external``, else localhost and a
private domain (doc/run.md).
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from delay_control import configs, params, topics
from delay_control.core.delay_line import split_delay
from delay_control.core.errors import ConfigError
from delay_control.realtime import granted_text
from delay_control.ros_env import DISCOVERY

#: The loop's nodes, in the order they are started in wall-clock mode (the generator
#: last: its first sample is the trajectory's t = 0).
NODES = ('plant_sim', 'delay_relay', 'predictor_controller', 'trajectory_generator')
CLOCKS = ('wall', 'lockstep')
PLANTS = ('sim', 'external')
#: How the nodes are grouped into processes (``--processes``): ``one``, all in one process on one
#: executor; ``control``, the control side (generator, controller, relay) in one process and the
#: plant, which stands in for the drive, in its own (as ros2_control's controller_manager hosts
#: every controller in one process); ``node``, a process per node.  Every node stays runnable alone.
PROCESS_SHAPES = ('one', 'control', 'node')
#: The shape ``run`` uses unless told (chosen by measurement: README, "Process shapes").
DEFAULT_SHAPE = 'one'
#: The nodes of the control side (shape ``control``; with an external drive ``one`` is the same).
CONTROL_SIDE = ('delay_relay', 'predictor_controller', 'trajectory_generator')
#: ``predictor_controller.state_source`` of an external drive's run until the orchestrator has found the drive's
#: publisher of ``joint_states`` (empty: any, for the moment between its start and the find).
FIND_SOURCE = ''
#: ``--realtime``: by role (on), none (off), or as the configuration says (config).
REALTIME_MODES = ('on', 'off', 'config')
#: The recorder's SCHED_FIFO priority (on): below the loop's nodes (theirs: params.REALTIME_PRIORITY);
#: the orchestrator itself is never real-time.
RECORDER_PRIORITY = 40


@dataclass(frozen=True)
class RunPlan:
    """One run, fully decided.

    Attributes:
        config: ``{node: {param: value}}`` as the nodes get it (plus ``experiment``).
        clock: ``wall`` or ``lockstep``.
        plant: ``sim`` (plant_sim) or ``external`` (a real drive publishes joint_states).
        processes: How the nodes are grouped into processes, one of :data:`PROCESS_SHAPES`.
        out: Output directory.
        config_path: The parameter file the run started from.
        flags: The command-line choices, as given (stored in the bag).
        discovery: ``local`` or ``user`` (see the module doc).
        exclude_topics: Topics the recorder leaves out (of :data:`delay_control.topics.EXCLUDABLE`).
        security: An SROS2 keystore: every process in its enclave, security enforced (run/security.py).

    """

    config: dict[str, dict[str, Any]]
    clock: str
    plant: str
    processes: str
    out: Path
    config_path: Path
    flags: dict[str, Any] = field(default_factory=dict)
    discovery: str = 'local'
    exclude_topics: tuple[str, ...] = ()
    security: Path | None = None

    @property
    def duration(self) -> float:
        """Length of the run, s."""
        return float(self.config['experiment']['duration'])

    @property
    def rate_hz(self) -> float:
        """The loop rate, Hz."""
        return float(self.config['plant_sim']['rate_hz'])

    @property
    def steps(self) -> int:
        """Samples of a lockstep run."""
        return int(round(self.duration * self.rate_hz))

    @property
    def lockstep(self) -> bool:
        """Whether the run steps in lockstep."""
        return self.clock == 'lockstep'

    @property
    def nodes(self) -> tuple[str, ...]:
        """The nodes this run starts (no plant_sim with an external drive)."""
        return tuple(n for n in NODES if not (n == 'plant_sim' and self.plant == 'external'))

    @property
    def find_state_source(self) -> bool:
        """Whether the orchestrator finds the drive's ``joint_states`` publisher at start (external, none named)."""
        return self.plant == 'external' and self.config['predictor_controller'].get('state_source') == FIND_SOURCE

    @property
    def single_process(self) -> bool:
        """Whether every node of the run shares one process."""
        return len(self.groups) == 1

    @property
    def groups(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        """``(process name, its nodes)`` for each process of nodes the run starts, in start order.

        A process of several nodes is named by its shape (``loop``: all of them; ``control``: the
        control side); a process of one node by the node.
        """
        nodes = self.nodes
        if self.processes == 'node':
            return tuple((n, (n,)) for n in nodes)
        side = tuple(n for n in nodes if n in CONTROL_SIDE)
        if self.processes == 'control' and 'plant_sim' in nodes:
            return (('plant_sim', ('plant_sim',)), ('control', side))
        return (('loop', nodes),)

    def describe_processes(self) -> str:
        """The shape in words, for the logs and the summary."""
        return ', '.join(n if len(g) == 1 else f'{n} ({" + ".join(g)})' for n, g in self.groups)

    @property
    def bag(self) -> Path:
        """The bag directory."""
        return self.out / 'bag'

    @property
    def params_file(self) -> Path:
        """The parameter file every node is started with."""
        return self.out / 'params.yaml'

    def stored_config(self) -> dict[str, Any]:
        """What goes into the bag: the parameters by node plus ``run`` (flags and mode)."""
        run = {'clock': self.clock, 'plant': self.plant, 'processes': self.processes,
               'single_process': self.single_process,
               'config_file': str(self.config_path), 'params_file': str(self.params_file),
               'steps': self.steps if self.lockstep else None, 'flags': self.flags, 'discovery': self.discovery}
        return {**{n: dict(v) for n, v in self.config.items()}, 'run': run}


def _set(cfg: dict[str, dict[str, Any]], node: str, **values: Any) -> dict[str, dict[str, Any]]:
    return configs.override(cfg, node, **values)


def make_plan(
    *,
    config: Path | None = None,
    controller: str | None = None,
    delay: float | None = None,
    assumed_delay: float | None = None,
    duration: float | None = None,
    clock: str | None = None,
    plant: str = 'sim',
    processes: str | None = None,
    realtime: str | None = None,
    out: Path | None = None,
    overrides: Mapping[str, Mapping[str, Any]] | None = None,
    discovery: str | None = None,
    exclude_topics: Sequence[str] = (),
    state_source: str | None = None,
    security: Path | None = None,
) -> RunPlan:
    """Merge ``config`` (default: configs.default_config()) with the flags and check it all.

    Args:
        overrides: Further ``{node: {param: value}}`` (e.g. a sweep cell's ``b_scale_percent``).
        processes: One of :data:`PROCESS_SHAPES` (default :data:`DEFAULT_SHAPE`).
        discovery: ``local`` or ``user``; default ``user`` for ``plant='external'``, else ``local``.
        exclude_topics: Topics not to record, each of :data:`delay_control.topics.EXCLUDABLE`.
        state_source: The node whose ``joint_states`` the controller takes (``predictor_controller.state_source``);
            default: ``plant_sim``, or with ``plant='external'`` the one node the graph shows publishing them
            once the drive is up (:data:`FIND_SOURCE`: the orchestrator finds it and sets the parameter).
        security: An SROS2 keystore with an enclave per process (:mod:`delay_control.run.security`).

    Raises:
        ConfigError: A value is refused (the message names it); nothing has been started.

    """
    path = Path(config) if config is not None else configs.default_config()
    cfg = configs.load(path)
    realtime = realtime or os.environ.get(params.REALTIME_ENV) or 'on'
    processes = processes or DEFAULT_SHAPE
    flags = {'config': str(path), 'controller': controller, 'delay': delay, 'assumed_delay': assumed_delay,
             'duration': duration, 'clock': clock, 'plant': plant, 'processes': processes,
             'realtime': realtime, 'discovery': discovery, 'exclude_topics': list(exclude_topics),
             'state_source': state_source, 'security': None if security is None else str(security)}
    if realtime not in REALTIME_MODES:
        raise ConfigError(f'--realtime must be one of {", ".join(REALTIME_MODES)}, got {realtime!r}')
    if processes not in PROCESS_SHAPES:
        raise ConfigError(f'--processes must be one of {", ".join(PROCESS_SHAPES)}, got {processes!r}')
    if plant not in PLANTS:
        raise ConfigError(f'--plant must be one of {", ".join(PLANTS)}, got {plant!r}')
    exclude_topics = [t if t.startswith('/') else f'/{t}' for t in exclude_topics]
    bad = [t for t in exclude_topics if t not in topics.EXCLUDABLE]
    if bad:
        raise ConfigError(f'--exclude-topics: {", ".join(bad)} cannot be left out; the topics that can: '
                          f'{", ".join(topics.EXCLUDABLE)} (the summary needs the others)')
    if discovery is None:
        discovery = 'user' if plant == 'external' else 'local'
    if discovery not in DISCOVERY:
        raise ConfigError(f'--discovery must be one of {", ".join(DISCOVERY)}, got {discovery!r}')
    cfg = configs.with_flags(cfg, controller=controller, delay=delay, assumed_delay=assumed_delay,
                             duration=duration, clock=clock)
    for node, values in (overrides or {}).items():
        cfg = _set(cfg, node, **dict(values))
    if state_source is not None:
        cfg = _set(cfg, 'predictor_controller', state_source=state_source)
    elif plant == 'external' and 'state_source' not in cfg.get('predictor_controller', {}):
        cfg = _set(cfg, 'predictor_controller', state_source=FIND_SOURCE)
    cfg = {n: params.merged(n, cfg.get(n, {})) for n in (*NODES, 'experiment')}
    mode = cfg['experiment']['clock']
    if plant == 'external' and mode == 'lockstep':
        raise ConfigError('--plant external runs on the wall clock: a real drive cannot step in lockstep '
                          '(experiment.clock / --clock)')
    cfg = _mode(cfg, mode)
    cfg = _realtime(cfg, realtime)
    _check(cfg, mode, plant)
    if out is None:
        c = cfg['predictor_controller']
        delay_ms = cfg['delay_relay']['delay'] * 1e3
        out = Path('runs') / time.strftime(f'%Y%m%d-%H%M%S_{c["controller"]}_{delay_ms:g}ms_{mode}')
    plan = RunPlan(cfg, mode, plant, processes, Path(out), path, flags, discovery,
                   tuple(dict.fromkeys(exclude_topics)), None if security is None else Path(security))
    if plan.security is not None:
        from delay_control.run import security as sec  # noqa: PLC0415 -- only for a secured run

        sec.check_keystore(plan.security, sec.enclaves(['recorder', *(name for name, _ in plan.groups)]))
    return plan


def _mode(cfg: dict[str, dict[str, Any]], mode: str) -> dict[str, dict[str, Any]]:
    """Set what the clock mode requires of every node (see module doc)."""
    lock = mode == 'lockstep'
    steps = int(round(cfg['experiment']['duration'] * cfg['plant_sim']['rate_hz']))
    cfg = _set(cfg, 'plant_sim', clock_mode=mode, max_steps=steps if lock else 0, start_paused=True)
    cfg = _set(cfg, 'delay_relay', lockstep=lock, start_paused=True)
    ctrl: dict[str, Any] = {'start_paused': True}
    if lock:
        ctrl['trigger'] = 'joint_states'
    elif cfg['predictor_controller']['trigger'] == 'joint_states':
        raise ConfigError('predictor_controller.trigger: joint_states is the lockstep trigger; on the wall clock '
                          'it is arrival (a step per joint state as it arrives) or timer')
    if lock:
        ctrl['loop_delay'] = 0.0
    cfg = _set(cfg, 'predictor_controller', **ctrl)
    cfg = _set(cfg, 'trajectory_generator', clock_mode=mode, start_paused=True)
    # Lockstep nodes are message-driven and take their time from their data, so none needs
    # ``use_sim_time``: rclpy's /clock subscription would cost each about 100 us a step (20 % of
    # lockstep's speed, measured), and the plant, which owns /clock, must not have it.
    for node in NODES:
        cfg[node]['use_sim_time'] = False
    return cfg


def _realtime(cfg: dict[str, dict[str, Any]], mode: str) -> dict[str, dict[str, Any]]:
    """Set every node's ``realtime.*`` by role (``on``: what a node started by hand defaults to) or to none."""
    if mode == 'config':
        return cfg
    for node in params.REALTIME_PRIORITY:
        cfg = _set(cfg, node, **params.realtime_values(node, on=mode == 'on'))
    return cfg


def recorder_realtime(plan: RunPlan) -> dict[str, Any]:
    """The recorder's settings (:class:`delay_control.realtime.Settings` fields): below the loop.

    Below it at the default scheduler too: every thread of the recorder SCHED_BATCH, which any user
    may set, so that none of its 4-5 thousand wake-ups a second preempts the loop's thread.

    Its collector is frozen in every mode (no privilege needed): its log times time every message of
    the run, and a full collection of its start-up heap (115 ms measured) reads as a stall of the loop.
    """
    # gc frozen and every thread batched at the default scheduler, whatever the mode
    return {**_recorder_scheduling(plan), 'gc': 'freeze', 'batch': 'all'}


def _recorder_scheduling(plan: RunPlan) -> dict[str, Any]:
    mode = plan.flags.get('realtime', 'on')
    if mode == 'off':
        return {'policy': 'other'}
    if mode == 'config':  # as strong as the weakest node asks, one below it
        rt = [v for n, v in plan.config.items()
              if n in params.REALTIME_PRIORITY and v.get('realtime.policy') != 'other']
        if not rt:
            return {'policy': 'other'}
        latency = [int(v['realtime.cpu_latency']) for v in rt if int(v.get('realtime.cpu_latency', -1)) >= 0]
        return {'policy': 'fifo', 'priority': max(1, min(int(v['realtime.priority']) for v in rt) - 5),
                'lock_memory': any(v.get('realtime.lock_memory') for v in rt), 'cpu_latency': min(latency, default=-1)}
    return {'policy': 'fifo', 'priority': RECORDER_PRIORITY, 'lock_memory': True, 'cpu_latency': 0}


def realtime_asked(plan: RunPlan, recorder: str) -> dict[str, dict[str, Any]]:
    """What each process is told to ask for: the nodes' ``realtime.*`` parameters, the recorder's spec."""
    out = {n: {k.split('.', 1)[1]: v for k, v in plan.config[n].items() if k.startswith('realtime.')}
           for n in plan.nodes}
    out[recorder] = recorder_realtime(plan)
    return out


def realtime_text(record: Mapping[str, Mapping[str, Any]]) -> str:
    """One line: what each process got (``{name: {"asked", "applied"}}``; the orchestrator stays off real time)."""
    parts = [f'{n} {granted_text(v.get("applied"), v.get("asked"))}' for n, v in record.items()]
    return ', '.join(parts) + '; orchestrator not real-time'


def realtime_refused(record: Mapping[str, Mapping[str, Any]]) -> list[str]:
    """The processes the system refused anything (as their ``applied["refused"]`` says)."""
    return [n for n, v in record.items() if (v.get('applied') or {}).get('refused')]


def _check(cfg: dict[str, dict[str, Any]], mode: str, plant: str = 'sim') -> None:
    """The cross-node checks a single node cannot make; and the core objects build."""
    errors: list[str] = []
    rates = {n: float(cfg[n]['rate_hz']) for n in NODES}
    if len(set(rates.values())) > 1:
        errors.append('rate_hz differs between nodes: ' + ', '.join(f'{n} {r:g}' for n, r in rates.items()))
    names = {n: list(cfg[n]['joint_names']) for n in ('plant_sim', 'predictor_controller', 'trajectory_generator')}
    if len({tuple(v) for v in names.values()}) > 1:
        errors.append('joint_names differ between nodes: ' + ', '.join(f'{n} {v}' for n, v in names.items()))
    rate = rates['plant_sim']
    steps = cfg['experiment']['duration'] * rate
    if steps < 1:
        errors.append(f'experiment.duration {cfg["experiment"]["duration"]} s is shorter than one sample '
                      f'at {rate:g} Hz')
    relay = cfg['delay_relay']
    if mode == 'wall' and plant == 'sim' and relay['delay_model'] == 'steps':
        errors.extend(_gap_check(relay, cfg['plant_sim']))
    if mode == 'lockstep':
        try:
            _, frac = split_delay(relay['delay'], 1.0 / rate, name='delay_relay.delay')
        except ConfigError as err:
            errors.append(str(err))
        else:
            if frac:
                errors.append(f'delay_relay.delay {relay["delay"]} s is not a whole number of samples at {rate:g} Hz '
                              '(the lockstep relay shifts by whole samples)')
        if not math.isclose(steps, round(steps), abs_tol=1e-6):
            errors.append(f'experiment.duration {cfg["experiment"]["duration"]} s is not a whole number of samples '
                          f'at {rate:g} Hz')
    for what, build in (('predictor_controller', lambda: params.controller_spec(cfg['predictor_controller'])),
                        ('plant_sim', lambda: (params.arm_params(cfg['plant_sim']),
                                               params.disturbance(cfg['plant_sim']))),
                        ('trajectory_generator', lambda: params.trajectory(cfg['trajectory_generator']))):
        try:
            build()
        except (ConfigError, ValueError) as err:
            errors.append(f'{what}: {err}')
    if errors:
        raise ConfigError('\n'.join(errors))


#: s: on the wall clock a relay's gap comes with the loop's jitter on top (its release error reaches ms).
GAP_MARGIN = 0.01


def _gap_check(relay: Mapping[str, Any], plant: Mapping[str, Any]) -> list[str]:
    """A step up of the relay's delay leaves the plant without commands for the step: not past its timeout."""
    try:
        rise = params.delay_schedule(relay).max_rise
    except ConfigError as err:
        return [f'delay_relay: {err}']
    timeout = float(plant['command_timeout'])
    if rise and timeout < rise + GAP_MARGIN - 1e-9:  # (the rise is a difference of two delays: to the ns)
        return [f'delay_relay.delay_schedule steps the delay up by {rise * 1e3:g} ms: the relay then releases '
                f'nothing for {rise * 1e3:g} ms, and plant_sim.command_timeout ({timeout:g} s) would zero the '
                f'torque in that gap; set plant_sim.command_timeout to at least {round(rise + GAP_MARGIN, 9):g} s']
    return []


def write_params(plan: RunPlan) -> Path:
    """Write ``<out>/params.yaml``: the merged configuration, loadable unchanged by every node."""
    header = (f'delay-control run: the merged, checked configuration of this run ({plan.clock} clock, '
              f'plant {plan.plant}).\nFrom {plan.config_path} and the flags {plan.flags}.\n'
              'Every node was started with --ros-args --params-file <this file>.')
    configs.write(plan.params_file, plan.config, header)  # writes no YAML aliases (rcl refuses them)
    # the file must read back as it was meant (the nodes' own loader is rcl's; this one is ours)
    params.load_params_file(plan.params_file)
    return plan.params_file
