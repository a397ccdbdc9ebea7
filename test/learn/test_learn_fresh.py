"""Training on new twin recordings every epoch (``edgefbg train --data sim:PRESET``)."""

import dataclasses
import json

import numpy as np
import pytest
from helpers_learn import synthetic_dataset

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.data.dataset.arrays import dataset_from_arrays
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.learn import fit, preset
from edgefbg_ros.learn.sequences import dataset_runs
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset
from edgefbg_ros.sim.recordings import MIX_SESSION_OFFSET, EpochRecordings


@pytest.mark.parametrize('config', ['tiny', 'tiny_siamese'])
def test_each_epoch_after_the_first_trains_on_its_own_draw(config):
    drawn = []

    def source(epoch):
        drawn.append(epoch)
        return synthetic_dataset(240, sessions=4, seed=100 + epoch)

    cfg = preset(config)
    cfg.epochs, cfg.patience = 3, 5
    val = synthetic_dataset(120, sessions=2, seed=99)
    fresh = fit(cfg, source(1), val, train_source=source, progress=False)
    assert drawn == [1, 2, 3] and len(fresh.history) == 3
    # the same first draw without the source trains on it three times: other losses
    same = fit(cfg, synthetic_dataset(240, sessions=4, seed=101), val, progress=False)
    assert fresh.history[0]['train_loss'] == pytest.approx(same.history[0]['train_loss'])
    assert fresh.history[2]['train_loss'] != pytest.approx(same.history[2]['train_loss'])


def test_epoch_recordings_are_new_motion_of_the_same_setups():
    src = EpochRecordings('paper', sessions=2, setups=2, seconds=0.2, seed=500)
    one, two = src(1), src(2)
    assert sorted(set(one.setup.tolist())) == sorted(set(two.setup.tolist())) == [0, 1]
    assert len(one) == len(two) == 2 * 2 * 20
    assert not np.allclose(one.points, two.points)          # new motion
    assert one.meta['seed'] == 500 and two.meta['seed'] == 501
    np.testing.assert_array_equal(src(1).spectra, one.spectra)   # deterministic per epoch


def test_cli_trains_on_fresh_recordings_and_refuses_a_leaking_validation_set(tmp_path, capsys):
    val = save_dataset(tmp_path / 'val.npz',
                       simulate_dataset('paper', sessions=2, seconds=0.3, seed=7, setups=2))
    common = ['train', '--data', 'sim:paper', '--sim-setups', '2', '--sim-sessions', '2',
              '--sim-seconds', '0.3', '--config', 'tiny', '--epochs', '2', '--no-progress']
    assert edgefbg(common + ['--sim-seed', '11', '--val', str(val),
                             '-o', str(tmp_path / 'run')]) == 0
    assert (tmp_path / 'run' / 'model.pt').is_file()
    assert '(2 epochs' in capsys.readouterr().out
    assert edgefbg(common + ['--sim-seed', '6', '--val', str(val),
                             '-o', str(tmp_path / 'leak')]) == 2
    assert 'simulated with seed 7, one of the training seeds 6..7' in capsys.readouterr().err
    assert edgefbg(common + ['--sim-seed', '11', '-o', str(tmp_path / 'noval')]) == 2
    assert 'needs --val' in capsys.readouterr().err


def test_cli_scores_held_out_test_data_into_the_run_and_the_exported_card(tmp_path, capsys):
    """``--test`` with ``--val``: the final model's metrics on it reach ``edgefbg.metrics``."""
    sim = {'sessions': 2, 'seconds': 0.3, 'setups': 2}
    val = save_dataset(tmp_path / 'val.npz', simulate_dataset('paper', seed=7, **sim))
    test = save_dataset(tmp_path / 'test.npz', simulate_dataset('paper', seed=9, **sim))
    common = ['train', '--data', 'sim:paper', '--sim-setups', '2', '--sim-sessions', '2',
              '--sim-seconds', '0.3', '--config', 'tiny', '--epochs', '2', '--no-progress',
              '--val', str(val)]
    run = tmp_path / 'run'
    assert edgefbg(common + ['--sim-seed', '11', '--test', str(test), '-o', str(run),
                             '--sim-set', 'shape.envelope_sigma=1.2']) == 0
    assert 'test (held-out): tip {"median"' in capsys.readouterr().out
    metrics = json.loads((run / 'test_metrics.json').read_text())
    assert metrics['split'] == 'held-out' and metrics['data'] == [str(test)]
    assert metrics['n'] == len(load_dataset(test))
    assert metrics['hash'] == load_dataset(test).meta['hash']
    onnx = tmp_path / 'm.onnx'
    assert edgefbg(['export', str(run), '-o', str(onnx)]) == 0
    card = json.loads(ShapeModel(onnx).metadata['metrics'])
    assert card['tip_mm'] == pytest.approx(metrics['tip_mm'])
    trained_on = json.loads(ShapeModel(onnx).metadata['trained_on'])
    assert trained_on['train_source'] == {'source': 'sim:paper', 'shape_prior': 2,
                                          'sessions_per_setup': 2,
                                          'seconds': 0.3, 'setups': [0, 1],
                                          'new_setups': False, 'known_setups': 0,
                                          'seeds': [11, 12],
                                          'overrides': {'shape.envelope_sigma': 1.2}}
    # a test set that training would draw, and --test without --val, are refused
    assert edgefbg(common + ['--sim-seed', '8', '--test', str(test),
                             '-o', str(tmp_path / 'leak')]) == 2
    assert 'the test data were simulated with seed 9' in capsys.readouterr().err
    npz = save_dataset(tmp_path / 'train.npz', simulate_dataset('paper', seed=3, **sim))
    assert edgefbg(['train', '--data', str(npz), '--test', str(test), '--config', 'tiny',
                    '-o', str(tmp_path / 'noval')]) == 2
    assert '--test needs --val' in capsys.readouterr().err


