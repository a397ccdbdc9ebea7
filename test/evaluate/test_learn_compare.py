"""``edgefbg compare`` on a tiny twin set: methods, tables, Tukey HSD, ratio table."""

import json

import pytest

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.cli.compare import METHODS, method_config
from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.sim import simulate_dataset


def test_method_configs_follow_the_paper_grid():
    cfgs = {m: method_config(m, 'full') for m in METHODS}
    assert cfgs['multi-M1'].input_scaling == 'zscore_multi'
    assert [cfgs[f'1d-M{k}'].target_scaling for k in range(1, 5)] == ['M1', 'M2', 'M3', 'M4']
    sia = cfgs['siamese-1d-M4']
    assert sia.model == 'siamese' and sia.optim.name == 'rmsprop' and sia.arch.head_hidden == 1344
    small = method_config('siamese-1d-M4', 'small')
    assert small.arch.conv[0].channels == 176 // 4
    assert small.arch.head_hidden == small.arch.feature_dim()
    assert method_config('1d-M2', 'full').arch.conv[1].channels == 120


@pytest.mark.slow
def test_compare_writes_tables_tukey_and_ratios(tmp_path):
    data = save_dataset(tmp_path / 'd.npz',
                        simulate_dataset('paper', sessions=4, seconds=1.5, seed=4))
    out = tmp_path / 'cmp'
    assert edgefbg(['compare', '--data', str(data), '-o', str(out), '--max-train', '200',
                    '--epochs', '1', '--methods', '1d-M1', 'multi-M1', 'classical']) == 0
    report = (out / 'report.md').read_text()
    for text in ('Table 1: input scaling', 'Tukey HSD', 'sessions/random', 'classical'):
        assert text in report
    results = json.loads((out / 'results.json').read_text())
    assert set(results) == {'random', 'sessions'}            # one setup: no setups split
    for kind in results:
        assert set(results[kind]['summary']) == {'1d-M1', 'multi-M1', 'classical'}
        assert len(results[kind]['tukey']) == 3
        assert (out / kind / 'tip_errors.png').is_file()
    # a second run reuses the cached per-method test errors
    assert edgefbg(['compare', '--data', str(data), '-o', str(out), '--max-train', '200',
                    '--epochs', '1', '--methods', '1d-M1', 'multi-M1', 'classical']) == 0
    again = json.loads((out / 'results.json').read_text())
    assert again['random']['summary'] == results['random']['summary']
