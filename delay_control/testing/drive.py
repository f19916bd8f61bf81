"""A test drive that behaves as a robot PC running ros2_control does: ``python -m delay_control.testing.drive``.

It publishes ``/joint_states`` as joint_state_broadcaster does and takes ``/effort_controller/commands`` as an
effort forward_command_controller does (their QoS, joint order and bad-command handling), on the wall clock,
with an arm heavier than the nominal model.  For the tests and bench/; the full behaviour: ``doc/test_drive.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core.arm import NJ, ArmParams, Disturbance
from delay_control.core.errors import ConfigError
from delay_control.core.integrate import rk4_hold
from delay_control import topics
from delay_control.nodes.logs import Throttled
from delay_control.sources import Watched, check_name

#: How the drive's arm differs from the nominal model by default (the issue asks for 10-20 % higher).
MASS_SCALE = FRICTION_SCALE = 1.15
NAN = float('nan')


@dataclass(frozen=True)
class DriveConfig:
    """What the drive is.

    Attributes:
        joints: The arm's joints in command order (the effort controller's ``joints``).
        state_order: Every joint of ``/joint_states``, in the broadcaster's order; names not in
            ``joints`` are extra joints (position and velocity 0, effort NaN).
        positions_only: Publish an empty velocity array.
        command_timeout: No valid command for this long: zero torque, s.
        rate_hz: The update loop's rate.
        mass_scale: Factor on p1, p2, p3 of the nominal arm.
        friction_scale: Factor on both friction terms of the nominal arm.
        duration: Stop after this many seconds (0: run until signalled).
        command_source: The only node whose commands it takes (``''``: any, as ros2_control); with one, a
            second publisher is refused with every command from then on (delay_control.nodes.sources).

    """

    joints: tuple[str, ...] = ('joint1', 'joint2')
    state_order: tuple[str, ...] = ('joint2', 'gripper', 'joint1')
    positions_only: bool = False
    command_timeout: float = 0.1
    rate_hz: float = 1000.0
    mass_scale: float = MASS_SCALE
    friction_scale: float = FRICTION_SCALE
    duration: float = 0.0
    command_source: str = ''
    report: str | None = field(default=None, compare=False)

    def __post_init__(self) -> None:
        """Refuse what no drive could be, naming the option."""
        errors = []
        bad_source = check_name(self.command_source)
        if bad_source:
            errors.append(f'--command-source: {bad_source}')
        if len(self.joints) != NJ or len(set(self.joints)) != NJ or not all(self.joints):
            errors.append(f'--joints must be {NJ} distinct names, got {list(self.joints)}')
        missing = [j for j in self.joints if j not in self.state_order]
        if missing or len(set(self.state_order)) != len(self.state_order) or not all(self.state_order):
            errors.append(f'--state-order must name every joint of --joints once (and extra joints at most once), '
                          f'got {list(self.state_order)}')
        for name, value, lo, hi in (('--command-timeout', self.command_timeout, 1e-4, 60.0),
                                    ('--rate', self.rate_hz, 1.0, 10000.0),
                                    ('--mass-scale', self.mass_scale, 0.1, 10.0),
                                    ('--friction-scale', self.friction_scale, 0.0, 10.0),
                                    ('--duration', self.duration, 0.0, 1e6)):
            if not (math.isfinite(value) and lo <= value <= hi):
                errors.append(f'{name} must be in [{lo:g}, {hi:g}], got {value!r}')
        if errors:
            raise ConfigError('; '.join(errors))

    def arm(self) -> ArmParams:
        """The drive's arm: the nominal one with masses and friction scaled."""
        nominal = ArmParams()
        m, f = self.mass_scale, self.friction_scale
        return ArmParams(nominal.p1 * m, nominal.p2 * m, nominal.p3 * m,
                         tuple(v * f for v in nominal.fd), tuple(v * f for v in nominal.fs), nominal.torque_limit)


