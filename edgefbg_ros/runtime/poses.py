"""Orientations along the fiber for the published poses (docs/design.md §3: x axis = tangent)."""

from __future__ import annotations

import numpy as np


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents ``[..., K, 3]`` by central differences (one-sided at the ends).

    Same as ``np.gradient(points, axis=-2)`` normalised (the spacing cancels), written out
    because ``np.gradient`` costs several times more on one 21-point shape (its per-call
    overhead; benchmarks/bench_shape_msgs.py times the tangent quaternions). A zero-length
    difference (coincident points) gives a zero vector; NaN points give NaN.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.empty_like(p)
    t[..., 1:-1, :] = p[..., 2:, :] - p[..., :-2, :]
    t[..., 0, :] = p[..., 1, :] - p[..., 0, :]
    t[..., -1, :] = p[..., -1, :] - p[..., -2, :]
    norm = np.sqrt(np.einsum('...i,...i->...', t, t))[..., None]
    np.divide(t, norm, out=t, where=norm > 0)
    t[(norm == 0)[..., 0]] = 0.0
    return t


def tangent_quaternions(points: np.ndarray) -> np.ndarray:
    """Quaternions ``[..., K, 4]`` (x, y, z, w) whose x axis is the fiber tangent at each point.

    Each is the smallest rotation taking +x onto the tangent t: the half-way quaternion
    ``normalize((e_x × t, 1 + e_x·t)) = normalize((0, -t_z, t_y, 1 + t_x))``. Roll about the
    tangent is not observable from 21 points and is left at that minimal choice. A tangent
    pointing along -x gets a half turn about z; a zero tangent gets the identity.
    """
    t = tangents(points)
    q = np.empty(t.shape[:-1] + (4,), dtype=np.float64)
    q[..., 0] = 0.0
    q[..., 1] = -t[..., 2]
    q[..., 2] = t[..., 1]
    q[..., 3] = 1.0 + t[..., 0]
    zero = ~t.any(axis=-1)
    q[zero] = (0.0, 0.0, 0.0, 1.0)
    norm = np.sqrt(np.einsum('...i,...i->...', q, q))
    flipped = norm < 1e-9
    if flipped.any():
        q[flipped] = (0.0, 0.0, 1.0, 0.0)
        norm[flipped] = 1.0
    q /= norm[..., None]
    return q
