"""Curvature targets from mocap markers: smooth centreline fit and Bishop curvature.

The classical baseline is calibrated against the curvature at the sensing planes (physics
notes §2), but a recording only holds marker positions. This module derives the targets from
the markers alone, as one would in the lab:

1. the markers' arc positions along the fiber are taken from the training set itself (median
   chord length between consecutive markers: the markers are glued to an inextensible fiber);
2. each shape gets a least-squares cubic B-spline ``r(s)`` through its markers
   (``scipy.interpolate.make_lsq_spline``, vectorised over all samples). Knots are sparser than
   markers, which smooths the sub-millimetre mocap noise (docs/physics.md §1f) that a second
   derivative over 15 mm marker spacing would amplify to several 1/m;
3. the curvature vector ``(r'' − (r''·T) T) / |r'|²`` is projected on a rotation-minimising
   (Bishop) frame transported from the base with the first normal along +y (frame
   ``fbg_base``, same convention as :func:`edgefbg_ros.geometry.integrate_bishop`).

The frame transport is the double-reflection method (Wang, Jüttler, Zheng, Liu, "Computation
of rotation minimizing frames", ACM TOG 27(1), 2008), written out here because neither numpy
nor scipy provides rotation-minimising frames; it is exact to fourth order in the step.
"""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_lsq_spline

from edgefbg_ros.errors import DatasetError

DENSE_STEP_M = 1e-3
"""Step of the dense grid on which the Bishop frame is transported."""


def marker_arclength(points: np.ndarray) -> np.ndarray:
    """Arc position (m) of each marker along the fiber, ``[K]``, first at 0.

    The median over samples of the chord between consecutive markers (NaN-tolerant), summed.
    """
    chords = np.linalg.norm(np.diff(np.asarray(points, dtype=np.float64), axis=-2), axis=-1)
    med = np.nanmedian(chords.reshape(-1, chords.shape[-1]), axis=0)
    if not np.isfinite(med).all() or (med <= 0).any():
        raise DatasetError('cannot infer marker spacing: some marker pair is never tracked')
    return np.concatenate([[0.0], np.cumsum(med)])


def knot_vector(s_markers: np.ndarray, knot_spacing_m: float, k: int = 3) -> np.ndarray:
    """Clamped cubic B-spline knots over ``[0, s_K]`` with interior knots ~``knot_spacing_m``."""
    length = float(s_markers[-1])
    n_int = max(int(round(length / knot_spacing_m)) - 1, 0)
    n_int = min(n_int, len(s_markers) - k - 1)
    interior = np.linspace(0.0, length, n_int + 2)[1:-1]
    return np.concatenate([[0.0] * (k + 1), interior, [length] * (k + 1)])


def fit_centerlines(points: np.ndarray, s_markers: np.ndarray, knot_spacing_m: float):
    """Least-squares cubic B-spline ``r(s)`` through the markers of every sample.

    ``points`` ``[N, K, 3]`` must be finite (drop samples with lost markers first). Returns one
    vector-valued ``BSpline`` whose values at ``s`` have shape ``[len(s), N, 3]``.
    """
    pts = np.asarray(points, dtype=np.float64)
    if not np.isfinite(pts).all():
        raise ValueError('fit_centerlines needs finite markers; drop samples with NaN first')
    t = knot_vector(s_markers, knot_spacing_m)
    y = np.moveaxis(pts, 1, 0)
    return make_lsq_spline(s_markers, y, t, k=3, axis=0)


def _normalize(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def bishop_frames(tangents: np.ndarray, positions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation-minimising normals along a sampled curve (double reflection, Wang et al. 2008).

    ``tangents`` and ``positions`` are ``[S, ..., 3]`` along the curve (axis 0). The first
    normal starts as +y made orthogonal to the first tangent. Returns ``(N1, N2)``, each
    ``[S, ..., 3]``, with ``N2 = T x N1``.
    """
    t = _normalize(tangents)
    n1 = np.empty_like(t)
    ey = np.zeros(t.shape[1:])
    ey[..., 1] = 1.0
    n1[0] = _normalize(ey - np.sum(ey * t[0], axis=-1, keepdims=True) * t[0])
    for i in range(len(t) - 1):
        v1 = positions[i + 1] - positions[i]
        c1 = np.maximum(np.sum(v1 * v1, axis=-1, keepdims=True), 1e-30)
        r_l = n1[i] - (2.0 / c1) * np.sum(v1 * n1[i], axis=-1, keepdims=True) * v1
        t_l = t[i] - (2.0 / c1) * np.sum(v1 * t[i], axis=-1, keepdims=True) * v1
        v2 = t[i + 1] - t_l
        c2 = np.maximum(np.sum(v2 * v2, axis=-1, keepdims=True), 1e-30)
        n1[i + 1] = _normalize(r_l - (2.0 / c2) * np.sum(v2 * r_l, axis=-1, keepdims=True) * v2)
    return n1, np.cross(t, n1)


def bishop_curvature(spline, s_eval: np.ndarray, step_m: float = DENSE_STEP_M) -> dict:
    """Bishop curvature components of a fitted centreline at arc positions ``s_eval``.

    Returns ``{'kappa': [N, len(s_eval), 2] (1/m), 'base_frame': [N, 3, 3]}``; the base frame's
    columns are ``(T, N1, N2)`` at ``s = 0`` (how the clamp really points, for the predictor).
    """
    s_eval = np.asarray(s_eval, dtype=np.float64)
    length = float(spline.t[-1])
    grid = np.union1d(np.arange(0.0, length, step_m), np.clip(s_eval, 0.0, length))
    grid = np.union1d(grid, [length])
    r = spline(grid)
    d1 = spline(grid, 1)
    d2 = spline(grid, 2)
    t = _normalize(d1)
    n1, n2 = bishop_frames(t, r)
    speed2 = np.sum(d1 * d1, axis=-1, keepdims=True)
    kvec = (d2 - np.sum(d2 * t, axis=-1, keepdims=True) * t) / np.maximum(speed2, 1e-12)
    idx = np.searchsorted(grid, np.clip(s_eval, 0.0, length))
    k1 = np.sum(kvec[idx] * n1[idx], axis=-1)
    k2 = np.sum(kvec[idx] * n2[idx], axis=-1)
    kappa = np.stack([k1, k2], axis=-1).swapaxes(0, 1)
    base = np.stack([t[0], n1[0], n2[0]], axis=-1)
    return {'kappa': kappa, 'base_frame': base}
