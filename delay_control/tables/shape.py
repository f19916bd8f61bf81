"""How well the shape of one of our tables agrees with the paper's, from the sweep's rows.

Simulation and hardware differ in absolute numbers; what must agree is which cells are worse than which: per
column, Spearman's ``rho`` against the paper, the extreme-to-nominal ``ratios``, and the ``failed`` cells.
:func:`targets` checks issue 11's targets.  Details: ``doc/tools.md``.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

LINKS = (0, 1)


def ranks(values: Sequence[float]) -> np.ndarray:
    """Ranks 1..n of ``values`` (``inf`` allowed), ties given their average rank."""
    x = np.asarray(values, dtype=np.float64)
    order = np.argsort(x, kind='stable')
    r = np.empty(x.size)
    r[order] = np.arange(1, x.size + 1, dtype=np.float64)
    for v in np.unique(x):
        tie = x == v
        if tie.sum() > 1:
            r[tie] = r[tie].mean()
    return r


def spearman(a: Sequence[float], b: Sequence[float]) -> float:
    """Spearman's rank correlation of ``a`` and ``b`` (NaN if either has no spread)."""
    ra, rb = ranks(a), ranks(b)
    if ra.size < 2 or np.all(ra == ra[0]) or np.all(rb == rb[0]):
        return math.nan
    ra, rb = ra - ra.mean(), rb - rb.mean()
    return float(np.dot(ra, rb) / math.sqrt(np.dot(ra, ra) * np.dot(rb, rb)))


@dataclass
class ColumnShape:
    """The shape numbers of one column (see the module doc)."""

    table: int
    column: str
    link: int
    rho: float
    nominal_key: float
    ratios: dict[float, tuple[float, float]] = field(default_factory=dict)  # key -> (ours, paper)
    failed: list[tuple[float, float | None]] = field(default_factory=list)  # (key, time failed)
    worst_key: float | None = None
    paper_worst_key: float | None = None
    #: Ranked against the key itself (Tables 2, 3; the cells of the column's own law): ours, the
    #: paper's, and the paper's against ``|key|``.  ``ours_vs_key`` of +-1 is a column monotone in the
    #: key, whose ``rho`` over those cells can only be ``+-paper_vs_key``; ``paper_vs_abs`` high says
    #: the paper's error grew with the size of the change either way.
    ours_vs_key: float = math.nan
    paper_vs_key: float = math.nan
    paper_vs_abs: float = math.nan


def _key(row: Mapping[str, Any]) -> float:
    return float(row['key'])


def column_shapes(rows: Sequence[Mapping[str, Any]]) -> list[ColumnShape]:
    """Shape numbers per column and link.

    ``rows`` are sweep rows with ``key``, ``column``, ``rms_deg``, ``paper_rms_deg`` and ``ok``.
    """
    main = [r for r in rows if not r.get('variant')]
    out = []
    for column in dict.fromkeys(r['column'] for r in main):
        col = [r for r in main if r['column'] == column]
        table = int(col[0]['table'])
        keys = [_key(r) for r in col]
        nominal = 0.0 if table != 1 else min(keys)
        extremes = sorted({min(keys), max(keys)} - {nominal})
        by = {_key(r): r for r in col}
        for link in LINKS:
            ours = [r['rms_deg'][link] if r['ok'] else math.inf for r in col]
            paper = [r['paper_rms_deg'][link] for r in col]
            shape = ColumnShape(table, column, link, spearman(ours, paper), nominal)
            if table != 1:
                # the column's own law only (Table 3's -100 % row runs the traditional one)
                own = [i for i, r in enumerate(col) if r.get('controller', column) == column]
                k_own = [keys[i] for i in own]
                shape.ours_vs_key = spearman(k_own, [ours[i] for i in own])
                shape.paper_vs_key = spearman(k_own, [paper[i] for i in own])
                shape.paper_vs_abs = spearman([abs(k) for k in k_own], [paper[i] for i in own])
            nom = by[nominal]
            for k in extremes:
                mine = by[k]['rms_deg'][link] / nom['rms_deg'][link] if by[k]['ok'] and nom['ok'] else math.nan
                shape.ratios[k] = (mine, by[k]['paper_rms_deg'][link] / nom['paper_rms_deg'][link])
            shape.failed = [(_key(r), r.get('aborted_at')) for r in col if not r['ok']]
            shape.worst_key = keys[int(np.argmax(ours))]
            shape.paper_worst_key = keys[int(np.argmax(paper))]
            out.append(shape)
    return out


