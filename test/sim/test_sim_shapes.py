"""Shapes of the twin: inextensible, smooth, clamped, and statistically like real fibers."""


import numpy as np
import pytest

from edgefbg_ros.geometry import arclength, discrete_curvature, integrate_bishop, tip_motion
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.real_shapes import recording_path
from edgefbg_ros.sim.shapes import (
    REAL_LIKE,
    ShapeGenerator,
    curvature_at,
    kappa_from_markers,
    load_real_labels,
    markers_from_kappa,
    mocap_observe,
    plane_oracle,
    resample_in_time,
    spline_curvature,
)
from edgefbg_ros.sim.simulate import REAL_ROWS_HZ, simulate_dataset
from edgefbg_ros.sim.twin_config import FiberConfig, MocapConfig, ShapeConfig

RECORDING = recording_path('1606_3min_first')


def _generate(prior: ShapeConfig, frames: int = 4000):
    fib, mc = FiberConfig(), MocapConfig()
    rng = np.random.default_rng(11)
    sessions = []
    for _ in range(3):
        kappa = ShapeGenerator(prior, fib, 100.0, rng).next(frames)
        markers, _ = markers_from_kappa(kappa, fib, mc)
        sessions.append((kappa, markers, mocap_observe(markers, mc, rng, rng)))
    return sessions


@pytest.fixture(scope='module')
def generated():
    return _generate(ShapeConfig())


@pytest.fixture(scope='module')
def real_like():
    return _generate(REAL_LIKE)


@pytest.fixture(scope='module')
def real():
    return load_real_labels(RECORDING)[0]


def test_arc_length_preserved_and_base_clamped(generated):
    fib = FiberConfig()
    kappa = generated[0][0][::200]
    fine = integrate_bishop(np.repeat(kappa, 10, axis=-2), fib.length / fib.n_segments / 10)
    assert np.all(np.abs(arclength(fine)[:, -1] / fib.length - 1) < 1e-3)
    markers = generated[0][1]
    np.testing.assert_allclose(markers[:, 0], 0.0, atol=1e-12)
    # markers 15 mm apart along the arc (plus up to 2 x 2 mm offset from the axis)
    gaps = np.linalg.norm(np.diff(markers, axis=1), axis=-1)
    assert gaps.max() < 0.016 and np.median(gaps) > 0.0145


def test_curvature_bounded_and_smooth_in_time(generated):
    kappa = generated[0][0]
    mag = np.linalg.norm(kappa, axis=-1)
    assert mag.max() <= ShapeConfig().max_curvature + 1e-9
    # a hand, not noise: frame-to-frame change is a small fraction of the curvature itself
    d1 = np.abs(np.diff(kappa, axis=0)).mean()
    d2 = np.abs(np.diff(kappa, 2, axis=0)).mean()
    assert d1 < 0.03 * np.abs(kappa).mean() and d2 < 0.1 * d1


def _stats(markers_seq, stride):
    k = np.concatenate([discrete_curvature(m).ravel() for m in markers_seq])
    tip = np.concatenate([tip_motion(m[::stride]) for m in markers_seq])
    return np.nanpercentile(k, [50, 90, 99]), np.nanmedian(tip)


def test_shape_statistics_match_the_real_recording(generated, real):
    sim_k, sim_tip = _stats([g[2] for g in generated], stride=3)
    real_k, real_tip = _stats([real], stride=1)
    # issue 2: median ~5.8, p90 ~17, p99 ~32 1/m; tip motion ~2.6 mm per real row (30 ms)
    np.testing.assert_allclose(sim_k, real_k, rtol=0.25)
    assert abs(sim_tip / real_tip - 1) < 0.3
    # the fiber is moved around widely: the mean shape is far from most samples
    tips = np.concatenate([g[1][:, -1] for g in generated])
    assert np.median(np.linalg.norm(tips - tips.mean(0), axis=-1)) > 0.08


def test_fitted_real_shapes_reproduce_the_recording(real):
    labels = real[::15]
    fib = FiberConfig()
    kappa = kappa_from_markers(labels, fib)
    pts = integrate_bishop(kappa, fib.length / fib.n_segments)
    # compare rotation-free quantities: distance of every marker from the base
    s_real = np.linalg.norm(labels - labels[:, :1], axis=-1)
    s_mark = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(labels, axis=1), axis=-1).mean(0))]
    s_mark *= fib.length / s_mark[-1]
    pts_at = np.stack([np.stack([np.interp(s_mark, np.linspace(0, fib.length, 61), p[:, d])
                                 for d in range(3)], -1) for p in pts])
    s_sim = np.linalg.norm(pts_at, axis=-1)
    assert np.median(np.abs(s_sim - s_real)) < 2e-3
    real_k = np.nanpercentile(discrete_curvature(labels), [50, 90, 99])
    sim_k = np.nanpercentile(discrete_curvature(pts_at), [50, 90, 99])
    np.testing.assert_allclose(sim_k, real_k, rtol=0.15)


def test_real_shape_mode_drives_the_simulator(real):
    labels = real[:200]
    d = simulate_dataset('paper', sessions=1, seconds=2.0, seed=0, real_shapes=[labels])
    frames = resample_in_time(kappa_from_markers(labels, FiberConfig()), REAL_ROWS_HZ, 100.0)
    assert len(d['spectra']) == min(200, len(frames) - 2)
    tip = np.linalg.norm(d['truth_points'][:, -1], axis=-1)
    assert 0.1 < np.median(tip) < 0.3


