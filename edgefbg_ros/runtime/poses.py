"""Orientations along the fiber for the published poses (DESIGN §3: x axis = tangent)."""

from __future__ import annotations

import numpy as np


def tangents(points: np.ndarray) -> np.ndarray:
    """Unit tangents ``[..., K, 3]`` by central differences (one-sided at the ends).

    A zero-length difference (coincident points) gives a zero vector; NaN points give NaN.
    """
    p = np.asarray(points, dtype=np.float64)
    t = np.gradient(p, axis=-2)
    norm = np.linalg.norm(t, axis=-1, keepdims=True)
    with np.errstate(invalid='ignore', divide='ignore'):
        return np.where(norm > 0, t / norm, 0.0)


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
    zero = np.all(t == 0.0, axis=-1)
    q[zero] = (0.0, 0.0, 0.0, 1.0)
    norm = np.linalg.norm(q, axis=-1, keepdims=True)
    flipped = (norm[..., 0] < 1e-9) & ~zero
    q[flipped] = (0.0, 0.0, 1.0, 0.0)
    norm[flipped] = 1.0
    return q / norm
