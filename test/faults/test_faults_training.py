"""Training and export refuse bad configurations and damaged run files with one clear line.

A mistyped YAML value (``lr: fast``), malformed YAML, and a truncated ``checkpoint.pt``,
``model.pt``, ``scalers.npz`` or ``config.yaml`` each give exit 2 and a message that names the
file or field, never a Python traceback (issue 14's probe of ``train`` and ``export``).
"""

import shutil

import pytest

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.sim import simulate_dataset


@pytest.fixture(scope='module')
def trained(tmp_path_factory):
    root = tmp_path_factory.mktemp('faults_training')
    data = save_dataset(root / 'd.npz', simulate_dataset('paper', sessions=4, seconds=0.5,
                                                         seed=1))
    run = root / 'run'
    assert edgefbg(['train', '--data', str(data), '--config', 'tiny', '-o', str(run),
                    '--epochs', '1', '--threads', '1']) == 0
    return root, data, run


def _run(capsys, argv):
    rc = edgefbg(list(map(str, argv)))
    err = capsys.readouterr().err
    assert 'Traceback' not in err
    return rc, err


@pytest.mark.parametrize('text, what', [
    ('optim:\n  lr: fast\n', "OptimConfig.lr must be a number, got 'fast'"),
    ('epochs: ten\n', "TrainConfig.epochs must be an integer, got 'ten'"),
    ('epochs: [1,\n', 'not a valid YAML configuration'),
    ('bogus: 1\n', "unknown keys ['bogus']"),
])
def test_bad_configuration_is_named(trained, tmp_path, capsys, text, what):
    _, data, _ = trained
    cfg = tmp_path / 'c.yaml'
    cfg.write_text(text)
    rc, err = _run(capsys, ['train', '--data', data, '--config', cfg, '-o', tmp_path / 'r',
                            '--epochs', '1'])
    assert rc == 2 and what in err and str(cfg) in err, err


def _damaged(trained, tmp_path, name):
    _, _, run = trained
    copy = tmp_path / 'run'
    shutil.copytree(run, copy)
    (copy / name).write_bytes((copy / name).read_bytes()[:40])
    return copy


def test_corrupt_checkpoint_on_resume(trained, tmp_path, capsys):
    _, data, _ = trained
    run = _damaged(trained, tmp_path, 'checkpoint.pt')
    rc, err = _run(capsys, ['train', '--data', data, '--config', 'tiny', '-o', run,
                            '--epochs', '2', '--threads', '1'])
    assert rc == 2 and 'checkpoint.pt: not a readable torch file' in err, err


@pytest.mark.parametrize('name, what', [('model.pt', 'not a readable torch file'),
                                        ('scalers.npz', 'not a .npz scalers file'),
                                        ('config.yaml', 'config.yaml')])
def test_export_of_a_damaged_run(trained, tmp_path, capsys, name, what):
    run = _damaged(trained, tmp_path, name)
    rc, err = _run(capsys, ['export', run, '-o', tmp_path / 'm.onnx'])
    assert rc == 2 and what in err and name in err, err
    assert not (tmp_path / 'm.onnx').exists()


def test_the_undamaged_run_exports(trained, tmp_path, capsys):
    _, _, run = trained
    rc, err = _run(capsys, ['export', run, '-o', tmp_path / 'm.onnx'])
    assert rc == 0, err
