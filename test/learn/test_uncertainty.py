"""``edgefbg uncertainty``: a sigma per shape fitted on never-seen recordings, in the file."""

import json
from pathlib import Path

import numpy as np
import onnx
import pytest
from helpers_contract import run_referee
from helpers_onnx import build_dummy_model
from scipy import stats

from edgefbg_ros.cli import main
from edgefbg_ros.contract import MODEL_SIGMA_OUTPUT, SIGMA_90
from edgefbg_ros.data.dataset.arrays import Dataset, concat_datasets
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.evaluate.output_checks import recording_coverage
from edgefbg_ros.learn.calibrate.corrections import head_layer, weight_layers
from edgefbg_ros.learn.calibrate.fit import CalibrationConfig, calibrate_file
from edgefbg_ros.learn.uncertainty import (
    BEND_FLOOR_M,
    UncertaintyConfig,
    features_and_points,
    fit_uncertainty,
    uncertainty_file,
)
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

REPO = Path(__file__).resolve().parents[2]
CNN = REPO / 'models' / 'edgefbg_cnn.onnx'


def _synthetic(n_rec: int, per: int, seed: int):
    """Recordings whose markers' error spread grows with the first feature: (ds, F, pred)."""
    rng = np.random.default_rng(seed)
    n = n_rec * per
    feats = rng.normal(size=(n, 6)).astype(np.float32)
    sigma = 0.002 * np.exp(0.8 * feats[:, :1]) * np.linspace(0.1, 1.0, 21)[None, :]
    truth = np.zeros((n, 21, 3), np.float32)
    truth[:, :, 0] = np.linspace(0.0, 0.3, 21)
    pred = (truth + sigma[..., None] * rng.normal(size=(n, 21, 3))).astype(np.float32)
    ds = Dataset(spectra=np.zeros((n, 3, 125), np.float32),
                 wavelengths=np.linspace(812, 871, 125), points=truth,
                 stamp_ns=np.arange(n, dtype=np.int64), session=np.repeat(np.arange(n_rec), per),
                 setup=np.zeros(n, np.int32))
    return ds, feats, pred


def test_the_sigma_follows_the_error_and_its_radius_holds_on_new_recordings():
    """The Gaussian NLL finds the feature the errors grow with, and the out-of-fold factor
    makes the 2.5-sigma radius hold for ~90 % of the tips of recordings never used."""
    ds, feats, pred = _synthetic(10, 400, 0)
    res = fit_uncertainty(onnx.load(str(CNN)), ds, UncertaintyConfig(
        inputs='features', components=4), outputs=(feats, pred))
    assert res.folds == 3 and res.fit_recordings == res.holdout_recordings == 10
    assert res.best_step > 50
    assert res.coverage == pytest.approx(0.9, abs=0.01) and res.spearman > 0.5
    _, f_new, p_new = _synthetic(5, 400, 1)
    sig = res.sigma(f_new, p_new)[:, -1]
    err = np.linalg.norm(p_new[:, -1] - ds.points[:2000, -1], axis=-1)
    assert 0.85 <= np.mean(err <= SIGMA_90 * sig) <= 0.95
    assert stats.spearmanr(sig, err).statistic > 0.5


def _bent(n_rec: int, per: int, seed: int):
    """Recordings whose tip error grows with how far the predicted tip is off the fiber's
    axis, and with no feature: (ds, F, pred)."""
    rng = np.random.default_rng(seed)
    n = n_rec * per
    off = rng.uniform(0.0, 0.15, n)                               # predicted tip deflection, m
    pred = np.zeros((n, 21, 3), np.float32)
    pred[:, :, 0] = np.linspace(0.0, 0.3, 21)
    pred[:, :, 1] = off[:, None] * np.linspace(0.0, 1.0, 21) ** 2
    spread = 0.1 * (off + BEND_FLOOR_M)[:, None, None] * np.linspace(0.1, 1.0, 21)[None, :, None]
    truth = (pred - spread * rng.normal(size=(n, 21, 3))).astype(np.float32)
    ds = Dataset(spectra=np.zeros((n, 3, 125), np.float32),
                 wavelengths=np.linspace(812, 871, 125), points=truth,
                 stamp_ns=np.arange(n, dtype=np.int64), session=np.repeat(np.arange(n_rec), per),
                 setup=np.zeros(n, np.int32))
    return ds, rng.normal(size=(n, 6)).astype(np.float32), pred


