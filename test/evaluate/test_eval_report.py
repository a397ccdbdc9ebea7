"""Report and comparison files: metrics.json schema, figures, Tukey HSD, Tables 1/2 layout."""

import json

import numpy as np
import pytest

from edgefbg_ros.evaluate.method_comparison import compare_methods, tukey_table
from edgefbg_ros.evaluate.metrics import shape_metrics
from edgefbg_ros.evaluate.report import load_errors, typical_index, write_report


def _shapes(n, rng):
    truth = np.zeros((n, 21, 3), np.float32)
    truth[:, :, 0] = np.linspace(0.0, 0.3, 21)
    truth[:, :, 1] = rng.normal(0, 0.02, (n, 1)) * np.linspace(0, 1, 21) ** 2
    pred = truth + rng.normal(0, 0.002, truth.shape).astype(np.float32)
    truth[3, 10] = np.nan
    return pred, truth


def test_report_files_and_exact_schema(tmp_path):
    rng = np.random.default_rng(0)
    pred, truth = _shapes(40, rng)
    out = tmp_path / 'rep'
    m = write_report(out, 'model-x', pred, truth, info={'data': 'synthetic'})
    for f in ('metrics.json', 'report.md', 'marker_errors.png', 'typical_shape.png',
              'errors.npz'):
        assert (out / f).is_file() and (out / f).stat().st_size > 0, f
    on_disk = json.loads((out / 'metrics.json').read_text())
    assert on_disk == m == json.loads(json.dumps(shape_metrics(pred, truth)))
    assert set(on_disk) == {'n', 'tip_mm', 'rmse_mm', 'per_marker_median_mm'}
    for key in ('tip_mm', 'rmse_mm'):
        assert set(on_disk[key]) == {'median', 'iqr', 'mean', 'p95'}
        assert all(isinstance(v, float) for v in on_disk[key].values())
    assert on_disk['n'] == 40 and len(on_disk['per_marker_median_mm']) == 21
    md = (out / 'report.md').read_text()
    assert 'model-x' in md and 'synthetic' in md and f'{m["tip_mm"]["median"]:.2f}' in md
    errs = load_errors(out)
    assert errs['tip_mm'].shape == (40,) and errs['marker_mm'].shape == (40, 21)
    assert np.isnan(errs['marker_mm'][3, 10])


def test_typical_index_is_the_median_tip_sample():
    tip = np.array([5.0, np.nan, 1.0, 9.0, 3.0])
    assert typical_index(tip) == 4        # sorted finite: 1, 3, 5, 9 -> lower middle is 3
    assert typical_index(np.array([2.0, 7.0, 4.0])) == 2
    assert typical_index(np.full(3, np.nan)) == 0


def test_tukey_finds_the_known_difference(tmp_path):
    rng = np.random.default_rng(1)
    groups = {'A': rng.normal(5.0, 1.0, 300), 'B': rng.normal(5.0, 1.0, 300),
              'C': rng.normal(8.0, 1.0, 300)}
    rows = {(r['a'], r['b']): r for r in tukey_table(groups)}
    assert set(rows) == {('A', 'B'), ('A', 'C'), ('B', 'C')}
    assert not rows['A', 'B']['significant'] and rows['A', 'B']['pvalue'] > 0.05
    assert rows['A', 'C']['significant'] and rows['A', 'C']['pvalue'] < 1e-6
    assert rows['A', 'C']['mean_diff_mm'] == pytest.approx(-3.0, abs=0.3)
    assert rows['A', 'C']['ci_low_mm'] < -3.0 + 0.5 and rows['A', 'C']['ci_high_mm'] > -3.0 - 0.5

    rmse = {k: v / 2 for k, v in groups.items()}
    res = compare_methods(groups, tmp_path, rmse=rmse,
                          tables={'Table 1': ['A', 'C'], 'Table 2': ['A', 'B', 'C']})
    assert (tmp_path / 'tip_errors.png').stat().st_size > 0
    md = (tmp_path / 'comparison.md').read_text()
    assert '### Table 1' in md and '### Table 2' in md
    header = ('| method | tip error median [mm] | tip error IQR [mm] | RMSE median [mm] '
              '| RMSE IQR [mm] |')
    assert md.count(header) == 2
    s = res['summary']['C']
    assert s['tip_mm']['median'] == pytest.approx(np.median(groups['C']))
    assert s['rmse_mm']['median'] == pytest.approx(np.median(groups['C']) / 2)
    best = min(('A', 'B'), key=lambda k: np.median(groups[k]))
    assert f'| **{best}** |' in md              # lowest median in bold, like the paper
    assert json.loads((tmp_path / 'comparison.json').read_text())['tukey'] == res['tukey']


def test_compare_refuses_unknown_names(tmp_path):
    with pytest.raises(ValueError, match='unknown methods'):
        compare_methods({'A': np.ones(3)}, tmp_path, tables={'T': ['A', 'Z']})
    assert tukey_table({'A': np.ones(5)}) == []
