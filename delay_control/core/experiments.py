"""The paper's Tables 1-3 as experiment matrices, and the paper's numbers.

Table 1: the four controllers at seven delays (1-200 ms), assumed delay = actual.  Table 2:
PD+CTR at 100 ms, every element of ``B`` changed by a percentage.  Table 3: PD+CTR and PID+CTR
at 100 ms, the assumed delay off by a percentage; its -100 % row ("no prediction") is, as the
paper's numbers show, the traditional controller with its Table 1 gains (the compensated law
at ``tau_hat = 0`` is an optional extra row, ``variant``).  As in the paper, one gain set per
controller is fixed for a whole table.  Gains come from a base experiment per cell (built by
the caller from the configuration files); this module says which runs make a table.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass, replace
from importlib import resources
from typing import Any

from delay_control.core.errors import ConfigError
from delay_control.core.simulate import Experiment

TABLES = (1, 2, 3)
TABLE3_DELAY = 0.1
TABLE2_DELAY = 0.1
#: The traditional counterpart of each compensated controller (Table 3's -100 % row).
TRADITIONAL = {'pid_ctr': 'pid', 'pd_ctr': 'pd'}
#: Label of Table 3's other reading of -100 %: the compensated law with tau_hat = 0.
NO_PREDICTION = 'CTR law, tau_hat = 0'


def paper_tables() -> dict[str, Any]:
    """Return the paper's Tables 1-3 (``delay_control/data/paper_tables.json``, degrees)."""
    text = resources.files('delay_control').joinpath('data/paper_tables.json').read_text(encoding='utf-8')
    return json.loads(text)  # type: ignore[no-any-return]


@dataclass(frozen=True)
class Cell:
    """One run of a table and the paper's result for it.

    Attributes:
        table: 1, 2 or 3.
        key: The cell's column value: delay in ms (Table 1), % change of ``B`` (Table 2),
            % error of the assumed delay (Table 3).
        experiment: What to run.
        paper_rms: The paper's RMS error per link, deg.
        paper_max: The paper's maximum absolute error per link, deg (Table 1 only).
        column: The table column the cell belongs to (a controller name; Table 3's
            -100 % row runs the traditional controller in the compensated one's column).
        variant: Empty for the paper's reading of a cell; else what the extra row is.

    """

    table: int
    key: float
    experiment: Experiment
    paper_rms: tuple[float, float]
    paper_max: tuple[float, float] | None = None
    column: str = ''
    variant: str = ''

    @property
    def controller(self) -> str:
        """The cell's column: the controller the table reports (see ``column``)."""
        return self.column or self.experiment.controller.kind


def table_cells(table: int, base: Callable[[str, float], Experiment], *, variants: bool = False) -> list[Cell]:
    """Return the runs of ``table``.

    Args:
        table: 1, 2 or 3.
        base: ``base(controller, delay_s)`` returns the experiment (gains, plant, ...)
            to use for that controller at that actual delay; its assumed delay is
            replaced as the table requires.
        variants: Table 3: add the other reading of the -100 % row (the compensated
            law with ``tau_hat = 0``, labelled :data:`NO_PREDICTION`) after the paper's.

    """
    paper = paper_tables()
    cells: list[Cell] = []
    if table == 1:
        t1 = paper['table1']
        for kind in t1['rms']:  # the paper's columns
            for i, ms in enumerate(t1['delays_ms']):
                exp = base(kind, ms / 1000.0)
                exp = replace(exp, delay=ms / 1000.0).with_controller(assumed_delay=ms / 1000.0)
                cells.append(Cell(1, ms, exp, _pair(t1['rms'][kind][i]), _pair(t1['max_abs'][kind][i])))
    elif table == 2:
        t2 = paper['table2']
        for pct, rms in zip(t2['percent_change'], t2['rms']):
            exp = replace(base('pd_ctr', TABLE2_DELAY), delay=TABLE2_DELAY)
            exp = exp.with_controller(assumed_delay=TABLE2_DELAY, b_scale_percent=float(pct))
            cells.append(Cell(2, pct, exp, _pair(rms)))
    elif table == 3:
        t3 = paper['table3']
        for kind in ('pd_ctr', 'pid_ctr'):
            for pct, rms in zip(t3['percent_error'], t3['rms'][kind]):
                exp = replace(base(kind, TABLE3_DELAY), delay=TABLE3_DELAY)
                exp = exp.with_controller(assumed_delay=TABLE3_DELAY * (1.0 + pct / 100.0))
                if pct == -100:
                    trad = replace(base(TRADITIONAL[kind], TABLE3_DELAY), delay=TABLE3_DELAY)
                    cells.append(Cell(3, pct, trad.with_controller(assumed_delay=0.0), _pair(rms), column=kind))
                    if variants:
                        cells.append(Cell(3, pct, exp, _pair(rms), column=kind, variant=NO_PREDICTION))
                else:
                    cells.append(Cell(3, pct, exp, _pair(rms)))
    else:
        raise ConfigError(f'table must be one of {TABLES}, got {table!r}')
    return cells


def _pair(v: Any) -> tuple[float, float]:
    return float(v[0]), float(v[1])


def robust_conditions(table: int) -> list[Callable[[Experiment], Experiment]]:
    """What Table 2 or 3 varies, as conditions for tuning gains that finish every cell.

    These are the cells the compensated controller runs in the paper's reading; Table 3's
    -100 % row is the traditional controller, not a condition on the compensated gains.
    """
    paper = paper_tables()
    if table == 2:
        return [
            (lambda e, p=float(p): e.with_controller(b_scale_percent=p))
            for p in paper['table2']['percent_change']
            if p != 0
        ]
    if table == 3:
        return [
            (lambda e, p=float(p): e.with_controller(assumed_delay=e.delay * (1.0 + p / 100.0)))
            for p in paper['table3']['percent_error']
            if p not in (0, -100)
        ]
    raise ConfigError(f'only Tables 2 and 3 have robustness conditions, not {table!r}')
