"""docs/design.md §8 metrics against hand-computed examples."""

import json

import numpy as np
import pytest

from edgefbg_ros.evaluate.metrics import marker_errors, per_sample_errors, shape_metrics, summarize


def _line(n=1):
    pts = np.zeros((n, 21, 3))
    pts[:, :, 0] = np.linspace(0.0, 0.3, 21)
    return pts


def test_tip_and_rmse_in_mm_by_hand():
    truth = _line(1)
    pred = truth.copy()
    pred[0, -1, 1] += 0.003      # tip off by 3 mm along y
    pred[0, 5, 2] += 0.004       # marker 6 off by 4 mm
    pred[0, 0, 0] += 0.010       # base off by 10 mm: must not enter the RMSE
    tip, rmse = per_sample_errors(pred, truth)
    assert tip[0] == pytest.approx(3.0)
    # 20 non-base markers: squared distances 9 + 16, the rest 0
    assert rmse[0] == pytest.approx(np.sqrt(25.0 / 20.0))
    d = marker_errors(pred, truth)
    assert d[0, 0] == pytest.approx(10.0)


def test_nan_truth_markers_left_out_of_both():
    truth = _line(2)
    pred = truth.copy()
    pred[:, 1:, 2] += 0.002          # every non-base marker 2 mm off
    pred[0, 7, 2] += 0.098           # marker 8 of sample 0 100 mm off ...
    truth[0, 7, :] = np.nan          # ... but lost by the mocap: ignored
    truth[1, -1, 0] = np.nan         # tip lost in sample 1 (one coordinate is enough)
    tip, rmse = per_sample_errors(pred, truth)
    assert tip[0] == pytest.approx(2.0)
    assert np.isnan(tip[1])
    assert rmse[0] == pytest.approx(2.0)
    assert rmse[1] == pytest.approx(2.0)
    m = shape_metrics(pred, truth)
    assert m['n'] == 2
    assert m['tip_mm']['median'] == pytest.approx(2.0)  # from the one finite tip
    assert m['per_marker_median_mm'][7] == pytest.approx(2.0)


def test_all_lost_gives_null_not_nan():
    truth = _line(1)
    truth[0, 1:] = np.nan
    m = shape_metrics(_line(1), truth)
    assert m['tip_mm'] == {'median': None, 'iqr': None, 'mean': None, 'p95': None}
    assert m['rmse_mm']['median'] is None
    json.dumps(m, allow_nan=False)


def test_summary_statistics_and_schema():
    truth = _line(4)
    pred = truth.copy()
    offsets = np.array([1.0, 2.0, 3.0, 10.0]) / 1000.0
    pred[:, 1:, 1] += offsets[:, None]
    m = shape_metrics(pred, truth)
    assert list(m) == ['n', 'tip_mm', 'rmse_mm', 'per_marker_median_mm']
    assert list(m['tip_mm']) == ['median', 'iqr', 'mean', 'p95']
    assert len(m['per_marker_median_mm']) == 21
    assert m['tip_mm']['median'] == pytest.approx(2.5)
    assert m['tip_mm']['mean'] == pytest.approx(4.0)
    # numpy linear percentiles of [1, 2, 3, 10]: p25 = 1.75, p75 = 4.75, p95 = 8.95
    assert m['tip_mm']['iqr'] == pytest.approx(3.0)
    assert m['tip_mm']['p95'] == pytest.approx(8.95)
    assert m['rmse_mm'] == pytest.approx(m['tip_mm'])
    assert m['per_marker_median_mm'][0] == pytest.approx(0.0)
    assert summarize(np.array([np.nan, 4.0]))['median'] == 4.0


def test_bad_input_is_refused_with_a_clear_error():
    truth = _line(2)
    with pytest.raises(ValueError, match='does not match'):
        shape_metrics(truth[:1], truth)
    with pytest.raises(ValueError, match=r'\[N, 21, 3\]'):
        shape_metrics(truth[:, :20], truth[:, :20])
    bad = truth.copy()
    bad[1, 3, 0] = np.nan
    with pytest.raises(ValueError, match='1 predicted shape'):
        shape_metrics(bad, truth)
