"""Fixtures of the analysis tests: one recorded run per session, the CLI, child processes.

Bags are all made here, in temporary directories (see ``analysis_bags.py``).
The CLI is called in process through ``delay_control.cli.main`` (errors the user can
fix: exit 2 and one line on stderr).
"""

from __future__ import annotations

import subprocess
from collections.abc import Iterator

import pytest
from analysis_bags import RecordedRun, recorded_run
from analysis_procs import Cli, CliResult, stop

from delay_control import cli as dc_cli


@pytest.fixture
def cli(capsys: pytest.CaptureFixture[str]) -> Cli:
    """``cli(*argv)``: run a bag subcommand in this process, return code and output."""

    def run(*argv: object) -> CliResult:
        capsys.readouterr()
        code = dc_cli.main([str(a) for a in argv])
        cap = capsys.readouterr()
        return CliResult(code, cap.out, cap.err)

    return run


@pytest.fixture(scope='session')
def run_bag(tmp_path_factory: pytest.TempPathFactory) -> RecordedRun:
    """The default configuration (PD+CTR, 50 ms) for 2 s, recorded as a lockstep run."""
    return recorded_run(tmp_path_factory.mktemp('runs') / 'pd_ctr_50ms')


@pytest.fixture
def processes() -> Iterator[list[subprocess.Popen[bytes]]]:
    """Child processes of one test; each is stopped at the end, whatever happened."""
    procs: list[subprocess.Popen[bytes]] = []
    try:
        yield procs
    finally:
        for proc in procs:
            stop(proc)
