"""End to end: ``edgefbg baseline fit`` and ``edgefbg evaluate`` on a tiny data set and bag."""

import json
from pathlib import Path

import numpy as np
import pytest
from helpers_contract import assert_honours_contract
from helpers_eval import linear_sensor, save

from edgefbg_ros.cli import main
from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TYPE_MOCAP,
    TYPE_SHAPE,
    TYPE_SPECTRA,
)
from edgefbg_ros.data.bag import messages as msgs
from edgefbg_ros.data.bag.writer import BagWriter

KEYS = {'n', 'tip_mm', 'rmse_mm', 'per_marker_median_mm'}


@pytest.fixture(scope='module')
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp('cli')
    ds, _ = linear_sensor(400, seed=3)
    ds.points[7, 4] = np.nan
    path = save(ds, root / 'tiny.npz')
    assert_honours_contract('dataset', path)
    return root, path, ds


def _metrics(d):
    m = json.loads((Path(d) / 'metrics.json').read_text())
    assert set(m) == KEYS
    return m


@pytest.mark.slow
def test_fit_evaluate_split_and_compare(data, capsys):
    root, path, ds = data
    mf, rg = root / 'mf.json', root / 'ridge.json'
    assert main(['baseline', 'fit', '--method', 'modefield', '--data', str(path), '-o', str(mf),
                 '--split', 'sessions', '--part', 'train']) == 0
    assert main(['baseline', 'fit', '--method', 'ridge', '--data', str(path), '-o', str(rg),
                 '--set', 'alphas=[0.1,10]']) == 0
    assert json.loads(rg.read_text())['provenance']['data_hash'] == ds.hash

    rep = root / 'rep_mf'
    assert main(['evaluate', '--model', str(mf), '--data', str(path), '-o', str(rep),
                 '--split', 'sessions', '--part', 'test']) == 0
    m = _metrics(rep)
    assert 0 < m['n'] < len(ds)
    for f in ('report.md', 'marker_errors.png', 'typical_shape.png'):
        assert (rep / f).is_file()
    assert m['tip_mm']['median'] < 6.0        # held-out sessions of the linear sensor

    cmp_dir = root / 'cmp'
    assert main(['evaluate', '--model', str(mf), '--name', 'classical', '--data', str(path),
                 '--compare', f'ridge={rg}', f'again={rep}', '-o', str(cmp_dir),
                 '--split', 'sessions', '--part', 'test']) == 0
    assert _metrics(cmp_dir) == m
    assert _metrics(cmp_dir / 'ridge')['n'] == m['n']
    res = json.loads((cmp_dir / 'comparison.json').read_text())
    assert set(res['summary']) == {'classical', 'ridge', 'again'}
    pair = next(r for r in res['tukey'] if {r['a'], r['b']} == {'classical', 'again'})
    assert pair['mean_diff_mm'] == pytest.approx(0.0, abs=1e-9)   # the same errors, re-read
    assert (cmp_dir / 'tip_errors.png').is_file()
    assert 'classical: median tip' in capsys.readouterr().out


