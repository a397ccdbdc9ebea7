"""Input scaling (1-D, Eq. 1) and target scaling M1–M4 with their torch twins."""

import numpy as np
import pytest
import torch
from helpers_learn import synthetic_dataset

from edgefbg_ros.learn.network import InputScaler, TargetInverse
from edgefbg_ros.learn.scaling import InputScaling, TargetScaling


@pytest.fixture(scope='module')
def ds():
    return synthetic_dataset(400, 4, seed=3)


@pytest.mark.parametrize('kind', ['M1', 'M2', 'M3', 'M4'])
def test_target_inverse_of_forward_is_identity(ds, kind):
    sc = TargetScaling(kind).fit(ds.points)
    other = synthetic_dataset(50, 1, seed=9).points
    for pts in (ds.points, other):
        back = sc.inverse(sc.transform(pts))
        np.testing.assert_allclose(back, pts, rtol=0, atol=1e-12)


def test_target_scalings_have_their_defining_statistics(ds):
    p = ds.points.astype(np.float64)
    centred = p - p.mean(axis=0)
    m1 = TargetScaling('M1').fit(p).transform(p)
    np.testing.assert_allclose(np.linalg.norm(m1, axis=2).mean(), 1.0, rtol=1e-9)
    np.testing.assert_allclose(m1, centred / np.linalg.norm(centred, axis=2).mean(), atol=1e-12)
    m2 = TargetScaling('M2').fit(p).transform(p)
    radius = np.linalg.norm(m2, axis=2).mean(axis=0)
    np.testing.assert_allclose(radius[1:], 1.0, rtol=1e-9)
    m3 = TargetScaling('M3').fit(p).transform(p)
    for i in (5, 12, 20):
        np.testing.assert_allclose(np.cov(m3[:, i], rowvar=False), np.eye(3), atol=1e-6)
    m4 = TargetScaling('M4').fit(p).transform(p)
    np.testing.assert_allclose(m4[:, 1:], 1e3 * np.diff(p, axis=1), atol=1e-9)
    np.testing.assert_allclose(m4[:, 0], 1e3 * p[:, 0], atol=1e-9)


def test_target_fit_ignores_lost_markers():
    clean = synthetic_dataset(300, 3, seed=4)
    lossy = synthetic_dataset(300, 3, seed=4, nan_rate=0.05)
    a = TargetScaling('M2').fit(clean.points)
    b = TargetScaling('M2').fit(lossy.points)
    assert np.isfinite(b.matrix).all() and np.isfinite(b.offset).all()
    np.testing.assert_allclose(a.offset, b.offset, atol=2e-3)
    y = b.transform(lossy.points)
    assert np.array_equal(np.isnan(y).any(axis=2), np.isnan(lossy.points).any(axis=2))


def test_eq1_whitening_gives_identity_covariance():
    rng = np.random.default_rng(0)
    mix = rng.normal(size=(125, 125))
    x = (rng.normal(size=(3000, 125)) @ mix.T + 500.0).reshape(1000, 3, 125)
    sc = InputScaling('zscore_multi').fit(x)
    z = sc.transform(x).reshape(-1, 125).astype(np.float64)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-3)
    np.testing.assert_allclose(np.cov(z, rowvar=False), np.eye(125), atol=2e-3)
    np.testing.assert_allclose(sc.matrix, sc.matrix.T, atol=1e-9)  # ZCA: U D^-1/2 U^T


def test_whitening_guards_constant_bins(ds):
    x = ds.spectra.copy()
    x[:, :, :10] = 7.0
    z = InputScaling('zscore_multi').fit(x).transform(x)
    assert np.isfinite(z).all()


def test_zscore1d_keeps_bin_ratios(ds):
    sc = InputScaling('zscore1d').fit(ds.spectra)
    z = sc.transform(ds.spectra).astype(np.float64)
    assert abs(z.mean()) < 1e-4 and abs(z.std() - 1.0) < 1e-4
    x = ds.spectra.astype(np.float64)
    mean, std = x.mean(), x.std()
    np.testing.assert_allclose(z * std + mean, x, rtol=1e-5)


