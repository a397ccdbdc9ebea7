"""``edgefbg calibrate``: the ONNX graph in torch, the input correction, the adapted file."""

import copy
import json
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from helpers_contract import run_referee
from helpers_learn import twisted
from helpers_onnx import DEFAULT_METADATA, build_dummy_model, dummy_points
from onnx import TensorProto, helper, numpy_helper

from edgefbg_ros.cli import main
from edgefbg_ros.contract import METADATA_PREFIX
from edgefbg_ros.data.dataset.load import Dataset, load_dataset, save_dataset
from edgefbg_ros.learn.calibrate.corrections import (
    Correction,
    InputCorrection,
    head_layer,
    input_bin_scale,
    resolve,
    weight_layers,
    with_initializers,
)
from edgefbg_ros.learn.calibrate.fit import CalibrationConfig, calibrate_file, select_seconds
from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
from edgefbg_ros.learn.init_source import exported_input_scaling
from edgefbg_ros.learn.scaling import InputScaling
from edgefbg_ros.runtime.health import unrecovered_calibration
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

REPO = Path(__file__).resolve().parents[2]


def _spectra_to_points(nodes, inits) -> onnx.ModelProto:
    """A model of ``nodes`` from ``spectra [N, 3, 125]`` to ``points [N, 21, 3]``."""
    graph = helper.make_graph(
        nodes, 'test', [helper.make_tensor_value_info('spectra', TensorProto.FLOAT,
                                                      ['N', 3, 125])],
        [helper.make_tensor_value_info('points', TensorProto.FLOAT, ['N', 21, 3])], inits)
    return helper.make_model(graph, opset_imports=[helper.make_opsetid('', 17)])


@pytest.mark.parametrize('name', ['edgefbg_cnn.onnx', 'edgefbg_siamese.onnx'])
def test_onnx_graph_in_torch_matches_onnxruntime(name):
    path = REPO / 'models' / name
    x = simulate_dataset('paper', sessions=1, seconds=0.05, seed=9)['spectra']
    with torch.no_grad():
        got = OnnxGraph(onnx.load(str(path)))(torch.from_numpy(x)).numpy()
    want = ort.InferenceSession(str(path), providers=['CPUExecutionProvider']).run(
        None, {'spectra': x})[0]
    assert got.shape == want.shape == (len(x), 21, 3)
    assert np.abs(got - want).max() < 1e-6


def test_same_padded_conv_and_odd_kernels_match_onnxruntime(tmp_path):
    """torch.onnx writes odd-kernel 'same' convolutions as auto_pad=SAME_UPPER (tiny nets)."""
    rng = np.random.default_rng(4)
    inits = [numpy_helper.from_array(rng.normal(0, 1e-4, (4, 3, 5)).astype(np.float32), 'w'),
             numpy_helper.from_array(rng.normal(0, 1e-2, (63, 4 * 63)).astype(np.float32), 'g'),
             numpy_helper.from_array(np.array([-1, 21, 3], np.int64), 'shape')]
    nodes = [helper.make_node('Conv', ['spectra', 'w'], ['c'], auto_pad='SAME_UPPER',
                              kernel_shape=[5], strides=[2]),
             helper.make_node('Flatten', ['c'], ['f']),
             helper.make_node('Gemm', ['f', 'g'], ['h'], transB=1),
             helper.make_node('Reshape', ['h', 'shape'], ['points'])]
    model = _spectra_to_points(nodes, inits)
    x = rng.uniform(100, 40000, (3, 3, 125)).astype(np.float32)
    want = ort.InferenceSession(model.SerializeToString(),
                                providers=['CPUExecutionProvider']).run(None, {'spectra': x})[0]
    with torch.no_grad():
        got = OnnxGraph(model)(torch.from_numpy(x)).numpy()
    assert got.shape == want.shape and np.abs(got - want).max() < 1e-5