class Drive:
    """The drive without ROS: commands in, the arm stepped, the state out (time passed in, ns).

    ``command`` takes a message's values as they arrive; ``advance_to`` integrates the arm
    up to sample ``k`` with the torque held; ``latch`` picks the torque of the next period.
    """

    def __init__(self, cfg: DriveConfig) -> None:
        self.cfg = cfg
        self.arm = cfg.arm()
        self._p = self.arm.as_array()
        self._dist = Disturbance().as_array()
        self._limit = self.arm.torque_limit
        self.period = 1.0 / cfg.rate_hz
        self._timeout_ns = cfg.command_timeout * 1e9
        self.x = np.zeros(4)  # [q1, q2, dq1, dq2] in ``joints`` order
        self.k = 0  # the sample x is at
        self.held = (0.0, 0.0)  # torque latched for the period after sample k
        self.applied = (0.0, 0.0)  # torque applied over the period that ended at sample k
        self._newest: tuple[int, tuple[float, float]] | None = None  # (arrival, command)
        self._latched_arrival = -1
        self.counters = {'commands': 0, 'dropped_non_finite': 0, 'dropped_wrong_length': 0, 'latched_commands': 0,
                         'timeout_periods': 0, 'timeouts': 0, 'clamped_periods': 0, 'samples': 0, 'published': 0}
        self._timed_out = False
        index = {n: i for i, n in enumerate(cfg.joints)}
        #: for each published joint, its index in ``joints`` (None: an extra joint)
        self.layout = [index.get(n) for n in cfg.state_order]
        rk4_hold(self._p, self._dist, np.zeros(4), 0.0, self.period, 0.0, 0.0, 1)  # load the kernel now

    def command(self, data: Sequence[float], now_ns: int) -> str | None:
        """Take a command; the reason it was dropped, or None."""
        if len(data) != NJ:
            self.counters['dropped_wrong_length'] += 1
            return f'{len(data)} values, expected {NJ} ({", ".join(self.cfg.joints)})'
        u1, u2 = float(data[0]), float(data[1])
        if not (math.isfinite(u1) and math.isfinite(u2)):
            self.counters['dropped_non_finite'] += 1
            return f'non-finite value {[u1, u2]}'
        self.counters['commands'] += 1
        self._newest = (now_ns, (u1, u2))
        return None

    def advance_to(self, k: int) -> None:
        """Integrate the arm from sample ``self.k`` to ``k`` with the held torque."""
        h = self.period
        u1, u2 = self.held
        for j in range(self.k, k):
            rk4_hold(self._p, self._dist, self.x, j * h, h, u1, u2, 1)
        if k > self.k:
            self.counters['samples'] += k - self.k
            self.applied = self.held
            self.k = k

    def latch(self, now_ns: int) -> bool:
        """Hold the newest command (clamped) for what follows, or zero after the timeout; True on a new timeout."""
        newest = self._newest
        if newest is None:
            self.held = (0.0, 0.0)
            return False
        arrival, u = newest
        if now_ns - arrival > self._timeout_ns:
            self.held = (0.0, 0.0)
            self.counters['timeout_periods'] += 1
            started = not self._timed_out
            self._timed_out = True
            if started:
                self.counters['timeouts'] += 1
            return started
        self._timed_out = False
        if arrival != self._latched_arrival:
            self._latched_arrival = arrival
            self.counters['latched_commands'] += 1
        l1, l2 = self._limit
        held = (min(max(u[0], -l1), l1), min(max(u[1], -l2), l2))
        if held != u:
            self.counters['clamped_periods'] += 1
        self.held = held
        return False

    def state(self) -> tuple[list[float], list[float], list[float]]:
        """Position, velocity and effort in ``state_order`` (velocity empty for a positions-only drive)."""
        x, a = self.x, self.applied
        pos = [0.0 if i is None else float(x[i]) for i in self.layout]
        vel = [] if self.cfg.positions_only else [0.0 if i is None else float(x[2 + i]) for i in self.layout]
        eff = [NAN if i is None else float(a[i]) for i in self.layout]
        return pos, vel, eff

    def report(self) -> dict[str, Any]:
        """Configuration, arm and counters (what ``--report`` writes)."""
        return {'config': asdict(self.cfg), 'arm': self.arm.to_dict(), 'counters': dict(self.counters),
                'sim_time_s': self.k * self.period}


# --- ROS ---------------------------------------------------------------------------------------------------


def _qos() -> tuple[Any, Any]:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    states = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE,
                        durability=DurabilityPolicy.TRANSIENT_LOCAL)
    commands = QoSProfile(depth=1, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.BEST_EFFORT,
                          durability=DurabilityPolicy.VOLATILE)
    return states, commands


