"""Siamese pair labelling (§2.4) against brute force on a tiny set."""

from types import SimpleNamespace

import numpy as np
import pytest
from helpers_learn import synthetic_dataset

from edgefbg_ros.learn.pairs import (
    GROUP_KEY,
    build_pairs,
    estimate_thresholds,
    pair_groups,
    shape_vectors,
)
from edgefbg_ros.learn.train_config import SiameseConfig


def _rmse_matrix(points):
    d = np.linalg.norm(points[:, None, 1:] - points[None, :, 1:], axis=-1)
    return np.sqrt((d ** 2).mean(axis=-1))


@pytest.fixture(scope='module')
def pts():
    return synthetic_dataset(120, 3, seed=5).points.astype(np.float64)


def test_shape_vector_distance_is_shape_rmse(pts):
    v = shape_vectors(pts)
    full = _rmse_matrix(pts)
    d = np.linalg.norm(v[:, None] - v[None], axis=-1)
    np.testing.assert_allclose(d, full, atol=1e-12)


def test_percentiles_from_sampled_pairs_match_all_pairs(pts):
    full = _rmse_matrix(pts)[np.triu_indices(len(pts), 1)]
    cfg = SiameseConfig(percentile_pairs=100_000)
    low, high = estimate_thresholds(shape_vectors(pts), cfg, np.random.default_rng(0))
    p1, p25 = np.percentile(full, [1, 25])
    assert abs(low - p1) < 0.15 * p1 and abs(high - p25) < 0.03 * p25


def test_genuine_and_imposter_labels_agree_with_brute_force(pts):
    cfg = SiameseConfig(genuine_k=5, imposter_tries=len(pts) - 1)
    pool = build_pairs(pts, cfg, np.random.default_rng(1))
    full = _rmse_matrix(pts)
    n = len(pts)
    for i in range(n):
        g = pool.genuine[i, :pool.genuine_count[i]]
        other = np.arange(n) != i
        # the low threshold is itself a sampled pair's RMSE: allow rounding at the boundary
        strict = np.flatnonzero((full[i] < pool.low * (1 - 1e-9)) & other)
        loose = np.flatnonzero((full[i] < pool.low * (1 + 1e-9)) & other)
        assert set(g) <= set(loose)
        assert min(cfg.genuine_k, len(strict)) <= len(g) <= min(cfg.genuine_k, len(loose))
        imp = pool.imposter[i, :pool.imposter_count[i]]
        assert (np.abs(full[i, imp] - pool.high) <= 0.01 * pool.high + 1e-15).all()
    anchors = np.arange(n).repeat(20)
    partners, labels = pool.sample(anchors, np.random.default_rng(2))
    r = full[anchors, partners]
    both = (pool.genuine_count[anchors] > 0) & (pool.imposter_count[anchors] > 0)
    assert both.sum() > 200 and 0.4 < labels[both].mean() < 0.6
    assert (labels[pool.imposter_count[anchors] == 0] == 0).all()
    assert (labels[(pool.genuine_count[anchors] == 0) & (pool.imposter_count[anchors] > 0)]
            == 1).all()
    assert (r[labels == 0] < pool.low * (1 + 1e-9)).all()
    assert (np.abs(r[labels == 1] - pool.high) <= 0.01 * pool.high + 1e-15).all()


def test_lost_markers_are_interpolated_for_the_distance():
    clean = synthetic_dataset(40, 1, seed=6).points
    lossy = clean.copy()
    lossy[3, 7] = np.nan
    v, w = shape_vectors(clean), shape_vectors(lossy)
    assert np.isfinite(w).all()
    assert np.linalg.norm(v[3] - w[3]) < 1e-3


def test_fixed_thresholds_label_another_set(pts):
    cfg = SiameseConfig()
    other = synthetic_dataset(30, 1, seed=8).points
    pool = build_pairs(other, cfg, np.random.default_rng(0), thresholds=(1e-9, 1.0))
    assert pool.genuine_count.sum() == 0
    partners, labels = pool.sample(np.arange(30), np.random.default_rng(0))
    genuine = labels == 0
    assert (partners[genuine] == np.arange(30)[genuine]).all()   # self as RMSE-0 fallback


@pytest.mark.parametrize('mode, key', sorted(GROUP_KEY.items()))
def test_genuine_partners_from_other_groups_only(pts, mode, key):
    n = len(pts)
    sessions = np.arange(n) % 7
    cfg = SiameseConfig(genuine_k=5, genuine_from=mode)
    data = SimpleNamespace(**{key: sessions})
    pool = build_pairs(pts, cfg, np.random.default_rng(1), groups=pair_groups(cfg, data))
    full = _rmse_matrix(pts)
    for i in range(n):
        g = pool.genuine[i, :pool.genuine_count[i]]
        assert (sessions[g] != sessions[i]).all()
        pool_i = np.flatnonzero((full[i] < pool.low * (1 - 1e-9)) & (sessions != sessions[i]))
        # the nearest ones: no closer partner from another session was left out
        assert min(cfg.genuine_k, len(pool_i)) <= len(g)
        if len(g):
            rest = np.setdiff1d(pool_i, g)
            assert not len(rest) or full[i, rest].min() >= full[i, g].max() - 1e-12
    assert pool.genuine_count.sum() > n
    same = build_pairs(pts, SiameseConfig(genuine_k=5), np.random.default_rng(1))
    assert any((sessions[same.genuine[i, :same.genuine_count[i]]] == sessions[i]).any()
               for i in range(n))
    assert pair_groups(SiameseConfig(), data) is None
    with pytest.raises(ValueError, match=f'{key} id'):
        build_pairs(pts, cfg, np.random.default_rng(1))
