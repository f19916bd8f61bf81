"""``delay-control run`` and ``delay-control sweep --through-ros``: the command-line layer.

``delay_control.cli`` wires these in (its ``main`` prints errors and maps Ctrl-C).

Exit codes of ``run``: 0 for a run that completed; 1 for one that failed (a node died,
aborted at a torque limit, or did not come up: the message names it); 130 after Ctrl-C
(everything stopped cleanly, the bag complete); 2 for an error the user can fix,
raised as :class:`~delay_control.core.errors.DelayControlError` before anything starts.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from delay_control.core.controllers import KINDS


def add_run_arguments(p: argparse.ArgumentParser) -> None:
    """The flags of ``delay-control run``."""
    p.add_argument('--config', type=Path, help='ROS parameter file (default: config/default.yaml)')
    p.add_argument('--controller', choices=KINDS, help='control law (overrides the config)')
    p.add_argument('--delay', type=float, metavar='S', help='actual input delay, s (the predictor assumes it too)')
    p.add_argument('--assumed-delay', type=float, metavar='S', help='delay the predictor assumes, s')
    p.add_argument('--duration', type=float, metavar='S', help='length of the run, s')
    p.add_argument('--clock', choices=('wall', 'lockstep'), help='wall clock at 1 kHz, or lockstep sim time '
                   '(default: experiment.clock of the config)')
    p.add_argument('--plant', choices=('sim', 'external'), default='sim',
                   help='sim: plant_sim; external: a drive that publishes joint_states and takes '
                        'effort_controller/commands (ros2_control)')
    p.add_argument('--discovery', choices=('local', 'user'),
                   help="local: this machine only, a ROS domain of the run's own; user: the environment's "
                        'ROS_DOMAIN_ID, ROS_AUTOMATIC_DISCOVERY_RANGE and ROS_STATIC_PEERS, as any ROS tool, for a '
                        'drive on another computer (default: user with --plant external, else local)')
    p.add_argument('--single-process', action='store_true', help='all nodes in one process on one executor')
    p.add_argument('--realtime', choices=('on', 'off', 'config'), default=None,
                   help='on (default, or $DELAY_CONTROL_REALTIME): SCHED_FIFO by role (loop 50, generator 45, '
                        'recorder 40) and memory locked where permitted (else one warning); off: the default '
                        "scheduler; config: as the config's realtime.* parameters say")
    p.add_argument('--out', type=Path, help='output directory (default: runs/<time>_<controller>_<delay>_<clock>)')
    p.add_argument('--startup-timeout', type=float, default=60.0, metavar='S',
                   help='longest wait for the nodes to come up and connect (default 60)')
    p.add_argument('--no-figures', action='store_true', help='skip the PNG figures')
    p.add_argument('--quiet', action='store_true', help='no progress line while the experiment runs (stderr)')


def cmd_run(args: argparse.Namespace) -> int:
    """Run one experiment through the ROS stack; print and write its summary."""
    from delay_control.run import summary as summ  # noqa: PLC0415
    from delay_control.run.orchestrator import Orchestrator  # noqa: PLC0415
    from delay_control.run.plan import make_plan  # noqa: PLC0415

    plan = make_plan(config=args.config, controller=args.controller, delay=args.delay,
                     assumed_delay=args.assumed_delay, duration=args.duration, clock=args.clock,
                     plant=args.plant, single_process=args.single_process, realtime=args.realtime,
                     out=args.out, discovery=args.discovery)
    outcome = Orchestrator(plan, startup_timeout=args.startup_timeout, quiet=args.quiet).run()
    s = summ.build(plan, outcome)
    print(summ.format_text(s))
    if outcome.status == 'completed' and not getattr(args, 'no_figures', False):
        try:
            s['figures'] = [str(p) for p in summ.figures(plan)]
            print('  figures         ' + ', '.join(s['figures']))
        except Exception as err:  # noqa: BLE001 - no figures is not a failed run
            print(f'  figures         not written: {err}', file=sys.stderr)
    path = summ.write(s, plan.out)
    print(f'  summary         {path}')
    if outcome.error is not None:
        what = 'interrupted' if outcome.status == 'interrupted' else 'failed'
        print(f'delay-control run: {what}: {outcome.error}', file=sys.stderr)
    return outcome.exit_code


def cmd_sweep_through_ros(args: argparse.Namespace) -> int:
    """Every cell of ``--table`` through the ROS stack, beside the paper's and the offline numbers."""
    from delay_control.run.sweep import run_table  # noqa: PLC0415

    return run_table(args)


def add_sweep_arguments(p: argparse.ArgumentParser) -> None:
    """The flags ``sweep --through-ros`` uses (``delay_control.cli`` has ``--table`` already)."""
    p.add_argument('--duration', type=float, metavar='S', help='shorten every cell to S seconds')
    p.add_argument('--out', type=Path, help='one bag per cell under this directory (default runs/table<N>_<time>)')
    p.add_argument('--clock', choices=('wall', 'lockstep'), default='lockstep', help='default lockstep')
    p.add_argument('--multi-process', action='store_true', help='a process per node (default: one process)')
    p.add_argument('--startup-timeout', type=float, default=60.0, metavar='S')
