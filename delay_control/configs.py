"""The experiment configuration files in ``config/`` (ROS parameter files), found and read.

* ``default.yaml``: the main job, PD+CTR at 50 ms.
* ``table1_<NNN>ms.yaml``: Table 1 at one delay, gains for all four controllers.
* ``table2.yaml``, ``table3.yaml``: the compensated controllers at 100 ms, one gain set for the table.

Every file loads unchanged with ``--ros-args --params-file``; the gains come from ``delay-control
tune --write`` (:mod:`delay_control.tables.tuning`).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from delay_control import params
from delay_control.core.errors import ConfigError
from delay_control.core.experiments import paper_tables
from delay_control.core.laws import GAIN_NAMES, LAWS
from delay_control.core.simulate import Experiment

PACKAGE = 'delay_control'


class _NoAliasDumper(yaml.SafeDumper):
    """Write shared values out in full: rcl's parameter parser refuses YAML aliases."""

    def ignore_aliases(self, data: Any) -> bool:  # noqa: ARG002 -- the signature yaml calls
        return True


def config_dir() -> Path:
    """Return the directory holding the configuration files.

    Order: ``$DELAY_CONTROL_CONFIG_DIR``; the checkout's ``config/`` next to the
    package; the installed ``share/delay_control/config`` (ament index, else
    ``sys.prefix``).
    """
    env = os.environ.get('DELAY_CONTROL_CONFIG_DIR')
    if env:
        return Path(env)
    return share_dir('config')


def share_dir(name: str) -> Path:
    """The checkout's ``<name>/`` next to the package, else the installed ``share/delay_control/<name>``."""
    here = Path(__file__).resolve().parent.parent / name
    if here.is_dir():
        return here
    try:
        from ament_index_python.packages import get_package_share_directory  # noqa: PLC0415 - ROS installs only

        return Path(get_package_share_directory(PACKAGE)) / name
    except Exception:  # noqa: BLE001 - ament index absent or package not registered
        import sys  # noqa: PLC0415 -- only the fallback needs it

        return Path(sys.prefix) / 'share' / PACKAGE / name


def default_config() -> Path:
    """The main job's configuration."""
    return config_dir() / 'default.yaml'


def table_config(table: int, delay_ms: float | None = None) -> Path:
    """The configuration file of a table (Table 1: of one delay)."""
    if table == 1:
        if delay_ms is None:
            raise ConfigError('Table 1 has one configuration per delay: give delay_ms')
        return config_dir() / f'table1_{int(round(delay_ms)):03d}ms.yaml'
    if table in (2, 3):
        return config_dir() / f'table{table}.yaml'
    raise ConfigError(f'no table {table!r}')


def load(path: str | Path) -> dict[str, dict[str, Any]]:
    """Read and check a parameter file (see :func:`delay_control.params.load_params_file`)."""
    path = Path(path)
    if not path.is_file():
        raise ConfigError(f'configuration file {path} does not exist')
    return params.load_params_file(path)


def override(config: Mapping[str, Mapping[str, Any]], node: str, **values: Any) -> dict[str, dict[str, Any]]:
    """Return a copy of ``config`` with ``node``'s parameters ``values`` set (and checked)."""
    errors = params.check(node, values)
    if errors:
        raise ConfigError('\n'.join(errors))
    out = {n: dict(v) for n, v in config.items()}
    out.setdefault(node, {}).update(values)
    return out


#: Where Tables 2 and 3 take their gains from (``sweep --gains``; else the path of a parameter file).
GAIN_SETS = {
    'table': "the table's own file (config/table2.yaml, table3.yaml): the gains the paper's results imply",
    'nominal': "Table 1's 100 ms gains: chosen at the nominal cell with Table 1's margins, nothing else",
}


def describe_gains(gains: str) -> str:
    """What a ``--gains`` value is, for a table's title."""
    return GAIN_SETS.get(gains) or f'the file {gains}'


def table_base(table: int, gains: str | Path = 'table') -> Callable[[str, float], Experiment]:
    """Return ``base(controller, delay)`` reading the table's configuration files.

    Tables 2 and 3 hold the compensated controllers' gains; a traditional controller
    there (Table 3's -100 % row) runs with its Table 1 gains at that delay, as the paper's.
    ``gains`` says where the compensated controllers' gains come from: ``table`` (the
    table's own file), ``nominal`` (Table 1's files, at the cell's delay) or the path of a
    parameter file of the same layout, which must hold every gain of each controller asked for.
    """
    own_file: Path | None = None
    if gains not in GAIN_SETS:
        if table == 1:
            raise ConfigError('a gains file applies to Tables 2 and 3; Table 1 has its own gains per delay')
        own_file = gains_file(gains)
        load(own_file)  # a bad file is refused before any run
    cache: dict[Path, dict[str, dict[str, Any]]] = {}

    def base(kind: str, delay: float) -> Experiment:
        own = table != 1 and LAWS[kind].compensated and gains != 'nominal'
        if not own:
            path = table_config(1, delay * 1000.0)
        else:
            path = own_file or table_config(table)
        if path not in cache:
            cache[path] = load(path)
        if own and own_file is not None:
            _require_gains(path, cache[path], kind)
        cfg = override(cache[path], 'predictor_controller', controller=kind)
        return experiment(cfg)

    return base