def test_new_setups_every_epoch_draw_setups_no_epoch_drew_and_refuse_a_drawn_held_out_setup():
    src = EpochRecordings('paper', sessions=1, setups=2, seconds=0.2, seed=500,
                          first_setup=10, new_setups=True)
    one, two = src(1), src(2)
    assert sorted(set(one.setup.tolist())) == [10, 11]
    assert sorted(set(two.setup.tolist())) == [12, 13]
    assert list(src.setup_indices(3)) == [10, 11, 12, 13, 14, 15]
    # epoch 2 is exactly the recordings of setups 12, 13 with session seed 501
    fixed = EpochRecordings('paper', sessions=1, setups=2, seconds=0.2, seed=501, first_setup=12)
    np.testing.assert_array_equal(fixed(1).spectra, two.spectra)
    held = dataset_from_arrays(simulate_dataset('paper', sessions=1, seconds=0.2, seed=7,
                                                setups=1, first_setup=14))
    src.check_held_out(held, epochs=2)
    with pytest.raises(ValueError, match=r'hold setups \[14\], which training draws'):
        src.check_held_out(held, epochs=3)
    EpochRecordings('paper', setups=2, first_setup=10).check_held_out(held, epochs=3)


def test_known_setups_join_every_new_setup_epoch_and_stay_shareable_with_held_out_data():
    src = EpochRecordings('paper', sessions=1, setups=2, seconds=0.2, seed=500,
                          first_setup=10, new_setups=True, known_setups=3)
    one, two = src(1), src(2)
    assert sorted(set(one.setup.tolist())) == [0, 1, 2, 10, 11]
    assert sorted(set(two.setup.tolist())) == [0, 1, 2, 12, 13]
    assert len(set(two.session.tolist())) == 5
    # the known setups' recordings are new motion every epoch, not a replay
    known = np.isin(one.setup, [0, 1, 2])
    assert not np.allclose(one.spectra[known], two.spectra[np.isin(two.setup, [0, 1, 2])])
    fixed = EpochRecordings('paper', sessions=1, setups=3, seconds=0.2, seed=501)
    np.testing.assert_array_equal(fixed(1).spectra, two.spectra[np.isin(two.setup, [0, 1, 2])])
    held = dataset_from_arrays(simulate_dataset('paper', sessions=1, seconds=0.2, seed=7,
                                                setups=2, first_setup=1))
    src.check_held_out(held, epochs=3)
    assert src.describe(2)['known_setups'] == 3
    with pytest.raises(ValueError, match='overlap the new ones'):
        EpochRecordings(setups=2, first_setup=2, new_setups=True, known_setups=3)
    with pytest.raises(ValueError, match='needs new_setups'):
        EpochRecordings(known_setups=3)


def test_simulator_overrides_change_the_training_draws_only_and_bad_names_fail_at_once():
    from edgefbg_ros.sim.twin_config import ShapeConfig
    rms = ShapeConfig().curvature_rms
    base = EpochRecordings('paper', sessions=2, setups=1, seconds=0.2, seed=500)
    wide = EpochRecordings('paper', sessions=2, setups=1, seconds=0.2, seed=500,
                           overrides=(('shape.curvature_rms', 2 * rms),))

    def lateral_tip_mm(ds):
        return 1e3 * np.linalg.norm(ds.points[:, -1, 1:], axis=-1).mean()
    assert lateral_tip_mm(wide(1)) > 1.3 * lateral_tip_mm(base(1))
    assert wide.describe(1)['overrides'] == {'shape.curvature_rms': 2 * rms}
    assert 'overrides' not in base.describe(1)
    with pytest.raises(ValueError, match="unknown simulator setting 'shape.nope'"):
        EpochRecordings(overrides=(('shape.nope', 1),))


