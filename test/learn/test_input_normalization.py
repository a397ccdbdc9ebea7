"""Per-frame input normalization (``input_normalization: frame``, runtime/normalization.py,
docs/design.md §4): a day that multiplies every bin alike (source power, connector loss) gives
the same scaled input and the same shape, in numpy, torch, the exported graph, calibrate's
torch run of that graph and the input score; files without it read as before."""

import dataclasses
import json

import numpy as np
import onnx
import pytest
import torch
from helpers_contract import assert_honours_contract

from edgefbg_ros.checks.model_file import metadata_violations
from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.learn import fit, preset
from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
from edgefbg_ros.learn.export import frame_reference_of, parity_mm
from edgefbg_ros.learn.init_source import config_from_source, exported_input_scaling
from edgefbg_ros.learn.network import InputScaler
from edgefbg_ros.learn.run_predictor import load_shape_model
from edgefbg_ros.learn.scaling import InputScaling
from edgefbg_ros.learn.train_config import load_config
from edgefbg_ros.learn.trainer import Trainer
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.normalization import FRAME_FLOOR, frame_normalized
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset


def test_a_common_gain_cancels_and_a_dark_frame_is_not_amplified():
    rng = np.random.default_rng(0)
    x = rng.uniform(100.0, 2000.0, (40, 3, 125))
    s = InputScaling('zscore_multi', normalization='frame').fit(x)
    assert s.frame_reference == pytest.approx(x.mean())
    np.testing.assert_allclose(s.transform(1.1 * x), s.transform(x), atol=1e-5)
    np.testing.assert_allclose(s.normalized(x).mean(axis=-1), s.frame_reference)
    # the whitening is the normalized spectra's: identity covariance there
    z = s.transform(x).reshape(-1, 125).astype(np.float64)
    assert np.abs(np.cov(z, rowvar=False) - np.eye(125)).max() < 0.2
    # without it a brighter day moves the scaled input
    plain = InputScaling('zscore_multi').fit(x)
    assert np.abs(plain.transform(1.1 * x) - plain.transform(x)).max() > 0.1
    # a dark frame (read noise around 0 counts) is scaled by at most 1 / FRAME_FLOOR
    dark = rng.normal(0.0, 3.0, (125,))
    assert np.abs(frame_normalized(dark, 1000.0)).max() <= np.abs(dark).max() / FRAME_FLOOR
    # the state round-trips, and one without a frame reference is the paper's raw counts
    back = InputScaling.from_state('zscore_multi', s.state())
    assert (back.normalization, back.frame_reference) == ('frame', s.frame_reference)
    assert InputScaling.from_state('zscore_multi', plain.state()).normalization == 'none'
    t = InputScaler(s)(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(t, s.transform(x), atol=2e-3)
    with pytest.raises(ValueError, match='unknown input normalization'):
        InputScaling('zscore1d', normalization='plane')
    with pytest.raises(ValueError, match='mean count is not positive'):
        InputScaling('zscore1d', normalization='frame').fit(np.zeros((4, 3, 125)))


@pytest.fixture(scope='module')
def normalized_model(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('norm')
    data = save_dataset(tmp / 'tiny.npz', simulate_dataset('paper', sessions=3, seconds=1.5,
                                                           seed=3))
    ds = load_dataset(data)
    s = split_indices(ds, 'sessions', seed=0)
    cfg = preset('tiny')
    cfg.epochs, cfg.input_scaling, cfg.input_normalization = 1, 'zscore_multi', 'frame'
    cfg.target_scaling, cfg.curvature.stations = 'curvature_bishop', 5
    fit(cfg, ds.subset(s.train), ds.subset(s.val), run_dir=tmp / 'run', progress=False)
    return tmp, data, ds.subset(s.train), ds.subset(s.val), ds.subset(s.test)


@pytest.mark.slow
def test_the_exported_graph_normalizes_and_every_runtime_agrees(normalized_model, capsys):
    tmp, data, train, val, test = normalized_model
    out = tmp / 'model.onnx'
    assert edgefbg(['export', str(tmp / 'run'), '-o', str(out), '--training-data',
                    str(data)]) == 0
    model, cfg = load_shape_model(tmp / 'run')
    assert cfg.input_normalization == 'frame'
    assert parity_mm(model, out, test.spectra) <= 1e-3
    proto = onnx.load(str(out))
    meta = {p.key.removeprefix('edgefbg.'): p.value for p in proto.metadata_props}
    assert meta['input_normalization'] == 'frame'
    assert not metadata_violations({'edgefbg.' + k: v for k, v in meta.items()})
    ort = ShapeModel(out)
    x = test.spectra[:64]
    # the brighter day's shape is the same shape (fp32 rounding of the division aside)
    np.testing.assert_allclose(ort.predict(1.1 * x), ort.predict(x), atol=2e-5)
    # calibrate's torch run of the graph (ReduceMean, Max) is the file's
    with torch.no_grad():
        graph = OnnxGraph(proto)(torch.as_tensor(x, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(graph, ort.predict(x), atol=2e-5)
    # the file's scaling reads back for --init-from and calibrate
    back = exported_input_scaling(proto)
    assert back.normalization == 'frame'
    assert back.frame_reference == pytest.approx(frame_reference_of(tmp / 'run'), rel=1e-6)
    assert frame_reference_of(out) == pytest.approx(back.frame_reference, rel=1e-6)
    # the input score reads what the model reads: a brighter day is not unlike training
    score = InputScore.from_metadata(ort.metadata)
    assert score.frame_reference == pytest.approx(back.frame_reference, rel=1e-6)
    assert 'normalized per frame' in json.loads(meta['input_score'])['input']
    np.testing.assert_allclose(score.score(1.1 * x), score.score(x), rtol=1e-4)
    np.testing.assert_allclose([score.frame(f) for f in 1.1 * x[:5]], score.score(x[:5]),
                               rtol=1e-4)
    assert_honours_contract('model', out, data)
    # --init-from the file: its normalization is the config's, and the scaling is adopted
    got, _ = config_from_source(out)
    assert got.input_normalization == 'frame'
    src = dataclasses.replace(got, init_from=str(out), epochs=1)
    assert Trainer(src, train, val).in_scale.normalization == 'frame'
    capsys.readouterr()
    other = Trainer(dataclasses.replace(src, input_normalization='none'), train, val)
    assert other.in_scale.normalization == 'none'
    assert 'input_normalization: frame' in capsys.readouterr().err
    # the command line sets both input-scaling choices of a continued model
    assert edgefbg(['train', '--data', str(data), '--init-from', str(out), '--init-scaling',
                    'refit', '--input-normalization', 'none', '--input-noise-floor', '2',
                    '--epochs', '1', '--no-progress', '-o', str(tmp / 'cli')]) == 0
    cli = load_config(tmp / 'cli' / 'config.yaml')
    assert (cli.input_normalization, cli.input_noise_floor) == ('none', 2.0)
    # a file whose normalization is unknown, or frame without its reference, is refused
    bad = {'edgefbg.' + k: v for k, v in meta.items()}
    bad['edgefbg.input_normalization'] = 'plane'
    assert any('input_normalization' in v for v in metadata_violations(bad))
    proto.graph.initializer.remove(next(i for i in proto.graph.initializer
                                        if i.name == 'scale_in.frame_reference'))
    assert exported_input_scaling(proto) is None


def test_a_file_without_the_key_has_no_normalization():
    proto = onnx.load('models/edgefbg_siamese.onnx')
    assert 'edgefbg.input_normalization' not in {p.key for p in proto.metadata_props}
    assert exported_input_scaling(proto).normalization == 'none'
    assert config_from_source('models/edgefbg_siamese.onnx')[0].input_normalization == 'none'
    assert InputScore.from_metadata(ShapeModel('models/edgefbg_siamese.onnx').metadata
                                    ).frame_reference is None