@dataclass
class Target:
    """One target of issue 11 and whether our rows meet it."""

    what: str
    met: bool
    detail: str


def targets(rows: Sequence[Mapping[str, Any]]) -> list[Target]:
    """The targets for the table of ``rows``.

    Table 1: both compensated controllers at least 2x better than their traditional
    counterparts, per link, from 50 ms up.  Table 2: the -75 % row the worst on link 1.
    Table 3: rank correlation at least 0.7 in every column.  Every table: no failed cell.
    """
    if not rows:
        return []
    table = int(rows[0]['table'])
    main = [r for r in rows if not r.get('variant')]
    shapes = column_shapes(main)
    out: list[Target] = []
    failed = [f'{r["column"]} {_key(r):+g}' for r in main if not r['ok']]
    out.append(Target('no failed cell (the paper reports none)', not failed, ', '.join(failed) or 'none failed'))
    if table == 1:
        by = {(r['column'], _key(r)): r for r in main}
        worst = math.inf
        where = ''
        for ctr, trad in (('pid_ctr', 'pid'), ('pd_ctr', 'pd')):
            for key in sorted({_key(r) for r in main if _key(r) >= 50}):
                a, b = by.get((ctr, key)), by.get((trad, key))
                if a is None or b is None:
                    continue
                for link in LINKS:
                    ratio = b['rms_deg'][link] / a['rms_deg'][link] if a['ok'] else 0.0
                    if ratio < worst:
                        worst, where = ratio, f'{trad} / {ctr} at {key:g} ms link {link + 1}'
        out.append(Target('CTR >= 2x better than traditional from 50 ms, per link', worst >= 2.0,
                          f'smallest ratio {worst:.2f} ({where})'))
    elif table == 2:
        s = next(c for c in shapes if c.link == 0)
        out.append(Target('-75 % row the worst on link 1', s.worst_key == -75,
                          f'worst on link 1: {s.worst_key:+g} % (paper: {s.paper_worst_key:+g} %)'))
    elif table == 3:
        low = min(shapes, key=lambda c: c.rho if math.isfinite(c.rho) else -math.inf)
        out.append(Target('rank correlation >= 0.7 in every column', all(c.rho >= 0.7 for c in shapes),
                          f'lowest {low.rho:.2f} ({low.column} link {low.link + 1})'))
    return out


def format_shape(rows: Sequence[Mapping[str, Any]], labels: Mapping[str, str] | None = None) -> str:
    """The shape numbers and targets as text, one line per column."""
    labels = labels or {}
    lines = ['Shape against the paper (rho: Spearman rank correlation of the column; failed cells rank worst):']
    for s in column_shapes(rows):
        sign = '+' if s.table != 1 else ''
        ratios = '  '.join(f'{k:{sign}g}/{s.nominal_key:g}: {o:.2f} (paper {p:.2f})' for k, (o, p) in s.ratios.items())
        failed = ', '.join(f'{k:+g} at {t:.2f} s' if t is not None else f'{k:+g}' for k, t in s.failed) or 'none'
        lines.append(f'  {labels.get(s.column, s.column):>8} link{s.link + 1}: rho {s.rho:+.2f}  {ratios}  '
                     f'worst {s.worst_key:{sign}g} (paper {s.paper_worst_key:{sign}g})  failed: {failed}')
        if s.table != 1:
            lines.append(f'{"":>17}rho against the key: ours {s.ours_vs_key:+.2f}, paper {s.paper_vs_key:+.2f}; '
                         f'paper against |key| {s.paper_vs_abs:+.2f}')
    for t in targets(rows):
        lines.append(f'  target {"MET" if t.met else "NOT MET"}: {t.what}: {t.detail}')
    return '\n'.join(lines)
