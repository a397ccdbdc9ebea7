"""A model of the recent past (docs/design.md §4): the causal filter, chunks of recordings,
training, export with the state ``state_past``, and onnxruntime stepping it frame by frame as
the node does."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from helpers_contract import assert_honours_contract
from helpers_learn import synthetic_dataset, twisted

from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.learn import export_onnx, fit, load_run_predictor, preset
from edgefbg_ros.learn.export import parity_mm
from edgefbg_ros.learn.init_source import config_from_source
from edgefbg_ros.learn.sequences import chunk_index, predict_dataset, predict_runs
from edgefbg_ros.learn.temporal import CausalFeatureFilter, TemporalRegressor
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.runs import recording_runs
from edgefbg_ros.sim import simulate_dataset

SHIPPED = Path(__file__).resolve().parents[2] / 'models' / 'edgefbg_cnn.onnx'


def test_filter_over_a_chunk_equals_stepping_it_from_a_zero_state():
    torch.manual_seed(0)
    filt = CausalFeatureFilter(5, 4)
    with torch.no_grad():
        filt.weight.normal_()
    x = torch.randn(2, 9, 5)
    whole = filt(x)
    state = torch.zeros(2, 3, 6)
    steps = []
    for t in range(9):
        g, state = filt.step(x[:, t], state)
        steps.append(g)
    torch.testing.assert_close(torch.stack(steps, 1), whole, rtol=1e-5, atol=1e-5)
    # a missing past is the current frame repeated: the first output is sum(w) * x_0
    torch.testing.assert_close(whole[:, 0], x[:, 0] * filt.weight.sum(1), rtol=1e-5, atol=1e-5)
    # and the identity at the start
    fresh = CausalFeatureFilter(5, 4)
    torch.testing.assert_close(fresh(x), x)


def test_runs_cut_recordings_at_gaps_and_chunks_cover_every_sample_once():
    keys = np.array([0, 0, 0, 1, 1, 0, 0])
    stamps = np.array([0, 10, 20, 0, 10, 200, 210]) * 1_000_000      # ms -> ns
    runs = recording_runs(keys, stamps, reset_after_ms=50)
    assert [r.tolist() for r in runs] == [[0, 1, 2], [5, 6], [3, 4]]
    assert [r.tolist() for r in recording_runs(keys, stamps, 500)] == [[0, 1, 2, 5, 6], [3, 4]]
    long = [np.arange(100, 170)]
    idx = chunk_index(long, 16, np.random.default_rng(1))
    real = idx[idx >= 0]
    assert sorted(real.tolist()) == list(range(100, 170))
    for row in idx:                                   # consecutive frames, padding at the end
        r = row[row >= 0]
        assert (np.diff(r) == 1).all() and (row[len(r):] == -1).all()


def test_recordings_sharing_ids_and_stamps_are_refused_not_cut_into_single_frames():
    """Two files simulated with the same seed and setups under two presets hold the same
    recording ids and stamps: their runs would be one frame long (a stamp step of 0 is a
    gap), so a model of the recent past would train with no past (docs/design.md §4)."""
    from edgefbg_ros.data.dataset.arrays import concat_datasets, dataset_from_arrays
    from edgefbg_ros.errors import DatasetError
    from edgefbg_ros.learn.sequences import dataset_runs
    paper, smooth = (dataset_from_arrays(simulate_dataset(p, sessions=1, seconds=0.2, seed=8,
                                                          setups=2)) for p in ('paper', 'smooth'))
    assert [len(r) for r in dataset_runs(paper, 50.0)] == [20, 20]
    with pytest.raises(DatasetError, match='share a recording .* and a stamp'):
        dataset_runs(concat_datasets([paper, smooth]), 50.0)
    other = dataset_from_arrays(simulate_dataset('smooth', sessions=1, seconds=0.2, seed=9,
                                                 setups=2))
    assert [len(r) for r in dataset_runs(concat_datasets([paper, other]), 50.0)] == [20] * 4


def test_predict_runs_in_segments_equals_the_runs_processed_whole():
    torch.manual_seed(1)
    filt = CausalFeatureFilter(3, 5)
    with torch.no_grad():
        filt.weight.normal_()
    x = torch.randn(60, 3)
    runs = [np.arange(0, 37), np.arange(37, 60)[::-1].copy()[::-1].copy()]
    got = predict_runs(filt, x, runs, past=4, segment=8, batch=3)
    for run in runs:
        torch.testing.assert_close(got[torch.as_tensor(run)], filt(x[run][None])[0])


@pytest.fixture(scope='module')
def recordings(tmp_path_factory):
    arrays = simulate_dataset('paper', sessions=3, seconds=1.5, seed=3)
    return save_dataset(tmp_path_factory.mktemp('data') / 'tiny.npz', arrays)


@pytest.mark.slow
def test_train_export_and_step_the_state_like_the_node(tmp_path, recordings):
    from edgefbg_ros.data.dataset.load import load_dataset
    ds = load_dataset(recordings)
    s = split_indices(ds, 'sessions', seed=0)
    train, val, test = (ds.subset(p) for p in (s.train, s.val, s.test))
    cfg, _ = config_from_source(SHIPPED)         # the shipped curvature network, continued
    cfg.init_from, cfg.epochs = str(SHIPPED), 1
    cfg.temporal = dataclasses.replace(cfg.temporal, frames=6, chunk=16)
    res = fit(cfg, train, val, run_dir=tmp_path / 'run', progress=False)
    assert isinstance(res.model.regressor, TemporalRegressor)
    assert res.info['runs'] == {'train': 1, 'val': 1}
    assert res.model.regressor.temporal.weight[:, :-1].abs().max() > 0     # it learned a past
    with torch.no_grad():                     # an epoch moves it little: a plain average
        res.model.regressor.temporal.weight.fill_(1 / 6)

    onnx_path = export_onnx(res, tmp_path / 'temporal.onnx')
    sess = ort.InferenceSession(str(onnx_path), providers=['CPUExecutionProvider'])
    meta = sess.get_modelmeta().custom_metadata_map
    assert json.loads(meta['edgefbg.state']) == [{'name': 'state_past', 'reset_after_ms': 50.0}]
    assert [i.name for i in sess.get_inputs()] == ['spectra', 'state_past']
    assert [o.name for o in sess.get_outputs()] == ['points', 'state_past_out']
    past, dim = res.model.regressor.state_shape
    assert sess.get_inputs()[1].shape[1:] == [past, dim] == [5, res.model.regressor.features.dim
                                                             + 1]
    assert parity_mm(res.model, onnx_path, test.spectra[:64]) <= 1e-3    # each sample alone

    # onnxruntime, one frame at a time from a zero state, equals the chunked torch predictions
    want = predict_dataset(res.model, test)
    order = np.argsort(test.stamp_ns)
    state = np.zeros((1, past, dim), np.float32)
    got = np.zeros_like(want)
    for i in order:
        y, state = sess.run(None, {'spectra': test.spectra[i:i + 1], 'state_past': state})
        got[i] = y[0]
    assert np.abs(got - want).max() * 1e3 < 1e-2
    # the state is live: a past unlike the zeros of a reset moves the shape
    rng = np.random.default_rng(0)
    other = rng.normal(0, 1, (1, past, dim)).astype(np.float32)
    other[..., -1] = 1.0
    one = test.spectra[:1]
    fresh = sess.run(['points'], {'spectra': one, 'state_past': np.zeros_like(other)})[0]
    carried = sess.run(['points'], {'spectra': one, 'state_past': other})[0]
    assert np.abs(carried - fresh).max() * 1e3 > 0.1

    run = load_run_predictor(tmp_path / 'run')
    assert run.is_stateful
    keys = np.stack([test.sensor, test.setup, test.session], 1)
    mixed = np.random.default_rng(2).permutation(len(test))      # any sample order
    got = run.predict_recordings(test.spectra[mixed], keys[mixed], test.stamp_ns[mixed])
    np.testing.assert_allclose(got, predict_dataset(run.model, test)[mixed], atol=1e-6)
    assert_honours_contract('model', onnx_path)

    _calibrate_and_uncertainty_run_it_along_recordings(onnx_path, recordings, tmp_path)


def _calibrate_and_uncertainty_run_it_along_recordings(onnx_path, recordings, tmp_path):
    """The verbs that rewrite a file run a state model as ``evaluate`` does (docs/design.md §8).

    A day whose fiber sits twisted in its tube (the model's own output with its station
    curvature turned by a known frame, 11.5° at the base, 2.9° at the tip, run along the
    recordings): the frame correction finds it and the written file keeps its state. The
    sigma's features are each frame's with its past: the file's sigma, stepped by the
    runtime, is the fitted map of them.
    """
    from edgefbg_ros.data.dataset.load import load_dataset
    from edgefbg_ros.learn.calibrate.fit import (
        CalibrationConfig,
        Frames,
        calibrate_file,
        predict_points,
    )
    from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
    from edgefbg_ros.learn.graph_layers import state_reset_ms
    from edgefbg_ros.learn.uncertainty import (
        UncertaintyConfig,
        features_and_points,
        uncertainty_file,
    )
    base = onnx.load(str(onnx_path))
    turned = twisted(onnx_path, tmp_path / 'turned.onnx')
    day = load_dataset(recordings)
    keys, stamps = day.recording_keys(), day.stamp_ns
    day.points[:] = ShapeModel(turned).predict_recordings(day.spectra, keys, stamps)
    # the graph in torch, each frame with its window of past frames, is the file stepped along
    # the recordings by onnxruntime
    frames = Frames(day.spectra, day.points, keys, stamps, state_reset_ms(base))
    along = ShapeModel(onnx_path).predict_recordings(day.spectra, keys, stamps)
    assert np.abs(predict_points(OnnxGraph(base).eval(), frames) - along).max() < 1e-6
    out = tmp_path / 'adapted.onnx'
    res = calibrate_file(onnx_path, day, out, 'day', CalibrationConfig(
        correction='frame', steps=60, lr=0.06), progress=False)
    assert res.frame_deg[0] == pytest.approx(11.46, abs=1.0)
    assert res.frame_deg[1] == pytest.approx(2.86, abs=1.0)
    adapted = ShapeModel(out)
    assert adapted.is_stateful

    def tip_mm(model):
        pred = model.predict_recordings(day.spectra, keys, stamps)
        return np.median(np.linalg.norm(pred[:, -1] - day.points[:, -1], axis=-1)) * 1e3
    before = tip_mm(ShapeModel(onnx_path))
    assert before > 5.0 and tip_mm(adapted) < 0.1 * before
    assert_honours_contract('model', out)

    ds = load_dataset(recordings)
    sig = uncertainty_file(onnx_path, ds, tmp_path / 'sigma.onnx', 'new',
                           UncertaintyConfig(inputs='bend+features'))
    with_sigma = ShapeModel(tmp_path / 'sigma.onnx')
    assert with_sigma.is_stateful and with_sigma.sigma_columns == 1
    packed = with_sigma.predict_recordings(ds.spectra, ds.recording_keys(), ds.stamp_ns)
    feats, points = features_and_points(base, ds.spectra, recording=ds.recording_keys(),
                                        stamp_ns=ds.stamp_ns)
    np.testing.assert_allclose(packed[..., :3], points, atol=1e-7)
    np.testing.assert_allclose(packed[..., 3], sig.sigma(feats, points), rtol=1e-4)
    # each frame alone (its own recording) has the features of a frame without a past
    alone = features_and_points(base, ds.spectra, recording=np.arange(len(ds)),
                                stamp_ns=ds.stamp_ns)[0]
    first = [np.flatnonzero(ds.session == k)[np.argmin(ds.stamp_ns[ds.session == k])]
             for k in np.unique(ds.session)]
    np.testing.assert_allclose(alone[first], feats[first], atol=1e-5)
    assert np.abs(alone - feats).max() > 100 * np.abs(alone[first] - feats[first]).max()
    assert_honours_contract('model', tmp_path / 'sigma.onnx')


@pytest.mark.parametrize('partner_grad', [True, False])
def test_a_siamese_model_of_the_recent_past_trains_on_pairs_and_exports_its_state(
        tmp_path, partner_grad):
    """The Siamese arm on chunks: every frame paired (the pool's statistics in the run), the
    similarity head learns, and the exported arm steps its state like the chunked torch
    predictions (docs/design.md §4)."""
    ds = synthetic_dataset(600, sessions=6, seed=4)
    train, val = ds.subset(np.arange(400)), ds.subset(np.arange(400, 600))
    cfg = preset('tiny')
    cfg.model, cfg.epochs, cfg.batch_size = 'siamese', 2, 32
    cfg.siamese.partner_grad = partner_grad
    cfg.temporal = dataclasses.replace(cfg.temporal, frames=3, chunk=8)
    res = fit(cfg, train, val, run_dir=tmp_path / 'run', progress=False)
    arm = res.model.regressor
    assert isinstance(arm, TemporalRegressor)
    assert res.info['runs'] == {'train': 4, 'val': 2} and res.info['pairs']['genuine_per_sample']
    assert all(np.isfinite(h['val_loss']) for h in res.history)
    assert arm.temporal.weight[:, :-1].abs().max() > 0                     # it learned a past
    onnx_path = export_onnx(res, tmp_path / 'siamese_temporal.onnx')
    sess = ort.InferenceSession(str(onnx_path), providers=['CPUExecutionProvider'])
    assert [i.name for i in sess.get_inputs()] == ['spectra', 'state_past']
    want = predict_dataset(res.model, val)
    state = np.zeros((1, *arm.state_shape), np.float32)
    got = np.zeros_like(want)
    for i in np.argsort(val.stamp_ns, kind='stable'):
        if i in (0, 100):                                   # each session from a reset
            state[:] = 0.0
        y, state = sess.run(None, {'spectra': val.spectra[i:i + 1], 'state_past': state})
        got[i] = y[0]
    assert np.abs(got - want).max() * 1e3 < 1e-2
    assert_honours_contract('model', onnx_path)
