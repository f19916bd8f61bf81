"""Stored configurations read as rcl reads a ``--params-file``: one place for the key and order rules.

A parameter file (``node_name: ros__parameters: ...``) and a configuration read back from a bag
(``{node: {param: value}}``) are turned into :class:`Section` lists; :func:`node_values` spreads
them onto one node as rclpy does (matching sections in file order, a later value winning; ``/**``
and ``/*`` give a node the parameters it declares).  This module knows rcl's rules, not our nodes:
the caller passes what each node declares (:mod:`delay_control.params` does, with its checks).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Collection, Mapping
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import Any

import yaml

from delay_control.core.errors import ConfigError

PARAMS_KEY = 'ros__parameters'
#: A token of a node name or namespace (rcl: letters, digits, underscores, not starting with a digit).
_TOKEN = re.compile(r'[A-Za-z_][A-Za-z0-9_]*')
_WILD = ('*', '**')


@dataclass(frozen=True)
class Section:
    """One ``<node name>: ros__parameters:`` section, its key read as rcl reads it.

    rcl_yaml_param_parser takes the key (and the keys of maps it is nested in, joined by ``/``) as a
    fully qualified node name; rclpy applies a section to a node whose name matches it, ``/*``
    standing for one token and ``/**`` for any number (``/**``: every node; ``/**/name``: ``name``
    in any namespace; ``/arm/name``: only in ``/arm``).

    Attributes:
        key: The key as written (nested keys joined by ``/``).
        tokens: Its tokens: names, ``*`` or ``**``.
        values: Its parameters, nested groups flattened to dotted names.
    """

    key: str
    tokens: tuple[str, ...]
    values: dict[str, Any]

    @property
    def name(self) -> str:
        """The fully qualified pattern, e.g. ``/**/predictor_controller``."""
        return '/' + '/'.join(self.tokens)

    @property
    def node(self) -> str | None:
        """The node name the section is for, ``None`` when its last token is a wildcard."""
        return None if self.tokens[-1] in _WILD else self.tokens[-1]

    @property
    def namespace(self) -> str | None:
        """The namespace the section is for (``''``: the root), ``None`` when it has a wildcard."""
        ns = self.tokens[:-1]
        return None if any(t in _WILD for t in ns) else '/'.join(ns)

    def matches(self, node: str, namespace: str = '') -> bool:
        """Whether rclpy applies this section to ``node`` in ``namespace`` (``''`` or ``'arm/x'``)."""
        fqn = '/' + '/'.join(t for t in (*namespace.strip('/').split('/'), node) if t)
        return _pattern(self.tokens).fullmatch(fqn) is not None


@lru_cache(maxsize=256)
def _pattern(tokens: tuple[str, ...]) -> re.Pattern[str]:
    # rclpy's rule: '/*' -> '(/\w+)', so '/**' -> '(/\w+)*'
    parts = [r'(/\w+)*' if t == '**' else r'(/\w+)' if t == '*' else '/' + re.escape(t) for t in tokens]
    return re.compile(''.join(parts))


def _key_tokens(key: str) -> tuple[str, ...] | None:
    tokens = tuple(key.strip('/').split('/'))
    ok = all(t in _WILD or _TOKEN.fullmatch(t) for t in tokens)
    return tokens if ok and not key.endswith('/') else None


def flatten(tree: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested parameter groups as dotted names (``{pd: {kb: v}}`` -> ``{'pd.kb': v}``), as rcl names them."""
    out: dict[str, Any] = {}
    for k, v in tree.items():
        if isinstance(v, Mapping):
            out.update(flatten(v, f'{prefix}{k}.'))
        else:
            out[f'{prefix}{k}'] = v
    return out


def is_params_file(doc: Any) -> bool:
    """Whether a parsed document is in parameter-file layout (some key holds ``ros__parameters``)."""
    return isinstance(doc, Mapping) and any(isinstance(v, Mapping) and PARAMS_KEY in v for v in doc.values())


def file_sections(doc: Any, where: str = 'parameter file',
                  skip: Callable[[str], None] | None = None) -> list[Section]:
    """The sections of a parsed parameter file, in file order (nested namespace maps joined).

    Raises:
        ConfigError: Not ROS layout, or a key rcl would not take as a node name; with ``skip``,
            such a section is passed to it (its message) and left out instead.
    """
    if not isinstance(doc, Mapping):
        raise ConfigError(f'{where}: not a ROS parameter file (expected "node_name: ros__parameters: ...")')
    out: list[Section] = []

    def bad(msg: str) -> None:
        if skip is None:
            raise ConfigError(msg)
        skip(msg)

    def walk(prefix: str, key: Any, body: Any) -> None:
        name = f'{prefix}/{str(key).strip("/")}' if prefix else str(key)
        tokens = _key_tokens(name)
        if not isinstance(body, Mapping) or not body:
            return bad(f'{where}: section {name!r} has no {PARAMS_KEY}')
        if tokens is None:
            return bad(f'{where}: {name!r} is not a node name rcl accepts (tokens of letters, digits and '
                       "'_', or the wildcards * and **, separated by '/')")
        for sub, value in body.items():
            if sub != PARAMS_KEY:
                walk(name, sub, value)
            elif value is not None and not isinstance(value, Mapping):
                bad(f'{where}: {name}: {PARAMS_KEY} must be a mapping, got {value!r}')
            else:
                out.append(Section(name, tokens, flatten(value or {})))
        return None

    for key, body in doc.items():
        walk('', key, body)
    return out