@pytest.fixture(scope='module')
def shifted(tmp_path_factory):
    """A recording of a 'new setup': every line scaled by its own factor, a new continuum.

    The model is the linear dummy; its markers for the *undistorted* spectra are the truth,
    so the per-bin correction that undoes the distortion exists and is what must be found.
    """
    tmp = tmp_path_factory.mktemp('cal')
    model = build_dummy_model(tmp / 'base.onnx')
    d = simulate_dataset('paper', sessions=2, seconds=2.0, seed=4)
    clean = d['spectra']
    rng = np.random.default_rng(1)
    gain = rng.uniform(0.6, 1.5, 125).astype(np.float32)
    seen = clean * gain + 300.0
    arrays = {**{k: d[k] for k in ('wavelengths', 'stamp_ns', 'session', 'setup', 'meta')},
              'spectra': seen.astype(np.float32), 'points': dummy_points(clean)}
    data = save_dataset(tmp / 'cal.npz', arrays)
    return model, data, tmp


def _tip_mm(path, spectra, points):
    pred = ShapeModel(path).predict(spectra)
    return float(np.nanmedian(np.linalg.norm(pred[:, -1] - points[:, -1], axis=-1)) * 1e3)


@pytest.mark.slow
def test_calibration_undoes_a_shifted_setup_and_passes_the_contract(shifted):
    model, data, tmp = shifted
    out = tmp / 'adapted.onnx'
    rc = main(['calibrate', '--model', str(model), '--data', str(data), '-o', str(out),
               '--steps', '150', '--threads', '2', '--quiet'])
    assert rc == 0
    with np.load(data) as z:
        spectra, points = z['spectra'], z['points']
    before, after = _tip_mm(model, spectra, points), _tip_mm(out, spectra, points)
    assert after < 0.3 * before
    loaded = ShapeModel(out)
    meta = loaded.metadata
    cal = json.loads(meta['calibrated_on'])
    assert cal['data'] == str(data) and len(cal['hash']) == 16
    assert cal['seconds'] == pytest.approx(4.0, abs=0.05)
    assert cal['holdout_tip_median_mm']['after'] < cal['holdout_tip_median_mm']['before']
    assert meta['base_model'].startswith('base@')
    base_meta = {p.key: p.value for p in onnx.load(str(model)).metadata_props}
    assert all(meta[k.removeprefix(METADATA_PREFIX)] == v for k, v in base_meta.items())
    assert main(['check', 'model', str(out)]) == 0
    run_referee('model', out)


def _scaled_linear_model(path, clean, kind='zscore_multi'):
    """A linear model behind the exporter's input scaling (``scale_in``) of ``kind``, fitted
    on ``clean`` spectra; returns (path, its markers for ``clean``)."""
    scaling = InputScaling(kind).fit(clean)
    rng = np.random.default_rng(2)
    weights = rng.normal(0.0, 3e-4, (3 * 125, 63)).astype(np.float32)
    weights[:, :3] = 0.0                                       # the clamped base marker
    line = np.zeros((21, 3), np.float32)
    line[:, 2] = np.linspace(0.0, 0.3, 21)
    inits = [numpy_helper.from_array(scaling.mean.astype(np.float32), 'scale_in.mean'),
             numpy_helper.from_array(scaling.matrix.T.astype(np.float32), 'scale_in.matrix_t'),
             numpy_helper.from_array(np.array([-1, 375], np.int64), 'flat'),
             numpy_helper.from_array(weights, 'A'),
             numpy_helper.from_array(line.reshape(63), 'b'),
             numpy_helper.from_array(np.array([-1, 21, 3], np.int64), 'out')]
    nodes = [helper.make_node('Sub', ['spectra', 'scale_in.mean'], ['centred']),
             helper.make_node('MatMul', ['centred', 'scale_in.matrix_t'], ['z']),
             helper.make_node('Reshape', ['z', 'flat'], ['zf']),
             helper.make_node('MatMul', ['zf', 'A'], ['za']),
             helper.make_node('Add', ['za', 'b'], ['p']),
             helper.make_node('Reshape', ['p', 'out'], ['points'])]
    model = _spectra_to_points(nodes, inits)
    model.ir_version = 8
    helper.set_model_props(model, {f'{METADATA_PREFIX}{k}': v for k, v in
                                   {**DEFAULT_METADATA, 'input_scaling': kind}.items()})
    onnx.save(model, str(path))
    return path, ShapeModel(path).predict(clean)