def test_the_bend_sigma_grows_with_the_predicted_tips_deflection():
    """``inputs='bend'`` reads the predicted points alone: where the error grows with the
    bend (and no feature says so) it ranks the errors and its radius holds on new
    recordings; the features alone cannot."""
    ds, feats, pred = _bent(10, 400, 2)
    bend = fit_uncertainty(onnx.load(str(CNN)), ds, UncertaintyConfig(inputs='bend'),
                           outputs=(feats, pred))
    blind = fit_uncertainty(onnx.load(str(CNN)), ds, UncertaintyConfig(
        inputs='features', components=4), outputs=(feats, pred))
    new, f_new, p_new = _bent(5, 400, 3)
    err = np.linalg.norm(p_new[:, -1] - new.points[:, -1], axis=-1)
    sig = bend.sigma(f_new, p_new)[:, -1]
    assert 0.85 <= np.mean(err <= SIGMA_90 * sig) <= 0.95
    assert stats.spearmanr(sig, err).statistic > 0.5
    blind_sig = blind.sigma(f_new, p_new)[:, -1]          # one sigma for all, or no ranking
    assert np.ptp(blind_sig) == 0 or abs(stats.spearmanr(blind_sig, err).statistic) < 0.2


def _two_kinds(seed: int):
    """Recordings of two kinds whose errors differ 2.5x for the same features (a known and a
    new setup): (ds, F, pred, group)."""
    known, f_known, p_known = _synthetic(6, 300, seed)
    new, f_new, p_new = _synthetic(6, 300, seed + 100)
    p_new = new.points + 2.5 * (p_new - new.points)
    new.session += 6
    return (concat_datasets([known, new]), np.concatenate([f_known, f_new]),
            np.concatenate([p_known, p_new]), np.repeat([0, 1], [len(known), len(new)]))


def test_a_factor_per_group_holds_the_radius_on_each_kind_of_recording():
    """One factor over a mix is too small on the kind whose errors are larger; the groups'
    largest factor holds the radius there too (on recordings never used), and the other kind
    gets a wider radius, not a narrower one."""
    ds, feats, pred, group = _two_kinds(4)
    cfg = UncertaintyConfig(inputs='features', components=4)
    mixed = fit_uncertainty(onnx.load(str(CNN)), ds, cfg, outputs=(feats, pred))
    grouped = fit_uncertainty(onnx.load(str(CNN)), ds, cfg, outputs=(feats, pred), groups=group)
    assert len(mixed.group_factors) == 1 and len(grouped.group_factors) == 2
    assert grouped.factor == max(grouped.group_factors) > 1.5 * min(grouped.group_factors)
    test, f_t, p_t, g_t = _two_kinds(9)
    err = np.linalg.norm(p_t[:, -1] - test.points[:, -1], axis=-1)

    def within(res, g):
        return np.mean((err <= SIGMA_90 * res.sigma(f_t, p_t)[:, -1])[g_t == g])

    assert within(mixed, 1) < 0.85 and within(grouped, 1) >= 0.85
    assert within(grouped, 0) >= within(mixed, 0)
    with pytest.raises(DatasetError, match='one per sample'):
        fit_uncertainty(onnx.load(str(CNN)), ds, cfg, outputs=(feats, pred), groups=group[1:])


def test_the_coverage_per_recording_says_which_recordings_the_radius_misses():
    within = np.array([1, 1, 0, 0, 1, 1, 1, 1, 1, 0], bool)
    keys = np.array([[0, 0]] * 4 + [[0, 1]] * 4 + [[1, 0]] * 2)
    u = recording_coverage(within, keys)
    assert u == {'recordings': 3, 'within_90_recording_min': 0.5,
                 'within_90_recording_p10': pytest.approx(0.5), 'within_90_recording_median': 0.5,
                 'recordings_below_75': 2}


@pytest.fixture(scope='module')
def recordings(tmp_path_factory):
    d = simulate_dataset('smooth', sessions=3, seconds=0.6, seed=11, setups=2)
    return save_dataset(tmp_path_factory.mktemp('sigma') / 'new.npz', d)