@pytest.mark.parametrize('kind', ['zscore1d', 'zscore_multi'])
def test_input_torch_twin_matches_numpy(ds, kind):
    sc = InputScaling(kind).fit(ds.spectra)
    got = InputScaler(sc)(torch.as_tensor(ds.spectra[:20])).numpy()
    np.testing.assert_allclose(got, sc.transform(ds.spectra[:20]), atol=2e-3)


@pytest.mark.parametrize('kind', ['M1', 'M2', 'M3', 'M4'])
def test_target_torch_twin_matches_numpy(ds, kind):
    sc = TargetScaling(kind).fit(ds.points)
    y = sc.transform(ds.points[:30])
    got = TargetInverse(sc)(torch.as_tensor(y.reshape(30, -1), dtype=torch.float32)).numpy()
    np.testing.assert_allclose(got, ds.points[:30], atol=2e-6)


def test_scaler_state_round_trip(ds):
    for kind in ('M3', 'M4'):
        sc = TargetScaling(kind).fit(ds.points)
        again = TargetScaling.from_state(kind, sc.state())
        np.testing.assert_array_equal(again.transform(ds.points), sc.transform(ds.points))
    sc = InputScaling('zscore_multi').fit(ds.spectra)
    again = InputScaling.from_state('zscore_multi', sc.state())
    np.testing.assert_array_equal(again.transform(ds.spectra), sc.transform(ds.spectra))


def test_bad_inputs_are_named():
    with pytest.raises(ValueError, match='unknown target scaling'):
        TargetScaling('M5')
    with pytest.raises(ValueError, match='NaN'):
        InputScaling('zscore1d').fit(np.full((2, 3, 125), np.nan))
    with pytest.raises(RuntimeError, match='before fit'):
        TargetScaling('M1').transform(np.zeros((1, 21, 3)))


def test_noise_floor_keeps_the_signal_and_quiets_directions_of_noise_alone():
    """``noise_floor`` c: a rank-3 signal shared by a sample's consecutive spectra plus white
    noise of variance s². The noise is estimated from the frames' differences (not given), the
    signal's directions keep nearly unit variance ((λ + s²) / (λ + s² + c s²)), every
    direction of noise alone drops to 1 / (1 + c); c = 0 is Eq. 1 exactly."""
    rng = np.random.default_rng(4)
    n, s = 20000, 30.0
    basis = np.linalg.qr(rng.normal(size=(125, 3)))[0]              # orthonormal signal plane
    sd = np.array([2000.0, 900.0, 400.0])
    signal = (rng.normal(size=(n, 3)) * sd) @ basis.T
    x = 5000.0 + signal[:, None, :] + s * rng.normal(size=(n, 3, 125))
    plain = InputScaling('zscore_multi').fit(x)
    np.testing.assert_array_equal(InputScaling('zscore_multi', noise_floor=0.0).fit(x).matrix,
                                  plain.matrix)
    quiet = InputScaling('zscore_multi', noise_floor=3.0).fit(x)
    assert quiet.noise_variance == pytest.approx(s ** 2, rel=0.03)
    z = quiet.transform(x).reshape(-1, 125)
    on_signal = np.var(z @ basis, axis=0)
    noise_dirs = np.linalg.svd(np.eye(125) - basis @ basis.T)[0][:, :122]
    off_signal = np.var(z @ noise_dirs, axis=0)
    total = sd ** 2 + s ** 2
    np.testing.assert_allclose(on_signal, total / (total + 3.0 * s ** 2), rtol=0.01)
    np.testing.assert_allclose(off_signal, 1.0 / 4.0, rtol=0.05)
    assert np.var(plain.transform(x).reshape(-1, 125) @ noise_dirs, axis=0).min() > 0.95
    with pytest.raises(ValueError, match='noise_floor must be >= 0'):
        InputScaling('zscore_multi', noise_floor=-1.0)
    with pytest.raises(ValueError, match='consecutive spectra'):
        InputScaling('zscore_multi', noise_floor=1.0).fit(x[:, :1])