@pytest.mark.parametrize('kind', ['zscore1d', 'zscore_multi'])
def test_an_input_correction_step_moves_what_the_network_sees_alike_in_every_bin(kind, shifted,
                                                                               tmp_path):
    """A step ``d`` of a bin's offset moves the scaled input by ``d``, of its log gain by
    ``d x / scale``, for either scaling kind. In raw counts a whitening model (every bin >10x
    as sensitive as when z-scored, up to hundreds of times for the whitening CNN
    ``multi_scratch`` of 2026-12-18) saw that much larger steps, which left that CNN at its
    uncalibrated error on most new setups (b007ac4)."""
    ds = load_dataset(shifted[1])
    model, _ = _scaled_linear_model(tmp_path / 'm.onnx', ds.spectra, kind)
    proto = onnx.load(str(model))
    scaling = exported_input_scaling(proto)
    scale = float(ds.spectra.std())
    if kind == 'zscore_multi':
        assert input_bin_scale(proto).max() < 0.1 * scale
    x = torch.from_numpy(ds.spectra[:50].astype(np.float64))   # steps below float32 counts
    corr = InputCorrection(scale, input_bin_scale(proto))
    z0 = scaling.transform(x.numpy())
    d = 1e-3
    for part in ('offset', 'log_gain'):
        moved = []
        for b in (3, 40, 62, 100):
            with torch.no_grad():
                getattr(corr, part).zero_()
                getattr(corr, part)[b] = d
                dz = scaling.transform(corr(x).numpy()) - z0
            unit = d if part == 'offset' else d * x[:, :, b].numpy().astype(np.float64) / scale
            moved.append(np.linalg.norm(dz, axis=-1) / unit)
        assert np.allclose(moved, 1.0, rtol=0.02), (part, np.round(moved, 3))
        with torch.no_grad():
            getattr(corr, part).zero_()


def test_max_seconds_uses_the_start_of_the_recording(shifted, tmp_path):
    model, data, _ = shifted

    ds = load_dataset(data)
    idx, seconds = select_seconds(ds, 1.5)
    assert seconds == pytest.approx(1.5, abs=0.011) and len(idx) == 150
    first = ds.session[np.argmin(ds.stamp_ns)]
    assert (ds.session[idx] == first).all() and np.all(np.diff(ds.stamp_ns[idx]) > 0)
    res = calibrate_file(model, ds, tmp_path / 'a.onnx', 'x',
                         CalibrationConfig(max_seconds=1.5, steps=5), progress=False)
    # the second before the tail is in neither part (at most a tenth of the fit part)
    assert res.gap_samples == 12 and res.fit_samples + res.gap_samples + res.holdout_samples == 150
    cal = json.loads(ShapeModel(tmp_path / 'a.onnx').metadata['calibrated_on'])
    assert cal['holdout_gap_samples'] == 12 and cal['fit_samples'] == res.fit_samples


def test_bad_input_is_one_line_and_exit_2(shifted, tmp_path, capsys):
    model, data, _ = shifted
    out = str(tmp_path / 'x.onnx')
    assert main(['calibrate', '--model', str(tmp_path / 'none.onnx'), '--data', str(data),
                 '-o', out]) == 2
    assert main(['calibrate', '--model', str(model), '--data', str(data), '-o', out,
                 '--max-seconds', '0.05']) == 2
    assert main(['calibrate', '--model', str(model), '--data', str(data), '-o', out,
                 '--correction', 'frame']) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 3 and all(e.startswith('edgefbg calibrate: error:') for e in err)
    assert 'none.onnx' in err[0] and 'too few' in err[1]
    assert "'frame' needs a model that predicts curvature" in err[2]
    assert not Path(out).exists()
    empty = Dataset(spectra=np.zeros((0, 3, 125), np.float32), wavelengths=np.zeros(125),
                    points=np.zeros((0, 21, 3)), stamp_ns=np.zeros(0, np.int64),
                    session=np.zeros(0, np.int32), setup=np.zeros(0, np.int32))
    with pytest.raises(ValueError, match='no consecutive samples'):
        select_seconds(empty, None)


def _marked_by(model_path, tmp_path, *, seconds, seed):
    """A twin recording whose markers are ``model_path``'s output: (arrays, points, file)."""
    d = simulate_dataset('paper', sessions=1, seconds=seconds, seed=seed)
    points = ShapeModel(model_path).predict(d['spectra'])
    arrays = {**{k: d[k] for k in ('wavelengths', 'stamp_ns', 'session', 'setup', 'meta',
                                   'spectra')}, 'points': points}
    return d, points, save_dataset(tmp_path / 'day.npz', arrays)


