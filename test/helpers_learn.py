"""Tiny synthetic data sets for the learning tests (docs/design.md §5 layout, no simulator needed).

Each sample is a constant-curvature arc (curvature κ, bending plane φ drifting smoothly in
time) sampled at 21 markers over 0.3 m; its spectra are 15 Gaussian peaks whose amplitudes
vary with the curvature projected on each grating's azimuth (edge-FBG-like), plus noise.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.contract import POINTS, wavelength_grid
from edgefbg_ros.data.dataset.load import Dataset


def arc_points(kappa: np.ndarray, phi: np.ndarray, length: float = 0.3) -> np.ndarray:
    """[N, 21, 3] m: arcs from the origin along +x, bending towards (cos φ, sin φ) in y-z."""
    s = np.linspace(0.0, length, POINTS)[None, :]
    k = np.maximum(kappa[:, None], 1e-6)
    x = np.sin(k * s) / k
    r = (1.0 - np.cos(k * s)) / k
    pts = np.stack([x, r * np.cos(phi)[:, None], r * np.sin(phi)[:, None]], axis=-1)
    return pts.astype(np.float32)


def synthetic_dataset(n: int = 300, sessions: int = 3, seed: int = 0, nan_rate: float = 0.0,
                      setups: int = 1) -> Dataset:
    """A learnable toy data set of ``n`` samples in ``sessions`` sessions."""
    rng = np.random.default_rng(seed)
    session = (np.arange(n) * sessions // n).astype(np.int32)
    t = np.arange(n) / 100.0
    offs = rng.uniform(0, 2 * np.pi, sessions)[session]
    kappa = 3.0 + 2.5 * np.sin(2 * np.pi * 0.3 * t + offs) + rng.normal(0, 0.05, n)
    phi = 1.2 * np.sin(2 * np.pi * 0.17 * t + 2 * offs)
    points = arc_points(kappa, phi)
    if nan_rate:
        lost = rng.random((n, POINTS)) < nan_rate
        lost[:, 0] = False
        points[lost] = np.nan
    wl = wavelength_grid()
    centers = np.linspace(818.0, 866.0, 15)
    theta = np.tile(np.array([np.pi, np.pi / 2, 0.0]), 5)
    amp = 3000.0 * (1.0 + 0.06 * kappa[:, None] * np.cos(phi[:, None] - theta[None, :]))
    peaks = np.exp(-0.5 * ((wl[None, :] - centers[:, None]) / 0.8) ** 2)
    base = amp @ peaks + 200.0
    spectra = np.repeat(base[:, None, :], 3, axis=1)
    spectra = spectra + rng.normal(0, 15.0, spectra.shape)
    setup = (session * setups // max(sessions, 1)).astype(np.int32)
    return Dataset(spectra=spectra.astype(np.float32), wavelengths=wl, points=points,
                   stamp_ns=(np.arange(n, dtype=np.int64) * 10_000_000),
                   session=session, setup=setup, meta={'source': 'helpers_learn', 'seed': seed})




TWIST_RAD = (0.2, -0.15)
"""The day's twist of the fiber in its tube that the frame tests plant: 11.5° at the base,
2.9° at the tip (a frame correction's two angles)."""


def twisted(base_path, out_path):
    """A copy of the curvature model at ``base_path`` whose station curvature is turned by
    :data:`TWIST_RAD`, written to ``out_path``: its output is the markers of a twisted day."""
    import onnx
    import torch

    from edgefbg_ros.learn.calibrate.corrections import FrameCorrection, curvature_tensor, splice
    base = onnx.load(str(base_path))
    found = curvature_tensor(base)
    assert found is not None and found[1] >= 5
    truth = FrameCorrection(found[1])
    with torch.no_grad():
        truth.angle.copy_(torch.tensor(TWIST_RAD))
        rot = truth.rotations().numpy()
    onnx.save(splice(base, rotations=rot, curvature=found[0]), str(out_path))
    return out_path
