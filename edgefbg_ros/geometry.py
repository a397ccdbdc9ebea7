"""Fiber centreline geometry shared by the simulator and the baselines (docs/physics.md §1g).

Conventions (frame ``fbg_base``, docs/design.md §2): the fiber starts at the origin with its
tangent along +x; the rotation-minimising (Bishop) frame starts with its first normal along +y
and its second normal along +z. Curvature components ``(k1, k2)`` (1/m) are the projections of the
curvature vector on those two normals, so ``T' = k1 N1 + k2 N2``, ``N1' = -k1 T``,
``N2' = -k2 T`` (docs/physics.md §1g). Every function works on arbitrary leading batch
dimensions and loops in Python at most over the segments of one fiber, never over samples.
"""

from __future__ import annotations

import numpy as np

_EPS = 1e-12


def _segment_transforms(kappa: np.ndarray, ds: float) -> tuple[np.ndarray, np.ndarray]:
    """Rotation and body-frame chord of each constant-curvature segment (exact arcs).

    The body-frame angular velocity of the Bishop frame is ``w = (0, -k2, k1)``; a segment of
    length ``ds`` is an exact circular arc, rotating by ``exp([w]x ds)`` (Rodrigues) with chord
    ``V e1 ds`` where ``V`` is the SO(3) left Jacobian. Arc length is therefore preserved
    exactly, whatever the curvature. With ``w1 = 0`` both have closed forms, written out
    entry by entry to avoid building and multiplying 3x3 matrices.
    """
    w2 = -kappa[..., 1] * ds
    w3 = kappa[..., 0] * ds
    t2 = w2 * w2 + w3 * w3
    theta = np.sqrt(t2)
    small = theta < 1e-4
    th = np.where(small, 1.0, theta)
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(th) / th)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(th)) / th**2)
    c = np.where(small, 1.0 / 6.0 - t2 / 120.0, (th - np.sin(th)) / th**3)
    rot = np.empty(kappa.shape[:-1] + (3, 3))
    rot[..., 0, 0] = 1.0 - b * t2
    rot[..., 0, 1] = -a * w3
    rot[..., 0, 2] = a * w2
    rot[..., 1, 0] = a * w3
    rot[..., 1, 1] = 1.0 - b * w3 * w3
    rot[..., 1, 2] = b * w2 * w3
    rot[..., 2, 0] = -a * w2
    rot[..., 2, 1] = b * w2 * w3
    rot[..., 2, 2] = 1.0 - b * w2 * w2
    chord = np.stack([1.0 - c * t2, b * w3, -b * w2], axis=-1) * ds
    return rot, chord


def integrate_bishop_frames(kappa, ds: float, keep=None) -> tuple[np.ndarray, np.ndarray]:
    """Integrate Bishop-frame curvature into positions and frames.

    Parameters
    ----------
    kappa : array ``[..., M, 2]``
        Curvature components (1/m) of M constant-curvature segments along N1 and N2.
    ds : float
        Segment length (m).
    keep : sequence of int, optional
        Point indices in ``0..M`` to return (default: all M+1).

    Returns
    -------
    points : ``[..., K, 3]`` positions (m), point 0 at the origin.
    frames : ``[..., K, 3, 3]`` rotation matrices whose columns are ``(T, N1, N2)``.
    """
    kappa = np.asarray(kappa, dtype=float)
    if kappa.ndim < 2 or kappa.shape[-1] != 2:
        raise ValueError(f'kappa must have shape [..., M, 2], got {kappa.shape}')
    if not ds > 0:
        raise ValueError(f'ds must be positive, got {ds}')
    m = kappa.shape[-2]
    keep = np.arange(m + 1) if keep is None else np.asarray(keep, dtype=int)
    if keep.ndim != 1 or (len(keep) and (keep.min() < 0 or keep.max() > m)):
        raise ValueError(f'keep must be indices in 0..{m}')
    rot, chord = _segment_transforms(kappa, float(ds))
    rot = np.ascontiguousarray(np.moveaxis(rot, -3, 0))
    chord = np.ascontiguousarray(np.moveaxis(chord, -2, 0))
    batch = kappa.shape[:-2]
    slot = {int(k): j for j, k in enumerate(keep)}
    frames = np.empty(batch + (len(keep), 3, 3))
    points = np.empty(batch + (len(keep), 3))
    r = np.broadcast_to(np.eye(3), batch + (3, 3)).copy()
    p = np.zeros(batch + (3,))
    for i in range(m + 1):
        j = slot.get(i)
        if j is not None:
            frames[..., j, :, :] = r
            points[..., j, :] = p
        if i == m:
            break
        p = p + np.einsum('...ij,...j->...i', r, chord[i])
        r = r @ rot[i]
    return points, frames


