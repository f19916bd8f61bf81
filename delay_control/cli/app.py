"""The parser and entry point of ``delay-control`` (run, sweep, study, tune and analyse experiments).

One parser; each module here adds a group of subcommands, thin layers over library functions.
An error the user can fix raises a DelayControlError: one line on stderr, exit 2; so does a missing
optional dependency (an extra of setup.py, or ROS itself).
"""

from __future__ import annotations

import argparse
import signal
import sys
from collections.abc import Sequence

from delay_control.cli import bags, offline, run, study
from delay_control.core.errors import DelayControlError

#: Optional dependencies, by top-level module: what a command says when one is missing.
OPTIONAL = {
    **dict.fromkeys(('mcap', 'rosbags', 'zstandard'), "the 'bag' extra: pip install mcap rosbags zstandard"),
    'matplotlib': "the 'plots' extra: pip install matplotlib",
    **dict.fromkeys(('dask', 'distributed', 'pyarrow'), "the 'study' extra: pip install 'dask[distributed]' pyarrow"),
    **dict.fromkeys(('rclpy', 'rosidl_runtime_py', 'rosgraph_msgs', 'sensor_msgs', 'std_msgs', 'trajectory_msgs',
                     'diagnostic_msgs', 'builtin_interfaces', 'rcl_interfaces'),
                    'ROS 2 Jazzy: source /opt/ros/jazzy/setup.bash, or pip install the \'ros\' extra'),
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``delay-control``."""
    parser = argparse.ArgumentParser(prog='delay-control',
                                     description='run, sweep, study, tune and analyse delay-compensation experiments')
    sub = parser.add_subparsers(dest='command', required=True)
    run.add_subcommands(sub)
    offline.add_subcommands(sub)
    study.add_subcommands(sub)
    bags.add_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``delay-control``."""
    args = build_parser().parse_args(argv)
    # Ctrl-C (or kill -INT) is a KeyboardInterrupt even if our parent left SIGINT ignored, as a shell
    # does for a background job; Python would keep it ignored.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        return int(args.func(args))
    except DelayControlError as err:
        print(f'delay-control {args.command}: error: {err}', file=sys.stderr)
        return 2
    except ModuleNotFoundError as err:
        hint = OPTIONAL.get((err.name or '').split('.')[0])
        if hint is None:
            raise  # not an optional dependency: a bug, with its traceback
        print(f'delay-control {args.command}: error: {err.name} is not installed ({hint})', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'delay-control {args.command}: interrupted', file=sys.stderr)
        return 130
