"""The Trainer object: callbacks decide when to stop, run files are their own classes."""

import json

import numpy as np
import pytest
import torch
from helpers_learn import synthetic_dataset

from edgefbg_ros.learn import preset
from edgefbg_ros.learn.callbacks import Callback, EarlyStopping
from edgefbg_ros.learn.run_files import Checkpoint
from edgefbg_ros.learn.trainer import Trainer


@pytest.fixture(scope='module')
def data():
    ds = synthetic_dataset(240, 4, seed=2)
    return ds.subset(np.arange(180)), ds.subset(np.arange(180, 240))


class Recorder(Callback):
    """Counts hooks; stops after ``stop_after`` batches with its own reason."""

    def __init__(self, stop_after=None):
        self.batches, self.epochs, self.started, self.ended = 0, [], 0, 0
        self.stop_after = stop_after

    def on_train_start(self, trainer):
        self.started += 1

    def on_batch_end(self, trainer):
        self.batches += 1
        return 'enough' if self.stop_after and self.batches >= self.stop_after else None

    def on_epoch_end(self, trainer, record):
        self.epochs.append(record['epoch'])

    def on_train_end(self, trainer):
        self.ended += 1


def test_a_callback_stops_mid_epoch_with_its_reason(data):
    cfg = preset('tiny')
    cfg.epochs = 4
    rec = Recorder(stop_after=2)
    res = Trainer(cfg, *data, callbacks=[rec]).run()
    assert res.stopped == 'enough' and rec.batches == 2 and rec.epochs == [1]
    assert rec.started == rec.ended == 1 and len(res.history) == 1
    # 2 batches of 64 samples seen, then the epoch is validated as usual
    assert res.history[0]['samples_per_s'] * res.history[0]['seconds'] == pytest.approx(128)


