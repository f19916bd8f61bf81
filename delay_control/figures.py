"""Figures as in the paper: tracking error per link (Fig. 2) and torque per link (Fig. 3).

Several runs overlay in one figure; each series has its own time base.  Long
series are reduced to a min/max envelope per horizontal bin before plotting
(every peak stays visible, and an hour at 1 kHz plots in well under a second).
The format follows the file suffix (``.png`` or ``.svg``).
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from delay_control.core.errors import DelayControlError

RAD2DEG = 180.0 / math.pi


class FigureError(DelayControlError):
    """A figure cannot be made (e.g. matplotlib is not installed)."""


def _pyplot() -> Any:
    try:
        import matplotlib  # noqa: PLC0415 -- an optional extra, imported when a figure is asked for

        matplotlib.use('Agg')  # files only: never a display
        import matplotlib.pyplot as plt  # noqa: PLC0415 -- after matplotlib.use(), as it must be
    except ImportError as err:  # pragma: no cover - depends on the install
        raise FigureError(
            'figures need matplotlib (pip install matplotlib, or apt install python3-matplotlib)') from err
    return plt


#: Points per line at most (min/max pairs over this many / 2 bins).
MAX_POINTS = 8000


@dataclass
class Trace:
    """One line per joint: ``y`` ``(N, J)`` over ``t`` ``(N,)`` seconds."""

    label: str
    t: np.ndarray
    y: np.ndarray


def envelope(t: np.ndarray, y: np.ndarray, max_points: int = MAX_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Reduce ``y`` (``(N,)``) over ``t`` to at most ``max_points`` points: min and max per bin."""
    n = t.size
    if n <= max_points:
        return t, y
    bins = max_points // 2
    per = n // bins
    m = bins * per
    blocks = y[:m].reshape(bins, per)
    with warnings.catch_warnings(), np.errstate(all='ignore'):
        warnings.simplefilter('ignore', RuntimeWarning)  # an all-NaN bin stays NaN (a gap in the line)
        lo, hi = np.nanmin(blocks, axis=1), np.nanmax(blocks, axis=1)
    tb = t[:m:per]
    te = t[per - 1 : m : per]
    tt = np.empty(2 * bins)
    yy = np.empty(2 * bins)
    tt[0::2], tt[1::2] = tb, te
    yy[0::2], yy[1::2] = lo, hi
    return tt, yy


def plot_traces(
    traces: Sequence[Trace], path: str | Path, *, ylabel: str, links: Sequence[str], title: str = ''
) -> Path:
    """Plot one subplot per link with every trace overlaid; return the file written."""
    plt = _pyplot()
    path = Path(path)
    fig, axes = plt.subplots(len(links), 1, figsize=(8, 2.2 + 1.7 * len(links)), sharex=True, constrained_layout=True,
                             squeeze=False)
    for tr in traces:
        for j, ax in enumerate(axes[:, 0]):
            if j < tr.y.shape[1]:
                tt, yy = envelope(tr.t, tr.y[:, j])
                ax.plot(tt, yy, lw=0.8, label=tr.label)
    for j, ax in enumerate(axes[:, 0]):
        ax.set_ylabel(f'{links[j]} {ylabel}')
        ax.grid(True, lw=0.3)
    axes[-1, 0].set_xlabel('time (s)')
    if any(tr.label for tr in traces):
        axes[0, 0].legend(loc='upper right', fontsize='small')
    return _save(fig, path, title)


def plot_runs(series: Sequence[Mapping[str, Any]], path: str | Path, *, title: str = '') -> list[Path]:
    """Plot error and torque per link for one or more runs; return the files written.

    Args:
        series: Each a mapping with ``label``, ``t`` (s), ``q`` and ``q_ref`` (rad, (N, 2)),
            ``u`` (N m, (N, 2)).
        path: Output file stem; ``<stem>_error.<ext>`` and ``<stem>_torque.<ext>`` are written
            (``ext`` from ``path``'s suffix, PNG by default).
        title: Figure title.

    """
    path = Path(path)
    ext = path.suffix or '.png'
    stem = path.with_suffix('')
    links = ('link 1', 'link 2')
    errors = [Trace(s.get('label', ''), np.asarray(s['t']), (np.asarray(s['q_ref']) - np.asarray(s['q'])) * RAD2DEG)
              for s in series]
    torques = [Trace(s.get('label', ''), np.asarray(s['t']), np.asarray(s['u'])) for s in series]
    return [
        plot_traces(errors, f'{stem}_error{ext}', ylabel='error (deg)', links=links,
                    title=f'{title}: tracking error' if title else ''),
        plot_traces(torques, f'{stem}_torque{ext}', ylabel='torque (N m)', links=links,
                    title=f'{title}: torque' if title else ''),
    ]


def plot_table_rms(rows: Sequence[Mapping[str, Any]], path: str | Path, *, title: str = '',
                   labels: Mapping[str, str] | None = None) -> Path:
    """Our RMS beside the paper's, one subplot per column and link, cells in table order.

    ``rows`` are the sweep's JSON rows (``key``, ``column``, ``variant``, ``rms_deg``,
    ``paper_rms_deg``, ``ok``); a failed cell (a trial that touched a torque limit) is a red cross.
    """
    plt = _pyplot()
    path = Path(path)
    labels = labels or {}
    main = [r for r in rows if not r.get('variant')]
    columns = list(dict.fromkeys(r['column'] for r in main))
    fig, axes = plt.subplots(len(columns), 2, figsize=(10, 1.2 + 2.4 * len(columns)), constrained_layout=True,
                             squeeze=False)
    for i, col in enumerate(columns):
        cells = sorted((r for r in main if r['column'] == col), key=lambda r: float(r['key']))
        keys = [float(r['key']) for r in cells]
        x = np.arange(len(keys))
        for link in (0, 1):
            ax = axes[i, link]
            ax.plot(x, [r['paper_rms_deg'][link] for r in cells], 'o-', color='0.35', lw=1.0, label='paper')
            ours = np.array([r['rms_deg'][link] for r in cells])
            ok = np.array([bool(r['ok']) for r in cells])
            ax.plot(x, np.where(ok, ours, np.nan), 's-', color='tab:blue', lw=1.0, label='ours')
            if not ok.all():
                ax.plot(x[~ok], ours[~ok], 'x', color='tab:red', ms=9, mew=2, label='ours: failed (torque limit)')
            ax.set_xticks(x, [f'{k:g}' for k in keys], fontsize='small')
            ax.set_title(f'{labels.get(col, col)} link {link + 1}', fontsize='medium')
            ax.set_ylabel('RMS error (deg)')
            ax.grid(True, lw=0.3)
            if int(cells[0]['table']) == 1:
                ax.set_yscale('log')
    axes[0, 0].legend(fontsize='small')
    return _save(fig, path, title)


def _save(fig: Any, path: Path, title: str | None) -> Path:
    """Title, write and close a figure; return its path."""
    if title:
        fig.suptitle(title)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    _pyplot().close(fig)
    return path
