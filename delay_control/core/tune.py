"""Gain tuning in the spirit of the paper's, with margins, batched.

The paper tuned by hand: best tracking without reaching a torque limit, and
traditional PID/PD gains lowered where the compensated controllers' gains would
saturate.  Gains that merely minimise the error sit on a stability edge, so
:func:`tune` also demands margin (its docstring gives the procedure).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from delay_control.core.controllers import GAIN_NAMES
from delay_control.core.errors import ConfigError
from delay_control.core.simulate import Experiment, RunResult, simulate

Condition = Callable[[Experiment], Experiment]
#: Candidates whose checks run in one batch (the best-scoring first): more wastes runs, fewer waits more.
CHECK_BATCH = 6
#: Candidates run whole in one batch, in the order of their bounds (see ``search`` in :func:`tune`).
SCORE_BATCH = 12
#: The share of a run that gives a candidate's lower bound.
PREFIX = 0.5


def _key(gains: dict[str, list[float]]) -> tuple[Any, ...]:
    return tuple((n, tuple(v)) for n, v in sorted(gains.items()))


@dataclass(frozen=True)
class Grid:
    """Candidate values per gain name and link.

    Attributes:
        k: Values of ``ka``/``kb`` per link.
        alpha: Values of ``alpha1``/``alpha`` (both links).
        alpha2: Values of the PID integral gain ``alpha2`` (both links).
        ratios: Link 2 ``k`` over link 1 ``k`` tried in the tied start search.

    """

    k: tuple[tuple[float, ...], tuple[float, ...]] = (
        tuple(np.geomspace(5.0, 2000.0, 10).round(3)),
        tuple(np.geomspace(0.5, 200.0, 10).round(4)),
    )
    alpha: tuple[float, ...] = tuple(np.geomspace(1.0, 60.0, 8).round(3))
    alpha2: tuple[float, ...] = (0.25, 1.0, 4.0, 16.0)
    ratios: tuple[float, ...] = (0.05, 0.1)


def margin_conditions(period: float) -> dict[str, Condition]:
    """The margin checks of step 2 (names are reported with the result)."""
    return {
        'delay +10%': lambda e: replace(e, delay=e.delay * 1.1),
        'delay +1 sample': lambda e: replace(e, delay=e.delay + period),
        'gain x2': _double_gain,
    }


#: How much shorter or longer than assumed the actual delay of a loop through ROS may be.
LOOP_SPREAD = 0.15


def loop_conditions(spread: float = LOOP_SPREAD, duration: float = 40.0) -> dict[str, Condition]:
    """Margins for a loop closed through ROS on the wall clock (the default configuration).

    There the delay the plant sees is the relay's plus transport and scheduling, and it
    varies from sample to sample.  Measured on a 2-core machine with the loop's nodes at
    SCHED_FIFO (bench/bench_loop.py): the command-to-effort delay within 1 ms of the
    assumed 51 ms, the relay's own error under 0.5 ms at p99 and a few ms at worst (before
    real-time scheduling: 1-4 ms on average, tens of ms at times, hence 30 % then).  So the
    actual delay may be ``spread`` shorter or longer than assumed, and these runs last
    ``duration``: a loop that is only slightly unstable grows slowly, and 20 s would not show it.
    """
    return {
        f'delay -{spread:.0%} for {duration:g} s':
            lambda e: replace(e, delay=e.delay * (1.0 - spread), duration=duration),
        f'delay +{spread:.0%} for {duration:g} s':
            lambda e: replace(e, delay=e.delay * (1.0 + spread), duration=duration),
    }


def gain_margins(
    experiments: Sequence[Experiment], *, top: float = 16.0, points: int = 33,
    run: Callable[[list[Experiment]], list[RunResult]] = simulate,
) -> list[float]:
    """Per run, the largest factor on its main gain (``ka``/``kb``, both links) with which it still finishes.

    A trial near its stability limit is where hardware shows large errors; this says how near
    each run of our model is (``inf``: beyond ``top``; 0: it fails as it is).  The factors are
    ``points`` steps from 1 to ``top``, geometric; the margin is the last before the first that fails.
    """
    factors = np.geomspace(1.0, top, points)
    exps = []
    for e in experiments:
        spec = e.controller
        name = GAIN_NAMES[spec.kind][0]
        for f in factors:
            gains = dict(spec.gains)
            gains[name] = tuple(f * v for v in gains[name])
            exps.append(e.with_controller(gains=gains, torque_policy='abort'))
    res = run(exps)
    out = []
    for i in range(len(experiments)):
        ok = [r.ok for r in res[i * points:(i + 1) * points]]
        bad = next((j for j, o in enumerate(ok) if not o), None)
        out.append(math.inf if bad is None else (0.0 if bad == 0 else float(factors[bad - 1])))
    return out


def _double_gain(exp: Experiment) -> Experiment:
    spec = exp.controller
    name = GAIN_NAMES[spec.kind][0]
    gains = dict(spec.gains)
    gains[name] = tuple(2.0 * v for v in gains[name])
    return exp.with_controller(gains=gains)


@dataclass
class TuneResult:
    """Outcome of :func:`tune`.

    Attributes:
        gains: The chosen gains (per name, per link).
        score: Its score (mean of ``rms1 + rms2`` over the scored conditions), deg.
        nominal: The nominal run with these gains.
        admissible: Whether any admissible point was found (else ``gains`` is the
            least bad start point and must not be used).
        evaluated: Number of simulated runs.
        history: ``(link, gains, score)`` after each step (link -1: the tied start).

    """

    gains: dict[str, tuple[float, float]]
    score: float
    nominal: RunResult | None
    admissible: bool
    evaluated: int
    history: list[tuple[int, dict[str, tuple[float, float]], float]] = field(default_factory=list)


def tune(
    base: Experiment,
    *,
    grid: Grid | None = None,
    scored: Sequence[Condition] = (),
    checked: Sequence[Condition] = (),
    rounds: int = 2,
    progress: Callable[[int, str, float], None] | None = None,
    run: Callable[[list[Experiment]], list[RunResult]] = simulate,
) -> TuneResult:
    """Tune ``base.controller``'s gains at ``base.delay``.  For one controller at one delay:

    1. A tied search for a start: link 2's ``k`` tied to link 1's by a fixed ratio
       (:attr:`Grid.ratios`), both links sharing ``alpha`` (PID: ``alpha2`` at the middle
       of its grid), over the grid of link 1.  Where no tied point is admissible, start from the lowest gains.
    2. From that start, and again from the lowest gains (coordinate descent can stop
       in a local optimum; the better of the two ends wins): for link 1, then link 2
       (the other link's gains held), run every grid point of that link's
       ``(k, alpha)``, then (PID) of its ``alpha2``, under every *check* condition:

       * nominal;
       * the actual delay 10 % longer, and one sample longer, than assumed;
       * twice the gain ``k`` (a 6 dB gain margin);
       * any extra conditions (Tables 2 and 3: every ``B`` scaling or assumed-delay
         error of the table, so those gains survive what the table varies; the default
         configuration, for loops through ROS: :func:`loop_conditions`).

       A grid point is *admissible* when no run of it touches a torque limit
       (runs use the ``abort`` policy, so an inadmissible one stops early).  Among
       admissible points keep the one with the lowest score: ``rms_link1 + rms_link2``
       of the nominal run, in degrees (averaged with any extra *scored* conditions).
       The same admissibility and score pick the start in step 1.
    3. Repeat step 2 for ``rounds`` rounds.

    A step runs the scored conditions of every grid point first, then the checks of the points
    that would win, best first, until one passes them all: the same point a scan of every run of
    the grid would choose, for about a quarter of the runs (``search`` below); a run made once
    (the same gains under the same condition) is not made again.  Each batch is one call of
    ``run`` (the core's batched :func:`~delay_control.core.simulate.simulate`, or the study
    engine's, which can send it to a cluster).  The result is deterministic: same inputs, same gains.

    Args:
        base: The experiment; its controller's kind and assumed delay are kept.
        grid: Candidate values.
        scored: Extra conditions that count in the score (and are checked).
        checked: Extra conditions that are only checked.
        rounds: Coordinate-descent rounds over the two links.
        progress: ``progress(runs, what, best)`` after each batch: the runs it simulated, what is tuned
            (controller and delay) and the best admissible score so far, deg (inf: none yet).
        run: Simulates a list of experiments, results in order.

    """
    grid = grid or Grid()
    if rounds < 1:
        raise ConfigError(f'rounds must be >= 1, got {rounds}')
    kind = base.controller.kind
    names = GAIN_NAMES[kind]
    is_pid = kind.startswith('pid')
    # abort at a limit: an inadmissible run stops there (most of the grid), and an
    # admissible one never touches a limit, so its score is the same as under clamp
    base = base.with_controller(torque_policy='abort')
    score_conds: list[Condition] = [lambda e: e, *scored]
    check_conds: list[Condition] = [*margin_conditions(base.period).values(), *checked]
    lowest: dict[str, list[float]] = {names[0]: [grid.k[0][0], grid.k[1][0]], names[1]: [grid.alpha[0]] * 2}
    if is_pid:
        lowest[names[2]] = [grid.alpha2[0]] * 2
    evaluated = 0
    history: list[tuple[int, dict[str, tuple[float, float]], float]] = []

    what = f'{kind} at {base.delay * 1e3:g} ms'
    overall = [np.inf]  # the best score of any search so far (for progress)

    Scored = tuple[float, dict[str, list[float]]]

    cache: dict[tuple[Any, int], RunResult] = {}

    def runs_of(points: list[dict[str, list[float]]], conds: Sequence[Condition], offset: int) -> list[list[RunResult]]:
        """Every point under every condition (``offset``: the conditions' index in the cache), each run once."""
        nonlocal evaluated
        keys = [_key(g) for g in points]
        todo: dict[tuple[Any, int], Experiment] = {}
        for g, key in zip(points, keys):
            exp = base.with_controller(gains={n: tuple(v) for n, v in g.items()})
            for j, c in enumerate(conds):
                if (key, offset + j) not in cache:
                    todo.setdefault((key, offset + j), c(exp))
        if todo:
            for k, r in zip(todo, run(list(todo.values()))):
                cache[k] = r
            evaluated += len(todo)
        return [[cache[(key, offset + j)] for j in range(len(conds))] for key in keys]

    prefix = [lambda e, c=c: replace(c(e), duration=c(e).duration * PREFIX) for c in score_conds]

    def search(candidates: list[dict[str, list[float]]], best: Scored) -> Scored:
        """The best admissible candidate (or ``best``): the one a run of every candidate under every condition
        would pick (lowest score, the earlier candidate on a tie, ``best`` unless beaten), for fewer runs.

        A score is ``rms1 + rms2`` over a run; the first :data:`PREFIX` of that run is the same run cut short,
        and its squared errors are part of the whole run's, so the prefix gives a lower bound of the score
        (and a prefix that aborts, a whole run that aborts).  Candidates are run whole in the order of their
        bounds, and checked lowest score first; one whose bound is above the best admissible score so far
        cannot win and is never run whole.  Runs already made are not made again.
        """
        before = evaluated
        total = [c(base).steps for c in score_conds]
        bounds = []
        for runs in runs_of(candidates, prefix, -len(score_conds)):
            if all(not r.aborted for r in runs):
                # sqrt(S_prefix / N_whole) per link, a hair low for the rounding of rms**2 * n
                lb = np.mean([sum(math.sqrt(v * v * r.steps / n) for v in r.rms_deg) for r, n in zip(runs, total)])
                bounds.append(float(lb) * (1.0 - 1e-9))
            else:
                bounds.append(np.inf)
        order = sorted((i for i, lb in enumerate(bounds) if math.isfinite(lb)), key=lambda i: (bounds[i], i))
        scores: dict[int, float] = {}
        failed: set[int] = set()
        winner = (best[0], -1)
        at = 0
        while True:
            batch = []
            while at < len(order) and len(batch) < SCORE_BATCH and bounds[order[at]] <= winner[0]:
                batch.append(order[at])
                at += 1
            for i, runs in zip(batch, runs_of([candidates[i] for i in batch], score_conds, 0)):
                ok = all(r.ok for r in runs)
                scores[i] = float(np.mean([sum(r.rms_deg) for r in runs])) if ok else np.inf
            beat = sorted((i for i, sc in scores.items() if i not in failed and (sc, i) < winner and
                           (winner[1] >= 0 or sc < winner[0])), key=lambda i: (scores[i], i))[:CHECK_BATCH]
            if not beat:
                if batch:
                    continue
                break
            checks = runs_of([candidates[i] for i in beat], check_conds, len(score_conds))
            for i, runs in zip(beat, checks):
                if all(r.ok for r in runs):
                    winner = (scores[i], i)
                    break
                failed.add(i)
            # a candidate scored below the new winner may still be waiting: the loop checks it next
        if winner[1] >= 0:
            best = (winner[0], candidates[winner[1]])
        overall[0] = min(overall[0], best[0])
        if progress:
            progress(evaluated - before, what, overall[0])
        return best

    def note(link: int, best: tuple[float, dict[str, list[float]]]) -> None:
        history.append((link, {n: tuple(v) for n, v in best[1].items()}, best[0]))

    # 1. tied start
    tied = []
    for k1, ratio, alpha in itertools.product(grid.k[0], grid.ratios, grid.alpha):
        g = {names[0]: [float(k1), float(k1) * ratio], names[1]: [float(alpha)] * 2}
        if is_pid:
            g[names[2]] = [grid.alpha2[len(grid.alpha2) // 2]] * 2
        tied.append(g)
    start = search(tied, (np.inf, lowest))
    note(-1, start)
    # 2.-3. coordinate descent from the tied start and from the lowest gains; keep the better
    starts = [start, (np.inf, lowest)] if np.isfinite(start[0]) else [start]
    results = []
    for best in starts:
        for rnd, link in itertools.product(range(rounds), (0, 1)):
            # (k, alpha) jointly, then the PID's alpha2 on its own: the integral gain
            # matters least and a joint 3-D grid would cost four times as much
            steps = [(names[:2], [grid.k[link], grid.alpha])]
            if is_pid:
                steps.append((names[2:], [grid.alpha2]))
            for step_names, axes in steps:
                candidates = []
                for point in itertools.product(*axes):
                    g = {n: list(v) for n, v in best[1].items()}
                    for n, val in zip(step_names, point):
                        g[n][link] = float(val)
                    candidates.append(g)
                best = search(candidates, best)
            note(link, best)
        results.append(best)
    best_score, gains = min(results, key=lambda r: r[0])
    admissible = bool(np.isfinite(best_score))
    final = {n: (float(v[0]), float(v[1])) for n, v in gains.items()}
    nominal = run([base.with_controller(gains=final)])[0] if admissible else None
    return TuneResult(final, best_score, nominal, admissible, evaluated, history)


def tuned_row(result: TuneResult) -> dict[str, Any]:
    """Return a JSON-friendly summary of a tuning result."""
    nominal = result.nominal
    return {
        'gains': {k: list(v) for k, v in result.gains.items()},
        'score_deg': result.score,
        'admissible': result.admissible,
        'evaluated_runs': result.evaluated,
        'rms_deg': list(nominal.rms_deg) if nominal else None,
        'peak_torque': list(nominal.peak_torque) if nominal else None,
    }
