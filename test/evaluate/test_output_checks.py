"""``edgefbg evaluate`` reports what infer's checks make of the predictions: implausible shapes
per reason and the input score (docs/design.md §4), in checks.json and report.md, beside an
unchanged metrics.json."""

import json

import numpy as np
import pytest
from helpers_eval import linear_sensor, save
from helpers_onnx import build_dummy_model

from edgefbg_ros.cli import main
from edgefbg_ros.evaluate.output_checks import checks_line, output_checks
from edgefbg_ros.learn.export import stamp_onnx, training_metadata
from edgefbg_ros.runtime.plausibility import REASONS, ShapeLimits


def test_counts_per_reason_and_the_score_summary():
    ds, _ = linear_sensor(300, seed=1)
    meta = {k.removeprefix('edgefbg.'): v for k, v in training_metadata(ds).items()}
    pred = ds.points.copy()
    loops = output_checks(pred, ds.spectra, meta)['implausible']['by_reason']
    assert loops['self_intersection'] == sum(loops.values())     # the helper's wild shapes
    ok = np.flatnonzero(ShapeLimits.from_metadata(meta).check(pred) == 0)
    pred[ok[:5]] *= 1.5                                           # stretched
    pred[ok[5:7], 10:] = pred[ok[5:7], 10:11]                     # collapsed onto one marker
    checks = output_checks(pred, ds.spectra, meta)
    imp = checks['implausible']
    assert imp['by_reason'] == {**loops, 'spacing': 7} and imp['limits'] == 'model file'
    assert imp['n'] == 7 + sum(loops.values())
    assert set(imp['by_reason']) == set(REASONS)
    assert imp['fraction'] == pytest.approx(imp['n'] / 300)
    score = checks['input_score']
    assert score['n'] == 300 and score['above_threshold'] <= 0.01
    assert output_checks(pred, ds.spectra * 1.5, meta)['input_score']['above_threshold'] > 0.9
    plain = output_checks(pred, ds.spectra, None)
    assert plain['input_score'] is None and plain['implausible']['limits'] == 'defaults'
    assert checks_line(plain).endswith('no input score in the model file')
    assert f"{imp['n']} of the predictions are shapes the fiber cannot take (spacing 7" in \
        checks_line(checks)


@pytest.mark.slow
def test_evaluate_writes_checks_json_and_keeps_metrics_json(tmp_path, capsys):
    ds, _ = linear_sensor(300, seed=2)
    data = save(ds, tmp_path / 'd.npz')
    model = build_dummy_model(tmp_path / 'dummy.onnx')
    stamped = stamp_onnx(model, tmp_path / 'stamped.onnx', training_metadata(ds))
    rep = tmp_path / 'rep'
    assert main(['evaluate', '--model', str(stamped), '--data', str(data), '-o', str(rep)]) == 0
    assert set(json.loads((rep / 'metrics.json').read_text())) == {
        'n', 'tip_mm', 'rmse_mm', 'per_marker_median_mm'}
    checks = json.loads((rep / 'checks.json').read_text())
    assert checks['implausible']['n'] == 0 and checks['input_score']['n'] == 300
    assert np.isfinite(checks['input_score']['median'])
    out = capsys.readouterr().out
    assert 'stamped.onnx: 0 of the predictions are shapes the fiber cannot take' in out
    assert '- checks: 0 of the predictions' in (rep / 'report.md').read_text()