def _ros_main(cfg: DriveConfig, ros_args: list[str]) -> int:
    import rclpy
    from rclpy.node import Node
    from rclpy.signals import SignalHandlerOptions
    from sensor_msgs.msg import JointState
    from std_msgs.msg import Float64MultiArray

    from delay_control.nodes.pacing import Pacer
    from delay_control.nodes.sources import Sources
    from delay_control.nodes.process import make_executor, shutdown_executor, spin, stop_on_signals
    from delay_control.nodes.stamps import set_stamp

    qos_states, qos_commands = _qos()
    rclpy.init(args=['drive', '--ros-args', *ros_args] if ros_args else None,
               signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    drive = Drive(cfg)
    manager = Node('controller_manager')
    broadcaster = Node('joint_state_broadcaster')
    controller = Node('effort_controller')
    dropped = Throttled(controller.get_logger(), 1.0)
    log = manager.get_logger()
    clock = manager.get_clock()
    msg = JointState(name=list(cfg.state_order))
    pub = broadcaster.create_publisher(JointState, 'joint_states', qos_states)

    def on_command(m: Float64MultiArray) -> None:
        why = drive.command(m.data, clock.now().nanoseconds)
        if why is not None:
            dropped('warning', 'dropped', f'command dropped: {why}')

    watches = Sources(controller)
    watch = Watched('drive', 'command_source', topics.APPLIED)
    watches.subscription(watch, Float64MultiArray, '~/commands', on_command, qos_commands,
                         source=lambda: cfg.command_source)
    pacer = Pacer(cfg.rate_hz, max_burst=1_000_000)  # never skip: the arm keeps to the wall clock
    timer = None

    def on_tick() -> None:
        now = clock.now().nanoseconds
        due = pacer.due(now, timer.time_until_next_call() if pacer.t0_ns is None else None)
        if not due:
            return
        last = due[-1]
        drive.advance_to(last)
        set_stamp(msg.header.stamp, pacer.time_ns(last))
        msg.position, msg.velocity, msg.effort = drive.state()
        pub.publish(msg)
        drive.counters['published'] += 1
        if drive.latch(now):
            log.warning(f'no valid command for more than {cfg.command_timeout:g} s: zero torque')

    timer = manager.create_timer(1.0 / cfg.rate_hz, on_tick)
    nodes = [manager, broadcaster, controller]
    executor = make_executor()
    for n in nodes:
        executor.add_node(n)
    if cfg.duration:
        manager.create_timer(cfg.duration, stop.set)
    log.info(f'drive up: {pub.topic_name} in order {list(cfg.state_order)}'
             f'{" (positions only)" if cfg.positions_only else ""}, {controller.get_fully_qualified_name()}/commands '
             f'in order {list(cfg.joints)}, {cfg.rate_hz:g} Hz, command timeout {cfg.command_timeout:g} s, '
             f'arm masses x{cfg.mass_scale:g}, friction x{cfg.friction_scale:g}')
    try:
        spin(executor, stop=stop)
    except KeyboardInterrupt:
        pass
    finally:
        report = drive.report()
        report['missed_deadlines'] = pacer.missed
        report['sources'] = watches.values()
        shutdown_executor(executor, nodes)
        rclpy.try_shutdown()
        if cfg.report:
            Path(cfg.report).write_text(json.dumps(report, indent=1), encoding='utf-8')
        print('drive: ' + ', '.join(f'{k} {v}' for k, v in report['counters'].items()), file=sys.stderr, flush=True)
    return 0


def _names(text: str) -> tuple[str, ...]:
    return tuple(s.strip() for s in text.split(','))


def parse_args(argv: Sequence[str] | None = None) -> tuple[DriveConfig, list[str]]:
    """Options (``--ros-args ...`` after them goes to rclpy); ConfigError for a bad value."""
    argv = list(sys.argv[1:] if argv is None else argv)
    ros_args: list[str] = []
    if '--ros-args' in argv:
        i = argv.index('--ros-args')
        argv, ros_args = argv[:i], argv[i + 1:]
    d = DriveConfig()
    p = argparse.ArgumentParser(prog='python -m delay_control.testing.drive', description=__doc__.split('\n')[0])
    p.add_argument('--joints', type=_names, default=d.joints, metavar='A,B',
                   help='the arm joints in command order (default %(default)s)')
    p.add_argument('--state-order', type=_names, default=None, metavar='N,...',
                   help='joints of /joint_states in order; extra names get effort NaN (default joint2,gripper,joint1 '
                        'for the default joints, else the joints reversed with gripper between)')
    p.add_argument('--positions-only', action='store_true', help='publish an empty velocity array')
    p.add_argument('--command-timeout', type=float, default=d.command_timeout, metavar='S',
                   help='no valid command for this long gives zero torque (default %(default)s)')
    p.add_argument('--rate', type=float, default=d.rate_hz, metavar='HZ', help='update rate (default %(default)s)')
    p.add_argument('--mass-scale', type=float, default=d.mass_scale, metavar='X',
                   help='masses (p1, p2, p3) against the nominal arm (default %(default)s)')
    p.add_argument('--friction-scale', type=float, default=d.friction_scale, metavar='X',
                   help='friction (fd, fs) against the nominal arm (default %(default)s)')
    p.add_argument('--duration', type=float, default=0.0, metavar='S', help='stop after S seconds (default: never)')
    p.add_argument('--command-source', default='', metavar='NODE',
                   help='the only node whose commands it takes (e.g. delay_relay); another publisher is refused with '
                        'every command from then on, zero torque after --command-timeout (default: any, as '
                        'ros2_control)')
    p.add_argument('--report', metavar='FILE', help='write the counts here (JSON) on exit')
    a = p.parse_args(argv)
    order = a.state_order
    if order is None:
        order = (a.joints[-1], 'gripper', *reversed(a.joints[:-1])) if len(a.joints) == NJ else a.joints
    cfg = DriveConfig(joints=a.joints, state_order=order, positions_only=a.positions_only,
                      command_timeout=a.command_timeout, rate_hz=a.rate, mass_scale=a.mass_scale,
                      friction_scale=a.friction_scale, duration=a.duration, command_source=a.command_source,
                      report=a.report)
    return cfg, ros_args


def main(argv: Sequence[str] | None = None) -> int:
    """Run the drive until SIGINT/SIGTERM (or ``--duration``); 2 for a bad option."""
    try:
        cfg, ros_args = parse_args(argv)
    except ConfigError as err:
        print(f'drive: {err}', file=sys.stderr)
        return 2
    started = time.monotonic()
    code = _ros_main(cfg, ros_args)
    print(f'drive: ran {time.monotonic() - started:.1f} s', file=sys.stderr, flush=True)
    return code


if __name__ == '__main__':
    raise SystemExit(main())
