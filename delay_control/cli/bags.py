"""The subcommands that read bags: report, replay, resim, play, layout, bag info/recover.

The analyses (numpy over the bag extra; rclpy for ``play``) are imported when their command runs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from delay_control import layouts, topics
from delay_control.analysis.errors import AnalysisError
from delay_control.cli import flags
from delay_control.figures import FigureError
from delay_control.progress import Progress

#: ``replay`` without an override succeeds when every command matches within this, N m.
REPLAY_TOLERANCE = 1e-9


_ROLE_HELP = {'joint_states': 'sensor_msgs/JointState', 'reference': 'trajectory_msgs/JointTrajectory',
              'command': "the controller's Float64MultiArray", 'applied': 'what the plant receives, Float64MultiArray'}


def _topic_flags(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group('topics (relative or absolute; a namespaced /ns/NAME is found too)')
    for role in topics.ROLES:
        g.add_argument(topics.ROLE_FLAGS[role], metavar='NAME',
                       help=f'{_ROLE_HELP[role]} (default {topics.ROLE_NAMES[role]})')
    p.add_argument('--joint-names', nargs='+', metavar='NAME',
                   help='joints to analyse (default: joint_names of the stored config, else from the messages)')


def _topics(args: argparse.Namespace) -> Any:
    from delay_control.analysis.recording import TopicNames  # noqa: PLC0415 -- the bag extra is optional

    given = {role: getattr(args, f'{role}_topic') for role in topics.ROLES}
    explicit = frozenset(role for role, name in given.items() if name)
    return TopicNames(**{role: name for role, name in given.items() if name}, explicit=explicit)


# -- report ---------------------------------------------------------------------------------


def cmd_report(args: argparse.Namespace) -> int:
    """Analyse one or more bags; print the report (--format) on stdout; with --out, write it and the figures."""
    from delay_control.analysis import report  # noqa: PLC0415 -- the bag extra is optional, loaded on use
    from delay_control.analysis.recording import load_recording  # noqa: PLC0415 -- as above

    options = report.ReportOptions(effort_timing=args.effort_timing, max_delay_s=args.max_delay)
    reports = []
    for i, bag in enumerate(args.bags):
        what = f'report {bag}' if len(args.bags) == 1 else f'report {bag} ({i + 1}/{len(args.bags)})'
        with Progress(what, unit='msgs', quiet=args.quiet) as bar:
            def step(done: int, total: int, bar: Progress = bar) -> None:
                bar.total = total
                bar.set(done)

            rec = load_recording(bag, topics=_topics(args), joints=args.joint_names, progress=step)
            reports.append(report.analyse(rec, options))
    sys.stdout.write(report.FORMATS[args.format](reports))
    if args.out is None:
        return 0
    out = args.out
    try:
        written = [report.write_report(reports, out, args.format)]
        if not args.no_figures:
            try:
                written += report.write_figures(reports, out, '.svg' if args.svg else '.png')
            except FigureError as err:
                print(f'no figures: {err}', file=sys.stderr)
    except OSError as err:
        raise AnalysisError(f'cannot write the report to {out}: {err}') from err
    if not args.quiet:
        print('written: ' + ', '.join(str(p) for p in written), file=sys.stderr)
    return 0


# -- replay / resim -------------------------------------------------------------------------


def cmd_replay(args: argparse.Namespace) -> int:
    """Feed the recorded inputs through a core controller; compare with the recorded commands."""
    from delay_control.analysis import replay  # noqa: PLC0415 -- the bag extra is optional, loaded on use
    from delay_control.analysis.recording import load_recording  # noqa: PLC0415 -- as above

    rec = load_recording(args.bag, topics=_topics(args), joints=args.joint_names,
                         need=('joint_states', 'reference', 'command'), want=())
    res = replay.replay(rec, controller=args.controller, gains=args.gains)
    print(replay.format_result(res))
    if args.figure:
        print(f'figure: {replay.plot(res, rec, args.figure)}')
    if res.compared == 0 and res.t_ns.size:
        print('no command could be recomputed (see "not reproduced" above)', file=sys.stderr)
        return 1
    if res.override:
        return 0
    if res.max_abs_diff <= REPLAY_TOLERANCE:
        return 0
    print(f'commands differ from the recording: max |difference| {res.max_abs_diff:.3g} N m > {REPLAY_TOLERANCE:g} N m '
          f'(first at command {res.first_mismatch}){replay.hint(res, rec)}', file=sys.stderr)
    return 1


def cmd_resim(args: argparse.Namespace) -> int:
    """Re-simulate the bag's configuration offline; print it beside the recorded run."""
    from delay_control.analysis import resim  # noqa: PLC0415 -- the bag extra is optional, loaded on use
    from delay_control.analysis.recording import load_recording  # noqa: PLC0415 -- as above

    rec = load_recording(args.bag, topics=_topics(args), joints=args.joint_names, need=('joint_states',),
                         want=('reference',))
    res = resim.resimulate(rec)
    print(resim.format_result(res))
    if args.figure:
        print(f'figure: {resim.plot(res, args.figure)}')
    return 0


