"""A tiny Hyperband study on LEARN's real training loop: pruning, rejection, reports, the
best configuration into ``edgefbg train``, and stages 2 and 3."""

import csv
import dataclasses
import subprocess
import zlib
from pathlib import Path

import optuna
import pytest
import yaml
from helpers_contract import assert_honours_contract
from helpers_tune import edgefbg, tiny_inputs

from edgefbg_ros.learn.train_config import load_config, save_config
from edgefbg_ros.tune import space as ss
from edgefbg_ros.tune.plan import TuneOptions
from edgefbg_ros.tune.run import tune
from edgefbg_ros.tune.states import trial_config

pytestmark = pytest.mark.slow   # every test shares a study that trains (the fixture)

SPACE = {'kernel': [2, 5], 'channels': [8, 16, 8], 'lr': [0.01, 0.0001],
         'layer_optimizers': ['sgdw', 'adamw']}


def _layers(kernel, pool_sizes, channels=8):
    p = {'kernel': kernel}
    for i, size in enumerate(pool_sizes, 1):
        p[f'channels_{i}'] = channels
        p[f'pool_{i}'] = size > 1
        if size > 1:
            p[f'pool_size_{i}'] = size
    return p


def _first_bracket_name(n_trials):
    """A study name whose first trials share Hyperband's first bracket (rungs at 1 and 3).

    Optuna assigns brackets by crc32(f'{study}_{number}') % 5 for epochs 1..3 (budgets 3, 2).
    """
    for i in range(10_000):
        name = f'tiny-{i}'
        if all(zlib.crc32(f'{name}_{n}'.encode()) % 5 < 3 for n in range(n_trials)):
            return name
    raise AssertionError('no name found')


@pytest.fixture(scope='module')
def tiny_study(tmp_path_factory):
    root = tmp_path_factory.mktemp('tune')
    paths = tiny_inputs(root, padding='valid', batch_size=8)
    (root / 'space.yaml').write_text(yaml.safe_dump(SPACE))
    opts = TuneOptions(stage='layers', data=[str(paths['data'])], run_dir=root / 'run',
                       study=_first_bracket_name(2), trials=4, max_epochs=3, threads=1,
                       from_config=str(paths['base']), space=str(root / 'space.yaml'),
                       reference=False, progress=False)
    (root / 'run').mkdir()
    storage = f'sqlite:///{root / "run" / "study.db"}'
    study = optuna.create_study(storage=storage, study_name=opts.study)
    # Deterministic (seeded, one thread): 'good' is at the mean-shape level after epoch 1 and
    # learns later; 'bad' overshoots to ~1.5x that error after epoch 1, so Hyperband's first
    # rung (epoch 1) prunes it.
    pools = [0, 2, 0, 2, 0, 0, 2]
    good = {**_layers(5, pools, 16), 'dropout': 0.0, 'optimizer': 'sgdw', 'lr': 0.01,
            'momentum': 0.9, 'weight_decay': 0.0001}
    bad = {**_layers(5, pools, 8), 'dropout': 0.0, 'optimizer': 'adamw', 'lr': 0.01,
           'weight_decay': 0.0001}
    rejected = {**good, **_layers(5, [3] * 7)}
    for params in (good, bad, rejected):
        study.enqueue_trial(params)
    result = tune(opts)
    study = optuna.load_study(study_name=opts.study, storage=storage)
    return {'root': root, 'paths': paths, 'opts': opts, 'study': study, 'result': result}


def test_study_prunes_rejects_and_counts_trained_trials(tiny_study):
    study = tiny_study['study']
    counts = tiny_study['result']['studies'][study.study_name]
    trials = study.trials
    assert counts['trained'] == 4 and counts['complete'] + counts['pruned'] == 4
    good, bad, rejected = trials[0], trials[1], trials[2]
    assert good.state == optuna.trial.TrialState.COMPLETE
    assert sorted(good.intermediate_values) == [1, 2, 3]
    assert good.value == pytest.approx(min(good.intermediate_values.values()))
    assert bad.state == optuna.trial.TrialState.PRUNED
    stop = max(bad.intermediate_values)            # Hyperband rungs at 1 and 3 epochs (eta 3)
    assert stop in (1, 3) and sorted(bad.intermediate_values) == list(range(1, stop + 1))
    assert bad.intermediate_values[stop] > good.intermediate_values[stop]
    assert rejected.state == optuna.trial.TrialState.PRUNED
    assert 'below 1' in rejected.user_attrs['rejected'] and not rejected.intermediate_values
    assert counts['rejected'] >= 1 and len(trials) == 4 + counts['rejected']
    assert not list(Path(bad.user_attrs['run_dir']).glob('*.pt'))


def test_completed_trials_carry_their_inference_cost(tiny_study):
    good = tiny_study['study'].trials[0]
    cfg = trial_config(good)
    assert good.user_attrs['macs'] == ss.arch_macs(cfg.arch, cfg.input_scaling)
    assert good.user_attrs['ort_ms'] > 0
    onnx = Path(good.user_attrs['onnx'])
    assert_honours_contract('model', onnx)


