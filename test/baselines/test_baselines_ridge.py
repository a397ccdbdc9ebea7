"""Ridge baseline: JSON round trip, cross-validated penalty, fold groups."""

import json

import numpy as np
import pytest
from helpers_eval import linear_sensor

from edgefbg_ros.baselines import fit_baseline, load_predictor, save_predictor
from edgefbg_ros.baselines.ridge import cv_groups
from edgefbg_ros.evaluate.metrics import shape_metrics


def test_round_trip_gives_identical_predictions(tmp_path):
    train, _ = linear_sensor(300, seed=0, amplitude=3.0)   # shapes ~linear in curvature
    test, _ = linear_sensor(50, seed=1, amplitude=3.0)
    model = fit_baseline('ridge', train, alphas=(0.01, 1.0, 100.0))
    path = save_predictor(model, tmp_path / 'ridge.json')
    d = json.loads(path.read_text())
    assert d['kind'] == 'ridge' and d['alpha'] in (0.01, 1.0, 100.0)
    again = load_predictor(path)
    np.testing.assert_array_equal(again.predict(test.spectra), model.predict(test.spectra))
    pred = model.predict(test.spectra)
    assert pred.shape == (50, 21, 3) and pred.dtype == np.float32
    m = shape_metrics(pred, test.points)
    m0 = shape_metrics(np.broadcast_to(train.points.mean(axis=0), test.points.shape),
                       test.points)
    assert m['tip_mm']['median'] < 0.2 * m0['tip_mm']['median']


def test_penalty_follows_the_noise():
    rng = np.random.default_rng(0)
    clean, _ = linear_sensor(240, seed=2, amplitude=3.0)
    noisy = clean.subset(np.arange(len(clean)))
    noisy.points = clean.points + rng.normal(0, 0.05, clean.points.shape).astype(np.float32)
    alphas = (0.1, 1.0, 10.0, 100.0)
    a_clean = fit_baseline('ridge', clean, alphas=alphas).alpha
    a_noisy = fit_baseline('ridge', noisy, alphas=alphas).alpha
    assert a_noisy > a_clean


def test_cv_groups_sessions_or_time_blocks():
    np.testing.assert_array_equal(cv_groups(np.array([4, 4, 7, 9]), np.arange(4), 5),
                                  [4, 4, 7, 9])
    g = cv_groups(np.zeros(10, int), np.arange(10)[::-1], 5)
    np.testing.assert_array_equal(g, [4, 4, 3, 3, 2, 2, 1, 1, 0, 0])


def test_bad_input(tmp_path):
    train, _ = linear_sensor(60, seed=0)
    model = fit_baseline('ridge', train, alphas=(1.0,))
    with pytest.raises(ValueError, match='spectra must be'):
        model.predict(train.spectra[:, :, :100])
    with pytest.raises(ValueError, match='unknown baseline method'):
        fit_baseline('lasso', train)


def test_fast_grouped_cv_matches_gridsearchcv():
    from sklearn.linear_model import Ridge
    from sklearn.model_selection import GridSearchCV, GroupKFold

    from edgefbg_ros.baselines.ridge import grouped_cv_mse

    rng = np.random.default_rng(0)
    x = rng.normal(size=(500, 40))
    y = x @ rng.normal(size=(40, 6)) + rng.normal(size=(500, 6)) * 3
    groups = np.arange(500) // 100          # equal folds: pooled and mean-of-folds MSE agree
    alphas = (0.01, 1.0, 100.0, 1e4)
    ours = grouped_cv_mse(x, y, groups, alphas, 5)
    gs = GridSearchCV(Ridge(), {'alpha': list(alphas)}, cv=GroupKFold(5),
                      scoring='neg_mean_squared_error').fit(x, y, groups=groups)
    np.testing.assert_allclose(ours, -gs.cv_results_['mean_test_score'], rtol=1e-8)