@pytest.mark.slow
def test_frame_calibration_finds_the_days_twist_of_a_curvature_model(tmp_path):
    """A new day whose fiber sits twisted in its tube: the markers are the shipped curvature
    model's own output with its station curvature turned by a known frame (11.5° at the
    base, 2.9° at the tip). The frame correction must find that frame, and the written file
    (onnxruntime) must reproduce the markers and load in the runtime unchanged."""
    base_path = REPO / 'models' / 'edgefbg_cnn.onnx'
    turned = twisted(base_path, tmp_path / 'turned.onnx')
    d, points, data = _marked_by(turned, tmp_path, seconds=2.0, seed=5)
    out = tmp_path / 'adapted.onnx'
    assert main(['calibrate', '--model', str(base_path), '--data', str(data), '-o', str(out),
                 '--correction', 'frame', '--steps', '60', '--lr', '0.06', '--threads', '2',
                 '--quiet']) == 0
    cal = json.loads(ShapeModel(out).metadata['calibrated_on'])
    assert cal['method'] == 'frame' and cal['fitted']['input'] is None
    assert cal['fitted']['frame_deg']['base'] == pytest.approx(11.46, abs=1.0)
    assert cal['fitted']['frame_deg']['tip'] == pytest.approx(2.86, abs=1.0)
    before = _tip_mm(base_path, d['spectra'], points)
    assert before > 5.0 and _tip_mm(out, d['spectra'], points) < 0.1 * before
    assert main(['check', 'model', str(out)]) == 0


MOTION = 'smooth'
"""The shipped models' training motion: a calibration test judges the corrections on days of
the motion the model knows, so what changes between days is the day's optics alone."""


def _recording(seconds, seed, setup):
    d = simulate_dataset(MOTION, sessions=1, seconds=seconds, seed=seed, first_setup=setup)
    return Dataset(**{k: d[k] for k in ('spectra', 'wavelengths', 'points', 'stamp_ns',
                                        'session', 'setup')})


@pytest.mark.slow
def test_bn_statistics_are_the_days_and_kept_only_where_the_tail_improves(tmp_path):
    """AdaBN on a never-seen setup's spectra. Where it helps (setup 25, 30 s, on a day whose
    source spectrum is tilted, 0.7x to 1.3x across the band: the held-out tail improves
    several-fold, measured with ``edgefbg_cnn@1b25f2e22586``; a 1.5x brighter day, which the
    z-scored ``edgefbg_cnn@1b339146dba6`` needed it for, costs a whitening model little and
    AdaBN does not help it) the written file's BatchNorms hold the statistics their inputs
    have on the fitted part under the adapted layers before them (a fixed point); where it
    hurts (the same setup as simulated: the tail gets worse; the shipped statistics, from
    400+ setups, beat one day's) calibrate drops it and the file is the shipped model. A
    recording without tip markers is refused, whatever is asked."""
    base_path = REPO / 'models' / 'edgefbg_cnn.onnx'
    shipped = {i.name: numpy_helper.to_array(i)
               for i in onnx.load(str(base_path)).graph.initializer}
    day = _recording(30.0, 41, 25)
    other = copy.deepcopy(day)                        # the same setup as simulated, untilted
    day.spectra[:] = day.spectra * np.linspace(0.7, 1.3, 125, dtype=np.float32)
    out = tmp_path / 'bn.onnx'
    res = calibrate_file(base_path, day, out, 'day', CalibrationConfig(correction='bn'),
                         progress=False)
    assert res.method == 'bn' and res.bn_tail_mm == res.after_mm < res.before_mm
    cal = json.loads(ShapeModel(out).metadata['calibrated_on'])
    assert cal['method'] == 'bn' and cal['fitted']['batchnorm_layers'] == 7
    adapted = onnx.load(str(out))
    fit = day.spectra[np.linspace(0, res.fit_samples - 1, 2000).astype(int)]
    stats = {}
    with torch.no_grad():
        OnnxGraph(adapted)(torch.from_numpy(fit), batch_statistics=stats)
    stored = {i.name: numpy_helper.to_array(i) for i in adapted.graph.initializer}
    assert len(stats) == 14
    for name, value in stats.items():
        np.testing.assert_allclose(stored[name], value.numpy(), rtol=1e-3, atol=1e-4)
    assert any(np.abs(stored[n] - shipped[n]).max() > 0.1 * np.abs(shipped[n]).max()
               for n in stats)
    assert main(['check', 'model', str(out)]) == 0

    res = calibrate_file(base_path, other, tmp_path / 'kept_out.onnx', 'other',
                         CalibrationConfig(correction='bn'), progress=False)
    assert res.bn_tail_mm > res.before_mm == res.after_mm and res.batchnorm is None
    assert res.method == 'none'
    kept_out = {i.name: numpy_helper.to_array(i)
                for i in onnx.load(str(tmp_path / 'kept_out.onnx')).graph.initializer}
    assert all(np.array_equal(kept_out[n], shipped[n]) for n in stats)

    other.points[:, -1] = np.nan
    with pytest.raises(ValueError, match='no mocap markers of the tip'):
        calibrate_file(base_path, other, tmp_path / 'x.onnx', 'x',
                       CalibrationConfig(correction='bn'), progress=False)