# -- play -----------------------------------------------------------------------------------


def cmd_play(args: argparse.Namespace) -> int:
    """Publish the recorded messages with their timing (rclpy needed only here)."""
    from delay_control.analysis import play  # noqa: PLC0415 -- rclpy and the bag extra are optional, loaded on use

    return play.play(
        args.bag, rate=args.rate, topics=args.topics, loop=args.loop, clock_hz=args.clock, delay_s=args.delay,
        wait_s=args.wait_for_subscribers, ros_args=args.ros_args, timing=args.timing,
        quiet=args.quiet,
    )


# -- bag info / recover ---------------------------------------------------------------------


def cmd_bag_info(args: argparse.Namespace) -> int:
    """Topics, types, counts, duration and stored configuration of a bag."""
    from delay_control.bag import bag_info, format_info  # noqa: PLC0415 -- the bag extra is optional, loaded on use

    info = bag_info(args.bag)
    print(json.dumps(info, indent=2, default=str) if args.json else format_info(info))
    return 0


def cmd_bag_recover(args: argparse.Namespace) -> int:
    """Rewrite a cut-short bag as a complete one."""
    from delay_control.bag import recover_bag  # noqa: PLC0415 -- the bag extra is optional, loaded on use

    print(recover_bag(args.bag, keep_original=not args.no_keep_original, force=args.force))
    return 0


def cmd_layout(args: argparse.Namespace) -> int:
    """Print the installed layout's path once it is checked against the bag (every topic and field it plots)."""
    path = layouts.layout_path(args.tool)
    missing = layouts.check(args.tool, args.bag)
    if missing:
        raise layouts.LayoutError(f'the {args.tool} layout does not match bag {args.bag}: it has no '
                                  f'{", ".join(missing[:6])}{" ..." if len(missing) > 6 else ""} '
                                  f'({len(missing)} of the names the layout plots)')
    print(path)
    return 0


