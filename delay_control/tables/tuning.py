"""Tuned gains into ``config/``: which experiments each file's gains are tuned on, and the files rewritten.

The search itself is :mod:`delay_control.core.tune`; ``delay-control tune`` calls these.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

from delay_control import configs, params
from delay_control.core.laws import KINDS
from delay_control.core.experiments import robust_conditions
from delay_control.core.simulate import Experiment
from delay_control.core.tune import LOOP_SPREAD, TuneResult, loop_conditions, tune, tuned_row
from delay_control.study.engine import Engine


TUNE_HEADER = """{title}
Gains from `delay-control tune --table {table} --write` (the procedure: README, "Tuning";
delay_control/core/tune.py). Loads unchanged with `--ros-args --params-file`.
{extra}"""


def _template(delay: float, controller: str, clock: str = 'wall') -> dict[str, dict[str, Any]]:
    plant = params.defaults('plant_sim')
    return {
        '/**': {'joint_names': ['joint1', 'joint2'], 'rate_hz': 1000.0},
        'experiment': {'duration': 20.0, 'clock': clock, 'label': ''},
        'plant_sim': {k: plant[k] for k in ('p1', 'p2', 'p3', 'fd', 'fs', 'torque_limit', 'substeps')},
        'delay_relay': {'delay': delay},
        'trajectory_generator': {'profile': 'paper'},
        # loop_delay: what a wall-clock ROS loop adds to the relay's delay (one sample of
        # read-compute-write); the offline and lockstep loops add none and ignore it.
        'predictor_controller': {'controller': controller, 'assumed_delay': delay, 'loop_delay': 0.001,
                                 'torque_policy': 'abort'},
    }


def _gains_params(kind: str, res: TuneResult) -> dict[str, list[float]]:
    return {f'{kind}.{g}': [round(v, 6) for v in vals] for g, vals in res.gains.items()}


def _tune_all(jobs: Sequence[tuple[Experiment, Sequence[Any]]], rounds: int, progress: Any, engine: Engine | None,
              ) -> list[TuneResult]:
    """Tune every ``(base, checked)`` job, side by side: each is a chain of small batches, so one alone
    leaves cores idle between its batches; the results are the same in any order."""
    eng = engine or Engine()
    lock = threading.Lock()
    stop = threading.Event()

    def report(runs: int, what: str, best: float) -> None:
        if progress:
            with lock:
                progress(runs, what, best)

    def run(exps: list[Experiment]) -> list[Any]:
        if stop.is_set():  # Ctrl-C in the main thread: end this tuning at its next batch
            raise _Stopped
        return eng.simulate(exps)

    def one(job: tuple[Experiment, Sequence[Any]]) -> TuneResult:
        return tune(job[0], checked=job[1], rounds=rounds, progress=report, run=run)

    pool = ThreadPoolExecutor(max_workers=min(len(jobs), PARALLEL_TUNES) or 1)
    try:
        return list(pool.map(one, jobs))
    except BaseException:
        stop.set()
        raise
    finally:
        pool.shutdown(wait=True, cancel_futures=True)  # the batches in flight end first: they write our arrays


class _Stopped(Exception):
    """A tuning ended early because another failed or was interrupted."""


#: Tunings run side by side (threads: the simulations drop the GIL; with a cluster, their batches are its tasks).
PARALLEL_TUNES = 4


def tune_table(
    table: int,
    *,
    controllers: Sequence[str] | None = None,
    delays_ms: Sequence[float] | None = None,
    rounds: int = 2,
    write: bool = False,
    progress: Callable[[int, str, float], None] | None = None,
    engine: Engine | None = None,
) -> list[dict[str, Any]]:
    """Tune the gains of ``table``'s cells; with ``write``, update the files in ``config/``.

    The cells are tuned side by side on ``engine`` (default: this process).
    """
    out: list[dict[str, Any]] = []

    def base_exp(kind: str, delay: float, path: Any) -> Experiment:
        try:
            cfg = configs.load(path)
        except Exception:  # noqa: BLE001 - no file yet: start from the template
            cfg = _template(delay, kind)
            cfg.pop('/**')
        cfg = configs.override(cfg, 'predictor_controller', controller=kind, assumed_delay=delay)
        cfg = configs.override(cfg, 'delay_relay', delay=delay)
        return configs.experiment(cfg)

    if table == 1:
        cells = [(ms, kind) for ms in delays_ms or configs.table1_delays_ms() for kind in controllers or KINDS]
        jobs = [(base_exp(kind, ms / 1000.0, configs.table_config(1, ms)), ()) for ms, kind in cells]
        done = dict(zip(cells, _tune_all(jobs, rounds, progress, engine)))
        for ms in dict.fromkeys(ms for ms, _ in cells):
            path = configs.table_config(1, ms)
            cfg = _template(ms / 1000.0, 'pd_ctr')
            for kind in controllers or KINDS:
                res = done[(ms, kind)]
                out.append({'table': 1, 'controller': kind, 'delay_ms': ms, **tuned_row(res)})
                if res.admissible:
                    cfg['predictor_controller'].update(_gains_params(kind, res))
            if write:
                title = f'Table 1 at {ms:g} ms input delay.'
                _merge_write(path, cfg, TUNE_HEADER.format(title=title, table=1, extra=''))
    else:
        path = configs.table_config(table)
        delay = 0.1
        kinds = controllers or (['pd_ctr'] if table == 2 else ['pd_ctr', 'pid_ctr'])
        cfg = _template(delay, kinds[0])
        jobs = [(base_exp(kind, delay, path), robust_conditions(table)) for kind in kinds]
        for kind, res in zip(kinds, _tune_all(jobs, rounds, progress, engine)):
            out.append({'table': table, 'controller': kind, 'delay_ms': 100, **tuned_row(res)})
            if res.admissible:
                cfg['predictor_controller'].update(_gains_params(kind, res))
        if write:
            what = 'Table 2' if table == 2 else 'Table 3 but -100 % (the traditional controller runs there)'
            _merge_write(
                path,
                cfg,
                TUNE_HEADER.format(
                    title=f'Table {table} at 100 ms input delay.',
                    table=table,
                    extra=(f"One gain set for the whole table, as the paper's: every cell of {what} must finish;\n"
                           "these are the gains the paper's results imply (README, \"Results\")."),
                ),
            )
    return out


DEFAULT_HEADER = """The main job: the paper's trajectory for 20 s, PD+CTR at 50 ms delay, wall clock.
Gains from `delay-control tune --default --write` (the procedure: README, "Tuning";
delay_control/core/tune.py): Table 1's procedure at 50 ms, plus margins for a loop
through ROS (the actual delay {spread:.0%} shorter or longer, for {duration:g} s). Loads
unchanged with `--ros-args --params-file`."""


def tune_default(
    *,
    controllers: Sequence[str] | None = None,
    rounds: int = 2,
    write: bool = False,
    progress: Callable[[int, str, float], None] | None = None,
    spread: float = LOOP_SPREAD,
    duration: float = 40.0,
    engine: Engine | None = None,
) -> list[dict[str, Any]]:
    """Tune the gains of the default configuration (50 ms, for loops through ROS); with ``write``, update it.

    Table 1's gains at 50 ms sit where the offline loop does best; a loop through ROS
    sees a delay that varies around the relay's, so these gains must also survive
    :func:`~delay_control.core.tune.loop_conditions`.
    """
    delay = 0.05
    path = configs.default_config()
    cfg = _template(delay, 'pd_ctr')
    cfg['experiment']['label'] = 'default: PD+CTR at 50 ms'
    # with the delay estimated, the gains tuned here follow tau_hat as Table 1's follow the delay
    cfg['predictor_controller'].update(gain_schedule='table1', gain_schedule_delay=delay)
    checked = list(loop_conditions(spread, duration).values())
    out: list[dict[str, Any]] = []
    loaded = configs.override(configs.load(path), 'delay_relay', delay=delay)
    kinds = list(controllers or KINDS)
    jobs = [(configs.experiment(configs.override(loaded, 'predictor_controller', controller=kind,
                                                 assumed_delay=delay)), checked) for kind in kinds]
    for kind, res in zip(kinds, _tune_all(jobs, rounds, progress, engine)):
        out.append({'table': 'default', 'controller': kind, 'delay_ms': 50, **tuned_row(res)})
        if res.admissible:
            cfg['predictor_controller'].update(_gains_params(kind, res))
    if write:
        _merge_write(path, cfg, DEFAULT_HEADER.format(spread=spread, duration=duration))
    return out


def _merge_write(path: Any, cfg: dict[str, dict[str, Any]], header: str) -> None:
    """Write ``cfg``, keeping gains of controllers that were not tuned this time."""
    try:
        old = configs.load(path)
    except Exception:  # noqa: BLE001 - no usable old file
        old = {}
    new = cfg['predictor_controller']
    ctrl = {k: v for k, v in new.items() if '.' not in k}
    ctrl.update({k: v for k, v in old.get('predictor_controller', {}).items() if '.' in k})
    ctrl.update({k: v for k, v in new.items() if '.' in k})
    configs.write(path, {**cfg, 'predictor_controller': ctrl}, header)
