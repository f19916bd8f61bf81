"""A study's results on disk: the manifest, the Parquet dataset of chunk files, CSV, and the summary along axes.

Layout of a results directory: ``manifest.json`` (the spec's hash, its runs, chunks and columns) and
``chunks/chunk-NNNNNN.parquet``, one file per finished task, one row per run.  ``--resume`` trusts
a chunk file only under a manifest with the same hash: a changed spec is refused.
"""

from __future__ import annotations

import csv
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core.errors import ConfigError
from delay_control.study.chunks import chunk_path
from delay_control.study.spec import StudySpec

MANIFEST = 'manifest.json'
QUANTILES = (0.05, 0.5, 0.95)


def manifest_of(spec: StudySpec) -> dict[str, Any]:
    """What the manifest records: enough to refuse a changed spec and to read the rows back."""
    return {'name': spec.name, 'hash': spec.digest(), 'runs': spec.runs, 'chunk_size': spec.chunk_size,
            'chunks': spec.chunks, 'axes': spec.axes, 'grid': [a for a in spec.axes[1:1 + len(spec.grid)]],
            'shape': list(spec.shape), 'spec': spec.source}


def prepare(out: Path, spec: StudySpec, *, resume: bool) -> list[int]:
    """Make ``out`` ready; return the chunks still to run (all, or with ``resume`` those without a file)."""
    man = out / MANIFEST
    want = manifest_of(spec)
    if man.is_file():
        have = json.loads(man.read_text(encoding='utf-8'))
        if not resume:
            raise ConfigError(f'{out} holds a study already: --resume to complete it, or choose another --out')
        if have.get('hash') != want['hash']:
            raise ConfigError(f'{out} holds results of another spec (hash {str(have.get("hash"))[:12]}, this spec '
                              f'{want["hash"][:12]}): --resume needs the spec unchanged; use another --out')
    elif resume and out.exists() and any(out.iterdir()):
        raise ConfigError(f'{out} has no {MANIFEST}: nothing to resume')
    (out / 'chunks').mkdir(parents=True, exist_ok=True)
    for tmp in (out / 'chunks').glob('.*.tmp'):  # a task interrupted while writing
        tmp.unlink()
    man.write_text(json.dumps(want, indent=1), encoding='utf-8')
    return remaining(out, spec.chunks)


def remaining(out: Path, chunks: int) -> list[int]:
    """The chunks of ``out`` without a (complete) file."""
    return [c for c in range(chunks) if not chunk_path(out, c).is_file()]


def read_manifest(out: Path) -> dict[str, Any]:
    """The manifest of a results directory, or a clear error."""
    man = Path(out) / MANIFEST
    if not man.is_file():
        raise ConfigError(f'{out}: no {MANIFEST} (not a study results directory)')
    return json.loads(man.read_text(encoding='utf-8'))  # type: ignore[no-any-return]


def read(out: Path, columns: Sequence[str] | None = None) -> dict[str, np.ndarray]:
    """Every row written so far, sorted by run, as columns."""
    import pyarrow.parquet as pq  # noqa: PLC0415 -- the 'study' extra

    files = sorted((Path(out) / 'chunks').glob('chunk-*.parquet'))
    if not files:
        raise ConfigError(f'{out}: no finished chunks yet')
    table = pq.ParquetDataset(files).read(columns=list(columns) if columns else None)
    order = np.argsort(table.column('run').to_numpy(), kind='stable') if 'run' in table.column_names else None
    cols = {name: table.column(name).to_numpy(zero_copy_only=False) for name in table.column_names}
    return {k: v[order] for k, v in cols.items()} if order is not None else cols


def write_csv(out: Path, path: Path) -> int:
    """Write every row to ``path`` as CSV; return the row count."""
    cols = read(out)
    names = list(cols)
    n = len(cols['run'])
    with Path(path).open('w', newline='', encoding='utf-8') as f:
        w = csv.writer(f)
        w.writerow(names)
        for i in range(n):
            w.writerow([_csv(cols[k][i]) for k in names])
    return n


def _csv(v: Any) -> Any:
    if isinstance(v, (float, np.floating)):
        return '' if math.isnan(v) else repr(float(v))
    return v.item() if isinstance(v, np.generic) else v


def _bins(values: np.ndarray, grid: bool, nbins: int = 5) -> tuple[list[Any], np.ndarray]:
    """Groups along one axis: each value of a grid axis, quantile bins of a drawn one."""
    if grid or values.dtype.kind not in 'fi':
        keys = list(dict.fromkeys(values.tolist()))
        lookup = {k: i for i, k in enumerate(keys)}
        return keys, np.array([lookup[v] for v in values.tolist()])
    edges = np.unique(np.quantile(values, np.linspace(0, 1, nbins + 1)))
    idx = np.clip(np.searchsorted(edges, values, side='right') - 1, 0, len(edges) - 2)
    return [f'[{edges[i]:.4g}, {edges[i + 1]:.4g}]' for i in range(len(edges) - 1)], idx


def summary(out: Path) -> str:
    """Quantiles of RMS error per link and the failure rate, along each axis (the controller's first)."""
    man = read_manifest(out)
    cols = read(out)
    n = len(cols['run'])
    lines = [f'study {man.get("name") or out}: {n} of {man["runs"]} runs, '
             f'{int(cols["failed"].sum())} failed ({100 * cols["failed"].mean():.1f} %)']
    q = '/'.join(f'p{int(100 * x)}' for x in QUANTILES)
    for axis in man['axes']:
        if axis not in cols:
            continue
        keys, idx = _bins(cols[axis], axis in man.get('grid', []) or axis == 'controller')
        if len(keys) > 50:
            keys, idx = _bins(cols[axis].astype(float), False, 10)
        lines.append(f'\n{axis}:')
        lines.append(f'  {"value":>24} {"runs":>7} {"failed":>8}   RMS link 1 deg {q:<17}  RMS link 2 deg {q}')
        for i, key in enumerate(keys):
            sel = idx == i
            ok = sel & ~cols['failed']
            fail = 100 * cols['failed'][sel].mean() if sel.any() else math.nan
            parts = []
            for link in ('1', '2'):
                v = cols[f'rms_deg_{link}'][ok]
                parts.append('/'.join(f'{x:.4g}' for x in np.quantile(v, QUANTILES)) if v.size else 'all failed')
            margin = ''
            if 'gain_margin' in cols:
                m = cols['gain_margin'][sel]
                margin = f'   gain margin min/p50 {m.min():.3g}/{np.quantile(m, 0.5):.3g}'
            lines.append(f'  {_key(key):>24} {int(sel.sum()):>7} {fail:>7.1f}%   {parts[0]:<32}  {parts[1]}{margin}')
    lines.append('\n(quantiles over the runs that did not fail)')
    return '\n'.join(lines)


def _key(k: Any) -> str:
    return f'{k:.6g}' if isinstance(k, float) else str(k)
