"""The optional model-file keys learned from the training data (docs/design.md §4): written by
``edgefbg export --training-data``, stamped into an existing file, read by the runtime, checked
by ``edgefbg check model``; and ``edgefbg calibrate`` reports them and adds its day."""

import json

import numpy as np
import pytest
from helpers_eval import linear_sensor, save
from helpers_onnx import build_dummy_model

from edgefbg_ros.checks.model_file import check_model, metadata_violations
from edgefbg_ros.cli import main
from edgefbg_ros.learn.export import stamp_onnx, training_metadata
from edgefbg_ros.runtime.dummy import DEFAULT_METADATA
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.plausibility import ShapeLimits


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    tmp = tmp_path_factory.mktemp('stamp')
    ds, _ = linear_sensor(300, seed=4)
    return tmp, ds, save(ds, tmp / 'train.npz'), build_dummy_model(tmp / 'base.onnx')


def test_a_model_file_is_stamped_and_reads_back(trained, capsys):
    tmp, ds, data, base = trained
    out = tmp / 'stamped.onnx'
    assert main(['export', str(base), '--training-data', str(data), '-o', str(out)]) == 0
    assert 'edgefbg.input_score, edgefbg.shape_limits' in capsys.readouterr().out
    model = ShapeModel(out)
    limits = ShapeLimits.from_metadata(model.metadata)
    assert limits.source == 'model file'
    assert limits.spacing_m == pytest.approx(0.015, rel=0.01)
    assert json.loads(model.metadata['shape_limits'])['data_hash'] == ds.hash
    score = InputScore.from_metadata(model.metadata)
    assert score.provenance['samples'] == 300 and score.provenance['data_hash'] == ds.hash
    assert np.allclose(model.predict(ds.spectra[:4]), ShapeModel(base).predict(ds.spectra[:4]))
    assert check_model(out) == []
    assert ShapeModel(base).metadata.keys() <= model.metadata.keys()


def test_broken_keys_are_violations_and_the_verb_refuses_bad_use(trained, capsys):
    tmp, ds, data, base = trained
    meta = {**{f'edgefbg.{k}': v for k, v in DEFAULT_METADATA.items()},
            **training_metadata(ds)}
    assert metadata_violations(meta) == []
    bad = {**meta, 'edgefbg.shape_limits': '{"spacing_m": 1}',
           'edgefbg.input_score': json.dumps({**json.loads(meta['edgefbg.input_score']),
                                              'means': [[1.0] * 100]})}
    problems = metadata_violations(bad)
    assert len(problems) == 2 and 'shape_limits lacks spacing_tolerance' in problems[0]
    assert 'edgefbg.input_score is unusable' in problems[1]
    stamped = stamp_onnx(base, tmp / 'bad.onnx', {'edgefbg.shape_limits': '{'})
    assert main(['check', 'model', str(stamped)]) == 1
    assert main(['export', str(base), '-o', str(tmp / 'x.onnx')]) == 2
    assert main(['export', str(tmp / 'none.onnx'), '--training-data', str(data), '-o',
                 str(tmp / 'x.onnx')]) == 2
    err = capsys.readouterr().err
    assert 'takes --training-data' in err and 'none.onnx' in err


@pytest.mark.slow
def test_calibrate_reports_the_checks_and_the_adapted_file_knows_the_day(trained, tmp_path):
    from edgefbg_ros.learn.calibrate.fit import CalibrationConfig, calibrate_file

    _, ds, _, base = trained
    stamped = stamp_onnx(base, tmp_path / 'stamped.onnx', training_metadata(ds))
    day, _ = linear_sensor(300, seed=5)
    day.spectra *= 1.5                                          # a brighter day
    out = tmp_path / 'adapted.onnx'
    res = calibrate_file(stamped, day, out, 'day', CalibrationConfig(steps=5), progress=False)
    assert res.input_score['above_threshold'] > 0.9
    assert set(res.implausible_before) == set(res.implausible_after) == {
        'n', 'fraction', 'by_reason', 'limits'}
    model = ShapeModel(out)
    cal = json.loads(model.metadata['calibrated_on'])
    assert cal['input_score'] == res.input_score
    assert cal['holdout_implausible']['before'] == res.implausible_before
    known = InputScore.from_metadata(model.metadata)
    assert known.provenance['days_added'] == 1
    assert known.summary(day.spectra)['above_threshold'] < 0.05
