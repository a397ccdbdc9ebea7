"""Tiny synthetic data sets for the data/bag tests (no simulator needed)."""

import json

import numpy as np

from edgefbg_ros.contract import BINS, POINTS, wavelength_grid


def fake_arrays(n=12, sessions=(0,), setups=None, seed=0, t0_ns=1_700_000_000_000_000_000,
                rate_hz=100.0, nan_frac=0.02, truth=False):
    """A data set dict per docs/design.md §5: smooth-ish random spectra, a bent 30 cm fiber."""
    rng = np.random.default_rng(seed)
    sessions = np.asarray(sessions)
    session = np.repeat(sessions, -(-n // len(sessions)))[:n].astype(np.int32)
    setup = (np.zeros(n, np.int32) if setups is None
             else np.repeat(np.asarray(setups), -(-n // len(setups)))[:n].astype(np.int32))
    spectra = rng.uniform(100, 60000, (n, 3, BINS)).astype(np.float32)
    s = np.linspace(0, 0.3, POINTS)
    bend = rng.uniform(-2, 2, (n, 1))
    points = np.zeros((n, POINTS, 3), np.float32)
    points[..., 0] = s
    points[..., 1] = 0.5 * bend * s**2
    points[..., 2] = rng.normal(0, 1e-3, (n, POINTS)) * (s > 0)
    lost = rng.random((n, POINTS)) < nan_frac
    lost[:, 0] = False
    points[lost] = np.nan
    stamp = (t0_ns + np.arange(n) * int(1e9 / rate_hz)).astype(np.int64)
    out = {'spectra': spectra, 'wavelengths': wavelength_grid(), 'points': points,
           'stamp_ns': stamp, 'session': session, 'setup': setup,
           'meta': json.dumps({'source': 'helpers_data.fake_arrays', 'seed': seed})}
    if truth:
        out['truth_curvature'] = rng.normal(size=(n, 5, 2)).astype(np.float32)
    return out
