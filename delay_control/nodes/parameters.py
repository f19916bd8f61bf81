"""A node's parameters, declared and checked exactly as :data:`delay_control.params.NODE_PARAMS` lists them."""

from __future__ import annotations

import array
import math
from collections.abc import Callable, Mapping
from typing import Any

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from delay_control import params as schema
from delay_control import realtime
from delay_control.core.errors import ConfigError
from delay_control.nodes.scheduling import realtime_settings


def _plain(value: Any) -> Any:
    """rclpy hands arrays over as ``array.array``; the schema wants lists."""
    if isinstance(value, (array.array, tuple, np.ndarray)):
        return list(value)
    return value


def _descriptor(p: schema.Param) -> ParameterDescriptor:
    d = ParameterDescriptor(description=p.description, read_only=p.read_only)
    kind = p.kind
    notes = []
    if p.choices:
        notes.append(f'one of: {", ".join(p.choices)}')
    if p.pattern is not None:
        notes.append(p.pattern_help or f'matches {p.pattern}')
    if kind in ('float[]', 'str[]'):
        length = 'as many as joint_names' if p.length == -1 else p.length
        if length is not None:
            notes.append(f'{length} elements' + (' (or empty)' if p.allow_empty else ''))
    bounded = math.isfinite(p.lo) or math.isfinite(p.hi)
    if kind == 'float[]' and bounded:
        notes.append(f'each in [{p.lo:g}, {p.hi:g}]')
    if kind == 'float' and math.isfinite(p.lo) and math.isfinite(p.hi):
        d.floating_point_range = [FloatingPointRange(from_value=float(p.lo), to_value=float(p.hi), step=0.0)]
    if kind == 'int' and math.isfinite(p.lo) and math.isfinite(p.hi):
        d.integer_range = [IntegerRange(from_value=int(p.lo), to_value=int(p.hi), step=0)]
    d.additional_constraints = '; '.join(notes)
    return d


class SchemaParams:
    """A node's parameters, declared and validated from :data:`delay_control.params.NODE_PARAMS`.

    Args:
        node: The node.
        kind: Its key in ``NODE_PARAMS`` (e.g. ``'plant_sim'``).
        validate: Optional cross-parameter check: ``validate(values) -> reason | None``
            over the full set of values a change would give.
        on_change: Called with the set of changed names after a change was accepted.

    ``values`` always holds the current values (lists, not arrays).  A value given as an
    integer for a floating-point parameter (``delay: 0``, ``kb: [60, 6]``) is taken as
    the float, as the offline tools read the same file.

    Raises:
        ConfigError: A start value is refused; the message names every bad parameter.

    """

    def __init__(
        self,
        node: Node,
        kind: str,
        *,
        validate: Callable[[dict[str, Any]], str | None] | None = None,
        on_change: Callable[[set[str]], None] | None = None,
    ) -> None:
        self._node = node
        self._kind = kind
        self._table = {p.name: p for p in schema.NODE_PARAMS[kind]}
        self._validate = validate
        self._on_change = on_change
        self._coerce_overrides()
        self.values: dict[str, Any] = {}
        for p in self._table.values():
            value = p.default if not isinstance(p.default, list) else list(p.default)
            try:
                got = node.declare_parameter(p.name, value, _descriptor(p))
            except Exception as err:  # rclpy raises several kinds; all mean "bad start value"
                raise ConfigError(f'{node.get_name()}: parameter {p.name}: {err}') from err
            self.values[p.name] = _plain(got.value)
        errors = schema.check(kind, self.values)
        if 'realtime.policy' in self.values:
            reason = realtime.check(realtime_settings(self.values))
            if reason:
                errors.append(f'{kind}: {reason}')
        if not errors and validate is not None:
            reason = validate(dict(self.values))
            if reason:
                errors.append(reason)
        if errors:
            raise ConfigError('; '.join(errors))
        node.add_on_set_parameters_callback(self._on_set)
        node.add_post_set_parameters_callback(self._post_set)

    def __getitem__(self, name: str) -> Any:
        """Return the current value of ``name``."""
        return self.values[name]

    def _coerce_overrides(self) -> None:
        # rclpy types a parameter by its default (float) and refuses an integer
        # override; the schema (and the offline tools) accept integers for floats.
        overrides = getattr(self._node, '_parameter_overrides', None)
        if not isinstance(overrides, dict):
            return
        for name, param in list(overrides.items()):
            p = self._table.get(name)
            value = _plain(param.value)
            if p is None:
                continue
            if p.kind == 'float' and isinstance(value, int) and not isinstance(value, bool):
                overrides[name] = Parameter(name, value=float(value))
            elif p.kind == 'float[]' and isinstance(value, list) and value and all(
                isinstance(v, int) and not isinstance(v, bool) for v in value
            ):
                overrides[name] = Parameter(name, value=[float(v) for v in value])

    def _on_set(self, changes: list[Parameter]) -> SetParametersResult:
        new = dict(self.values)
        mine = {}
        for change in changes:
            if change.name in self._table:
                mine[change.name] = _plain(change.value)
        new.update(mine)
        errors = schema.check(self._kind, mine)
        if not errors and mine and self._validate is not None:
            reason = self._validate(new)
            if reason:
                errors.append(reason)
        if errors:
            reason = '; '.join(errors)
            self._node.get_logger().warning(f'refused parameter change: {reason}')
            return SetParametersResult(successful=False, reason=reason)
        return SetParametersResult(successful=True)

    def _post_set(self, changes: list[Parameter]) -> None:
        changed = set()
        for change in changes:
            if change.name in self._table:
                self.values[change.name] = _plain(change.value)
                changed.add(change.name)
        if changed and self._on_change is not None:
            self._on_change(changed)


def overrides(values: Mapping[str, Any]) -> list[Parameter]:
    """Return ``parameter_overrides`` for a node constructor from a plain dict."""
    return [Parameter(k, value=_plain(v)) for k, v in values.items()]



def accepted_by(kind: str, *builders: Callable[[dict[str, Any]], Any]) -> Callable[[dict[str, Any]], str | None]:
    """A cross-parameter check for :class:`SchemaParams`: each builder must take the values (its error: the reason)."""

    def check(values: dict[str, Any]) -> str | None:
        try:
            for build in builders:
                build(values)
        except ConfigError as err:
            return f'{kind}: {err}'
        return None

    return check