def integrate_bishop(kappa, ds: float) -> np.ndarray:
    """Positions ``[..., M+1, 3]`` (m) of a fiber with Bishop curvature ``kappa [..., M, 2]``."""
    return integrate_bishop_frames(kappa, ds)[0]


def arclength(points) -> np.ndarray:
    """Cumulative polyline arc length ``[..., K]`` (m), starting at 0."""
    points = np.asarray(points, dtype=float)
    seg = np.linalg.norm(np.diff(points, axis=-2), axis=-1)
    return np.concatenate([np.zeros(seg.shape[:-1] + (1,)), np.cumsum(seg, axis=-1)], axis=-1)


def resample_arclength(points, n: int) -> np.ndarray:
    """``n`` points equally spaced in arc length along the polyline ``points [..., K, 3]``.

    The first and last points are kept; intermediate ones are linearly interpolated on the
    polyline, so the resampled chord lengths are all equal to within the polyline's kinks.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim < 2 or points.shape[-1] != 3 or points.shape[-2] < 2:
        raise ValueError(f'points must have shape [..., K>=2, 3], got {points.shape}')
    if n < 2:
        raise ValueError(f'n must be at least 2, got {n}')
    s = arclength(points)
    total = s[..., -1:]
    t = np.linspace(0.0, 1.0, n) * total
    k = points.shape[-2]
    idx = (s[..., None, :] <= t[..., :, None]).sum(axis=-1) - 1
    idx = np.clip(idx, 0, k - 2)
    s0 = np.take_along_axis(s, idx, axis=-1)
    s1 = np.take_along_axis(s, idx + 1, axis=-1)
    frac = np.clip((t - s0) / np.maximum(s1 - s0, _EPS), 0.0, 1.0)
    p0 = np.take_along_axis(points, idx[..., None], axis=-2)
    p1 = np.take_along_axis(points, idx[..., None] + 1, axis=-2)
    return p0 + frac[..., None] * (p1 - p0)


def discrete_curvature(points) -> np.ndarray:
    """Curvature ``[..., K-2]`` (1/m) of the circle through each consecutive point triple.

    ``k = 2 |ab x bc| / (|ab| |bc| |ac|)`` (circumscribed circle); NaN propagates from
    missing markers.
    """
    points = np.asarray(points, dtype=float)
    a, b, c = points[..., :-2, :], points[..., 1:-1, :], points[..., 2:, :]
    ab, bc, ac = b - a, c - b, c - a
    cross = np.linalg.norm(np.cross(ab, bc), axis=-1)
    denom = np.linalg.norm(ab, axis=-1) * np.linalg.norm(bc, axis=-1) * np.linalg.norm(ac, axis=-1)
    return 2.0 * cross / np.maximum(denom, _EPS)


def tip_motion(points_seq) -> np.ndarray:
    """Displacement (m) of the last point between consecutive frames of ``[..., T, K, 3]``."""
    points_seq = np.asarray(points_seq, dtype=float)
    if points_seq.ndim < 3:
        raise ValueError(f'points_seq must have shape [..., T, K, 3], got {points_seq.shape}')
    tip = points_seq[..., -1, :]
    return np.linalg.norm(np.diff(tip, axis=-2), axis=-1)
