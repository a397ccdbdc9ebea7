"""Figures of the evaluation reports, in the style of the paper's Figs. 7, 8 and A3.

Matplotlib's object API (``matplotlib.figure.Figure``) is used instead of pyplot, so no GUI
backend is needed and figures never leak between calls.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.figure import Figure

MM_PER_M = 1000.0
FLIER = {'marker': 'd', 'markersize': 3, 'markerfacecolor': 'none', 'alpha': 0.5}
"""Outliers as diamonds, like the paper's box plots (Figs. 8 and A3)."""


def boxplot(path: Path, groups: Sequence[np.ndarray], labels: Sequence[str], *, xlabel: str,
            ylabel: str, title: str, clip_pct: float = 99.0) -> Path:
    """Write a box plot: median line, p25–p75 box, 1.5·IQR whiskers, diamond outliers.

    Like the paper ("some outliers were excluded for better visualization"), the y axis stops
    at the ``clip_pct`` percentile of all values; the statistics use every value.
    """
    data = [np.asarray(g, dtype=np.float64) for g in groups]
    data = [g[np.isfinite(g)] for g in data]
    fig = Figure(figsize=(max(5.0, 0.45 * len(data) + 2.0), 4.0), layout='constrained')
    ax = fig.add_subplot()
    ax.boxplot([g if g.size else [np.nan] for g in data], tick_labels=list(labels),
               flierprops=FLIER, medianprops={'color': 'tab:red'})
    finite = np.concatenate([g for g in data if g.size] or [np.zeros(1)])
    top = float(np.percentile(finite, clip_pct)) if finite.size else 1.0
    ax.set_ylim(0.0, max(top, 1e-3) * 1.05)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(axis='y', alpha=0.3)
    if len(labels) > 8:
        ax.tick_params(axis='x', labelrotation=45 if max(map(len, labels)) > 3 else 0)
    fig.savefig(path, dpi=120)
    return path


def shape_figure(path: Path, pred: np.ndarray, truth: np.ndarray, title: str) -> Path:
    """Predicted vs true shape in 3-D with XY/XZ/YZ projections (the paper's Fig. 7).

    The 3-D panel draws the projections as transparent lines on the box walls, as in the paper;
    three 2-D panels repeat them at full scale. ``pred`` and ``truth`` are ``[21, 3]`` in m;
    lost truth markers (NaN) are simply not drawn.
    """
    p = np.asarray(pred, dtype=np.float64) * MM_PER_M
    t = np.asarray(truth, dtype=np.float64) * MM_PER_M
    both = np.concatenate([p, t[np.isfinite(t).all(axis=1)]])
    lo, hi = both.min(axis=0), both.max(axis=0)
    pad = 0.05 * max(float((hi - lo).max()), 1.0)
    lo, hi = lo - pad, hi + pad
    fig = Figure(figsize=(13.0, 4.2), layout='constrained')
    grid = fig.add_gridspec(1, 4, width_ratios=(1.6, 1.0, 1.0, 1.0))
    ax = fig.add_subplot(grid[0, 0], projection='3d')
    styles = (('true', t, 'tab:blue', 'o'), ('predicted', p, 'tab:orange', '^'))
    for label, xyz, color, mk in styles:
        ax.plot(*xyz.T, color=color, marker=mk, markersize=3, label=label)
        for fixed, axis in ((lo[2], 2), (hi[1], 1), (lo[0], 0)):
            shadow = xyz.copy()
            shadow[:, axis] = fixed
            ax.plot(*shadow.T, color=color, alpha=0.25, marker=mk, markersize=2,
                    markerfacecolor='none')
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(lo[2], hi[2]),
           xlabel='x [mm]', ylabel='y [mm]', zlabel='z [mm]')
    ax.set_box_aspect(None, zoom=0.85)
    ax.legend(loc='upper left', fontsize=7)
    for k, (i, j, name) in enumerate(((0, 1, 'XY'), (0, 2, 'XZ'), (1, 2, 'YZ'))):
        a2 = fig.add_subplot(grid[0, k + 1])
        for label, xyz, color, mk in styles:
            a2.plot(xyz[:, i], xyz[:, j], color=color, marker=mk, markersize=3, label=label)
        a2.set_xlabel(f'{"xyz"[i]} [mm]')
        a2.set_ylabel(f'{"xyz"[j]} [mm]')
        a2.set_title(name)
        a2.set_aspect('equal', adjustable='datalim')
        a2.grid(alpha=0.3)
    fig.suptitle(title)
    fig.savefig(path, dpi=120)
    return path
