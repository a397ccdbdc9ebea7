"""Pair labelling for Siamese training (§2.4): genuine and imposter pairs by shape RMSE.

The shape RMSE between samples i and j is the root-mean-square over markers 1..20 of the
Euclidean distance between their markers (the base marker is fixed and left out, as in the
evaluation metric, docs/design.md §8). It is a scaled Euclidean distance in the 60-d space of the
flattened markers, ``||v_i - v_j|| / sqrt(20)``, so a KD-tree (``scipy.spatial.cKDTree``)
finds genuine pairs without the N² matrix.

- Thresholds: the ``low_pct`` (1st) and ``high_pct`` (25th) percentiles of the pairwise RMSE
  distribution, estimated from a large random sample of distinct pairs of the training set
  (all N² pairs of ~40k samples would be ~10^9).
- Genuine (label 0): RMSE below the lower threshold; up to ``genuine_k`` nearest neighbours per
  sample; with ``genuine_from='other_sessions'`` only neighbours from other recordings, with
  ``'other_setups'`` only from other setups (one KD-tree per group over the rest of the set).
- Imposter (label 1): RMSE within ±``band`` (relative, i.e. ±1 %) of the upper threshold,
  found by drawing ``imposter_tries`` random partners per sample.

Markers lost by the mocap (NaN) are filled by linear interpolation along the fiber for the
distance only. ``PairPool.sample`` draws one partner per anchor, genuine or imposter with equal
probability (falling back to the other kind, and to the sample itself as a genuine partner of
RMSE 0, when a sample has none).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .train_config import SiameseConfig


def shape_vectors(points: np.ndarray) -> np.ndarray:
    """``[N, 21, 3]`` m -> ``[N, 60]`` float64 whose Euclidean distances are shape RMSEs (m).

    NaN markers are interpolated along the fiber.
    """
    p = np.array(points[:, 1:], np.float64)
    bad = ~np.isfinite(p).all(axis=2)
    idx = np.arange(p.shape[1])
    for n in np.flatnonzero(bad.any(axis=1)):
        good = ~bad[n]
        if not good.any():
            p[n] = 0.0
            continue
        for c in range(3):
            p[n, :, c] = np.interp(idx, idx[good], p[n, good, c])
    return p.reshape(len(p), -1) / np.sqrt(p.shape[1])


def estimate_thresholds(vectors: np.ndarray, cfg: SiameseConfig,
                        rng: np.random.Generator) -> tuple[float, float]:
    """(low, high) RMSE percentiles (m) from ``cfg.percentile_pairs`` random distinct pairs."""
    n = len(vectors)
    if n < 2:
        raise ValueError('pair labelling needs at least two samples')
    i = rng.integers(0, n, cfg.percentile_pairs)
    j = (i + rng.integers(1, n, cfg.percentile_pairs)) % n
    d = np.linalg.norm(vectors[i] - vectors[j], axis=1)
    low, high = np.percentile(d, [cfg.low_pct, cfg.high_pct])
    return float(low), float(high)


GROUP_KEY = {'other_sessions': 'session', 'other_setups': 'setup'}
"""The data-set column (docs/design.md §5) a genuine partner must differ in."""


def pair_groups(cfg: SiameseConfig, data) -> np.ndarray | None:
    """The ``groups`` argument of :func:`build_pairs` for a data set (None for ``any``)."""
    key = GROUP_KEY.get(cfg.genuine_from)
    return None if key is None else np.asarray(getattr(data, key))


@dataclass
class PairPool:
    """Candidate partners per sample: ``genuine[n, :genuine_count[n]]`` etc."""

    genuine: np.ndarray
    genuine_count: np.ndarray
    imposter: np.ndarray
    imposter_count: np.ndarray
    low: float
    high: float

    def sample(self, anchors: np.ndarray, rng: np.random.Generator
               ) -> tuple[np.ndarray, np.ndarray]:
        """One partner per anchor -> (partners, labels float32, 0 genuine / 1 imposter)."""
        gc, ic = self.genuine_count[anchors], self.imposter_count[anchors]
        want_imp = rng.random(len(anchors)) < 0.5
        label = np.where(ic == 0, False, np.where(gc == 0, True, want_imp))
        u = rng.random(len(anchors))
        g_pick = self.genuine[anchors, np.minimum((u * gc).astype(int),
                                                  np.maximum(gc - 1, 0))]
        i_pick = self.imposter[anchors, np.minimum((u * ic).astype(int),
                                                   np.maximum(ic - 1, 0))]
        partner = np.where(label, i_pick, np.where(gc > 0, g_pick, anchors))
        return partner.astype(np.int64), label.astype(np.float32)

    def stats(self) -> dict[str, float]:
        """Counts for logs and the model card."""
        return {'low_mm': 1e3 * self.low, 'high_mm': 1e3 * self.high,
                'genuine_per_sample': float(self.genuine_count.mean()),
                'imposter_per_sample': float(self.imposter_count.mean()),
                'without_genuine': float((self.genuine_count == 0).mean())}


def build_pairs(points: np.ndarray, cfg: SiameseConfig, rng: np.random.Generator,
                thresholds: tuple[float, float] | None = None,
                groups: np.ndarray | None = None) -> PairPool:
    """Label pairs within ``points``.

    The thresholds are estimated here unless given (e.g. the training set's, when labelling
    the validation set). ``groups`` (per sample: the recording id for
    ``genuine_from='other_sessions'``, the setup id for ``'other_setups'``; see
    :func:`pair_groups`) is needed unless ``cfg.genuine_from`` is ``any``: a genuine partner
    then comes from another group.
    """
    v = shape_vectors(points)
    n = len(v)
    low, high = thresholds if thresholds is not None else estimate_thresholds(v, cfg, rng)
    if cfg.genuine_from != 'any':
        if groups is None or len(groups) != n:
            raise ValueError(f'genuine_from={cfg.genuine_from} needs a '
                             f'{GROUP_KEY[cfg.genuine_from]} id per sample')
        genuine, genuine_count = _genuine_across(v, np.asarray(groups), cfg.genuine_k, low)
    else:
        genuine, genuine_count = _genuine(v, np.arange(n), v, cfg.genuine_k + 1, low,
                                          np.arange(n))
    tries = max(1, cfg.imposter_tries)
    chunk = max(1, 200_000 // tries)
    parts = []
    for start in range(0, n, chunk):
        a = np.arange(start, min(n, start + chunk))
        b = (a[:, None] + rng.integers(1, max(n, 2), (len(a), tries))) % n
        d = np.linalg.norm(v[a, None, :] - v[b], axis=2)
        in_band = np.abs(d - high) <= cfg.band * high
        parts.append(np.where(in_band, b, -1))
    candidates = np.concatenate(parts)
    imposter, imposter_count = _pack(candidates, candidates >= 0)
    return PairPool(genuine, genuine_count, imposter, imposter_count, low, high)


def _genuine(v: np.ndarray, candidates: np.ndarray, queries: np.ndarray, k: int,
             low: float, query_ids: np.ndarray | None = None):
    """Up to ``k`` neighbours of ``queries`` among ``v[candidates]`` closer than ``low``.

    Indices into the full set, ``query_ids`` (the queries' own indices) excluded, packed as
    in :class:`PairPool`.
    """
    n = len(queries)
    k = min(k, len(candidates))
    if k == 0:
        return np.full((n, 1), -1, np.int64), np.zeros(n, np.int64)
    dist, idx = cKDTree(v[candidates]).query(queries, k=k, distance_upper_bound=low)
    dist, idx = dist.reshape(n, k), idx.reshape(n, k)
    found = np.isfinite(dist) & (dist < low)
    glob = np.where(found, candidates[np.minimum(idx, len(candidates) - 1)], -1)
    if query_ids is not None:
        found &= glob != query_ids[:, None]
    return _pack(np.where(found, glob, -1), found)


def _genuine_across(v: np.ndarray, groups: np.ndarray, k: int, low: float):
    """Genuine partners of every sample from groups (recordings, setups) other than its own."""
    n = len(v)
    genuine = np.full((n, k), -1, np.int64)
    count = np.zeros(n, np.int64)
    for s in np.unique(groups):
        inside = np.flatnonzero(groups == s)
        g, c = _genuine(v, np.flatnonzero(groups != s), v[inside], k, low)
        genuine[inside, :g.shape[1]] = g
        count[inside] = c
    width = max(1, int(count.max()))
    return genuine[:, :width], count


def _pack(candidates: np.ndarray, ok: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Move the valid entries of each row to the front; trim the width to the max count."""
    order = np.argsort(~ok, axis=1, kind='stable')
    packed = np.take_along_axis(candidates, order, axis=1)
    count = ok.sum(axis=1)
    width = max(1, int(count.max()) if len(count) else 1)
    return packed[:, :width].astype(np.int64), count.astype(np.int64)
