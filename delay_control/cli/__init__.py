"""``delay-control``: run, sweep, study, tune and analyse delay-compensation experiments.

The parser and entry point are :mod:`delay_control.cli.app`; this package imports nothing at import
time, so a subcommand's module (``offline``, ``bags``, ``run``, ``study``) can import ``flags`` without
an import cycle through the package.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of ``delay-control`` (see :func:`delay_control.cli.app.main`)."""
    from delay_control.cli import app  # noqa: PLC0415 -- the subcommands load on use

    return app.main(argv)


def build_parser() -> Any:
    """The argument parser of ``delay-control``."""
    from delay_control.cli import app  # noqa: PLC0415 -- as in main

    return app.build_parser()