def test_auto_picks_what_the_model_supports_and_bad_names_are_refused(shifted):
    model, _, _ = shifted
    shipped = onnx.load(str(REPO / 'models' / 'edgefbg_cnn.onnx'))
    dummy = onnx.load(str(model))
    assert resolve(shipped, 'auto') == {Correction.INPUT, Correction.FRAME, Correction.WEIGHTS}
    assert resolve(dummy, 'auto') == {Correction.INPUT, Correction.WEIGHTS}
    assert resolve(shipped, 'frame+bn') == {Correction.FRAME, Correction.BN}
    assert resolve(shipped, 'head') == {Correction.HEAD}
    # every layer of the network, not the input scaling's matrix
    layers = weight_layers(shipped)
    assert len(layers) == 8 and layers[-1] == head_layer(shipped)
    assert all(not w.startswith('scale_in') and b is not None for w, b in layers)
    with pytest.raises(ValueError, match="give 'head' or 'weights'"):
        resolve(shipped, 'head+weights')
    with pytest.raises(ValueError, match="'head' needs a model whose last dense layer"):
        resolve(dummy, 'input+head')
    with pytest.raises(ValueError, match="'bn' needs a model with BatchNormalization"):
        resolve(dummy, 'bn')
    with pytest.raises(ValueError, match=r"unknown correction 'frame\+gain'"):
        resolve(shipped, 'frame+gain')


@pytest.mark.slow
def test_head_calibration_retrains_the_last_layer_toward_the_days_truth(tmp_path):
    """A day on which the shipped model's last dense layer is off: the markers are the
    shipped model's output, the model calibrated is the same file with that layer's weights
    and bias perturbed. ``head`` must bring the error down by far, changing that layer's
    weights and no other initializer. On the unperturbed model no step can help: the layer
    is dropped and the file keeps the shipped weights."""
    base_path = REPO / 'models' / 'edgefbg_cnn.onnx'
    base = onnx.load(str(base_path))
    weight, bias = head_layer(base)
    shipped = {i.name: numpy_helper.to_array(i) for i in base.graph.initializer}
    rng = np.random.default_rng(3)
    off = {n: shipped[n] + rng.normal(0, 0.3 * shipped[n].std(), shipped[n].shape)
           .astype(np.float32) for n in (weight, bias)}
    wrong = tmp_path / 'wrong.onnx'
    onnx.save(with_initializers(base, off), str(wrong))
    d, points, data = _marked_by(base_path, tmp_path, seconds=2.0, seed=6)
    out = tmp_path / 'adapted.onnx'
    assert main(['calibrate', '--model', str(wrong), '--data', str(data), '-o', str(out),
                 '--correction', 'head', '--steps', '50', '--threads', '2', '--quiet']) == 0
    cal = json.loads(ShapeModel(out).metadata['calibrated_on'])
    assert cal['method'] == 'head' and cal['fitted']['head'] == sorted([weight, bias])
    before = _tip_mm(wrong, d['spectra'], points)
    assert before > 5.0 and _tip_mm(out, d['spectra'], points) < 0.3 * before
    got = {i.name: numpy_helper.to_array(i) for i in onnx.load(str(out)).graph.initializer}
    assert not np.array_equal(got[weight], off[weight])
    assert all(np.array_equal(got[n], shipped[n]) for n in shipped if n not in (weight, bias))
    assert main(['check', 'model', str(out)]) == 0

    ds = load_dataset(data)
    res = calibrate_file(base_path, ds, tmp_path / 'same.onnx', 'same',
                         CalibrationConfig(correction='head', steps=25), progress=False)
    assert res.head_best_step == 0 and res.head is None and res.method == 'none'
    same = {i.name: numpy_helper.to_array(i)
            for i in onnx.load(str(tmp_path / 'same.onnx')).graph.initializer}
    assert all(np.array_equal(same[n], shipped[n]) for n in shipped)