def test_reports_summary_pareto_figures_and_best_config(tiny_study):
    run, study = tiny_study['opts'].run_dir, tiny_study['study']
    rows = list(csv.DictReader(open(run / 'trials.csv')))
    assert len(rows) == len(study.trials)
    assert {r['state'] for r in rows} >= {'COMPLETE', 'PRUNED', 'REJECTED'}
    summary = (run / 'summary.md').read_text()
    assert 'Pareto' in summary and 'rejected' in summary and 'budget used' in summary
    front = list(csv.DictReader(open(run / 'pareto.csv')))
    full_budget = {('COMPLETE', '3'), ('PRUNED', '3')}     # pruned at the last rung
    assert front and all((r['state'], r['epochs']) in full_budget for r in front)
    ms = [float(r['ort_ms']) for r in front]
    rmse = [float(r['value_mm']) for r in front]
    assert ms == sorted(ms) and rmse == sorted(rmse, reverse=True)
    for name in ('history', 'intermediate'):
        assert (run / 'figures' / f'{study.study_name}_{name}.png').stat().st_size > 1000
    best = min((t for t in study.trials if t.value is not None and t.state.name == 'COMPLETE'),
               key=lambda t: t.value)
    assert load_config(run / 'best_config.yaml') == trial_config(best)


def test_best_config_trains_unchanged_with_edgefbg_train(tiny_study):
    run, paths = tiny_study['opts'].run_dir, tiny_study['paths']
    out = tiny_study['root'] / 'retrain'
    proc = subprocess.run(edgefbg('train', '--data', paths['data'], '--config',
                                  run / 'best_config.yaml', '-o', out),
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    assert load_config(out / 'config.yaml').arch == load_config(run / 'best_config.yaml').arch


def test_resume_refuses_a_study_set_up_differently(tiny_study):
    opts = tiny_study['opts']
    other = dataclasses.replace(opts, max_epochs=9)
    with pytest.raises(ValueError, match='max_epochs'):
        tune(other)


def test_training_and_siamese_stages_run_from_the_cli(tiny_study, tmp_path):
    paths, best = tiny_study['paths'], tiny_study['opts'].run_dir / 'best_config.yaml'
    out = tmp_path / 'stage2'
    proc = subprocess.run(edgefbg('tune', '--stage', 'training', '--data', paths['data'],
                                  '--from-config', best, '-o', out, '--trials', '2',
                                  '--max-epochs', '1', '--preprocessing',
                                  'zscore1d:M4,zscore_multi:M1', '--repeats', '1',
                                  '--threads', '1', '--no-progress'),
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    summary = (out / 'summary.md').read_text()
    assert 'edgefbg-training-zscore1d-M4-r0' in summary and 'per preprocessing' in summary
    stage2 = load_config(out / 'best_config.yaml')
    assert stage2.arch.conv == load_config(best).arch.conv
    assert (stage2.input_scaling, stage2.target_scaling) in (('zscore1d', 'M4'),
                                                             ('zscore_multi', 'M1'))
    out3 = tmp_path / 'stage3'
    proc = subprocess.run(edgefbg('tune', '--stage', 'siamese', '--data', paths['data'],
                                  '--from-config', out / 'best_config.yaml', '-o', out3,
                                  '--trials', '1', '--max-epochs', '1', '--threads', '1',
                                  '--no-progress'),
                          capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    stage3 = load_config(out3 / 'best_config.yaml')
    assert stage3.model == 'siamese' and stage3.arch.conv == stage2.arch.conv


def test_a_base_selecting_on_the_tip_makes_the_tip_the_objective(tmp_path):
    """``select_on: tip_median`` in the base configuration: every Hyperband report and the
    trial's value are the validation tip median of its epochs, not their RMSE."""
    paths = tiny_inputs(tmp_path, batch_size=8)
    cfg = load_config(paths['base'])
    cfg.select_on = 'tip_median'
    base = tmp_path / 'base_tip.yaml'
    save_config(cfg, base)
    opts = TuneOptions(stage='layers', data=[str(paths['data'])], run_dir=tmp_path / 'run',
                       study='tip', trials=1, max_epochs=2, threads=1, from_config=str(base),
                       space=str(paths['space']), reference=False, progress=False)
    tune(opts)
    study = optuna.load_study(study_name='tip', storage=f'sqlite:///{tmp_path}/run/study.db')
    trial, = [t for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert trial_config(trial).select_on == 'tip_median'
    history = list(csv.DictReader(open(Path(trial.user_attrs['run_dir']) / 'history.csv')))
    tips = {int(r['epoch']): float(r['val_tip_median_mm']) for r in history}
    rmse = {int(r['epoch']): float(r['val_rmse_mm']) for r in history}
    assert trial.intermediate_values == pytest.approx(tips) and tips != pytest.approx(rmse)
    assert trial.value == pytest.approx(min(tips.values()))
