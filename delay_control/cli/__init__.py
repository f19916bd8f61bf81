"""``delay-control``: run, sweep, tune and analyse delay-compensation experiments.

One parser; each module here adds a group of subcommands, thin layers over library functions.
An error the user can fix raises a DelayControlError: one line on stderr, exit 2.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from delay_control.cli import bags, offline, run
from delay_control.core.errors import DelayControlError


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of ``delay-control``."""
    parser = argparse.ArgumentParser(prog='delay-control', description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest='command', required=True)
    run.add_subcommands(sub)
    offline.add_subcommands(sub)
    bags.add_subcommands(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``delay-control``."""
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args))
    except DelayControlError as err:
        print(f'delay-control {args.command}: error: {err}', file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f'delay-control {args.command}: interrupted', file=sys.stderr)
        return 130
