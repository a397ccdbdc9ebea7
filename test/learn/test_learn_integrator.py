"""The curvature target space: the integrator inside the graph is exact, and exports."""

import json

import numpy as np
import onnx
import pytest
import torch
from helpers_learn import arc_points, synthetic_dataset

from edgefbg_ros.geometry import integrate_bishop
from edgefbg_ros.learn import export_onnx, fit, load_run_predictor, preset
from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
from edgefbg_ros.learn.export import parity, parity_mm
from edgefbg_ros.learn.integrator import CurvatureDecoder, arc_transforms
from edgefbg_ros.learn.scaling import TargetScaling
from edgefbg_ros.learn.train_config import CurvatureConfig
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim.shapes import markers_from_kappa
from edgefbg_ros.sim.twin_config import FiberConfig, MocapConfig

EVEN = np.arange(21) * 0.015          # markers on every 3rd of 60 segments over 0.3 m


def _decoder(marker_s=EVEN, stations=9, segments=60, scale=1.0):
    dec = CurvatureDecoder(CurvatureConfig(stations, segments)).double()
    return dec.set_geometry(marker_s, scale)


def _run(dec, y):
    """Decoder output as markers [N, 21, 3] in m."""
    with torch.no_grad():
        return dec(y).reshape(len(y), 21, 3).numpy() / 1e3


def _constant(dec, k1, k2, n=1):
    """Head outputs for a constant curvature (k1, k2) 1/m at every station."""
    y = np.tile([k1, k2], dec.stations) / float(dec.kappa_scale)
    return torch.as_tensor(np.tile(y, (n, 1)), dtype=torch.float64)


def test_straight_fiber_gives_a_straight_line():
    uneven = np.r_[0.0, np.cumsum(np.linspace(0.012, 0.019, 20))]
    dec = _decoder(uneven)
    out = _run(dec, torch.zeros(3, dec.inputs, dtype=torch.float64))
    want = np.stack([uneven, np.zeros(21), np.zeros(21)], -1)
    np.testing.assert_allclose(out, np.broadcast_to(want, out.shape), atol=1e-9)


@pytest.mark.parametrize('k1, k2', [(10.0, 0.0), (-3.0, 25.0), (1e-4, 0.0), (44.0, -12.0)])
def test_constant_curvature_gives_an_exact_arc(k1, k2):
    uneven = np.r_[0.0, np.cumsum(np.linspace(0.019, 0.012, 20))]
    dec = _decoder(uneven, scale=7.5)
    out = _run(dec, _constant(dec, k1, k2))[0]
    k = np.hypot(k1, k2)
    phi = np.arctan2(k2, k1)
    want = np.stack([np.sin(k * uneven) / k, (1 - np.cos(k * uneven)) / k * np.cos(phi),
                     (1 - np.cos(k * uneven)) / k * np.sin(phi)], -1)
    np.testing.assert_allclose(out, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(out[-1]), 2 / k * abs(np.sin(k * uneven[-1] / 2)),
                               rtol=1e-9)


def test_identity_with_the_numpy_integrator_and_the_twins_markers():
    rng = np.random.default_rng(0)
    dec = _decoder(scale=8.0)
    y = torch.as_tensor(rng.normal(0, 1.5, (5, dec.inputs)))
    kappa = dec.curvature(y).detach().numpy()
    out = _run(dec, y)
    np.testing.assert_allclose(out, integrate_bishop(kappa, 0.005)[:, ::3], atol=1e-12)
    # offsets along N2 relative to the base marker: the twin's marker model, exactly
    fib, mc = FiberConfig(), MocapConfig()
    with torch.no_grad():
        dec.offset[:, 1] = mc.marker_offset
    out = _run(dec, y)
    np.testing.assert_allclose(out, markers_from_kappa(kappa, fib, mc)[0], atol=1e-12)
    # a base rotation turns the whole fiber about the clamp
    with torch.no_grad():
        dec.base_rotvec.copy_(torch.tensor([0.0, 0.0, np.pi / 2], dtype=torch.float64))
    turned = _run(dec, y)
    np.testing.assert_allclose(turned[..., 0], -out[..., 1], atol=1e-12)
    np.testing.assert_allclose(turned[..., 1], out[..., 0], atol=1e-12)