def add_subcommands(sub: Any) -> None:
    """Add report, replay, resim, play and bag (info, recover) to a subparsers action."""
    p = sub.add_parser('report', help='errors, delays, timing and drops of recorded runs; figures')
    p.add_argument('bags', nargs='+', type=Path, metavar='BAG', help='bag directories or .mcap files')
    p.add_argument('--out', type=Path, metavar='DIR',
                   help='also write report.<format> and the figures into DIR (default: nothing is written)')
    p.add_argument('--format', choices=('md', 'csv', 'json'), default='md',
                   help='what stdout carries (and report.<format> with --out): md (default), csv, json')
    p.add_argument('--svg', action='store_true', help='figures as SVG instead of PNG (with --out)')
    p.add_argument('--no-figures', action='store_true', help='with --out: write no figures')
    flags.add(p, 'quiet', quiet={'help': 'no progress or file lines on stderr'})
    p.add_argument('--effort-timing', choices=('end', 'start'), default='end',
                   help="JointState effort is the torque over the period ending (default, this project's plant) "
                        'or starting at the stamp')
    p.add_argument('--max-delay', type=flags.positive, default=1.0, metavar='S',
                   help='largest delay searched, s (default 1)')
    _topic_flags(p)
    p.set_defaults(func=cmd_report)

    p = sub.add_parser('replay',
                       help='feed recorded inputs through a core controller; compare with the recorded commands')
    p.add_argument('bag', type=Path, metavar='BAG')
    flags.add(p, 'controller', controller={'help': 'another control law than the recorded one'})
    p.add_argument('--gains', type=Path, metavar='FILE',
                   help='gains: a ROS parameter file (its predictor_controller section) or a YAML mapping '
                        'gain -> values')
    p.add_argument('--figure', type=Path, metavar='FILE', help='plot recorded and replayed commands (.png or .svg)')
    _topic_flags(p)
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser('resim', help="re-simulate the bag's configuration offline, beside the recorded result")
    p.add_argument('bag', type=Path, metavar='BAG')
    p.add_argument('--figure', type=Path, metavar='FILE', help='plot recorded and simulated positions (.png or .svg)')
    _topic_flags(p)
    p.set_defaults(func=cmd_resim)

    p = sub.add_parser('play', help='publish the recorded messages into ROS with their timing (like ros2 bag play)')
    p.add_argument('bag', type=Path, metavar='BAG')
    p.add_argument('--rate', type=flags.positive, default=1.0, help='playback speed factor (default 1)')
    p.add_argument('--topics', nargs='+', metavar='TOPIC', help='only these topics (default all)')
    p.add_argument('--loop', action='store_true', help='play again and again until interrupted')
    p.add_argument('--clock', type=flags.positive, nargs='?', const=40.0, metavar='HZ',
                   help='publish /clock (playback time) at HZ (default 40) while playing')
    p.add_argument('--timing', choices=('auto', 'log', 'stamp'), default='auto',
                   help='time messages by log time or by their stamp (auto: stamps for a lockstep bag of run)')
    p.add_argument('--delay', type=float, default=0.0, metavar='S', help='wait S seconds before playing')
    p.add_argument('--wait-for-subscribers', type=float, nargs='?', const=10.0, default=0.0, metavar='S',
                   help='before playing, wait up to S s (default 10) until every topic has a subscriber')
    flags.add(p, 'quiet')
    p.add_argument('--ros-args', nargs=argparse.REMAINDER, default=[], help='arguments for rclpy (remaps, ...)')
    p.set_defaults(func=cmd_play)

    p = sub.add_parser('layout', help='the Foxglove or PlotJuggler layout for a bag: checked against it, path printed')
    p.add_argument('tool', choices=('foxglove', 'plotjuggler'))
    p.add_argument('bag', type=Path, metavar='BAG', help='the bag the layout is for')
    p.set_defaults(func=cmd_layout)

    p = sub.add_parser('bag', help='inspect or repair a bag')
    bsub = p.add_subparsers(dest='bag_command', required=True)
    q = bsub.add_parser('info', help='topics, types, counts, duration and stored configuration')
    q.add_argument('bag', type=Path, metavar='BAG')
    q.add_argument('--json', action='store_true', help='print JSON')
    q.set_defaults(func=cmd_bag_info)
    q = bsub.add_parser('recover', help='rewrite a cut-short bag as a complete one (original kept as .orig)')
    q.add_argument('bag', type=Path, metavar='BAG')
    q.add_argument('--no-keep-original', action='store_true', help='do not keep the original file')
    q.add_argument('--force', action='store_true', help='rewrite complete files too')
    q.set_defaults(func=cmd_bag_recover)
