"""The ``delay-control`` command line (placeholder until the subcommands land)."""

from __future__ import annotations

import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point."""
    print('delay-control: no subcommands yet', file=sys.stderr)
    return 2
