"""One parameter's declaration (name, default, description, range) and the check of a value against it.

The type is the default's: float, int, str, bool, or a list of floats or strings.  The nodes' tables
of declarations are :data:`delay_control.params.NODE_PARAMS`; this module has no rclpy import.
"""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

INF = math.inf

@dataclass(frozen=True)
class Param:
    """One parameter of one node.

    Attributes:
        name: ROS parameter name (dots group, e.g. ``pd_ctr.kb``).
        default: Default value; its type is the parameter's type.
        description: What it means, with its unit.
        lo: Lowest allowed value (each element, for lists).
        hi: Highest allowed value (each element, for lists).
        choices: Allowed strings.
        length: Required list length (``None``: any; ``-1``: as many as ``joint_names``).
        allow_empty: A list may also be empty (meaning "use the default rule").
        read_only: May not change once the node runs.
        pattern: A string must match this regular expression in full (``pattern_help`` says what it means).
        pattern_help: What a value matching ``pattern`` is, in words (the refusal names it).

    """

    name: str
    default: Any
    description: str
    lo: float = -INF
    hi: float = INF
    choices: tuple[str, ...] | None = None
    length: int | None = None
    allow_empty: bool = False
    read_only: bool = False
    pattern: str | None = None
    pattern_help: str = ''

    @property
    def kind(self) -> str:
        """One of ``bool``, ``int``, ``float``, ``str``, ``float[]``, ``str[]``."""
        d = self.default
        if isinstance(d, bool):
            return 'bool'
        if isinstance(d, int):
            return 'int'
        if isinstance(d, float):
            return 'float'
        if isinstance(d, str):
            return 'str'
        if isinstance(d, (list, tuple)) and d and isinstance(d[0], str):
            return 'str[]'
        return 'float[]'

    def check(self, value: Any, n_joints: int = 2) -> str | None:
        """Return why ``value`` is refused (naming this parameter), or ``None`` if it is fine."""
        kind = self.kind
        name = self.name
        if kind == 'bool':
            return None if isinstance(value, bool) else f'{name} must be true or false, got {value!r}'
        if kind == 'str':
            if not isinstance(value, str):
                return f'{name} must be a string, got {value!r}'
            if self.choices is not None and value not in self.choices:
                return f'{name} must be one of {", ".join(self.choices)}, got {value!r}'
            if self.pattern is not None and not re.fullmatch(self.pattern, value):
                return f'{name} must be {self.pattern_help or "of the form " + self.pattern}, got {value!r}'
            return None
        if kind == 'str[]':
            if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) and v for v in value):
                return f'{name} must be a list of non-empty strings, got {value!r}'
            if len(set(value)) != len(value):
                return f'{name} has duplicates: {list(value)!r}'
            return self._check_length(list(value), n_joints)
        values = [value] if kind in ('int', 'float') else value
        if kind == 'float[]' and not isinstance(value, (list, tuple)):
            return f'{name} must be a list of numbers, got {value!r}'
        for v in values:
            if isinstance(v, bool) or not isinstance(v, (int, float)):
                return f'{name} must be numeric, got {value!r}'
            if kind == 'int' and not isinstance(v, int):
                return f'{name} must be an integer, got {value!r}'
            if not math.isfinite(v):
                return f'{name} must be finite, got {value!r}'
            if not self.lo <= v <= self.hi:
                return f'{name} must be in [{self.lo:g}, {self.hi:g}], got {value!r}'
        return self._check_length(values, n_joints) if kind == 'float[]' else None

    def _check_length(self, values: list[Any], n_joints: int) -> str | None:
        if self.allow_empty and not values:
            return None
        want = n_joints if self.length == -1 else self.length
        if want is not None and len(values) != want:
            return f'{self.name} must have {want} elements, got {len(values)}'
        return None
