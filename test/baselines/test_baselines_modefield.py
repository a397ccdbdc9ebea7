"""Mode-field baseline on a synthetic sensor whose log peak powers are linear in curvature."""

import numpy as np
import pytest
from helpers_eval import PEAK_BINS, PLANE_OF, PLANES, linear_sensor

from edgefbg_ros.baselines import fit_baseline, load_predictor, save_predictor
from edgefbg_ros.baselines.centerline import bishop_curvature, fit_centerlines, marker_arclength
from edgefbg_ros.baselines.spectral import band_powers, find_bands
from edgefbg_ros.evaluate.metrics import shape_metrics


@pytest.fixture(scope='module')
def sensor():
    train, _ = linear_sensor(600, seed=0)
    test, kappa = linear_sensor(200, seed=1)
    return train, test, kappa


def test_peaks_found_from_the_spectra_alone(sensor):
    train, _, _ = sensor
    bands = find_bands(train.spectra.mean(axis=(0, 1)), 15)
    np.testing.assert_array_equal(bands.peak, PEAK_BINS)
    assert (bands.lo < bands.peak).all() and (bands.hi > bands.peak).all()
    assert (bands.hi[:-1] < bands.lo[1:]).all()
    # band power is linear in the peak amplitude once the flat floor is removed
    p1 = band_powers(train.spectra[:5, 0], bands)
    doubled = 2 * (train.spectra[:5, 0] - 200.0) + 200.0
    np.testing.assert_allclose(band_powers(doubled, bands), 2 * p1, rtol=1e-3)


def test_curvature_targets_from_markers(sensor):
    train, _, _ = sensor
    _, kappa = linear_sensor(100, seed=0)
    s_m = marker_arclength(train.points[:100])
    assert s_m[-1] == pytest.approx(0.30, abs=2e-3)
    planes = np.array([0.03, 0.09, 0.15, 0.21, 0.27])
    k = bishop_curvature(fit_centerlines(train.points[:100], s_m, 0.015), planes)['kappa']
    assert np.sqrt(np.mean((k - kappa) ** 2)) < 0.02 * np.sqrt(np.mean(kappa ** 2))


@pytest.mark.parametrize('calibration', ['affine', 'forward'])
def test_recovers_plane_curvature_and_shape(sensor, calibration, tmp_path):
    train, test, kappa = sensor
    # a quadratic curvature field correlates every position with every other: the plane
    # search has nothing to localise, so this sensor's layout is given
    model = fit_baseline('modefield', train, calibration=calibration, planes_s_m=tuple(PLANES))
    np.testing.assert_array_equal(model.plane_of_grating, PLANE_OF)
    k = model.plane_curvature(test.spectra)
    rms = np.sqrt(np.mean(kappa ** 2))
    assert np.sqrt(np.mean((k - kappa) ** 2)) < 0.06 * rms
    m = shape_metrics(model.predict(test.spectra), test.points)
    mean_shape = np.broadcast_to(np.nanmean(train.points, axis=0), test.points.shape)
    m0 = shape_metrics(mean_shape, test.points)
    assert m['tip_mm']['median'] < 4.0 < 0.1 * m0['tip_mm']['median']
    path = save_predictor(model, tmp_path / 'mf.json', data='synthetic')
    again = load_predictor(path)
    x = test.spectra[:20]
    np.testing.assert_array_equal(again.predict(x), model.predict(x))


def test_refuses_bad_input(sensor, tmp_path):
    train, _, _ = sensor
    with pytest.raises(ValueError, match='plane positions'):
        fit_baseline('modefield', train, planes_s_m=(0.03, 0.09, 0.15, 0.21, 0.35))
    model = fit_baseline('modefield', train, planes_s_m=tuple(PLANES))
    with pytest.raises(ValueError, match=r'\[N, 3, 125\]'):
        model.predict(train.spectra[:, :2])
    bad = tmp_path / 'bad.json'
    bad.write_text('{"format": "something else"}')
    with pytest.raises(ValueError, match='not an edgefbg baseline'):
        load_predictor(bad)


def test_plane_assignment_survives_recording_offsets():
    from edgefbg_ros.baselines.modefield import _assign

    rng = np.random.default_rng(5)
    n, groups = 2000, np.repeat(np.arange(8), 250)
    # few long recordings: each holds its own mean bend, the shape moves around it
    kappa = rng.normal(0, 6.0, (8, 5, 2))[groups] + rng.normal(0, 2.0, (n, 5, 2))
    truth = np.repeat(np.arange(5), 3)
    ang = np.deg2rad(np.tile([180.0, 90.0, 0.0], 5))
    gain = 0.01 * np.stack([np.cos(ang), np.sin(ang)], axis=1)
    s = np.einsum('njc,jc->nj', kappa[:, truth], gain) + rng.normal(0, 0.01, (n, 15))
    s += rng.normal(0, 0.3, (8, 15))[groups]             # each recording's own offsets
    np.testing.assert_array_equal(_assign(s, kappa, 3, groups), truth)
    assert not np.array_equal(_assign(s, kappa, 3), truth)