def stored_sections(config: Any) -> list[Section]:
    """The sections of a configuration read back from elsewhere (a bag): never an error.

    Either ``{key: {param: value}}`` (what the recorder stores: the keys are node names, nested
    maps are parameter groups) or parameter-file layout; what rcl would not take is left out.
    """
    if is_params_file(config):
        return file_sections(config, skip=lambda _msg: None)
    if not isinstance(config, Mapping):
        return []
    return [Section(str(k), t, flatten(v)) for k, v in config.items()
            if isinstance(v, Mapping) and (t := _key_tokens(str(k))) is not None]


class _RclLoader(getattr(yaml, 'CSafeLoader', yaml.SafeLoader)):  # type: ignore[misc]
    """Safe YAML (libyaml's parser where present) with rcl's rule for a key written twice: merged."""


def _merge(old: Any, new: Any) -> Any:
    # rcl_yaml_param_parser keeps one entry per node name and parameter: a repeated section adds to
    # the first (at its place in the file), a repeated parameter takes the later value.
    if not (isinstance(old, dict) and isinstance(new, dict)):
        return new
    out = dict(old)
    for k, v in new.items():
        out[k] = _merge(out[k], v) if k in out else v
    return out


def _mapping(loader: yaml.SafeLoader, node: yaml.MappingNode) -> dict[Any, Any]:
    loader.flatten_mapping(node)
    out: dict[Any, Any] = {}
    for key_node, value_node in node.value:
        key = loader.construct_object(key_node, deep=True)
        if not isinstance(key, (str, int, float, bool)) and key is not None:
            raise yaml.constructor.ConstructorError(None, None, f'unhashable key {key!r}', key_node.start_mark)
        value = loader.construct_object(value_node, deep=True)
        out[key] = _merge(out[key], value) if key in out else value
    return out


_RclLoader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _mapping)


def read_yaml(path: str | Path) -> Any:
    """Parse a parameter file (libyaml's parser where present: the sweep reads a file per table row).

    Raises:
        ConfigError: Unreadable file or bad YAML (one line: what and where).
    """
    try:
        return yaml.load(Path(path).read_text(encoding='utf-8'), Loader=_RclLoader)
    except yaml.MarkedYAMLError as err:
        mark = err.problem_mark
        at = f' (line {mark.line + 1}, column {mark.column + 1})' if mark is not None else ''
        raise ConfigError(f'cannot read parameter file {path}: {err.problem}{at}') from err
    except (OSError, yaml.YAMLError) as err:
        raise ConfigError(f'cannot read parameter file {path}: {err}') from err


def namespace_of(found: Collection[Section], nodes: Collection[str], where: str) -> str:
    """The namespace of the sections naming one of ``nodes`` outright (``''``: none does, the root).

    Raises:
        ConfigError: They are in several namespaces (the offline tools model one arm).
    """
    spaces = {s.namespace for s in found if s.node in nodes and s.namespace is not None}
    if len(spaces) > 1:
        listed = ', '.join(sorted('/' + n for n in spaces))
        raise ConfigError(f'{where}: sections for nodes in several namespaces ({listed}); the offline tools model '
                          'one arm: keep the sections of one namespace')
    return spaces.pop() if spaces else ''


def node_values(found: Collection[Section], node: str, declared: Collection[str],
                namespace: str = '') -> dict[str, Any]:
    """What rclpy gives ``node`` in ``namespace``: every matching section in file order, later winning.

    A section naming ``node`` gives all its values (an undeclared one is the caller's error to
    report); a wildcard section (``/**``, ``/*``) gives those of the ``declared`` parameters it sets.
    """
    out: dict[str, Any] = {}
    for s in found:
        if s.matches(node, namespace):
            out.update(s.values if s.node == node else {k: v for k, v in s.values.items() if k in declared})
    return out


def unknown_keys(found: Collection[Section], declared: Mapping[str, Collection[str]], namespace: str,
                 where: str) -> list[str]:
    """Why sections set what no node of ``declared`` (node -> parameter names) would take, one line each."""
    errors: list[str] = []
    for s in found:
        if s.node is not None and s.node not in declared:
            errors.append(f'{where}: unknown node {s.node!r} in {s.key!r} (known: {", ".join(declared)})')
        elif s.node is None:
            targets = [n for n in declared if s.matches(n, namespace)]
            known = {k for n in targets for k in declared[n]}
            errors += [f'{where}: {s.key}: unknown parameter {k!r}' for k in sorted(set(s.values) - known) if targets]
    return errors