def gains_file(name: str | Path) -> Path:
    """The parameter file ``name``: a path, else a file of that name in :func:`config_dir` (installed too)."""
    path = Path(name)
    if path.is_file() or path.is_absolute() or len(path.parts) > 1:
        if not path.is_file():
            raise ConfigError(f'gains file {path} does not exist')
        return path
    if (config_dir() / path).is_file():
        return config_dir() / path
    raise ConfigError(f'gains file {path} does not exist (here or in {config_dir()}); '
                      f"--gains takes {', '.join(GAIN_SETS)} or a parameter file")


def _require_gains(path: Path, cfg: Mapping[str, Mapping[str, Any]], kind: str) -> None:
    """A user's gains file must set every gain of ``kind``: a default in its place would go unnoticed."""
    have = cfg.get('predictor_controller', {})
    missing = [f'{kind}.{g}' for g in GAIN_NAMES[kind] if f'{kind}.{g}' not in have]
    if missing:
        raise ConfigError(f'{path}: predictor_controller has no {", ".join(missing)} (every gain of {kind} is needed)')


def write(path: str | Path, config: Mapping[str, Mapping[str, Any]], header: str) -> None:
    """Write ``config`` (``{node: {dotted.name: value}}``) as a ROS parameter file."""
    doc: dict[str, Any] = {}
    for node, values in config.items():
        tree: dict[str, Any] = {}
        for name, value in values.items():
            *groups, leaf = name.split('.')
            at = tree
            for g in groups:
                at = at.setdefault(g, {})
            at[leaf] = list(value) if isinstance(value, tuple) else value
        doc[node] = {'ros__parameters': tree}
    text = yaml.dump(doc, Dumper=_NoAliasDumper, sort_keys=False, default_flow_style=None, width=100)
    comment = ''.join(f'# {line}\n' if line else '#\n' for line in header.splitlines())
    Path(path).write_text(comment + text, encoding='utf-8')


def with_flags(
    config: Mapping[str, Mapping[str, Any]],
    *,
    controller: str | None = None,
    delay: float | None = None,
    assumed_delay: float | str | None = None,
    duration: float | None = None,
    clock: str | None = None,
    b_scale_percent: float | None = None,
    torque_policy: str | None = None,
) -> dict[str, dict[str, Any]]:
    """Return ``config`` with command-line style overrides applied (``None``: keep), each checked.

    A new ``delay`` without an ``assumed_delay`` makes the predictor assume the new delay.  ``assumed_delay='auto'``
    turns the online estimate on (``delay_estimation: auto``); the predictor starts from the configured delay.
    """
    cfg = {n: dict(v) for n, v in config.items()}
    ctrl: dict[str, Any] = {}
    if controller is not None:
        ctrl['controller'] = controller
    if assumed_delay == 'auto':
        ctrl['delay_estimation'] = 'auto'
    elif assumed_delay is not None:
        ctrl['assumed_delay'] = assumed_delay
    elif delay is not None:
        ctrl['assumed_delay'] = delay
    if b_scale_percent is not None:
        ctrl['b_scale_percent'] = b_scale_percent
    if torque_policy is not None:
        ctrl['torque_policy'] = torque_policy
    if ctrl:
        cfg = override(cfg, 'predictor_controller', **ctrl)
    if delay is not None:
        cfg = override(cfg, 'delay_relay', delay=delay)
    run = {k: v for k, v in (('duration', duration), ('clock', clock)) if v is not None}
    if run:
        cfg = override(cfg, 'experiment', **run)
    return cfg


def experiment(config: Mapping[str, Mapping[str, Any]]) -> Experiment:
    """Build the offline experiment of ``config``, with ``plant_sim``'s sensing model (off by default)."""
    return params.experiment(config)


def experiment_with(config: Mapping[str, Mapping[str, Any]], **flags: Any) -> Experiment:
    """Build the offline experiment of ``config`` with :func:`with_flags` overrides."""
    return experiment(with_flags(config, **flags))


def table1_delays_ms() -> list[int]:
    """The delays of Table 1, ms."""
    return [int(d) for d in paper_tables()['table1']['delays_ms']]


__all__ = [
    'config_dir',
    'default_config',
    'experiment_with',
    'with_flags',
    'load',
    'override',
    'table1_delays_ms',
    'table_base',
    'table_config',
    'write',
]
