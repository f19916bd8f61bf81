"""A study's specification (YAML), read and checked: its axes, controllers, duration and torque policy.

An axis names a parameter as the configuration files do, ``node.name`` (``plant_sim.p1``,
``predictor_controller.pd_ctr.kb``), one element of a per-link list as ``node.name[i]``
(``plant_sim.fd[0]``), or one of :data:`ALIASES`.  A grid axis takes a list of values or
``{range: [lo, hi], count: n}`` (``logrange`` for geometric steps); Monte Carlo axes draw from a
distribution per run.  Every name and value is checked against the parameter declarations
(:mod:`delay_control.params`), so a misspelling is refused naming the valid ones.  No dask here.
"""

from __future__ import annotations

import difflib
import hashlib
import json
import math
import re
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from delay_control import configs, params
from delay_control.core.controllers import POLICIES
from delay_control.core.errors import ConfigError
from delay_control.core.laws import KINDS
from delay_control.param_spec import Param

#: Short names for the axes people sweep most.
ALIASES = {
    'delay': 'delay_relay.delay',
    'assumed_delay': 'predictor_controller.assumed_delay',
    'b_scale_percent': 'predictor_controller.b_scale_percent',
    'duration': 'experiment.duration',
}
#: An axis that is no parameter: the assumed delay off the actual one by this much, % (Table 3's key).
DELAY_ERROR = 'assumed_delay_error_percent'
#: Parameters the offline loop does not read, or that the study itself sets (``controllers``, ``torque_policy``).
NOT_OFFLINE = re.compile(
    r'(.*\.)?(realtime\..*|joint_names|diagnostics_period|start_paused|command_timeout|lockstep_timeout|max_steps|'
    r'clock_mode|torque_policy|controller|label|clock)$|delay_relay\.(?!delay$).*|'
    r'predictor_controller\.(rate_hz|loop_delay|state_timeout|reference_timeout|trigger)$')
DISTRIBUTIONS = {'uniform': ('low', 'high'), 'loguniform': ('low', 'high'), 'normal': ('mean', 'std')}
#: Runs a study may have unless its spec (``max_runs``) or ``--max-runs`` raises the limit.
MAX_RUNS = 1_000_000
DEFAULT_CHUNK = 500
KEYS = ('name', 'config', 'controllers', 'duration', 'torque_policy', 'set', 'grid', 'montecarlo', 'chunk_size',
        'max_runs', 'seed', 'margins')


@dataclass(frozen=True)
class Target:
    """Where an axis's value goes: ``node``'s parameter ``name`` (element ``index`` of a list, or all of it)."""

    node: str
    name: str
    index: int | None
    param: Param

    @property
    def label(self) -> str:
        """The axis's name in results and figures."""
        return f'{self.node}.{self.name}' + ('' if self.index is None else f'[{self.index}]')

    def check(self, value: Any) -> str | None:
        """Why ``value`` is refused here, or ``None``."""
        if self.index is None:
            return self.param.check(value)
        probe = list(self.param.default)
        probe[self.index] = value
        return self.param.check(probe)


@dataclass(frozen=True)
class Draw:
    """A Monte Carlo axis: ``dist`` with its parameters; ``normal`` draws are redrawn into ``[low, high]``."""

    dist: str
    args: tuple[float, ...]
    low: float = -math.inf
    high: float = math.inf

    def sample(self, rng: np.random.Generator) -> float:
        """One value (the same generator state gives the same value everywhere)."""
        if self.dist == 'uniform':
            return float(rng.uniform(*self.args))
        if self.dist == 'loguniform':
            return float(math.exp(rng.uniform(math.log(self.args[0]), math.log(self.args[1]))))
        for _ in range(1000):
            v = float(rng.normal(*self.args))
            if self.low <= v <= self.high:
                return v
        raise ConfigError(f'normal{self.args} gave no value in [{self.low:g}, {self.high:g}] in 1000 draws')