def test_arc_transforms_are_smooth_across_the_series_branch():
    ds = 0.005
    k = torch.tensor([[3.99, 0.0], [4.01, 0.0]], dtype=torch.float64)  # 0.02 rad either side
    rot, chord = arc_transforms(k, ds)
    np.testing.assert_allclose(chord[1, 1] / chord[0, 1], (4.01 / 3.99), rtol=1e-6)
    assert torch.allclose(rot @ rot.transpose(-1, -2), torch.eye(3, dtype=torch.float64))
    z = torch.zeros(2, 9 * 2, requires_grad=True)
    CurvatureDecoder(CurvatureConfig()).set_geometry(EVEN, 5.0)(z).sum().backward()
    assert torch.isfinite(z.grad).all() and z.grad.abs().sum() > 0


def test_geometry_is_estimated_from_the_training_markers():
    rng = np.random.default_rng(1)
    pts = arc_points(rng.uniform(2, 12, 400), rng.uniform(-3, 3, 400))
    dec = CurvatureDecoder.fitted(pts, CurvatureConfig())
    np.testing.assert_allclose(dec.remainder[-1] + dec.node[-1] * dec.ds, 0.3, rtol=1e-3)
    assert 2.0 < float(dec.kappa_scale) < 12.0
    with pytest.raises(ValueError, match='marker arc positions'):
        CurvatureDecoder.fitted(np.full((3, 21, 3), np.nan), CurvatureConfig())
    scaling = TargetScaling('curvature_bishop').fit(pts)
    assert not scaling.cumulative
    np.testing.assert_allclose(scaling.inverse(scaling.transform(pts)), pts, atol=1e-12)
    np.testing.assert_allclose(scaling.transform(pts), 1e3 * pts, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize('config', ['tiny', 'tiny_siamese'])
def test_curvature_target_trains_exports_and_matches_onnx(tmp_path, config):
    ds = synthetic_dataset(300, 4, seed=3)
    train, val = ds.subset(np.arange(240)), ds.subset(np.arange(240, 300))
    cfg = preset(config)
    cfg.epochs, cfg.target_scaling = 2, 'curvature_bishop'
    res = fit(cfg, train, val, run_dir=tmp_path / 'r', progress=False)
    assert np.isfinite(res.best_val_rmse_mm)
    pred = load_run_predictor(tmp_path / 'r').predict(val.spectra)
    # every prediction is an inextensible fiber clamped at the origin
    np.testing.assert_allclose(pred[:, 0], 0.0, atol=1e-6)
    gaps = np.linalg.norm(np.diff(pred, axis=1), axis=-1)
    assert np.abs(gaps - gaps.mean(0)).max() < 1e-3
    out = export_onnx(tmp_path / 'r', tmp_path / 'm.onnx')
    assert parity_mm(res.model, out, val.spectra) <= 1e-3
    arch = json.loads(ShapeModel(out).metadata['architecture'])
    assert arch['curvature'] == {'stations': cfg.curvature.stations,
                                 'segments': cfg.curvature.segments}
    # calibrate runs the exported graph in torch (every operator of the integrator) and
    # differentiates through it
    x = torch.from_numpy(val.spectra[:16].astype(np.float32)).requires_grad_()
    got = OnnxGraph(onnx.load(str(out)))(x)
    want = ShapeModel(out).predict(val.spectra[:16])
    assert np.abs(got.detach().numpy() - want).max() < 1e-6
    got.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0
    good = parity(res.model, out, val.spectra)
    assert good.ok and 0.0 < good.fp32_noise_mm < good.bound_mm
    with torch.no_grad():                         # a graph that is not this model's
        for p in res.model.parameters():
            p.mul_(1.01)
    bad = parity(res.model, out, val.spectra)
    assert not bad.ok and bad.ort_mm > 10 * bad.bound_mm
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta['edgefbg.target_scaling'] == 'curvature_bishop'
    assert json.loads(meta['edgefbg.architecture'])['model'] == cfg.model
