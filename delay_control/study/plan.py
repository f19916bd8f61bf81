"""What each run of a study is: run index -> its axis values, its seed and its experiment.

Two plans, one interface (``runs``, ``axes``, ``chunk_size``, :meth:`experiments`), so the engine
runs both the same way: :class:`SpecPlan` (a study spec's grid and draws, built per chunk from the
index, so a 10^6-run study is never held in memory) and :class:`ListPlan` (experiments made by the
caller: the paper's tables for ``sweep``, candidate gains for ``tune``).  Seeds come from
``numpy.random.SeedSequence(seed, spawn_key=(run,))``: a run's draws and noise depend on its index
only, never on which worker or chunk ran it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from delay_control import configs, params
from delay_control.core.simulate import Experiment
from delay_control.study.spec import DELAY_ERROR, StudySpec, Target

Run = tuple[dict[str, Any], int, Experiment]


def run_seed(root: int, run: int) -> np.random.SeedSequence:
    """The seed sequence of run ``run`` of a study seeded ``root``."""
    return np.random.SeedSequence(root, spawn_key=(run,))


def _put(values: dict[str, dict[str, Any]], t: Target, v: Any) -> None:
    node = values.setdefault(t.node, {})
    if t.index is None:
        node[t.name] = v
    else:
        lst = list(node.get(t.name, t.param.default))
        lst[t.index] = v
        node[t.name] = lst


@dataclass(frozen=True)
class SpecPlan:
    """The runs of a :class:`~delay_control.study.spec.StudySpec`, in C order of its :attr:`~StudySpec.shape`."""

    spec: StudySpec
    base: Mapping[str, Mapping[str, Any]]

    @classmethod
    def of(cls, spec: StudySpec) -> SpecPlan:
        """Read the base configuration once; every run starts from it."""
        cfg = configs.load(spec.config)
        base = {n: dict(params.config_values(cfg, n)) for n in params.OFFLINE_NODES}
        for t, v in spec.fixed:
            _put(base, t, v)
        if spec.duration is not None:
            base['experiment']['duration'] = spec.duration
        base['predictor_controller']['torque_policy'] = spec.torque_policy
        return cls(spec, base)

    @property
    def runs(self) -> int:
        """How many runs."""
        return self.spec.runs

    @property
    def chunk_size(self) -> int:
        """Runs per task."""
        return self.spec.chunk_size

    @property
    def axes(self) -> list[str]:
        """The columns a row has beside run, seed and metrics."""
        return self.spec.axes

    @property
    def margins(self) -> bool:
        """Whether rows carry the gain margin."""
        return self.spec.margins

    def _follows(self) -> bool:
        """Whether the assumed delay follows a varied delay (as ``sim --delay`` does): nothing sets it."""
        names = {t if isinstance(t, str) else t.label for t, _ in self.spec.grid}
        names |= {t.label for t, _ in (*self.spec.draws, *self.spec.fixed)}
        return 'delay_relay.delay' in names and not names & {'predictor_controller.assumed_delay', DELAY_ERROR}

    def experiments(self, start: int, stop: int) -> list[Run]:
        """Runs ``start`` to ``stop - 1``: ``(axis values, seed, experiment)``."""
        spec = self.spec
        follows = self._follows()
        noise_seeded = 'plant_sim.sensing.seed' in spec.axes or any(
            t.label == 'plant_sim.sensing.seed' for t, _ in spec.fixed)
        out = []
        for run in range(start, stop):
            index = np.unravel_index(run, spec.shape)
            ss = run_seed(spec.seed, run)
            seed = int(ss.generate_state(1)[0])
            values = {n: dict(v) for n, v in self.base.items()}
            kind = spec.controllers[index[0]]
            row: dict[str, Any] = {'controller': kind}
            values['predictor_controller']['controller'] = kind
            error = None
            for (t, grid), i in zip(spec.grid, index[1:-1]):
                v = grid[i]
                if isinstance(t, str):
                    row[t], error = v, float(v)
                else:
                    row[t.label] = v
                    _put(values, t, v)
            rng = np.random.default_rng(ss)
            for t, draw in spec.draws:
                v = draw.sample(rng)
                row[t.label] = v
                _put(values, t, v)
            delay = values['delay_relay'].get('delay', params.param('delay_relay', 'delay').default)
            if error is not None:
                values['predictor_controller']['assumed_delay'] = delay * (1.0 + error / 100.0)
            elif follows:
                values['predictor_controller']['assumed_delay'] = delay
            if not noise_seeded:
                values['plant_sim']['sensing.seed'] = seed & 0x7FFFFFFF
            out.append((row, seed, params.experiment_of(values)))
        return out


@dataclass(frozen=True)
class ListPlan:
    """Experiments made by the caller, with the columns each row carries (``columns[i]`` for run ``i``)."""

    items: Sequence[Experiment]
    columns: Sequence[Mapping[str, Any]] = ()
    chunk_size: int = 500

    @property
    def runs(self) -> int:
        """How many runs."""
        return len(self.items)

    @property
    def axes(self) -> list[str]:
        """The columns a row has beside run, seed and metrics."""
        return ['controller', *(self.columns[0] if self.columns else {})]

    def experiments(self, start: int, stop: int) -> list[Run]:
        """Runs ``start`` to ``stop - 1``."""
        out = []
        for run in range(start, stop):
            exp = self.items[run]
            row = {'controller': exp.controller.kind, **(self.columns[run] if self.columns else {})}
            out.append((row, 0, exp))
        return out

    def with_policy(self, policy: str) -> ListPlan:
        """The same runs under another torque policy."""
        return replace(self, items=[e.with_controller(torque_policy=policy) for e in self.items])