@dataclass(frozen=True)
class StudySpec:
    """A checked study.

    Attributes:
        name: Free text.
        config: The base parameter file every run starts from.
        controllers: The control laws run at every point.
        duration: Length of each run, s (``None``: the configuration's).
        torque_policy: ``abort`` (the paper: a run that touches a limit ends) or ``clamp``.
        fixed: Parameters set for every run (target, value).
        grid: The grid axes (target or :data:`DELAY_ERROR`, values), outer first.
        draws: The Monte Carlo axes (target, draw).
        samples: Monte Carlo draws per grid point (1 without ``montecarlo``).
        seed: Root of every run's seed (``SeedSequence(seed, spawn_key=(run,))``).
        chunk_size: Runs per task.
        margins: Also find each run's gain margin (column ``gain_margin``; up to 33 runs more per run).
        source: The spec as read (for the hash).

    """

    name: str
    config: Path
    controllers: tuple[str, ...]
    duration: float | None
    torque_policy: str
    fixed: tuple[tuple[Target, Any], ...]
    grid: tuple[tuple[Target | str, tuple[Any, ...]], ...]
    draws: tuple[tuple[Target, Draw], ...] = ()
    samples: int = 1
    seed: int = 0
    chunk_size: int = DEFAULT_CHUNK
    margins: bool = False
    source: Mapping[str, Any] = field(default_factory=dict)

    @property
    def axes(self) -> list[str]:
        """Every column a row has beside its metrics: the controller, each grid axis, each drawn axis."""
        return ['controller', *(_label(t) for t, _ in self.grid), *(t.label for t, _ in self.draws)]

    @property
    def shape(self) -> tuple[int, ...]:
        """Runs along controllers, each grid axis, and the Monte Carlo draws."""
        return (len(self.controllers), *(len(v) for _, v in self.grid), self.samples)

    @property
    def runs(self) -> int:
        """How many runs the study has."""
        return math.prod(self.shape)

    @property
    def chunks(self) -> int:
        """How many tasks."""
        return -(-self.runs // self.chunk_size)

    def digest(self) -> str:
        """A hash of what decides the rows: the spec as read and the base configuration's text."""
        # key order kept: the order of the axes decides which run is which
        doc = json.dumps({'spec': self.source, 'config': self.config.read_text(encoding='utf-8')}, default=str)
        return hashlib.sha256(doc.encode()).hexdigest()


def _label(target: Target | str) -> str:
    return target if isinstance(target, str) else target.label


def offline_parameters() -> list[str]:
    """Every name an axis may take (but list elements and aliases)."""
    return [f'{node}.{p.name}' for node in params.OFFLINE_NODES for p in params.NODE_PARAMS[node]
            if not NOT_OFFLINE.match(f'{node}.{p.name}')]


def target(name: str) -> Target:
    """Resolve an axis name, or refuse it naming the valid ones."""
    if not isinstance(name, str):
        raise ConfigError(f'an axis name must be a string, got {name!r}')
    full = ALIASES.get(name, name)
    m = re.fullmatch(r'([a-z_]+)\.(.+?)(?:\[(\d+)\])?', full)
    valid = offline_parameters()
    if m and f'{m[1]}.{m[2]}' in valid:
        node, pname, idx = m[1], m[2], None if m[3] is None else int(m[3])
        p = params.param(node, pname)
        if idx is not None and (p.kind != 'float[]' or p.length is None or idx >= (2 if p.length == -1 else p.length)):
            raise ConfigError(f'{full}: {node}.{pname} has no element {idx} (it is a {p.kind})')
        return Target(node, pname, idx, p)
    near = difflib.get_close_matches(full, [*valid, *ALIASES, DELAY_ERROR], n=3)
    hint = f' (did you mean {", ".join(near)}?)' if near else ''
    raise ConfigError(f'unknown study parameter {name!r}{hint}; valid: {", ".join([*ALIASES, DELAY_ERROR])}, '
                      f'{", ".join(valid)} (a per-link list also as NAME[0], NAME[1])')


def _number(where: str, v: Any) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ConfigError(f'{where} must be a finite number, got {v!r}')
    return float(v)


def _grid_values(name: str, spec: Any) -> tuple[Any, ...]:
    if isinstance(spec, list):
        values = tuple(spec)
    elif isinstance(spec, Mapping):
        kind = next((k for k in ('range', 'logrange') if k in spec), None)
        extra = set(spec) - {'range', 'logrange', 'count'}
        if kind is None or extra or 'count' not in spec:
            raise ConfigError(f'grid axis {name}: give a list, or {{range: [lo, hi], count: n}} '
                              f'(or logrange), got {dict(spec)!r}')
        lohi = spec[kind]
        if not (isinstance(lohi, list) and len(lohi) == 2):
            raise ConfigError(f'grid axis {name}: {kind} must be [lo, hi], got {lohi!r}')
        lo, hi = (_number(f'grid axis {name}: {kind}', v) for v in lohi)
        n = spec['count']
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ConfigError(f'grid axis {name}: count must be a positive integer, got {n!r}')
        if kind == 'logrange' and not (lo > 0 and hi > 0):
            raise ConfigError(f'grid axis {name}: logrange needs positive ends, got {lohi!r}')
        values = tuple(float(v) for v in (np.geomspace(lo, hi, n) if kind == 'logrange' else np.linspace(lo, hi, n)))
    else:
        raise ConfigError(f'grid axis {name}: give a list of values or {{range: [lo, hi], count: n}}, got {spec!r}')
    if not values:
        raise ConfigError(f'grid axis {name} is empty')
    return values


def _draw(t: Target, spec: Any) -> Draw:
    name = t.label
    if not isinstance(spec, Mapping) or 'dist' not in spec:
        raise ConfigError(f'montecarlo axis {name}: give {{dist: uniform|loguniform|normal, ...}}, got {spec!r}')
    dist = spec['dist']
    if dist not in DISTRIBUTIONS:
        raise ConfigError(f'montecarlo axis {name}: dist must be one of {", ".join(DISTRIBUTIONS)}, got {dist!r}')
    if t.param.kind not in ('float', 'float[]') or (t.param.kind == 'float[]' and t.index is None):
        raise ConfigError(f'montecarlo axis {name}: only a number (or one element of a list) can be drawn')
    need = DISTRIBUTIONS[dist]
    allowed = set(need) | ({'low', 'high'} if dist == 'normal' else set())
    missing = [k for k in need if k not in spec]
    extra = sorted(set(spec) - allowed - {'dist'})
    if missing or extra:
        raise ConfigError(f'montecarlo axis {name}: {dist} takes {", ".join(sorted(allowed))}'
                          + (f'; missing {", ".join(missing)}' if missing else '')
                          + (f'; unknown {", ".join(extra)}' if extra else ''))
    args = tuple(_number(f'montecarlo axis {name}: {k}', spec[k]) for k in need)
    p = t.param
    if dist == 'normal':
        if args[1] <= 0:
            raise ConfigError(f'montecarlo axis {name}: std must be positive, got {args[1]:g}')
        low = _number(f'montecarlo axis {name}: low', spec.get('low', p.lo if math.isfinite(p.lo) else -1e300))
        high = _number(f'montecarlo axis {name}: high', spec.get('high', p.hi if math.isfinite(p.hi) else 1e300))
        ends = (low, high)
    else:
        if not args[0] < args[1]:
            raise ConfigError(f'montecarlo axis {name}: low must be below high, got {args[0]:g}, {args[1]:g}')
        if dist == 'loguniform' and args[0] <= 0:
            raise ConfigError(f'montecarlo axis {name}: loguniform needs low > 0, got {args[0]:g}')
        low, high, ends = -math.inf, math.inf, args
    for v in ends:
        why = t.check(v)
        if why:
            raise ConfigError(f'montecarlo axis {name}: draws reach {v:g}: {why}')
    return Draw(dist, args, low, high)


def _positive_int(where: str, v: Any, hi: int) -> int:
    if isinstance(v, bool) or not isinstance(v, int) or not 1 <= v <= hi:
        raise ConfigError(f'{where} must be an integer in [1, {hi}], got {v!r}')
    return v


def from_dict(doc: Any, *, base_dir: Path | None = None, max_runs: int | None = None) -> StudySpec:
    """Check a study document (the YAML's contents) and return it; ``max_runs`` overrides the spec's limit."""
    if not isinstance(doc, Mapping):
        raise ConfigError(f'a study spec is a mapping of {", ".join(KEYS)}; got {type(doc).__name__}')
    unknown = [k for k in doc if k not in KEYS]
    if unknown:
        raise ConfigError(f'unknown study key {unknown[0]!r}; valid: {", ".join(KEYS)}')
    if 'grid' not in doc and 'montecarlo' not in doc:
        raise ConfigError('a study needs a grid or montecarlo section (its axes)')
    config = doc.get('config')
    path = configs.default_config() if config is None else Path(config)
    if config is not None and not path.is_absolute() and not path.is_file():
        for root in (base_dir, configs.config_dir()):
            if root is not None and (root / path).is_file():
                path = root / path
                break
    configs.load(path)  # refused here, naming its bad value, before anything runs
    ctrls = doc.get('controllers', None)
    if ctrls is None:
        ctrls = [configs.load(path).get('predictor_controller', {}).get('controller', 'pd_ctr')]
    if isinstance(ctrls, str):
        ctrls = [ctrls]
    if not isinstance(ctrls, list) or not ctrls or any(c not in KINDS for c in ctrls):
        raise ConfigError(f'controllers must be a non-empty list of {", ".join(KINDS)}, got {ctrls!r}')
    duration = doc.get('duration')
    if duration is not None:
        why = params.param('experiment', 'duration').check(duration)
        if why:
            raise ConfigError(why)
    policy = doc.get('torque_policy', 'abort')
    if policy not in POLICIES:
        raise ConfigError(f'torque_policy must be one of {", ".join(POLICIES)}, got {policy!r}')
    fixed = []
    for name, value in (doc.get('set') or {}).items():
        t = target(name)
        why = t.check(value)
        if why:
            raise ConfigError(f'set {name}: {why}')
        fixed.append((t, value))
    grid: list[tuple[Target | str, tuple[Any, ...]]] = []
    g = doc.get('grid') or {}
    if not isinstance(g, Mapping):
        raise ConfigError(f'grid must map axis names to values, got {g!r}')
    for name, values_spec in g.items():
        values = _grid_values(name, values_spec)
        if name == DELAY_ERROR:
            errs = tuple(_number(f'grid axis {name}', v) for v in values)
            if min(errs) < -100:
                raise ConfigError(f'grid axis {name}: below -100 % the assumed delay is negative, got {min(errs):g}')
            grid.append((DELAY_ERROR, errs))
            continue
        t = target(name)
        for v in values:
            why = t.check(v)
            if why:
                raise ConfigError(f'grid axis {name}: {why}')
        if t.param.kind == 'float' or (t.param.kind == 'float[]' and t.index is not None):
            values = tuple(float(v) for v in values)  # one column type in every chunk
        grid.append((t, values))
    draws: list[tuple[Target, Draw]] = []
    samples, seed = 1, int(doc.get('seed', 0) or 0)
    mc = doc.get('montecarlo')
    if mc is not None:
        if not isinstance(mc, Mapping) or set(mc) - {'count', 'seed', 'draws'} or 'count' not in mc:
            raise ConfigError(f'montecarlo takes count, seed and draws, got {mc!r}')
        samples = _positive_int('montecarlo count', mc['count'], 10**9)
        seed = mc.get('seed', seed)
        for name, d in (mc.get('draws') or {}).items():
            draws.append((target(name), _draw(target(name), d)))
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        raise ConfigError(f'seed must be a non-negative integer, got {seed!r}')
    labels = [_label(t) for t, _ in grid] + [t.label for t, _ in draws] + [t.label for t, _ in fixed]
    dup = next((x for x in labels if labels.count(x) > 1), None)
    if dup:
        raise ConfigError(f'{dup} is set twice (an axis or set appears once)')
    margins = doc.get('margins', False)
    if not isinstance(margins, bool):
        raise ConfigError(f'margins must be true or false, got {margins!r}')
    spec = StudySpec(
        name=str(doc.get('name', '')), config=path, controllers=tuple(ctrls), duration=duration, torque_policy=policy,
        fixed=tuple(fixed), grid=tuple(grid), draws=tuple(draws), samples=samples, seed=seed,
        chunk_size=_positive_int('chunk_size', doc.get('chunk_size', DEFAULT_CHUNK), 100_000), margins=margins,
        source=json.loads(json.dumps(dict(doc), default=str)),
    )
    limit = max_runs if max_runs is not None else _positive_int('max_runs', doc.get('max_runs', MAX_RUNS), 10**12)
    if spec.runs > limit:
        raise ConfigError(f'the study has {spec.runs} runs, past the limit of {limit} (raise it with max_runs: in the '
                          'spec or --max-runs)')
    return spec


def read(path: str | Path) -> Any:
    """The YAML document of a study spec file (unchecked); a missing file or bad YAML is a ConfigError naming it."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f'study spec {path} does not exist')
    try:
        return yaml.safe_load(path.read_text(encoding='utf-8'))
    except yaml.YAMLError as err:
        raise ConfigError(f'{path}: not YAML: {err}') from None


def load(path: str | Path, *, max_runs: int | None = None) -> StudySpec:
    """Read and check a study spec file."""
    path = Path(path)
    doc = read(path)
    try:
        return from_dict(doc, base_dir=path.parent, max_runs=max_runs)
    except ConfigError as err:
        raise ConfigError(f'{path}: {err}') from None
