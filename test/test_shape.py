"""Shape agreement with the paper, from sweep rows: a small case worked by hand, and the real sweeps."""

from __future__ import annotations

import math

import pytest

from delay_control.tables import runs as sweep
from delay_control.tables import shape


def _row(key: float, ours: list[float], paper: list[float], ok: bool = True, column: str = 'pd_ctr', table: int = 2,
         variant: str = '', at: float | None = None) -> dict:
    return {'table': table, 'key': key, 'column': column, 'variant': variant, 'rms_deg': ours, 'paper_rms_deg': paper,
            'ok': ok, 'aborted_at': at}


def test_spearman_by_hand() -> None:
    # ranks of b: 1, 2, 3.5, 5, 3.5; deviations -2 -1 .5 2 .5 against -2 -1 0 1 2: 8 / sqrt(10 * 9.5)
    assert shape.spearman([1, 2, 3, 4, 5], [5, 6, 7, 8, 7]) == pytest.approx(8 / math.sqrt(95), abs=1e-12)
    assert shape.spearman([1, 2, 3], [30, 20, 10]) == pytest.approx(-1.0)
    assert math.isnan(shape.spearman([1, 2, 3], [4, 4, 4]))
    assert list(shape.ranks([3.0, math.inf, 1.0, math.inf])) == [2.0, 3.5, 1.0, 3.5]


def test_a_small_table_worked_by_hand() -> None:
    rows = [
        _row(0, [1.0, 2.0], [1.0, 1.0]),
        _row(10, [1.5, 1.0], [1.2, 1.1]),
        _row(-75, [0.5, 4.0], [3.0, 1.3], ok=False, at=1.52),
        _row(100, [2.0, 3.0], [1.1, 1.05]),
        _row(-75, [9.0, 9.0], [3.0, 1.3], variant='other reading'),  # never counted
    ]
    link1, link2 = shape.column_shapes(rows)
    # link 1: ours 1, 1.5, inf (failed), 2 against 1, 1.2, 3, 1.1 -> ranks 1 2 4 3 / 1 3 4 2: 1 - 6*2/(4*15)
    assert link1.rho == pytest.approx(0.8)
    # link 2: ours 2, 1, inf, 3 against 1, 1.1, 1.3, 1.05 -> ranks 2 1 4 3 / 1 3 4 2: 1 - 6*6/60
    assert link2.rho == pytest.approx(0.4)
    assert math.isnan(link1.ratios[-75][0]) and link1.ratios[-75][1] == pytest.approx(3.0)
    assert link1.ratios[100] == pytest.approx((2.0, 1.1)) and link2.ratios[100] == pytest.approx((1.5, 1.05))
    assert link1.failed == [(-75.0, 1.52)] and link1.worst_key == -75 and link1.paper_worst_key == -75
    met = {t.what: t.met for t in shape.targets(rows)}
    assert met == {'no failed cell (the paper reports none)': False, '-75 % row the worst on link 1': True}
    # against the key -75 0 10 100 (ranks 1 2 3 4): ours link 1 ranks 4 1 2 3 -> 1 - 6*12/60;
    # paper link 1 ranks 4 1 3 2 -> 1 - 6*14/60; against |key| 0 10 75 100 (ranks 1 2 3 4): 1 3 4 2 -> 1 - 6*6/60
    assert link1.ours_vs_key == pytest.approx(-0.2) and link1.paper_vs_key == pytest.approx(-0.4)
    assert link1.paper_vs_abs == pytest.approx(0.4)
    assert 'rho against the key: ours -0.20, paper -0.40; paper against |key| +0.40' in shape.format_shape(rows)


def test_against_the_key_counts_only_the_columns_own_law() -> None:
    """Table 3's -100 % row runs the traditional controller: not a point of the compensated law's curve."""
    rows = [_row(k, [v, v], [p, p], table=3) for k, v, p in ((-50, 1.0, 2.0), (0, 2.0, 1.0), (50, 3.0, 3.0))]
    rows.append({**_row(-100, [9.0, 9.0], [4.0, 4.0], table=3), 'controller': 'pd'})
    link1 = shape.column_shapes(rows)[0]
    assert link1.ours_vs_key == pytest.approx(1.0) and link1.paper_vs_key == pytest.approx(0.5)
    assert link1.rho == pytest.approx(0.8)  # ranks 1 2 3 4 against 2 1 3 4: the -100 row still counts here


def test_table1_target_is_per_link_from_50_ms() -> None:
    rows = []
    for key, trad, ctr in ((10, [0.1, 0.1], [0.1, 0.1]), (50, [1.0, 2.0], [0.5, 0.9]), (100, [3.0, 3.0], [1.0, 1.0])):
        rows += [_row(key, trad, [1, 1], column='pd', table=1), _row(key, ctr, [1, 1], column='pd_ctr', table=1)]
    (t_failed, t_ratio) = shape.targets(rows)
    assert t_failed.met and t_ratio.met and '2.00 (pd / pd_ctr at 50 ms link 1)' in t_ratio.detail
    rows[3]['rms_deg'] = [0.6, 0.9]  # 1.0 / 0.6 < 2 at 50 ms
    assert not shape.targets(rows)[1].met


def test_real_sweeps_report_their_numbers() -> None:
    cells, results = sweep.run_table(1)
    rows = sweep.rows(cells, results, 1)
    assert all(t.met for t in shape.targets(rows))  # Table 1's claim holds, and no run fails
    cells, results = sweep.run_table(3, gains='nominal', variants=True)
    rows = sweep.rows(cells, results, 3, 'nominal')
    text = shape.format_shape(rows, sweep.LABELS)
    assert 'target NOT MET: no failed cell' in text  # Table 1's 100 ms gains do not survive Table 3
    assert sum(1 for r in rows if r['variant']) == 2 and {r['controller'] for r in rows if r['key'] == -100
                                                         and not r['variant']} == {'pd', 'pid'}
