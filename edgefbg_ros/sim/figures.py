"""Figures of the twin: spectra of a straight vs bent fiber, and 3-D shapes with projections.

Matplotlib with the Agg backend (files only). Millimetres in plots (brief: units).
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .presets import get_preset  # noqa: E402
from .shapes import ShapeGenerator, markers_from_kappa  # noqa: E402
from .twin import Twin  # noqa: E402

_DIRECTIONS = {'outer side right (0 deg)': (-1.0, 0.0), 'outer side top (90 deg)': (0.0, -1.0),
               'outer side left (180 deg)': (1.0, 0.0)}


def bend_spectra(twin: Twin, curvature: float = 20.0) -> dict[str, np.ndarray]:
    """Noise-free spectra of a straight fiber and of uniform bends in three directions.

    A Bishop curvature vector points to the centre of curvature; the mode, and the grating
    that gains, lie on the opposite (outer) side (physics §1a–b).
    """
    m = twin.cfg.fiber.n_segments
    shapes = {'straight': np.zeros((m, 2))}
    for name, (k1, k2) in _DIRECTIONS.items():
        shapes[name] = np.tile([k1 * curvature, k2 * curvature], (m, 1))
    spectra = twin.static_spectrum(np.stack(list(shapes.values())))
    return dict(zip(shapes, spectra))


def plot_spectra(out: Path, preset: str = 'paper', curvature: float = 20.0) -> Path:
    """PNG: spectra straight vs bent, and each grating's change in line power."""
    twin = Twin(get_preset(preset))
    spectra = bend_spectra(twin, curvature)
    wl = twin.spectrometer.wl
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(11, 7.5), sharex=True,
                                 gridspec_kw={'height_ratios': [3, 2]})
    for name, s in spectra.items():
        ax.plot(wl, s, lw=1.6 if name == 'straight' else 1.0, label=name,
                color='k' if name == 'straight' else None)
    ax.set_ylabel('counts (dark-subtracted)')
    ax.set_title(f'{preset} preset: straight vs uniform bend, kappa = {curvature:g} 1/m '
                 f'(R = {1000 / curvature:.0f} mm)')
    ax.legend(fontsize=8)
    base = twin.line_areas(spectra['straight'])
    lam = twin.gratings.bragg_nm
    marks = np.array(['L', 'T', 'R'])[np.arange(len(lam)) % 3]
    width = 0.8
    for i, name in enumerate(list(spectra)[1:]):
        rel = 100 * (twin.line_areas(spectra[name]) / base - 1)
        bx.bar(lam + (i - 1) * width, rel, width=width, label=name)
    for x, mark in zip(lam, marks):
        bx.text(x, bx.get_ylim()[1] * 0.9, mark, ha='center', fontsize=8)
    bx.axhline(0, color='k', lw=0.6)
    bx.set_ylabel('line power change (%)')
    bx.set_xlabel('wavelength (nm)')
    bx.legend(fontsize=8)
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def plot_shapes(out: Path, preset: str = 'paper', n: int = 6, seed: int = 0) -> Path:
    """PNG: a few shapes of one simulated session in 3-D and their XY/XZ/YZ projections."""
    cfg = get_preset(preset)
    gen = ShapeGenerator(cfg.shape, cfg.fiber, 100.0, np.random.default_rng(seed))
    kappa = gen.next(100 * 4 * n)[::400]
    markers, _ = markers_from_kappa(kappa, cfg.fiber, cfg.mocap)
    mm = markers * 1000
    fig = plt.figure(figsize=(13, 4))
    ax3 = fig.add_subplot(1, 4, 1, projection='3d')
    views = [(0, 1, 'XY'), (0, 2, 'XZ'), (1, 2, 'YZ')]
    axes = [fig.add_subplot(1, 4, 2 + i) for i in range(3)]
    for i, p in enumerate(mm):
        c = plt.cm.viridis(i / max(len(mm) - 1, 1))
        ax3.plot(p[:, 0], p[:, 1], p[:, 2], '-o', ms=2, color=c)
        for ax, (a, b, _) in zip(axes, views):
            ax.plot(p[:, a], p[:, b], '-o', ms=2, color=c)
    ax3.set_xlabel('x (mm)')
    ax3.set_ylabel('y (mm)')
    ax3.set_zlabel('z (mm)')
    for ax, (a, b, name) in zip(axes, views):
        ax.set_title(name)
        ax.set_xlabel('xyz'[a] + ' (mm)')
        ax.set_ylabel('xyz'[b] + ' (mm)')
        ax.set_aspect('equal', adjustable='datalim')
        ax.grid(alpha=0.3)
    fig.suptitle(f'{preset} preset: shapes 4 s apart (fbg_base frame, markers)')
    fig.tight_layout()
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out


def render_all(out_dir, preset: str = 'paper') -> list[Path]:
    """Write every figure of the twin into ``out_dir``."""
    out_dir = Path(out_dir)
    return [plot_spectra(out_dir / f'spectra_{preset}.png', preset),
            plot_spectra(out_dir / 'spectra_ideal.png', 'ideal'),
            plot_shapes(out_dir / f'shapes_{preset}.png', preset)]
