"""Synthetic inputs for the evaluation / baseline tests (no simulator needed).

``linear_sensor`` is an idealised edge-FBG sensor whose per-grating log peak powers are an
exactly linear function of the Bishop curvature at the sensing planes (plus a per-sample
common mode), so the mode-field pipeline must recover curvature and shape from it.
"""

import json

import numpy as np

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.data.dataset.load import Dataset
from edgefbg_ros.geometry import integrate_bishop

PLANES = np.array([0.03, 0.09, 0.15, 0.21, 0.27])
LENGTH = 0.30
DS = 0.001
MARKER_EVERY = 15          # dense steps between markers: 21 markers over 300 mm
PEAK_BINS = 6 + 8 * np.arange(15)
PLANE_OF = np.arange(15) % 5   # gratings interleaved across planes in wavelength


def curvature_fields(n, rng, amplitude=12.0):
    """Smooth Bishop curvature ``[n, 300, 2]`` (quadratic in s) and its values at PLANES."""
    s = (np.arange(int(round(LENGTH / DS))) + 0.5) * DS
    coef = rng.normal(0.0, 1.0, (n, 3, 2)) * amplitude / np.array([1.0, 2.0, 3.0])[None, :, None]
    u = s / LENGTH - 0.5
    basis = np.stack([np.ones_like(u), u, u ** 2 - 1.0 / 12], axis=0)
    kappa = np.einsum('kb,nbc->nkc', basis.T, coef)
    up = PLANES / LENGTH - 0.5
    bp = np.stack([np.ones_like(up), up, up ** 2 - 1.0 / 12], axis=0)
    return kappa, np.einsum('pb,nbc->npc', bp.T, coef)


def sensitivities(gain=0.02, sensor_seed=123):
    """Per-grating sensitivity vectors ``[15, 2]`` (per 1/m): L/T/R azimuths with spread."""
    rng = np.random.default_rng(sensor_seed)
    theta = np.deg2rad(np.array([180.0, 90.0, 0.0]))
    ang = np.empty(15)
    for p in range(5):
        ang[PLANE_OF == p] = theta + rng.normal(0, np.deg2rad(8), 3)
    return gain * np.stack([np.cos(ang), np.sin(ang)], axis=1) * rng.uniform(0.8, 1.2, (15, 1))


def linear_sensor(n, seed=0, noise=0.0, gain=0.02, amplitude=12.0):
    """A Dataset of ``n`` samples from the linear sensor, and the true plane curvature.

    The sensor (grating sensitivities) is the same for every seed; ``seed`` draws the shapes,
    the common mode and the noise.
    """
    rng = np.random.default_rng(seed)
    kappa, kp = curvature_fields(n, rng, amplitude)
    dense = integrate_bishop(kappa, DS)
    points = dense[:, ::MARKER_EVERY].astype(np.float32)
    a = sensitivities(gain)
    common = rng.normal(0, 0.05, (n, 1))
    s = np.einsum('njc,jc->nj', kp[:, PLANE_OF], a) + common
    bins = np.arange(125)
    profile = np.exp(-0.5 * ((bins[None, :] - PEAK_BINS[:, None]) / 1.0) ** 2)
    amp = 3000.0 * np.exp(s)
    spec = 200.0 + amp @ profile
    spectra = np.repeat(spec[:, None, :], 3, axis=1)
    spectra = spectra + rng.normal(0, noise, spectra.shape) if noise else spectra
    ds = Dataset(spectra=spectra.astype(np.float32), wavelengths=wavelength_grid(),
                 points=points, stamp_ns=np.arange(n, dtype=np.int64) * 10_000_000,
                 session=(np.arange(n) * 4 // n).astype(np.int32), setup=np.zeros(n, np.int32),
                 meta={'source': 'test linear sensor', 'seed': seed})
    return ds, kp


def save(ds, path):
    """Write a Dataset as a docs/design.md §5 npz (through the data module's validation)."""
    from edgefbg_ros.data.dataset.load import save_dataset

    arrays = ds.arrays()
    arrays['meta'] = json.dumps(ds.meta)
    return save_dataset(path, arrays)