def test_without_callbacks_all_epochs_run_and_best_weights_return(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.optim.lr = 3, 0.3
    trainer = Trainer(cfg, *data, run_dir=tmp_path / 'r', callbacks=[Recorder()])
    res = trainer.run()
    assert res.stopped == 'epochs' and [h['epoch'] for h in res.history] == [1, 2, 3]
    best = min(h['val_rmse_mm'] for h in res.history)
    assert res.best_val_rmse_mm == best
    assert res.best_epoch == 1 + int(np.argmin([h['val_rmse_mm'] for h in res.history]))
    saved = json.loads((tmp_path / 'r' / 'result.json').read_text())
    assert saved['stopped'] == 'epochs' and saved['best_epoch'] == res.best_epoch
    ck = torch.load(Checkpoint(tmp_path / 'r').path, weights_only=True)
    assert ck['epoch'] == 3 and ck['bad_epochs'] == 3 - res.best_epoch


def test_a_stopped_run_resumes_as_stopped(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.optim.lr = 6, 0.3
    first = Trainer(cfg, *data, run_dir=tmp_path / 'r', callbacks=[EarlyStopping(1)]).run()
    assert first.stopped == 'early_stopping' and len(first.history) < 6
    rec = Recorder()
    again = Trainer(cfg, *data, run_dir=tmp_path / 'r', callbacks=[EarlyStopping(1), rec]).run()
    assert again.stopped == 'early_stopping' and rec.epochs == []
    assert again.history == first.history and again.best_epoch == first.best_epoch


class Killed(Exception):
    pass


class KillAt(Recorder):
    """Dies at batch ``n`` (mid-epoch), as a run killed for its time or its data would."""

    def __init__(self, n):
        super().__init__()
        self.n = n

    def on_batch_end(self, trainer):
        super().on_batch_end(trainer)
        if self.batches >= self.n:
            raise Killed


def test_an_interrupted_run_exports_naming_its_data_and_one_that_cannot_is_refused(
        data, tmp_path, capsys):
    """The default model ``edgefbg_cnn@40203c0061cf`` came from a killed run: no result.json,
    so its ``edgefbg.trained_on`` said nothing. Every checkpoint now keeps what the run trained
    on."""
    from edgefbg_ros.learn.export import export_onnx
    from edgefbg_ros.learn.run_files import RunFileError
    from edgefbg_ros.runtime.onnx_model import ShapeModel
    cfg = preset('tiny')
    cfg.epochs = 5
    run = tmp_path / 'r'
    trainer = Trainer(cfg, *data, run_dir=run, callbacks=[KillAt(7)])   # 3 batches per epoch
    with pytest.raises(Killed):
        trainer.run()
    assert not (run / 'result.json').exists()
    trained_on = json.loads(ShapeModel(export_onnx(run, tmp_path / 'm.onnx')).metadata[
        'trained_on'])
    assert trained_on['train'] == trainer.info['train'] and trained_on['train']['sha256']
    assert trained_on['val'] == trainer.info['val']
    assert 'interrupted at epoch 2' in capsys.readouterr().err
    ck = torch.load(Checkpoint(run).path, weights_only=True)
    del ck['info']                                    # a checkpoint of an earlier version
    torch.save(ck, Checkpoint(run).path)
    with pytest.raises(RunFileError, match='cannot say what it was trained on'):
        export_onnx(run, tmp_path / 'n.onnx')


class LearningRates(Callback):
    """The rate each optimizer step used."""

    def __init__(self):
        self.rates = []

    def on_batch_end(self, trainer):
        self.rates.append(trainer.optimizer.param_groups[0]['lr'])


def test_warm_up_raises_the_rate_linearly_and_a_resumed_run_continues_it(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.warmup_steps = 3, 6                      # 3 batches per epoch
    lr = cfg.optim.lr
    want = [lr * k / 6 for k in range(1, 7)] + [lr] * 3
    whole = LearningRates()
    Trainer(cfg, *data, callbacks=[whole]).run()
    np.testing.assert_allclose(whole.rates, want, rtol=1e-12)

    run = tmp_path / 'r'
    first, second = LearningRates(), LearningRates()
    cfg.epochs = 1
    Trainer(cfg, *data, run_dir=run, callbacks=[first]).run()
    cfg.epochs = 3
    resumed = Trainer(cfg, *data, run_dir=run, callbacks=[second])
    assert resumed.steps == 3
    resumed.run()
    np.testing.assert_allclose(first.rates + second.rates, want, rtol=1e-12)
    cfg.warmup_steps = -1
    with pytest.raises(ValueError, match='warmup_steps'):
        cfg.validate()


class RawWeights(Callback):
    """The raw (optimized) regressor weights after every optimizer step."""

    def __init__(self):
        self.steps = []

        self.averages = []

    def on_batch_end(self, trainer):
        self.steps.append({k: v.detach().clone()
                           for k, v in trainer.task.regressor().state_dict().items()})

    def on_epoch_end(self, trainer, record):
        self.averages.append({k: v.detach().clone()
                              for k, v in trainer.ema.module.state_dict().items()})


def test_the_weight_average_is_the_exponential_one_and_is_what_the_run_keeps(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.optim.lr, cfg.ema_decay = 3, 0.3, 0.6
    raw = RawWeights()
    trainer = Trainer(cfg, *data, run_dir=tmp_path / 'r', callbacks=[raw])
    start = {k: v.detach().clone() for k, v in trainer.task.regressor().state_dict().items()}
    res = trainer.run()
    assert len(raw.steps) == 9                                 # 3 batches per epoch
    want = {k: v for k, v in start.items() if v.is_floating_point()}    # BatchNorm's too
    for w in raw.steps:
        want = {k: 0.6 * want[k] + 0.4 * w[k] for k in want}
    got = trainer.ema.module.state_dict()
    for k in want:
        torch.testing.assert_close(got[k], want[k], rtol=1e-5, atol=1e-6)
    assert not torch.allclose(got['head.1.weight'], raw.steps[-1]['head.1.weight'], atol=1e-3)
    assert all(h['val_rmse_raw_mm'] != h['val_rmse_mm'] for h in res.history)
    assert trainer.validate()[1] == pytest.approx(res.history[-1]['val_rmse_mm'])
    best = torch.load(tmp_path / 'r' / 'model.pt', weights_only=True)
    for k in want:
        torch.testing.assert_close(best[k], raw.averages[res.best_epoch - 1][k])
    cfg.ema_decay = 1.0
    with pytest.raises(ValueError, match='ema_decay'):
        cfg.validate()


def test_a_resumed_run_continues_its_weight_average(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.optim.lr, cfg.ema_decay = 3, 0.3, 0.8
    whole = Trainer(cfg, *data).run()
    cfg.epochs = 1
    Trainer(cfg, *data, run_dir=tmp_path / 'r').run()
    cfg.epochs = 3
    resumed = Trainer(cfg, *data, run_dir=tmp_path / 'r').run()
    for a, b in zip(whole.history, resumed.history):
        assert a['val_rmse_mm'] == pytest.approx(b['val_rmse_mm'], rel=1e-6)
        assert a['val_rmse_raw_mm'] == pytest.approx(b['val_rmse_raw_mm'], rel=1e-6)


@pytest.mark.parametrize('name,ema', [('tiny', 0.0), ('tiny', 0.7), ('tiny_siamese', 0.0)])
def test_the_last_weights_export_as_the_run_ended_and_say_so(data, tmp_path, name, ema):
    """``edgefbg export --weights last``: the last epoch's weights (their average where kept,
    the Siamese network's arm otherwise), named in the metadata; a best-weights test score is
    not put on them."""
    from edgefbg_ros.learn.export import export_onnx
    from edgefbg_ros.learn.run_predictor import load_shape_model
    from edgefbg_ros.runtime.onnx_model import ShapeModel
    cfg = preset(name)
    cfg.epochs, cfg.optim.lr, cfg.ema_decay = 3, 0.3, ema
    run = tmp_path / 'r'
    class Final(Callback):
        def on_train_end(self, trainer):               # before the best weights come back
            self.state = {k: v.clone() for k, v in trainer.scored().state_dict().items()}

    final = Final()
    trainer = Trainer(cfg, *data, run_dir=run, callbacks=[final])
    trainer.run()
    want = final.state
    last, _ = load_shape_model(run, 'last')
    best, _ = load_shape_model(run, 'best')
    for k, v in last.regressor.state_dict().items():
        torch.testing.assert_close(v, want[k])
    assert any(not torch.equal(v, best.regressor.state_dict()[k])
               for k, v in last.regressor.state_dict().items()) or trainer.best_epoch == 3
    (run / 'test_metrics.json').write_text(json.dumps({'split': 'sessions', 'tip_mm': {}}))
    meta = ShapeModel(export_onnx(run, tmp_path / 'm.onnx', weights='last')).metadata
    assert json.loads(meta['trained_on'])['weights'] == {'state': 'last', 'epoch': 3}
    metrics = json.loads(meta['metrics'])
    assert metrics['split'] == 'validation' and metrics['weights'] == 'last'
    assert metrics['rmse_mm']['global'] == pytest.approx(trainer.history[-1]['val_rmse_mm'])
    meta = ShapeModel(export_onnx(run, tmp_path / 'b.onnx')).metadata
    assert json.loads(meta['metrics'])['split'] == 'sessions'
    assert json.loads(meta['trained_on'])['weights'] == {
        'state': 'best', 'epoch': trainer.best_epoch, 'select_on': 'rmse'}
    with pytest.raises(ValueError, match='weights must be one of'):
        load_shape_model(run, 'final')


@pytest.mark.parametrize('select_on,best,lr_cut', [('rmse', 1, True), ('tip_median', 2, False)])
def test_the_selection_score_picks_the_best_epoch_and_drives_the_schedule(data, select_on, best,
                                                                        lr_cut):
    """``select_on``: an epoch whose RMSE rose while its tip error fell is the best one only
    when selecting on the tip; the plateau schedule counts bad epochs on the same score."""
    cfg = preset('tiny')
    cfg.select_on, cfg.lr_schedule, cfg.lr_patience = select_on, 'plateau', 0
    trainer = Trainer(cfg, *data)
    lr = trainer.optimizer.param_groups[0]['lr']
    for epoch, rmse, tip in [(1, 10.0, 9.0), (2, 11.0, 8.0)]:
        trainer._end_epoch({'epoch': epoch, 'val_rmse_mm': rmse, 'val_tip_median_mm': tip})
    assert trainer.best_epoch == best and trainer.bad_epochs == 2 - best
    assert trainer.best_val == {'rmse': 10.0, 'tip_median': 8.0}[select_on]
    assert trainer.best_val_rmse() == {1: 10.0, 2: 11.0}[best]
    assert (trainer.optimizer.param_groups[0]['lr'] < lr) == lr_cut
    trainer._end_epoch({'epoch': 3, 'val_rmse_mm': 9.0, 'val_tip_median_mm': float('nan')})
    assert trainer.best_epoch == (3 if select_on == 'rmse' else 2)   # no tip: not a best epoch


def test_a_run_selected_on_the_tip_keeps_that_epoch_and_reports_its_rmse(data, tmp_path):
    cfg = preset('tiny')
    cfg.epochs, cfg.optim.lr, cfg.select_on = 4, 0.3, 'tip_median'

    class States(Callback):
        def __init__(self):
            self.states = []

        def on_epoch_end(self, trainer, record):
            self.states.append({k: v.clone() for k, v in trainer.scored().state_dict().items()})

    states = States()
    res = Trainer(cfg, *data, run_dir=tmp_path / 'r', callbacks=[states]).run()
    tips = [h['val_tip_median_mm'] for h in res.history]
    assert res.best_epoch == 1 + int(np.argmin(tips))
    assert res.best_val_rmse_mm == res.history[res.best_epoch - 1]['val_rmse_mm']
    saved = torch.load(tmp_path / 'r' / 'model.pt', weights_only=True)
    for k, v in states.states[res.best_epoch - 1].items():
        torch.testing.assert_close(saved[k], v)
    result = json.loads((tmp_path / 'r' / 'result.json').read_text())
    assert result['best_val_rmse_mm'] == pytest.approx(res.best_val_rmse_mm)
    cfg.select_on = 'loss'
    with pytest.raises(ValueError, match='select_on'):
        cfg.validate()


def test_validation_scores_known_and_new_setups_apart(tmp_path):
    """Validation data holding setups training has and setups it has not: the history keeps
    each group's tip median beside the pooled one; one group alone adds no columns."""
    from edgefbg_ros.learn.trainer import setup_groups, val_scores_mm
    ds = synthetic_dataset(320, 8, seed=3, setups=4)           # sessions 2k, 2k+1: setup k
    train = ds.subset(np.flatnonzero(np.isin(ds.session, [0, 2, 4])))     # setups 0, 1, 2
    val = ds.subset(np.flatnonzero(np.isin(ds.session, [1, 6, 7])))       # setups 0, 3, 3
    groups = setup_groups(train, val)
    assert groups['known_setups'].sum() == 40 and groups['new_setups'].sum() == 80
    assert not setup_groups(train, ds.subset(np.flatnonzero(ds.session == 1)))
    cfg = preset('tiny')
    cfg.epochs = 2
    trainer = Trainer(cfg, train, val, run_dir=tmp_path / 'r')
    res = trainer.run()
    reg = trainer.scored().eval()                        # the best epoch's weights again
    with torch.inference_mode():
        pts = trainer.inverse(reg(trainer.xv))
    best = res.history[res.best_epoch - 1]
    for name, mask in groups.items():
        want = val_scores_mm(pts[torch.as_tensor(mask)], trainer.truth_val[mask])[1]
        assert best[f'val_tip_median_{name}_mm'] == pytest.approx(want, rel=1e-5)
    assert best['val_tip_median_known_setups_mm'] != best['val_tip_median_new_setups_mm']
    header = (tmp_path / 'r' / 'history.csv').read_text().splitlines()[0]
    assert 'val_tip_median_known_setups_mm' in header and 'val_tip_median_new_setups_mm' in header
    plain = Trainer(cfg, train, ds.subset(np.flatnonzero(ds.session == 1))).run()
    assert not any('setups' in k for k in plain.history[-1])


def test_a_history_whose_later_epochs_have_more_columns_is_written_whole(tmp_path):
    """A run resumed by a version that records more per epoch keeps its earlier rows."""
    from edgefbg_ros.learn.run_files import RunArtefacts
    history = [{'epoch': 1, 'val_rmse_mm': 3.0},
               {'epoch': 2, 'val_rmse_mm': 2.0, 'val_tip_median_new_setups_mm': 4.0}]
    RunArtefacts(tmp_path).write_history(history)
    rows = (tmp_path / 'history.csv').read_text().splitlines()
    assert rows == ['epoch,val_rmse_mm,val_tip_median_new_setups_mm', '1,3.0,', '2,2.0,4.0']
