"""The subcommands through ROS: ``run`` (one experiment, recorded) and ``sweep --through-ros`` (a table).

Exit codes of ``run``: 0 for a run that completed; 1 for one that failed (a node died, aborted at a
torque limit, or did not come up: the message names it); 130 after Ctrl-C (everything stopped
cleanly, the bag complete); 2 for an error the user can fix, raised before anything starts.
rclpy and the orchestrator are imported only when such a command runs.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
from pathlib import Path
from typing import Any

from delay_control import realtime, topics
from delay_control.cli import flags
from delay_control.run.plan import DEFAULT_SHAPE, PROCESS_SHAPES
from delay_control.core.sensing import Sensing


def end_with_starter() -> bool:
    """A run started by a bench or a test (``procs.start`` names its pid) ends when that starter dies.

    As Ctrl-C ends it (SIGTERM to itself), within :data:`~delay_control.realtime.ORPHAN_GRACE` or by
    the kernel's timer after; its nodes then end with it.  Only where the starter is our parent: a
    command between them that forks (``su -c``) would read as the starter's death at once.
    """
    starter = os.environ.get(realtime.PARENT_ENV, '')
    if not starter.isdigit() or os.getppid() != int(starter):
        return False

    def stop() -> None:
        os.kill(os.getpid(), signal.SIGTERM)

    signal.signal(realtime.PARENT_DEATH_SIGNAL, realtime.on_parent_death_signal(stop))
    return realtime.die_with_parent(stop)


def cmd_run(args: argparse.Namespace) -> int:
    """Run one experiment through the ROS stack; print and write its summary."""
    end_with_starter()
    from delay_control.run import summary as summ  # noqa: PLC0415 -- rclpy is loaded only for a run through ROS
    from delay_control.run.orchestrator import Orchestrator  # noqa: PLC0415 -- as above
    from delay_control.run.plan import make_plan  # noqa: PLC0415 -- as above

    plan = make_plan(config=args.config, **flags.experiment_flags(args), clock=args.clock, plant=args.plant,
                     processes=args.processes, realtime=args.realtime, out=args.out,
                     discovery=args.discovery, exclude_topics=args.exclude_topics, state_source=args.state_source,
                     security=args.security)
    outcome = Orchestrator(plan, startup_timeout=args.startup_timeout, quiet=args.quiet).run()
    s = summ.build(plan, outcome)
    print(summ.format_text(s))
    if outcome.status == 'completed' and not args.no_figures:
        try:
            s['figures'] = [str(p) for p in summ.figures(plan)]
            print('  figures         ' + ', '.join(s['figures']))
        except Exception as err:  # noqa: BLE001 -- no figures is not a failed run
            print(f'  figures         not written: {err}', file=sys.stderr)
    path = summ.write(s, plan.out)
    print(f'  summary         {path}')
    if outcome.error is not None:
        what = 'interrupted' if outcome.status == 'interrupted' else 'failed'
        print(f'delay-control run: {what}: {outcome.error}', file=sys.stderr)
    return outcome.exit_code


def cmd_sweep_through_ros(args: argparse.Namespace, sensing: Sensing | None) -> int:
    """Every cell of ``--table`` through the ROS stack, beside the paper's and the offline numbers."""
    from delay_control.run.ros_table import run_table  # noqa: PLC0415 -- rclpy is loaded only for a run through ROS

    code, rows = run_table(args.table, duration=args.duration, out=args.out, clock=args.clock,
                           single_process=not args.multi_process, torque_policy=args.torque_policy,
                           sensing=sensing, startup_timeout=args.startup_timeout, quiet=args.quiet,
                           gains=args.gains)
    if args.json and code != 130:
        Path(args.json).write_text(json.dumps({'rows': rows}, indent=2, default=str), encoding='utf-8')
    return code


def add_through_ros_flags(p: argparse.ArgumentParser) -> None:
    """The flags ``sweep --through-ros`` adds to ``sweep``'s own."""
    flags.add(p, 'duration', duration={'help': 'shorten every cell to S seconds'})
    p.add_argument('--out', type=Path, help='one bag per cell under this directory (default runs/table<N>_<time>)')
    flags.add(p, 'clock', clock={'default': 'lockstep', 'help': 'default lockstep'})
    p.add_argument('--multi-process', action='store_true', help='a process per node (default: one process)')
    flags.add(p, 'startup_timeout')


def add_subcommands(sub: Any) -> None:
    """Add ``run`` to the subparsers action ``sub``."""
    p = sub.add_parser('run', help='the main job: one experiment through the ROS 2 nodes, recorded to a bag, '
                                   'summarised')
    flags.add(p, *flags.EXPERIMENT[:5], 'clock')
    p.add_argument('--plant', choices=('sim', 'external'), default='sim',
                   help='sim: plant_sim; external: a drive that publishes joint_states and takes '
                        'effort_controller/commands (ros2_control)')
    p.add_argument('--state-source', metavar='NODE',
                   help='the only node whose joint_states the controller takes (predictor_controller.state_source; '
                        "'' takes any); default plant_sim, with --plant external the one node publishing "
                        'joint_states once the drive is up (found at start)')
    p.add_argument('--security', type=Path, metavar='KEYSTORE',
                   help='SROS2: every process in its enclave /delay_control/<process> of this keystore (made by '
                        "ros2 security), ROS_SECURITY_ENABLE=true, ROS_SECURITY_STRATEGY=Enforce; needs a Fast DDS "
                        'with its security plugins (README, "Who may command the arm")')
    p.add_argument('--discovery', choices=('local', 'user'),
                   help="local: this machine only, a ROS domain of the run's own; user: the environment's "
                        'ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS, as any ROS tool, for a '
                        'drive on another computer (default: user with --plant external, else local)')
    p.add_argument('--processes', choices=PROCESS_SHAPES, default=None,
                   help=f'how the nodes share processes: one (all on one executor), control (generator, '
                        f'controller and relay in one, the plant in its own, as a drive would be), node (a process '
                        f'per node); default {DEFAULT_SHAPE} (README, "Process shapes")')
    p.add_argument('--single-process', dest='processes', action='store_const', const='one',
                   help='the same as --processes one')
    p.add_argument('--realtime', choices=('on', 'off', 'config'), default=None,
                   help='on (default, or $DELAY_CONTROL_REALTIME): SCHED_FIFO by role (loop 50, generator 45, '
                        'recorder 40: what a node started by hand defaults to) and memory locked where permitted '
                        "(else one warning); off: the default scheduler; config: as the config's realtime.* "
                        "parameters say (else the nodes' defaults)")
    p.add_argument('--out', type=Path, help='output directory (default: runs/<time>_<controller>_<delay>_<clock>)')
    p.add_argument('--exclude-topics', nargs='+', default=[], metavar='TOPIC',
                   help=f'leave these out of the bag, as rosbag2 record does (of {", ".join(topics.EXCLUDABLE)}; '
                        "the relay's output is the commands shifted by the delay: leaving it out eases a 2-core "
                        'machine)')
    flags.add(p, 'startup_timeout')
    p.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    flags.add(p, 'quiet', quiet={'help': 'no progress line while the experiment runs (stderr)'})
    p.set_defaults(func=cmd_run)
