"""``edgefbg``'s exit codes: bad input is one line and exit 2, a bug an internal error (exit 1).

Bad input raises a package error (``edgefbg_ros.errors``), which ``cli.main`` prints as one
line; anything else that escapes a verb, a bare ``ValueError`` included, is a bug and is
reported with its traceback (docs/design.md §8).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers_data import fake_arrays

from edgefbg_ros.cli import evaluate as evaluate_verb
from edgefbg_ros.cli import main
from edgefbg_ros.data.dataset.load import save_dataset

INTERNAL = 'edgefbg evaluate: internal error — please report it with the traceback above: '


@pytest.fixture(scope='module')
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp('cli_errors')
    return root, save_dataset(root / 'set.npz', fake_arrays(n=8))


def _truncated_report(root):
    """A report directory whose ``errors.npz`` is cut after 40 bytes (a zip that numpy opens)."""
    report = root / 'report'
    report.mkdir(exist_ok=True)
    np.savez(report / 'errors.npz', tip_mm=np.zeros(8), rmse_mm=np.zeros(8))
    (report / 'errors.npz').write_bytes((report / 'errors.npz').read_bytes()[:40])
    return report


@pytest.mark.parametrize('case, named', [
    ('smoothing', 'smoothing: need tau_ms >= 0 and reset_ms > 0, got -5.0'),
    ('model_suffix', 'expected a .onnx file, a baseline .json or a training run directory'),
    ('compare_twice', "--compare name 'a' given twice"),
    ('truncated_report', 'errors.npz: not a .npz evaluation report (no zip archive'),
])
def test_bad_input_is_one_line_and_exit_2(data, tmp_path, capsys, case, named):
    root, ds = data
    argv = ['evaluate', '--data', str(ds), '-o', str(tmp_path / 'out')]
    if case == 'smoothing':
        argv += ['--model', str(root / 'm.onnx'), '--smooth-ms', '-5']
    elif case == 'model_suffix':
        (root / 'm.txt').write_text('not a model')
        argv += ['--model', str(root / 'm.txt')]
    elif case == 'compare_twice':
        argv += ['--compare', 'a=x.onnx', 'a=y.onnx']
    else:
        argv += ['--compare', f'base={_truncated_report(root)}']
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert 'Traceback' not in err and 'internal error' not in err, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith('edgefbg evaluate: error: '), err
    assert named in lines[0], err


def _evaluate_raising(exc, data, tmp_path, capsys, monkeypatch) -> tuple[int, str]:
    """Run ``edgefbg evaluate`` with its verb function replaced by one that raises ``exc``."""
    def verb(_args):
        raise exc

    monkeypatch.setattr(evaluate_verb, 'run', verb)
    rc = main(['evaluate', '--data', str(data[1]), '-o', str(tmp_path / 'out')])
    return rc, capsys.readouterr().err


@pytest.mark.parametrize('exc, shown', [
    (ValueError('boom'), 'ValueError: boom'),
    (KeyError('tip_mm'), "KeyError: 'tip_mm'"),
    (TypeError('unsupported operand'), 'TypeError: unsupported operand'),
])
def test_a_bug_is_an_internal_error_with_its_traceback(data, tmp_path, capsys, monkeypatch,
                                                        exc, shown):
    rc, err = _evaluate_raising(exc, data, tmp_path, capsys, monkeypatch)
    assert rc == 1, err
    assert 'Traceback (most recent call last)' in err and 'in verb' in err, err
    assert err.strip().splitlines()[-1] == INTERNAL + shown, err


@pytest.mark.parametrize('exc, rc', [
    (FileNotFoundError('no such file: x.npz'), 2),
    (OSError(28, 'No space left on device'), 1),
])
def test_missing_files_and_run_time_failures_are_one_line(data, tmp_path, capsys, monkeypatch,
                                                          exc, rc):
    got, err = _evaluate_raising(exc, data, tmp_path, capsys, monkeypatch)
    assert got == rc, err
    assert err.strip().splitlines() == [f'edgefbg evaluate: error: {exc}'], err