def test_the_file_gains_points_sigma_and_keeps_its_points(tmp_path, recordings, capsys):
    """The written file: the same points, a finite positive sigma per point, the metadata,
    accepted by ``edgefbg check`` and the runtime (packed predictions); fitted again it has
    one sigma; calibrated, it keeps it and its head is the network's, not the sigma's."""
    out = tmp_path / 'sigma.onnx'
    assert main(['uncertainty', '--model', str(CNN), '--data', str(recordings), '-o', str(out),
                 '--steps', '30', '--threads', '2']) == 0
    assert 'tips within 2.5 sigma' in capsys.readouterr().out
    base, model = ShapeModel(CNN), ShapeModel(out)
    assert not base.has_sigma and model.has_sigma and model.sigma_columns == 1
    x = load_dataset(recordings).spectra[:50]
    packed = model.predict_packed(x)
    assert packed.shape == (50, 21, 4)
    np.testing.assert_allclose(packed[..., :3], base.predict(x), atol=1e-6)
    assert np.isfinite(packed[..., 3]).all() and (packed[..., 3] > 0).all()
    meta = json.loads(model.metadata['uncertainty'])
    assert meta['kind'] == 'isotropic' and meta['holdout']['recordings'] >= 1
    assert meta['holdout']['coverage'] == pytest.approx(0.9, abs=0.05)
    assert main(['check', 'model', str(out)]) == 0
    run_referee('model', out)
    assert main(['evaluate', '--model', str(out), '--data', str(recordings), '-o',
                 str(tmp_path / 'report')]) == 0
    assert 'tips within 2.5 sigma' in capsys.readouterr().out
    u = json.loads((tmp_path / 'report' / 'checks.json').read_text())['uncertainty']
    assert u['n'] == len(load_dataset(recordings)) and 0.5 < u['within_90'] <= 1.0
    assert u['tip_sigma_median_mm'] > 0
    assert u['recordings'] == 6                                     # 2 setups x 3 sessions
    assert (0.0 <= u['within_90_recording_min'] <= u['within_90_recording_p10']
            <= u['within_90_recording_median'] <= 1.0)
    grouped = tmp_path / 'grouped.onnx'            # one group per --data path
    assert main(['uncertainty', '--model', str(CNN), '--data', str(recordings), str(recordings),
                 '-o', str(grouped), '--steps', '0']) == 0
    meta_g = json.loads(ShapeModel(grouped).metadata['uncertainty'])
    assert len(meta_g['group_factors']) == 2 and meta_g['factor'] == max(meta_g['group_factors'])
    assert meta_g['fit']['recordings'] == 12       # the same file twice: two groups' recordings
    again = tmp_path / 'again.onnx'                  # fitted again, reading the bend as well
    res = uncertainty_file(out, load_dataset(recordings), again, 'again',
                           UncertaintyConfig(steps=5, inputs='bend+features'))
    proto = onnx.load(str(again))
    assert [o.name for o in proto.graph.output] == ['points', MODEL_SIGMA_OUTPUT]
    assert json.loads(ShapeModel(again).metadata['uncertainty'])['inputs'] == 'bend+features'
    np.testing.assert_allclose(ShapeModel(again).predict_packed(x)[..., 3],
                               res.sigma(*features_and_points(proto, x)), rtol=1e-4)
    plain = onnx.load(str(CNN))
    assert head_layer(proto) == head_layer(plain)
    assert weight_layers(proto) == weight_layers(plain)
    day = load_dataset(recordings)
    calibrated = tmp_path / 'day.onnx'
    calibrate_file(again, day, calibrated, 'day', CalibrationConfig(correction='input', steps=3),
                   progress=False)
    assert ShapeModel(calibrated).has_sigma
    assert main(['check', 'model', str(calibrated)]) == 0


def test_bad_inputs_are_refused_with_one_line(tmp_path, recordings, capsys):
    one = tmp_path / 'one.npz'
    ds = load_dataset(recordings)
    save_dataset(one, ds.subset(ds.session == ds.session[0]))
    cases = [
        (['--model', str(tmp_path / 'none.onnx'), '--data', str(recordings)], 'no such file'),
        (['--model', str(CNN), '--data', str(one)], 'at least 2 recordings'),
        (['--model', str(build_dummy_model(tmp_path / 'dummy.onnx')), '--data',
          str(recordings)], 'no dense layer'),
        (['--model', str(CNN), '--data', str(recordings), '--coverage', '1.2'], 'coverage'),
    ]
    for args, want in cases:
        assert main(['uncertainty', *args, '-o', str(tmp_path / 'o.onnx')]) == 2
        err = capsys.readouterr().err
        assert want in err and err.count('\n') == 1, err
    assert not (tmp_path / 'o.onnx').exists()