@pytest.mark.slow
def test_recorded_shapes_score_like_the_model(data, tmp_path):
    root, path, ds = data
    mf = root / 'mf_all.json'
    assert main(['baseline', 'fit', '--method', 'modefield', '--data', str(path),
                 '-o', str(mf)]) == 0
    from edgefbg_ros.baselines import load_predictor

    sub = ds.subset(np.arange(60))
    pred = load_predictor(mf).predict(sub.spectra)
    bag = tmp_path / 'live'
    with BagWriter(bag) as w:
        w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
        w.add_topic(TOPIC_MOCAP, TYPE_MOCAP)
        w.add_topic(TOPIC_SHAPE, TYPE_SHAPE)
        for i, stamp in enumerate(sub.stamp_ns.tolist()):
            w.write(TOPIC_SPECTRA, msgs.spectra_to_cdr(sub.spectra[i], stamp), stamp)
            w.write(TOPIC_MOCAP, msgs.points_to_posearray_cdr(sub.points[i], stamp + 1_000_000),
                    stamp + 1_000_000)
            if i != 5:            # one shape lost on the way: that sample is not scored
                w.write(TOPIC_SHAPE, msgs.points_to_posearray_cdr(pred[i], stamp), stamp + 5)
    live, offline = tmp_path / 'live_rep', tmp_path / 'off_rep'
    assert main(['evaluate', '--data', str(bag), '--recorded', '-o', str(live)]) == 0
    assert main(['evaluate', '--model', str(mf), '--data', str(bag), '-o', str(offline)]) == 0
    m_live, m_off = _metrics(live), _metrics(offline)
    assert m_live['n'] == 59 and m_off['n'] == 60
    keep = np.arange(60) != 5
    from edgefbg_ros.evaluate.metrics import shape_metrics
    expected = json.loads(json.dumps(shape_metrics(pred[keep], sub.points[keep])))
    for key in ('tip_mm', 'rmse_mm'):
        assert m_live[key] == pytest.approx(expected[key], rel=1e-6)
    assert m_live['per_marker_median_mm'] == pytest.approx(expected['per_marker_median_mm'])
    assert 'recorded /fbg/shape' in (live / 'report.md').read_text()


def test_clear_errors(data, tmp_path, capsys):
    root, path, _ = data
    assert main(['evaluate', '--model', str(tmp_path / 'nope.onnx'), '--data', str(path),
                 '-o', str(tmp_path / 'r')]) == 2
    assert 'does not exist' in capsys.readouterr().err
    assert main(['evaluate', '--data', str(path), '--recorded', '-o', str(tmp_path / 'r')]) == 2
    assert 'error' in capsys.readouterr().err
    assert main(['evaluate', '--data', str(path), '--compare', 'x', '-o', str(tmp_path)]) == 2
    assert 'NAME=MODEL' in capsys.readouterr().err
    assert main(['baseline', 'fit', '--method', 'ridge', '--data', str(path), '-o',
                 str(tmp_path / 'b.json'), '--set', 'bogus=1']) == 2
    assert 'bogus' in capsys.readouterr().err


def test_onnx_model_is_scored_like_its_numpy_twin(data, tmp_path):
    from helpers_onnx import build_dummy_model, dummy_points

    from edgefbg_ros.evaluate.metrics import shape_metrics

    _, path, ds = data
    model = tmp_path / 'dummy.onnx'
    build_dummy_model(model)
    rep = tmp_path / 'rep'
    assert main(['evaluate', '--model', str(model), '--data', str(path), '-o', str(rep)]) == 0
    expected = shape_metrics(dummy_points(ds.spectra), ds.points)
    got = _metrics(rep)
    assert got['n'] == len(ds)
    assert got['tip_mm']['median'] == pytest.approx(expected['tip_mm']['median'], rel=1e-4)


def test_smooth_ms_scores_the_shapes_as_the_node_would_publish_them(data, tmp_path):
    """``--smooth-ms``: each session filtered on its own with the node's filter, then scored."""
    from helpers_onnx import build_dummy_model, dummy_points

    from edgefbg_ros.evaluate.metrics import shape_metrics
    from edgefbg_ros.runtime.smoothing import SmoothingConfig, smooth_recording

    _, path, ds = data
    model = build_dummy_model(tmp_path / 'dummy.onnx')
    rep = tmp_path / 'rep'
    assert main(['evaluate', '--model', str(model), '--data', str(path), '--smooth-ms', '30',
                 '-o', str(rep)]) == 0
    pred = dummy_points(ds.spectra)
    want = shape_metrics(smooth_recording(pred, ds.stamp_ns, np.stack([ds.setup, ds.session], 1),
                                          SmoothingConfig(30.0)), ds.points)
    raw = shape_metrics(pred, ds.points)
    got = _metrics(rep)
    assert got['tip_mm']['median'] == pytest.approx(want['tip_mm']['median'], rel=1e-4)
    assert abs(got['tip_mm']['median'] - raw['tip_mm']['median']) > 1e-3
