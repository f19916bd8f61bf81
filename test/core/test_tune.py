"""Tuning: the procedure's margins, and the shipped gains against them."""

from __future__ import annotations

import itertools
from dataclasses import replace

import pytest

from delay_control import configs, params
from delay_control.cli import main
from delay_control.core.controllers import KINDS
from delay_control.core.experiments import paper_tables
from delay_control.core.simulate import simulate
from delay_control.core.tune import Grid, loop_conditions, margin_conditions, tune


def test_loop_conditions_change_the_actual_delay_only_and_run_longer() -> None:
    base = configs.table_base(1)('pd_ctr', 0.05)
    short, long_ = (c(base) for c in loop_conditions(0.3, 40.0).values())
    assert short.delay == pytest.approx(0.035) and long_.delay == pytest.approx(0.065)
    assert short.duration == long_.duration == 40.0
    assert short.controller == long_.controller == base.controller  # tau_hat stays 50 ms


def test_the_default_config_passes_its_own_margins() -> None:
    """What `tune --default` demanded of the shipped gains still holds (a hand edit would show)."""
    cfg = configs.load(configs.default_config())
    exps = []
    for kind in KINDS:
        base = params.experiment(configs.override(cfg, 'predictor_controller', controller=kind)).with_controller(
            torque_policy='abort')
        checks = [*margin_conditions(base.period).values(), *loop_conditions().values()]
        exps += [base] + [c(base) for c in checks]
    res = simulate(exps)
    bad = [(r.experiment.controller.kind, r.experiment.delay, r.aborted_at) for r in res if not r.ok]
    assert not bad


def test_table1_gains_pass_their_margins() -> None:
    base = configs.table_base(1)
    exps = []
    for ms in configs.table1_delays_ms():
        for kind in paper_tables()['table1']['rms']:  # the paper's laws, with Table 1's gains
            e = base(kind, ms / 1000.0).with_controller(torque_policy='abort')
            exps += [e] + [c(e) for c in margin_conditions(e.period).values()]
    bad = [(r.experiment.controller.kind, r.experiment.delay) for r in simulate(exps) if not r.ok]
    assert not bad


def test_gains_beyond_the_margin_are_caught_by_the_loop_conditions() -> None:
    """Table 1's 50 ms PD+CTR gains do best offline but fail +15 % delay for 40 s: why the default differs."""
    e = configs.table_base(1)('pd_ctr', 0.05).with_controller(torque_policy='abort')
    runs = simulate([c(e) for c in loop_conditions().values()])
    assert not all(r.ok for r in runs)


def test_tune_on_a_small_grid_is_deterministic_admissible_and_beats_the_lowest_gains() -> None:
    base = replace(configs.table_base(1)('pd_ctr', 0.01), duration=2.0)
    grid = Grid(k=((20.0, 80.0, 320.0, 5000.0), (2.0, 8.0, 32.0, 500.0)), alpha=(5.0, 20.0), ratios=(0.1,))
    a = tune(base, grid=grid, rounds=1)
    b = tune(base, grid=grid, rounds=1)
    assert a.admissible and a.gains == b.gains and a.score == b.score
    lowest = simulate(base.with_controller(gains={'kb': (20.0, 2.0), 'alpha': (5.0, 5.0)}))[0]
    assert a.nominal is not None and a.nominal.ok
    assert a.score < sum(lowest.rms_deg)
    assert 5000.0 not in a.gains['kb'] and 500.0 not in a.gains['kb']  # those hit the limits


def test_tune_default_refuses_table_only_flags(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(['tune', '--default', '--delays', '50']) != 0
    assert '--delays is for --table 1' in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(['tune', '--default', '--table', '1'])


def test_tune_reports_every_run_it_simulates_and_the_best_score_so_far() -> None:
    base = replace(configs.table_base(1)('pd_ctr', 0.01), duration=2.0)
    grid = Grid(k=((20.0, 80.0, 320.0, 5000.0), (2.0, 8.0, 32.0, 500.0)), alpha=(5.0, 20.0), ratios=(0.1,))
    calls: list[tuple[int, str, float]] = []
    res = tune(base, grid=grid, rounds=1, progress=lambda n, what, best: calls.append((n, what, best)))
    assert sum(n for n, _, _ in calls) == res.evaluated
    assert {what for _, what, _ in calls} == {'pd_ctr at 10 ms'}
    best = [b for _, _, b in calls]
    assert all(b <= a for a, b in zip(best, best[1:])) and best[-1] == res.score


def test_the_pruned_search_ends_where_a_scan_of_every_candidate_would() -> None:
    """The last step of the winning descent is link 2's (k, alpha) grid: no admissible point of it, run whole under
    every condition, scores below the result (the bound from a run's first half prunes nothing that could win)."""
    base = replace(configs.table_base(1)('pd_ctr', 0.05), duration=4.0).with_controller(torque_policy='abort')
    grid = Grid(k=((20.0, 80.0, 320.0, 1280.0), (2.0, 8.0, 32.0, 128.0)), alpha=(2.0, 8.0, 32.0), ratios=(0.1,))
    res = tune(base, grid=grid, rounds=1)
    assert res.admissible
    points = []
    for k, alpha in itertools.product(grid.k[1], grid.alpha):
        gains = {'kb': (res.gains['kb'][0], k), 'alpha': (res.gains['alpha'][0], alpha)}
        points.append(base.with_controller(gains=gains))
    conds = [lambda e: e, *margin_conditions(base.period).values()]
    runs = simulate([c(e) for e in points for c in conds])
    scores = []
    for i in range(len(points)):
        mine = runs[i * len(conds):(i + 1) * len(conds)]
        if all(r.ok for r in mine):
            scores.append(sum(mine[0].rms_deg))
    assert min(scores) == res.score
    # and it made fewer runs than the scan would: 12 tied candidates, then 2 starts x 2 links x 12, 4 runs each
    assert res.evaluated < 4 * (12 + 2 * 2 * 12)
