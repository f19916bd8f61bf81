"""A study's figures: heat maps of RMS error for 2-D grids, histograms and empirical CDFs for Monte Carlo.

Heat maps: one panel per link and controller, failed cells crossed out, and the paper's Table 2 or 3
drawn as the slice of the grid it is (the row at 100 ms), where the grid has the axes to show it.
A 1-D grid gets the RMS along its axis (median and 5-95 % over any draws).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from delay_control.figures import _pyplot
from delay_control.study import results
from delay_control.study.spec import DELAY_ERROR

#: The paper's one-dimensional tables as slices of a 2-D grid: (the axis it varies, its fixed delay, label).
PAPER_SLICES = {
    'predictor_controller.b_scale_percent': 'Table 2 (100 ms, B changed)',
    DELAY_ERROR: 'Table 3 (100 ms, assumed delay off)',
    'predictor_controller.assumed_delay': 'Table 3 (100 ms, assumed delay off)',
}
PAPER_DELAY = 0.1


def _centres_to_edges(v: np.ndarray) -> np.ndarray:
    if len(v) == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = (v[1:] + v[:-1]) / 2
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def heatmaps(out: Path, fig_dir: Path) -> list[Path]:
    """For a 2-D grid: RMS per link and controller over the two axes; failed cells crossed."""
    plt = _pyplot()
    man = results.read_manifest(out)
    ya, xa = man['grid']
    cols = results.read(out)
    kinds = list(dict.fromkeys(cols['controller'].tolist()))
    xs, ys = np.unique(cols[xa]), np.unique(cols[ya])
    fig, axes = plt.subplots(len(kinds), 2, figsize=(11, 4.2 * len(kinds)), squeeze=False)
    for row, kind in enumerate(kinds):
        sel = cols['controller'] == kind
        ix = np.searchsorted(xs, cols[xa][sel])
        iy = np.searchsorted(ys, cols[ya][sel])
        failed = np.zeros((len(ys), len(xs)), bool)
        np.logical_or.at(failed, (iy, ix), cols['failed'][sel])
        for link in (0, 1):
            grid = np.full((len(ys), len(xs)), np.nan)
            vals = cols[f'rms_deg_{link + 1}'][sel]
            np.fmax.at(grid, (iy, ix), vals)  # the worst over any repeats of a cell
            grid[failed] = np.nan
            ax = axes[row][link]
            mesh = ax.pcolormesh(_centres_to_edges(xs), _centres_to_edges(ys), grid, shading='flat', cmap='viridis',
                                 norm=_lognorm(grid))
            fig.colorbar(mesh, ax=ax, label=f'RMS error link {link + 1}, deg')
            fy, fx = np.nonzero(failed)
            if fy.size:
                ax.scatter(xs[fx], ys[fy], marker='x', color='red', s=25, label='failed (torque limit)')
            label = PAPER_SLICES.get(xa) if ya == 'delay_relay.delay' else None
            if label and ys.min() <= PAPER_DELAY <= ys.max():
                ax.axhline(PAPER_DELAY, color='white', ls='--', lw=1.2, label=f'paper {label}')
            if fy.size or label:
                ax.legend(loc='lower right', fontsize=7, framealpha=0.8)
            ax.set_xlabel(xa)
            ax.set_ylabel(ya)
            ax.set_title(f'{kind}, link {link + 1}')
    fig.suptitle(f'{man.get("name") or out.name}: RMS tracking error over the grid')
    return [_save(plt, fig, Path(fig_dir) / 'study_heatmap.png')]


def _lognorm(grid: np.ndarray) -> Any:
    from matplotlib.colors import LogNorm  # noqa: PLC0415 -- matplotlib is loaded by _pyplot

    finite = grid[np.isfinite(grid) & (grid > 0)]
    if finite.size < 2 or finite.max() / finite.min() < 10:
        return None
    return LogNorm(vmin=finite.min(), vmax=finite.max())


def distributions(out: Path, fig_dir: Path) -> list[Path]:
    """For Monte Carlo: histogram and empirical CDF of RMS per link, one colour per controller."""
    plt = _pyplot()
    man = results.read_manifest(out)
    cols = results.read(out)
    kinds = list(dict.fromkeys(cols['controller'].tolist()))
    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5))
    for kind in kinds:
        sel = (cols['controller'] == kind) & ~cols['failed']
        n_fail = int(((cols['controller'] == kind) & cols['failed']).sum())
        for link in (0, 1):
            v = np.sort(cols[f'rms_deg_{link + 1}'][sel])
            if not v.size:
                continue
            lab = f'{kind} ({n_fail} of {n_fail + v.size} failed)'
            axes[0][link].hist(v, bins=min(60, max(10, v.size // 20)), alpha=0.55, label=lab)
            axes[1][link].step(v, np.arange(1, v.size + 1) / (v.size + n_fail), where='post', label=lab)
    for link in (0, 1):
        axes[0][link].set_title(f'link {link + 1}: RMS error, runs that did not fail')
        axes[0][link].set_xlabel('RMS error, deg')
        axes[0][link].set_ylabel('runs')
        axes[1][link].set_title(f'link {link + 1}: empirical CDF (failed runs count as beyond)')
        axes[1][link].set_xlabel('RMS error, deg')
        axes[1][link].set_ylabel('fraction of runs')
        for ax in axes[:, link]:
            ax.legend(fontsize=7)
    fig.suptitle(f'{man.get("name") or out.name}: {len(cols["run"])} runs')
    return [_save(plt, fig, Path(fig_dir) / 'study_distribution.png')]


def _save(plt: Any, fig: Any, path: Path) -> Path:
    """Lay out, write and close ``fig``; its path."""
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def along(out: Path, fig_dir: Path) -> list[Path]:
    """For a 1-D grid: median RMS (and 5-95 %) along the axis per controller and link; failures marked."""
    plt = _pyplot()
    man = results.read_manifest(out)
    (xa,) = man['grid']
    cols = results.read(out)
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for kind in dict.fromkeys(cols['controller'].tolist()):
        sel = cols['controller'] == kind
        xs = np.unique(cols[xa][sel])
        for link in (0, 1):
            v = cols[f'rms_deg_{link + 1}']
            q = np.array([np.quantile(v[sel & (cols[xa] == x) & ~cols['failed']], (0.05, 0.5, 0.95))
                          if (sel & (cols[xa] == x) & ~cols['failed']).any() else [np.nan] * 3 for x in xs])
            line, = axes[link].plot(xs, q[:, 1], marker='o', label=kind)
            axes[link].fill_between(xs, q[:, 0], q[:, 2], color=line.get_color(), alpha=0.2)
            bad = [x for x in xs if (sel & (cols[xa] == x) & cols['failed']).any()]
            if bad:
                axes[link].scatter(bad, [np.nanmax(q[:, 1])] * len(bad), marker='x', color='red')
    for link in (0, 1):
        axes[link].set_xlabel(xa)
        axes[link].set_ylabel(f'RMS error link {link + 1}, deg')
        axes[link].legend(fontsize=7)
    return [_save(plt, fig, Path(fig_dir) / 'study_along.png')]


def draw(out: Path, fig_dir: Path) -> list[Path]:
    """The figures that fit the study: heat maps (2-D grid), distributions (Monte Carlo), a line (1-D grid)."""
    fig_dir = Path(fig_dir)
    fig_dir.mkdir(parents=True, exist_ok=True)
    man = results.read_manifest(Path(out))
    paths = []
    if len(man['grid']) == 2:
        paths += heatmaps(Path(out), fig_dir)
    elif len(man['grid']) == 1:
        paths += along(Path(out), fig_dir)
    if man['shape'][-1] > 1:
        paths += distributions(Path(out), fig_dir)
    return paths
