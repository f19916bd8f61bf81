"""The C header of the kernels' constants, read from the core's syntax (standard library only).

``setup.py`` runs this at build time, where numpy (and so the core) cannot be imported:
it reads the module-level assignments (plain integers or ``range(...)`` unpacked into
names) of the packed layout and law codes in :mod:`delay_control.core.laws`, of the
plan and status codes in :mod:`delay_control.core.replay` and of the delay estimator's rows in
:mod:`delay_control.core.delay_estimator`, so each is written once, in Python.  The test suite
checks that this reading equals the import.
"""

from __future__ import annotations

import ast
from pathlib import Path

HERE = Path(__file__).parent
#: Module -> the prefixes (or whole names) of its constants the C code uses.
SOURCES = {
    'laws.py': ('G_', 'S_', 'LAW_', 'NG', 'NS'),
    'replay.py': ('P_', 'NO_INPUT', 'COMPUTED', 'FAULT_ZERO', 'NOT_REPRODUCED'),
    'delay_estimator.py': ('E_', 'ES_', 'EB_', 'NE', 'NES', 'NEB', 'LAG'),
}
HEADER = 'dc_layout.h'


def _value(node: ast.expr) -> list[int]:
    if isinstance(node, ast.Constant) and type(node.value) is int:
        return [node.value]
    if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == 'range' and not node.keywords:
        return list(range(*(ast.literal_eval(a) for a in node.args)))
    raise ValueError(f'line {node.lineno}: a layout constant must be an int or range(...), got {ast.unparse(node)}')


def read_layout(source: str, wanted: tuple[str, ...]) -> dict[str, int]:
    """Return the constants named ``wanted*`` assigned at the top level of ``source``, in order."""
    out: dict[str, int] = {}
    for stmt in ast.parse(source).body:
        if not isinstance(stmt, ast.Assign) or len(stmt.targets) != 1:
            continue
        target = stmt.targets[0]
        names = [target] if isinstance(target, ast.Name) else getattr(target, 'elts', [])
        ids = [n.id for n in names if isinstance(n, ast.Name)]
        if not ids or not any(i.startswith(wanted) for i in ids):
            continue
        values = _value(stmt.value)
        if len(values) != len(ids) or len(ids) != len(names):
            raise ValueError(f'line {stmt.lineno}: {len(ids)} names for {len(values)} values')
        out.update(zip(ids, values))
    return out


def generated(name: str) -> bool:
    """Whether ``name`` is one of the constants this module reads (by its prefix)."""
    return any(name.startswith(wanted) for wanted in SOURCES.values())


def header(layout: dict[str, int]) -> str:
    """The C text: an enum constant per name and ``DC_LAYOUT(X)``, which applies ``X`` to every name."""
    lines = ['/* Generated from delay_control/core/{laws,replay,delay_estimator}.py by core/layout_header.py: '
             'do not edit. */',
             '#ifndef DC_LAYOUT_H', '#define DC_LAYOUT_H']
    lines += [f'enum {{ {name} = {value} }};' for name, value in layout.items()]
    lines += ['#define DC_LAYOUT(X) ' + ' '.join(f'X({name})' for name in layout), '#endif', '']
    return '\n'.join(lines)


def layout() -> dict[str, int]:
    """Every constant of :data:`SOURCES`, read from the files beside this one."""
    out: dict[str, int] = {}
    for name, wanted in SOURCES.items():
        out.update(read_layout((HERE / name).read_text(encoding='utf-8'), wanted))
    return out


def write(directory: Path) -> Path:
    """Write the header into ``directory`` (unless it is there already, unchanged); return its path."""
    path = Path(directory) / HEADER
    path.parent.mkdir(parents=True, exist_ok=True)
    text = header(layout())
    if not path.is_file() or path.read_text(encoding='utf-8') != text:
        path.write_text(text, encoding='utf-8')
    return path