def test_a_mix_adds_each_presets_recordings_of_the_same_draws():
    """``mix``: the smooth prior's recordings of the same setups and seeds beside the
    realistic ones, so a continuation keeps both priors (docs/design.md §8)."""
    one = EpochRecordings('paper', sessions=1, setups=2, seconds=0.2, seed=500)
    both = EpochRecordings('paper', sessions=1, setups=2, seconds=0.2, seed=500,
                           mix=('smooth',))
    paper, mixed = one(1), both(1)
    smooth = EpochRecordings('smooth', sessions=1, setups=2, seconds=0.2, seed=500)(1)
    assert len(mixed) == len(paper) + len(smooth)
    np.testing.assert_array_equal(mixed.spectra, np.concatenate([paper.spectra, smooth.spectra]))
    # the same ids in both presets: the mixed one's sessions are offset, each recording its own
    np.testing.assert_array_equal(smooth.session, paper.session)
    assert len(np.unique(mixed.recording_keys(), axis=0)) == 2 * len(np.unique(paper.session))
    np.testing.assert_array_equal(mixed.session[len(paper):], smooth.session + MIX_SESSION_OFFSET)
    assert [len(r) for r in dataset_runs(mixed, 50.0)] == [20] * 4
    assert not np.allclose(paper.points, smooth.points)      # another prior, other shapes
    assert both.describe(1)['mix'] == ['smooth'] and 'mix' not in one.describe(1)
    with pytest.raises(ValueError, match='repeats a preset'):
        EpochRecordings('paper', mix=('paper',))
    with pytest.raises(ValueError, match='nope'):
        EpochRecordings('paper', mix=('nope',))


def test_every_sim_option_of_train_reaches_the_epoch_source():
    from edgefbg_ros.cli import _build_parser
    from edgefbg_ros.cli.train import epoch_recordings
    args = _build_parser('train').parse_args(
        ['train', '--data', 'sim:harsh', '--val', 'v.npz', '--config', 'tiny', '-o', 'r',
         '--sim-sessions', '3', '--sim-setups', '5', '--sim-seconds', '0.4', '--sim-seed', '77',
         '--sim-new-setups', '--sim-first-setup', '40', '--sim-known-setups', '6',
         '--sim-set', 'shape.curvature_rms=8', '--sim-set', 'shape.burn_in=2.5',
         '--sim-mix', 'smooth', 'ideal'])
    assert epoch_recordings(args) == EpochRecordings(
        'harsh', sessions=3, setups=5, seconds=0.4, seed=77, first_setup=40, new_setups=True,
        known_setups=6, mix=('smooth', 'ideal'),
        overrides=(('shape.curvature_rms', 8), ('shape.burn_in', 2.5)))


def test_new_setups_end_the_run_where_the_sensor_runs_out_of_setups(tmp_path, capsys):
    """A sensor has ``setups_per_sensor`` setup indices: a run that draws new ones every
    epoch ends, with its results written, at the last epoch that still has new ones (session
    12: a 45-min run died at epoch 38 on index 1011 and wrote no result)."""
    assert EpochRecordings(setups=2, first_setup=995, new_setups=True).max_epochs() == 2
    assert EpochRecordings(setups=2, first_setup=10).max_epochs() is None
    val = save_dataset(tmp_path / 'val.npz',
                       simulate_dataset('paper', sessions=1, seconds=0.3, seed=7, setups=2))
    run = tmp_path / 'run'
    assert edgefbg(['train', '--data', 'sim:paper', '--sim-setups', '2', '--sim-sessions', '1',
                    '--sim-seconds', '0.3', '--sim-new-setups', '--sim-first-setup', '995',
                    '--config', 'tiny', '--epochs', '5', '--no-progress', '--val', str(val),
                    '-o', str(run)]) == 0
    assert 'epochs capped at 2' in capsys.readouterr().err
    assert (run / 'result.json').is_file()
    assert len((run / 'history.csv').read_text().splitlines()) == 1 + 2
    assert edgefbg(['train', '--data', 'sim:paper', '--sim-setups', '2', '--sim-new-setups',
                    '--sim-first-setup', '999', '--config', 'tiny', '--val', str(val),
                    '-o', str(tmp_path / 'none')]) == 2
    assert 'leaves no room' in capsys.readouterr().err


@pytest.mark.parametrize('stream', [
    EpochRecordings('paper', sessions=30, setups=8, seed=6100, first_setup=400, new_setups=True,
                    known_setups=24, overrides=(('shape.curvature_rms', 7.0),)),
    EpochRecordings('paper', sessions=4, setups=2, seed=6200, first_setup=30, new_setups=True,
                    known_setups=24, mix=('harsh',)),
    EpochRecordings('paper', sessions=5, setups=3, seconds=0.4, seed=7)])
def test_a_described_stream_is_rebuilt_as_it_was(stream):
    """`describe` goes into an exported model's trained_on; `described` reads it back, so a
    benchmark can rebuild the recordings a model trained on (bench_memorization.py)."""
    assert EpochRecordings.described(stream.describe(12)) == (stream, 12)
    other, _ = EpochRecordings.described(stream.describe(12), seed=9000)
    assert other.seed == 9000 and other.first_setup == stream.first_setup
    with pytest.raises(ValueError, match='not a sim:PRESET stream'):
        EpochRecordings.described({'source': 'runs/x.npz'})
    # a description written while `paper` had the smooth prior (no `shape_prior`) reads as it
    old = {k: v for k, v in stream.describe(12).items() if k != 'shape_prior'}
    assert EpochRecordings.described(old)[0] == dataclasses.replace(stream, preset='smooth')