def test_a_fine_tune_of_every_layer_recovers_a_day_the_corrections_cannot(tmp_path, capsys):
    """A day that changed the network's map itself (the markers are a perturbed copy of the
    model's output): no per-bin correction expresses it, the fine-tune of every layer
    (``weights``) does, within its compute budget, and is kept. Where the tail
    still stays above 1.5x the file's known-day figure, the output, the file and the node's
    health say the day did not recover."""
    metrics = json.dumps({'tip_mm': {'median': 1e-3, 'iqr': 0.0}})   # a card no day reaches
    base = build_dummy_model(tmp_path / 'base.onnx', metrics=metrics)
    proto = onnx.load(str(base))
    w = next(i for i in proto.graph.initializer if i.name == 'W')
    rng = np.random.default_rng(3)
    value = numpy_helper.to_array(w)
    w.CopyFrom(numpy_helper.from_array(
        (value * rng.uniform(0.0, 2.0, value.shape)).astype(np.float32), 'W'))
    changed = tmp_path / 'changed.onnx'
    onnx.save(proto, str(changed))
    d, points, data = _marked_by(changed, tmp_path, seconds=4.0, seed=5)
    day = load_dataset(data)
    alone = calibrate_file(base, day, tmp_path / 'input.onnx', 'day',
                           CalibrationConfig(correction='input'), progress=False)
    out = tmp_path / 'tuned.onnx'
    assert main(['calibrate', '--model', str(base), '--data', str(data), '-o', str(out),
                 '--correction', 'input+weights', '--compute-seconds', '20', '--threads', '2',
                 '--quiet']) == 0
    printed = capsys.readouterr()
    cal = json.loads(ShapeModel(out).metadata['calibrated_on'])
    assert cal['method'] == 'input+weights' and cal['fitted']['weights'] == 1   # its MatMul's W
    assert 0 < cal['weights_best_step'] <= cal['weights_steps'] <= 300
    assert cal['fine_tune'] == 'kept'
    tail = cal['holdout_tip_median_mm']
    assert tail['after'] < 0.5 * min(tail['before'], alone.after_mm)
    # the written file computes what calibrate scored, and a fresh recording of the day agrees
    fresh, fresh_points, _ = _marked_by(changed, tmp_path / 'fresh', seconds=2.0, seed=6)
    assert _tip_mm(out, fresh['spectra'], fresh_points) < 0.5 * _tip_mm(
        base, fresh['spectra'], fresh_points)
    # far above the (impossible) card: said, recorded, and warned about by the node's health
    assert cal['recovered'] is False and cal['known_day_tip_median_mm'] == 0.001
    assert 'the day did not recover' in printed.err
    assert unrecovered_calibration(ShapeModel(out).metadata).startswith(
        'the model is a calibration that did not recover its day')
    assert main(['check', 'model', str(out)]) == 0
    # asked for more than it can give on the tail, the same fine-tune is not kept: the file
    # is the corrections alone and says what the fine-tune reached
    strict = tmp_path / 'strict.onnx'
    res = calibrate_file(base, day, strict, 'day',
                         CalibrationConfig(correction='input+weights', weights_margin=0.99,
                                           compute_s=3.0), progress=False)
    assert res.fine_tune.startswith('not kept: the tail') and res.weights is None
    assert res.method == 'input' and res.weights_tail_mm < res.after_mm
    cal = json.loads(ShapeModel(strict).metadata['calibrated_on'])
    assert cal['fitted']['weights'] is None
    assert cal['holdout_tip_median_mm']['fine_tune'] == pytest.approx(res.weights_tail_mm,
                                                                      abs=1e-3)
    assert _tip_mm(strict, fresh['spectra'], fresh_points) == pytest.approx(
        _tip_mm(tmp_path / 'input.onnx', fresh['spectra'], fresh_points), rel=0.05)
    with pytest.raises(ValueError, match='weights_margin'):
        CalibrationConfig(weights_margin=1.0)
