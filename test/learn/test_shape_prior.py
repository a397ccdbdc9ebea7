"""The learned shape prior at the output (``curvature.prior: pca``; docs/design.md §8).

The head predicts a code; ``integrator.PriorCurvatureDecoder`` maps it to station curvature
through components fitted on the training shapes, then integrates it like the spline decoder.
"""

import dataclasses
import json

import numpy as np
import onnx
import pytest
import torch
from helpers_learn import arc_points, synthetic_dataset

from edgefbg_ros.checks import model_file
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.learn import export_onnx, fit, load_run_predictor, preset
from edgefbg_ros.learn.export import parity_mm
from edgefbg_ros.learn.graph_layers import head_layer
from edgefbg_ros.learn.integrator import (
    CurvatureDecoder,
    PriorCurvatureDecoder,
    fit_station_fields,
    marker_jacobian,
    station_fields_from_markers,
)
from edgefbg_ros.learn.network import ShapeNet
from edgefbg_ros.learn.train_config import CurvatureConfig
from edgefbg_ros.learn.trainer import Trainer
from edgefbg_ros.runtime.onnx_model import ShapeModel


def _geometry():
    rng = np.random.default_rng(1)
    return CurvatureDecoder.fitted(arc_points(rng.uniform(2, 12, 200), rng.uniform(-3, 3, 200)),
                                   CurvatureConfig())


def _tiny_curvature(epochs):
    """The tiny network on the curvature target, and a toy data set's two parts."""
    ds = synthetic_dataset(300, 4, seed=3)
    cfg = preset('tiny')
    cfg.epochs, cfg.target_scaling = epochs, 'curvature_bishop'
    return cfg, ds.subset(np.arange(240)), ds.subset(np.arange(240, 300))


def _markers(decoder, fields):
    with torch.no_grad():
        return decoder(torch.as_tensor(fields, dtype=torch.float32)).numpy().reshape(
            len(fields), -1, 3) / 1e3


def test_fields_fitted_through_the_decoder_give_back_the_fields_that_made_the_markers():
    dec = _geometry()
    fields = np.random.default_rng(2).normal(0.0, 0.5, (48, dec.inputs))
    markers = _markers(dec, fields)
    direct = station_fields_from_markers(dec, markers)
    fitted, rms_mm = fit_station_fields(dec, markers)
    scale = np.abs(fields).mean()
    assert np.abs(direct - fields).mean() < 0.15 * scale       # frame, signs and units agree
    assert np.abs(fitted - fields).mean() < np.abs(direct - fields).mean()
    assert rms_mm < 0.05
    again = _markers(dec, fitted)
    assert np.abs(again - markers).max() * 1e3 < 0.5
    lost = markers.copy()                                          # a lost marker is left out
    lost[:, 7] = np.nan
    _, rms_lost = fit_station_fields(dec, lost)
    assert np.isfinite(rms_lost) and rms_lost < 0.1


def test_the_prior_spans_the_ways_the_shapes_varied_measured_by_the_markers():
    dec = _geometry()
    rng = np.random.default_rng(3)
    ways = rng.normal(0.0, 1.0, (3, dec.inputs))
    fields = 0.2 + rng.normal(0.0, 0.4, (400, 3)) @ ways
    jac = marker_jacobian(dec, fields.mean(0))
    assert jac.shape == (63, dec.inputs)
    prior = PriorCurvatureDecoder(CurvatureConfig(prior='pca', components=3))
    prior.load_state_dict({**dec.state_dict(), **{k: v for k, v in prior.state_dict().items()
                                                  if k.startswith('prior_')}})
    info = prior.set_prior(fields, jac.T @ jac)
    assert info['components'] == 3 and info['explained'] > 0.999999
    code = (fields - prior.prior_mean.numpy()) @ prior.prior_project.numpy().T
    np.testing.assert_allclose(code.std(0, ddof=1), 1.0, rtol=1e-4)   # a unit is one s.d.
    with torch.no_grad():
        back = prior.stations_of(torch.as_tensor(code, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(back, fields, atol=1e-4)
    np.testing.assert_allclose(_markers(prior, code), _markers(dec, fields), atol=1e-6)
    short = PriorCurvatureDecoder(CurvatureConfig(prior='pca', components=2))
    assert short.set_prior(fields, jac.T @ jac)['explained'] < 0.99   # three ways, two kept
    assert short.inputs == 2
    with pytest.raises(ParameterError, match='curvature.components 19 exceeds the 18'):
        CurvatureConfig(prior='pca', components=19).validate()


@pytest.mark.slow
def test_a_pca_prior_trains_exports_and_runs_the_same_in_every_runtime(tmp_path):
    cfg, train, val = _tiny_curvature(epochs=1)
    cfg.curvature = CurvatureConfig(prior='pca', components=4)
    res = fit(cfg, train, val, run_dir=tmp_path / 'r', progress=False)
    assert np.isfinite(res.best_val_rmse_mm)
    info = json.loads((tmp_path / 'r' / 'result.json').read_text())['shape_prior']
    assert info['components'] == 4 and 0.9 < info['explained'] <= 1.0
    assert info['field_fit_rms_mm'] < 1.0
    assert res.model.regressor.head[-1].out_features == 4    # the head predicts the code
    pred = load_run_predictor(tmp_path / 'r').predict(val.spectra)
    np.testing.assert_allclose(pred[:, 0], 0.0, atol=1e-6)         # still a clamped fiber
    out = export_onnx(tmp_path / 'r', tmp_path / 'm.onnx')
    assert parity_mm(res.model, out, val.spectra) <= 1e-3
    np.testing.assert_allclose(ShapeModel(out).predict(val.spectra), pred, atol=1e-6)
    proto = onnx.load(str(out))
    arch = json.loads({p.key: p.value for p in proto.metadata_props}['edgefbg.architecture'])
    assert arch['curvature'] == {'stations': 9, 'segments': 60, 'prior': 'pca', 'components': 4}
    weight, _ = head_layer(proto)                # calibrate's head correction finds the head
    assert 'head' in weight and 'prior' not in weight
    assert model_file.check_model(out) == []


@pytest.mark.slow
def test_a_station_head_continued_under_a_prior_starts_as_its_projection(tmp_path):
    cfg, train, val = _tiny_curvature(epochs=1)
    fit(cfg, train, val, run_dir=tmp_path / 'src', progress=False)
    src = export_onnx(tmp_path / 'src', tmp_path / 'src.onnx')
    want = ShapeModel(src).predict(val.spectra)

    def start(components):
        again = dataclasses.replace(cfg, init_from=str(src),
                                    curvature=CurvatureConfig(prior='pca', components=components))
        trainer = Trainer(again, train, val)
        return trainer, error_mm(trainer)

    def error_mm(trainer):
        net = ShapeNet(trainer.task.regressor(), trainer.in_scale, trainer.out_scale).eval()
        with torch.no_grad():
            return np.abs(net(torch.as_tensor(val.spectra)).numpy() - want).max() * 1e3

    full, err_full = start(18)                     # every station direction kept: the source
    assert not full.info['init_from']['not_fitting']
    assert err_full < 0.05
    short, err_short = start(2)                    # two ways kept: near it, not at it
    with torch.no_grad():                          # a zero code: the prior's mean shape
        for p in short.task.regressor().head[-1].parameters():
            p.zero_()
    assert err_full < err_short < 0.5 * error_mm(short)