def test_real_shape_sessions_tile_the_recording(real):
    labels = real[:200]
    whole = simulate_dataset('paper', sessions=1, seconds=2.0, seed=0, real_shapes=[labels])
    tiled = simulate_dataset('paper', sessions=2, seconds=1.0, seed=0, setups=2,
                             real_shapes=[labels])
    assert len(np.unique(tiled['session'])) == 4
    for setup in np.unique(tiled['setup']):
        mine = tiled['setup'] == setup
        np.testing.assert_array_equal(tiled['truth_kappa'][mine], whole['truth_kappa'])
        np.testing.assert_array_equal(tiled['truth_points'][mine], whole['truth_points'])
    with pytest.raises(ValueError, match='6.0 s: too short for 4 sessions of 2 s'):
        simulate_dataset('paper', sessions=4, seconds=2.0, seed=0, real_shapes=[labels])


def test_real_loader_refuses_shuffled_rows(tmp_path):
    rng = np.random.default_rng(0)
    rows = rng.normal(0, 100, size=(50, 60))
    np.savetxt(tmp_path / 'label.txt', rows)
    with pytest.raises(ValueError, match='time-ordered'):
        load_real_labels(tmp_path / 'label.txt')
    with pytest.warns(UserWarning, match='skipped'), pytest.raises(ValueError, match='no time'):
        load_real_labels(tmp_path)
    with pytest.raises(FileNotFoundError):
        load_real_labels(tmp_path / 'nothing_here')


def _oracle_tip_mm(kappa):
    """Median tip error (mm) of the plane-curvature oracle against the noise-free markers."""
    fib, mc = FiberConfig(), MocapConfig()
    pred = plane_oracle(curvature_at(kappa, fib, fib.plane_s), fib.plane_s, fib, mc)
    truth = markers_from_kappa(kappa, fib, mc)[0]
    return 1e3 * np.median(np.linalg.norm(pred[:, -1] - truth[:, -1], axis=-1))


def test_oracle_is_exact_where_a_natural_spline_is():
    fib, mc = FiberConfig(), MocapConfig()
    s = (np.arange(fib.n_segments) + 0.5) * fib.length / fib.n_segments
    rng = np.random.default_rng(0)
    a, b = rng.normal(0, 8, (4, 1, 2)), rng.normal(0, 40, (4, 1, 2))
    linear = a + b * s[None, :, None]          # constant and linear fields: splines are exact
    planes = a + b * np.asarray(fib.plane_s)[None, :, None]
    np.testing.assert_allclose(spline_curvature(planes, fib.plane_s, fib), linear, atol=1e-9)
    np.testing.assert_allclose(plane_oracle(planes, fib.plane_s, fib, mc),
                               markers_from_kappa(linear, fib, mc)[0], atol=1e-12)
    # curvature_at reads a plane as the twin's truth_kappa does: between two segments
    step = np.zeros((1, fib.n_segments, 2))
    step[0, 6:, 0] = 10.0
    np.testing.assert_allclose(curvature_at(step, fib, [0.03, 0.1])[0, :, 0], [5.0, 10.0])


@pytest.mark.slow
def test_the_default_prior_has_the_real_structure_between_planes():
    """Issue 35 item 1: the twin's default motion (preset ``paper``) is `REAL_LIKE`, whose plane
    oracle misses the tip as it does on both whole vendored real recordings."""
    assert get_preset('paper').shape == REAL_LIKE
    fib = FiberConfig()
    real = [kappa_from_markers(lab[::4], fib) for name in ('1606_3min_first', '1606_3min_second')
            for lab in load_real_labels(recording_path(name))]
    real_mm = _oracle_tip_mm(np.concatenate(real))
    # 8 sessions of 40 s: one session's oracle error alone ranges 30-65 mm (slow envelope)
    twin = [ShapeGenerator(REAL_LIKE, fib, 100.0, np.random.default_rng(100 + k)).next(4000)
            for k in range(8)]
    twin_mm = _oracle_tip_mm(np.concatenate(twin)[::2])
    # the twin's plane-curvature oracle within +-25 % of the real shapes'
    assert 30.0 < real_mm < 80.0
    assert abs(twin_mm / real_mm - 1) < 0.25, (twin_mm, real_mm)


def test_real_like_prior_keeps_the_real_statistics(real_like, real):
    sim_k, sim_tip = _stats([g[2] for g in real_like], stride=3)
    real_k, real_tip = _stats([real], stride=1)
    np.testing.assert_allclose(sim_k, real_k, rtol=0.25)
    assert abs(sim_tip / real_tip - 1) < 0.3
    assert np.abs(np.stack([g[0] for g in real_like])).max() <= REAL_LIKE.max_curvature


def test_session_scale_mixes_gentle_and_vigorous_recordings():
    """``session_scale_sd`` draws one factor per recording on ``curvature_rms``: recordings'
    curvature levels spread (a mixture prior), the mean level stays, and 0 (every preset)
    leaves the draws exactly as they were."""
    fib = FiberConfig()

    def levels(shape):
        return np.array([np.sqrt(np.mean(ShapeGenerator(shape, fib, 100.0, np.random.default_rng(
            [9, k])).next(50) ** 2)) for k in range(80)])

    plain, mixed = levels(ShapeConfig()), levels(ShapeConfig(session_scale_sd=0.6))
    assert np.std(np.log(mixed)) > 1.3 * np.std(np.log(plain))
    assert 0.7 < np.mean(mixed) / np.mean(plain) < 1.3
    rng_a, rng_b = np.random.default_rng(4), np.random.default_rng(4)
    np.testing.assert_array_equal(ShapeGenerator(ShapeConfig(), fib, 100.0, rng_a).next(20),
                                  ShapeGenerator(ShapeConfig(session_scale_sd=0.0), fib, 100.0,
                                                 rng_b).next(20))
