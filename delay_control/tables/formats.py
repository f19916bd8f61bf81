"""The offline tables' output formats: the paper's layout as text, gain margins, JSON and CSV rows."""

from __future__ import annotations

import csv
import io
import json
import math
from collections.abc import Sequence
from typing import Any

from delay_control.core.experiments import Cell
from delay_control.core.simulate import RunResult
from delay_control.core.laws import KINDS, LABELS
from delay_control.tables import shape
from delay_control.tables.runs import TITLES


def _fmt(ours: Sequence[float], paper: Sequence[float] | None, res: RunResult,
         ideal: Sequence[float] | None = None) -> list[str]:
    flag = '' if res.ok else ('!' if res.aborted else '*')
    out = []
    for j, o in enumerate(ours):
        text = f'{o:.3f}{flag}' + (f' / {ideal[j]:.3f}' if ideal is not None else '')
        out.append(text + (f' ({paper[j]:.3f})' if paper is not None else ''))
    return out


def format_table(table: int, cells: Sequence[Cell], results: Sequence[RunResult], *, title: str = '',
                 ideal: Sequence[RunResult] | None = None) -> str:
    """Our numbers beside the paper's, laid out as the paper's table (``ideal``: the ideal plant's beside ours)."""
    by = {(c.controller, c.key, c.variant): (c, r) for c, r in zip(cells, results)}
    ideal_by = {(c.controller, c.key, c.variant): r for c, r in zip(cells, ideal)} if ideal is not None else {}
    kinds = [k for k in KINDS if any(c.controller == k for c in cells)]
    keys = list(dict.fromkeys((c.key, c.variant) for c in cells))
    head_key = {1: 'delay ms', 2: 'B change %', 3: 'delay error %'}[table]
    header = [head_key] + [f'{LABELS[k]} {link}' for k in kinds for link in ('link1', 'link2')]
    blocks = [('RMS', 'rms_deg', 'paper_rms')]
    if table == 1:
        blocks.append(('max |e|', 'max_deg', 'paper_max'))
    lines = [title or TITLES[table]]
    for name, attr, pattr in blocks:
        body = []
        for key, variant in keys:
            label = f'{key:+g}' if table != 1 else f'{key:g}'
            if table == 3 and key == -100:
                label += f' ({variant})' if variant else ' (PID, PD: Table 1 gains)'
            line = [label]
            for k in kinds:
                cell, res = by[(k, key, variant)]
                ref = ideal_by.get((k, key, variant))
                line += _fmt(getattr(res, attr), getattr(cell, pattr), res, getattr(ref, attr) if ref else None)
            body.append(line)
        widths = [max(len(r[i]) for r in [header, *body]) for i in range(len(header))]
        lines.append(f'{name}:')
        lines += ['  '.join(v.rjust(w) for v, w in zip(r, widths)) for r in [header, *body]]
    failed = [(c, r) for c, r in zip(cells, results) if not r.ok]
    if failed:
        lines.append('* touched a torque limit (clamped)   ! aborted at a torque limit: the trial would have ended')
        lines.append('failed: ' + ', '.join(
            f'{LABELS[c.controller]} {c.key:+g}{" (" + c.variant + ")" if c.variant else ""}'
            + (f' at {r.aborted_at:.2f} s' if r.aborted else f' ({r.limit_hits} steps at a limit)')
            for c, r in failed))
    return '\n'.join(lines)


def format_margins(cells: Sequence[Cell], margins: Sequence[float]) -> str:
    """The gain margins per column, and how they rank against the paper's errors."""
    lines = ['Gain margin per cell (largest factor on ka/kb that still finishes; near 1: near instability), '
             'and rho of 1/margin with the paper\'s column:']
    for col in dict.fromkeys(c.controller for c in cells if not c.variant):
        idx = [i for i, c in enumerate(cells) if c.controller == col and not c.variant]
        inv = [1.0 / margins[i] if margins[i] > 0 else math.inf for i in idx]
        rho = [shape.spearman(inv, [cells[i].paper_rms[link] for i in idx]) for link in (0, 1)]
        cellwise = ' '.join(f'{cells[i].key:+g}:{margins[i]:.2f}' for i in idx)
        lines.append(f'  {LABELS[col]:>8}: {cellwise}   rho link1 {rho[0]:+.2f} link2 {rho[1]:+.2f}')
    return '\n'.join(lines)


def to_json(rows_: Sequence[dict[str, Any]]) -> str:
    """The documented JSON document ``{"rows": [...]}``."""
    return json.dumps({'rows': list(rows_)}, indent=2)


def to_csv(rows_: Sequence[dict[str, Any]]) -> str:
    """One line per run; pairs become ``_1``/``_2`` columns."""
    flat = []
    for r in rows_:
        f: dict[str, Any] = {}
        for k, v in r.items():
            if k == 'gains':
                for g, vals in v.items():
                    f[f'gain_{g}_1'], f[f'gain_{g}_2'] = vals
            elif isinstance(v, list):
                f[f'{k}_1'], f[f'{k}_2'] = v
            elif isinstance(v, dict):
                f[k] = json.dumps(v, sort_keys=True)
            elif v is not None or k in ('aborted_at',):
                f[k] = v
        flat.append(f)
    fields = list(dict.fromkeys(k for f in flat for k in f))
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=fields, lineterminator='\n')
    w.writeheader()
    w.writerows(flat)
    return buf.getvalue()
