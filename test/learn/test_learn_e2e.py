"""End-to-end smoke run on a tiny twin set: train (CNN and Siamese) -> export -> parity ->
evaluate (ONNX equals run dir) -> contract check; plus resume, determinism, callbacks."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from helpers_contract import assert_honours_contract

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.learn import export_onnx, fit, load_run_predictor, preset
from edgefbg_ros.learn.export import parity_mm
from edgefbg_ros.learn.run_predictor import load_shape_model
from edgefbg_ros.learn.trainer import Trainer
from edgefbg_ros.runtime.noise import typical_noise
from edgefbg_ros.sim import simulate_dataset


@pytest.fixture(scope='module')
def data_path(tmp_path_factory):
    arrays = simulate_dataset('paper', sessions=3, seconds=1.5, seed=3)
    return save_dataset(tmp_path_factory.mktemp('data') / 'tiny.npz', arrays)


@pytest.fixture(scope='module')
def parts(data_path):
    ds = load_dataset(data_path)
    s = split_indices(ds, 'sessions', seed=0)
    return ds.subset(s.train), ds.subset(s.val), ds.subset(s.test)


@pytest.mark.slow
@pytest.mark.parametrize('config', ['tiny', 'tiny_siamese'])
def test_train_export_evaluate(tmp_path, data_path, parts, config):
    run = tmp_path / 'run'
    assert edgefbg(['train', '--data', str(data_path), '--config', config, '-o', str(run),
                    '--epochs', '1', '--no-progress']) == 0
    for name in ('config.yaml', 'scalers.npz', 'model.pt', 'checkpoint.pt', 'history.csv',
                 'history.png', 'result.json', 'split.json', 'test_metrics.json'):
        assert (run / name).is_file(), name
    ck = torch.load(run / 'checkpoint.pt', weights_only=True)
    assert ck['epoch'] == 1 and len(ck['history']) == 1
    test_metrics = json.loads((run / 'test_metrics.json').read_text())
    assert test_metrics['split'] == 'sessions' and test_metrics['n'] == len(parts[2])

    onnx_path = tmp_path / 'model.onnx'
    assert edgefbg(['export', str(run), '-o', str(onnx_path)]) == 0
    model, cfg = load_shape_model(run)
    assert cfg.model == {'tiny': 'cnn', 'tiny_siamese': 'siamese'}[config]
    test = parts[2]
    assert parity_mm(model, onnx_path, test.spectra) <= 1e-3

    import onnx
    meta = {p.key: p.value for p in onnx.load(str(onnx_path)).metadata_props}
    assert meta['edgefbg.target_scaling'] == 'M4'
    assert json.loads(meta['edgefbg.metrics'])['tip_mm'] == test_metrics['tip_mm']
    assert json.loads(meta['edgefbg.architecture'])['model'] == cfg.model
    # the training recordings' read-out noise, which infer compares the live stream's with
    train = parts[0]
    assert float(meta['edgefbg.input_noise_fano']) == pytest.approx(typical_noise(
        train.spectra, np.stack([train.sensor, train.setup, train.session], 1)), rel=1e-5)

    reports = {}
    for kind, model_path in (('run', run), ('onnx', onnx_path)):
        out = tmp_path / f'eval_{kind}'
        assert edgefbg(['evaluate', '--model', str(model_path), '--data', str(data_path),
                        '--split', 'sessions', '-o', str(out)]) == 0
        reports[kind] = json.loads((out / 'metrics.json').read_text())
    for key in ('tip_mm', 'rmse_mm'):
        for stat in ('median', 'iqr', 'mean', 'p95'):
            assert reports['onnx'][key][stat] == pytest.approx(reports['run'][key][stat],
                                                               abs=1e-3)
    assert reports['run']['tip_mm'] == pytest.approx(test_metrics['tip_mm'], abs=1e-3)

    assert_honours_contract('model', onnx_path, data_path)


def test_resume_continues_exactly_and_is_deterministic(tmp_path, parts):
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.patience = 2, 5
    full = fit(cfg, train, val, run_dir=tmp_path / 'full', progress=False)
    cfg.epochs = 1
    fit(cfg, train, val, run_dir=tmp_path / 'resumed', progress=False)
    cfg.epochs = 2
    resumed = fit(cfg, train, val, run_dir=tmp_path / 'resumed', progress=False)
    assert resumed.info['resumed_at_epoch'] == 2
    assert [h['epoch'] for h in resumed.history] == [1, 2]
    for a, b in zip(full.history, resumed.history):
        assert a['train_loss'] == pytest.approx(b['train_loss'], rel=1e-5)
        assert a['val_rmse_mm'] == pytest.approx(b['val_rmse_mm'], rel=1e-5)
    x = torch.as_tensor(val.spectra[:8])
    torch.testing.assert_close(full.model(x), resumed.model(x))
    other = preset('tiny')
    other.optim.lr = 0.5
    with pytest.raises(ValueError, match='different configuration'):
        fit(other, train, val, run_dir=tmp_path / 'full', progress=False)


@pytest.mark.slow
def test_resume_refuses_other_data_or_a_replaced_init_file(tmp_path, parts):
    """The configuration names data and ``init_from`` by path: the same command after the
    data were re-simulated, or after the source file was replaced (a new shipped default),
    must not continue the old run as if it had trained on the new inputs."""
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs = 1
    fit(cfg, train, val, run_dir=tmp_path / 'a', progress=False)
    fit(dataclasses.replace(cfg, seed=99), train, val, run_dir=tmp_path / 'b', progress=False)
    src = tmp_path / 'src.onnx'
    export_onnx(tmp_path / 'a', src)
    tune = dataclasses.replace(cfg, init_from=str(src), epochs=1)
    first = fit(tune, train, val, run_dir=tmp_path / 'tune', progress=False)
    again = dataclasses.replace(tune, epochs=2)
    assert fit(again, train, val, run_dir=tmp_path / 'tune', progress=False).info[
        'resumed_at_epoch'] == 2                          # the same inputs resume as before
    other_train = train.subset(np.arange(len(train.spectra) - 10))
    with pytest.raises(ValueError, match=r'other inputs \(train differ\)'):
        fit(again, other_train, val, run_dir=tmp_path / 'tune', progress=False)
    export_onnx(tmp_path / 'b', src)                      # the file replaced at the same path
    with pytest.raises(ValueError, match=r'init_from \(weights '
                       + first.info['init_from']['sha256']):
        fit(again, train, val, run_dir=tmp_path / 'tune', progress=False)
    fresh = fit(again, train, val, run_dir=tmp_path / 'tune', progress=False, resume=False)
    assert fresh.info['init_from']['sha256'] != first.info['init_from']['sha256']
    assert 'resumed_at_epoch' not in fresh.info
    import onnx
    meta = {p.key: p.value for p in onnx.load(str(export_onnx(
        tmp_path / 'tune', tmp_path / 'tuned.onnx'))).metadata_props}
    assert json.loads(meta['edgefbg.trained_on'])['init_from'] == {
        'run': str(src), 'sha256': fresh.info['init_from']['sha256']}


def test_callback_stops_or_raises_and_budget(parts):
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.patience = 5, 5
    seen = []
    res = fit(cfg, train, val, on_epoch=lambda e, v: seen.append((e, v)) or e >= 2,
              progress=False)
    assert res.stopped == 'callback' and [e for e, _ in seen] == [1, 2]
    assert seen[res.best_epoch - 1][1] == res.best_val_rmse_mm

    class Pruned(Exception):
        pass

    def prune(epoch, value):
        raise Pruned

    with pytest.raises(Pruned):
        fit(cfg, train, val, on_epoch=prune, progress=False)
    res = fit(cfg, train, val, max_minutes=1e-6, progress=False)
    assert res.stopped == 'max_minutes' and len(res.history) == 1


def test_best_checkpoint_is_restored(tmp_path, parts):
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.patience = 3, 3
    cfg.optim.lr = 0.3           # noisy on purpose: later epochs are often worse
    res = fit(cfg, train, val, run_dir=tmp_path / 'r', progress=False)
    pred = load_run_predictor(tmp_path / 'r').predict(val.spectra)
    d2 = ((pred - val.points) ** 2).sum(-1)[:, 1:]
    rmse = 1e3 * np.sqrt(np.nanmean(d2))
    assert rmse == pytest.approx(res.best_val_rmse_mm, rel=1e-4)
    out = export_onnx(res, tmp_path / 'm.onnx', metadata_extra={'trained_on': 'tiny set'})
    import onnx
    meta = {p.key: p.value for p in onnx.load(str(out)).metadata_props}
    assert meta['edgefbg.trained_on'] == 'tiny set'


def test_bad_inputs_are_refused(tmp_path, parts):
    train, val, _ = parts
    with pytest.raises(FileNotFoundError, match='not a training run'):
        load_run_predictor(tmp_path)
    cfg = preset('tiny')
    cfg.target_scaling = 'M7'
    with pytest.raises(ValueError, match='target_scaling'):
        fit(cfg, train, val, progress=False)
    (tmp_path / 'r').mkdir()
    cfg = preset('tiny')
    cfg.epochs = 1
    fit(cfg, train, val, run_dir=tmp_path / 'r', progress=False)
    pred = load_run_predictor(tmp_path / 'r')
    with pytest.raises(ValueError, match='spectra must be'):
        pred.predict(np.zeros((2, 3, 100), np.float32))
    with pytest.raises(ValueError, match='NaN'):
        pred.predict(np.full((2, 3, 125), np.nan, np.float32))


def test_bf16_training_is_close_to_fp32(parts):
    train, val, _ = parts
    scores = {}
    for precision in ('fp32', 'bf16'):
        cfg = preset('tiny')
        cfg.epochs, cfg.precision = 1, precision
        scores[precision] = fit(cfg, train, val, progress=False).best_val_rmse_mm
    assert np.isfinite(scores['bf16'])
    assert scores['bf16'] == pytest.approx(scores['fp32'], rel=0.05)


def test_plateau_schedule_halves_the_rate_after_a_plateau(parts):
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.patience = 5, 10
    cfg.optim.lr = 0.3           # noisy on purpose: some epochs do not improve
    cfg.lr_schedule, cfg.lr_factor, cfg.lr_patience = 'plateau', 0.5, 0
    hist = fit(cfg, train, val, progress=False).history
    best, lr = float('inf'), cfg.optim.lr
    for row in hist:
        assert row['lr'] == pytest.approx(lr)
        if row['val_rmse_mm'] < best:
            best = row['val_rmse_mm']
        else:
            lr *= cfg.lr_factor
    assert lr < cfg.optim.lr, 'no plateau happened: the test did not exercise the schedule'
    cfg.lr_schedule = 'cosine'
    with pytest.raises(ValueError, match='lr_schedule'):
        cfg.validate()


@pytest.mark.parametrize('partner_grad', [True, False])
def test_siamese_with_genuine_partners_from_other_sessions(parts, partner_grad):
    train, val, _ = parts
    cfg = preset('tiny_siamese')
    cfg.epochs, cfg.siamese.genuine_from = 2, 'other_sessions'
    cfg.siamese.partner_grad = partner_grad
    res = fit(cfg, train, val, progress=False)
    assert len(res.history) == 2 and np.isfinite(res.best_val_rmse_mm)
    assert res.history[-1]['train_loss'] < res.history[0]['train_loss']
    assert preset('paper_siamese_xsess').siamese.genuine_from == 'other_sessions'


@pytest.mark.slow
def test_init_from_an_exported_curvature_model_starts_as_that_model(tmp_path, parts, capsys):
    """Fine-tuning the shipped ``.onnx`` must start from the shipped model: its input scaling
    (not one refitted on the new data) and the curvature decoder's marker offsets and base
    rotation, which the exporter folds into anonymous constants and ``init_from`` recovers
    from the graph's output. Without them the shipped model started at several times its own
    validation RMSE (8ed43c6)."""
    from edgefbg_ros.learn.network import ShapeNet
    from edgefbg_ros.learn.trainer import Trainer
    from edgefbg_ros.runtime.onnx_model import ShapeModel
    train, val, test = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.target_scaling, cfg.optim.lr = 1, 'curvature_bishop', 1e-6
    fit(cfg, train, val, run_dir=tmp_path / 'src', progress=False)
    state = torch.load(tmp_path / 'src' / 'model.pt', weights_only=True)
    gen = torch.Generator().manual_seed(5)     # a fitted decoder: markers off-axis, base turned
    state['decoder.offset'] = 2e-3 * torch.randn(state['decoder.offset'].shape, generator=gen)
    state['decoder.base_rotvec'] = torch.tensor([0.01, -0.05, 0.02])
    torch.save(state, tmp_path / 'src' / 'model.pt')
    onnx_path = export_onnx(tmp_path / 'src', tmp_path / 'src.onnx')
    rng = np.random.default_rng(0)
    probe = (test.spectra * rng.uniform(0.3, 1.7, (len(test), 1, 125))).astype(np.float32)
    want = ShapeModel(onnx_path).predict(probe)   # near one shape: the decoder places it
    src_scaled = Trainer(dataclasses.replace(cfg, epochs=1), train, val).in_scale.transform(probe)
    tilt = np.linspace(1.0, 2.0, train.spectra.shape[-1], dtype=np.float32)
    brighter = dataclasses.replace(train, spectra=train.spectra * tilt)   # not a z-score's affine
    for source in (onnx_path, tmp_path / 'src'):
        again = preset('tiny')
        again.target_scaling, again.init_from = 'curvature_bishop', str(source)
        trainer = Trainer(again, brighter, val)
        info = trainer.info['init_from']
        assert info['input_scaling'] == 'source'
        np.testing.assert_allclose(trainer.in_scale.transform(probe), src_scaled,  # the inputs
                                   rtol=1e-5, atol=1e-5)
        net = ShapeNet(trainer.task.regressor(), trainer.in_scale, trainer.out_scale).eval()
        with torch.no_grad():
            got = net(torch.as_tensor(probe)).numpy()
        assert np.abs(got - want).max() * 1e3 < 0.01, source
    assert info.get('recovered') is None                       # a run directory has them all
    exported = Trainer(dataclasses.replace(again, init_from=str(onnx_path)), brighter, val)
    recovered = exported.info['init_from']['recovered']
    assert set(recovered) == {'decoder.offset', 'decoder.base_rotvec'}
    assert exported.info['init_from']['recovered_max_mm'] < 0.01
    assert 'input scaling' not in capsys.readouterr().err
    other = Trainer(dataclasses.replace(again, init_from=str(onnx_path),
                                        input_scaling='zscore_multi'), brighter, val)
    assert other.info['init_from']['input_scaling'] == 'refitted'   # another kind: refitted,
    assert other.info['init_from']['recovered_max_mm'] < 0.01        # recovered with its own
    assert 'its input scaling is zscore1d' in capsys.readouterr().err   # and the user told
    refit = Trainer(dataclasses.replace(again, init_from=str(onnx_path), init_scaling='refit'),
                    brighter, val)                           # a new sensor: its own scaling
    assert refit.info['init_from']['input_scaling'] == 'refitted'
    np.testing.assert_allclose(refit.in_scale.mean, brighter.spectra.mean(), rtol=1e-4)
    assert not np.allclose(refit.in_scale.transform(probe), src_scaled, rtol=1e-2, atol=1e-2)
    assert refit.info['init_from']['recovered_max_mm'] < 0.01
    assert 'input scaling' not in capsys.readouterr().err
    with pytest.raises(ValueError, match='init_scaling must be one of'):
        dataclasses.replace(again, init_scaling='keep').validate()


def test_init_from_a_run_or_its_exported_model_copies_its_weights(tmp_path, parts, capsys):
    """``train --init-from`` takes a run directory or a model file (a user may have only the
    shipped ``.onnx``): every tensor of the source's regressor lands in the new model."""
    import onnx
    from onnx import numpy_helper

    from edgefbg_ros.learn.trainer import Trainer
    train, val, _ = parts
    cfg = preset('tiny')
    cfg.epochs = 1
    fit(cfg, train, val, run_dir=tmp_path / 'src', progress=False)
    onnx_path = export_onnx(tmp_path / 'src', tmp_path / 'src.onnx')
    want = {i.name[len('regressor.'):]: numpy_helper.to_array(i)
            for i in onnx.load(str(onnx_path)).graph.initializer
            if i.name.startswith('regressor.')}
    for source in (tmp_path / 'src', onnx_path):
        cfg2 = preset('tiny')
        cfg2.init_from, cfg2.seed = str(source), 123
        trainer = Trainer(cfg2, train, val)
        got = trainer.task.regressor().state_dict()
        # the run's model.pt also holds BatchNorm's num_batches_tracked, the graph does not
        assert trainer.info['init_from']['tensors'] >= len(want)
        assert trainer.info['init_from']['not_fitting'] == []
        for name, value in want.items():
            np.testing.assert_array_equal(got[name].numpy(), value, err_msg=name)
    assert 'warning' not in capsys.readouterr().err
    head = preset('tiny')                       # another target space: a new head, said aloud
    head.init_from, head.target_scaling = str(onnx_path), 'curvature_bishop'
    skipped = Trainer(head, train, val).info['init_from']['not_fitting']
    assert skipped and set(skipped) < set(want)
    assert f'{len(skipped)} of its {len(want)} tensors do not fit' in capsys.readouterr().err
    other = preset('tiny')
    other.init_from = str(onnx_path)
    other.arch.conv = [dataclasses.replace(c, channels=c.channels + 1) for c in other.arch.conv]
    other.arch.head_hidden += 1
    with pytest.raises(ValueError, match='none of its'):
        Trainer(other, train, val)
    (tmp_path / 'junk.onnx').write_bytes(b'not a model')
    junk = preset('tiny')
    junk.init_from = str(tmp_path / 'junk.onnx')
    with pytest.raises(ValueError, match='junk.onnx: not a readable ONNX model'):
        Trainer(junk, train, val)


@pytest.mark.slow
@pytest.mark.parametrize('name, op', [('relu', 'Relu'), ('silu', 'Mul')])
def test_another_activation_trains_exports_and_runs_in_every_runtime(tmp_path, parts, name, op):
    """``arch.activation`` replaces the regressor's Sigmoids; its ONNX file keeps parity and runs
    in ``onnx_graph`` (what ``calibrate`` differentiates) as in onnxruntime."""
    import onnx
    import onnxruntime as ort

    from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
    train, val, test = parts
    cfg = preset('tiny')
    cfg.epochs, cfg.target_scaling, cfg.arch.head_hidden = 1, 'curvature_bishop', 16
    cfg.arch.activation = name
    res = fit(cfg, train, val, run_dir=tmp_path / 'r', progress=False)
    kinds = {type(m).__name__ for m in res.model.modules()}
    assert 'Sigmoid' not in kinds and {'ReLU': 'relu', 'SiLU': 'silu'}.keys() & kinds
    out = export_onnx(res, tmp_path / 'm.onnx')
    proto = onnx.load(str(out))
    ops = [n.op_type for n in proto.graph.node]
    assert ops.count(op) >= len(cfg.arch.conv) + 1          # every conv block and the head
    arch = json.loads({p.key: p.value for p in proto.metadata_props}['edgefbg.architecture'])
    assert arch['activation'] == name
    assert parity_mm(res.model, out, test.spectra) < 1e-3
    want = ort.InferenceSession(str(out), providers=['CPUExecutionProvider']).run(
        None, {'spectra': test.spectra})[0]
    with torch.no_grad():
        got = OnnxGraph(proto)(torch.from_numpy(test.spectra)).numpy()
    assert np.abs(got - want).max() < 1e-6
    from edgefbg_ros.learn.trainer import Trainer
    for source in (out, tmp_path / 'r'):             # fine-tuning needs the same function
        again = dataclasses.replace(cfg, init_from=str(source))
        assert Trainer(again, train, val).info['init_from']
        other = dataclasses.replace(again, arch=dataclasses.replace(cfg.arch,
                                                                    activation='sigmoid'))
        with pytest.raises(ValueError, match=f"activation '{name}', this configuration "
                                             "'sigmoid'"):
            Trainer(other, train, val)


@pytest.mark.slow
def test_train_without_config_takes_the_network_of_its_init_source(tmp_path, data_path, parts,
                                                                   capsys):
    """``train --init-from MODEL.onnx`` without ``--config``: the file's own network (layers,
    activation, head, scalings, curvature stations from its metadata) with the ``finetune``
    preset's training settings; a run directory gives its own config.yaml. A file whose
    metadata do not describe its weights is refused, not guessed."""
    import onnx

    from edgefbg_ros.learn.init_source import config_from_source
    from edgefbg_ros.learn.train_config import load_config
    train, val, _ = parts
    cfg = preset('tiny_siamese')
    cfg.epochs, cfg.arch.activation, cfg.input_scaling = 1, 'relu', 'zscore_multi'
    cfg.target_scaling, cfg.curvature.stations = 'curvature_bishop', 5
    fit(cfg, train, val, run_dir=tmp_path / 'src', progress=False)
    onnx_path = export_onnx(tmp_path / 'src', tmp_path / 'src.onnx')
    got, where = config_from_source(onnx_path)
    assert 'finetune' in where
    want = preset('finetune')
    want.arch, want.input_scaling, want.target_scaling = cfg.arch, cfg.input_scaling, \
        cfg.target_scaling
    want.curvature = cfg.curvature
    assert got.to_dict() == want.to_dict()                    # a plain regression of the arm
    assert config_from_source(tmp_path / 'src')[0].to_dict() == cfg.to_dict()
    # the shipped files describe the configuration the card fine-tunes them with
    shipped = load_config('models/configs/cnn24_multi_silu.yaml').to_dict()
    for name in ('models/edgefbg_siamese.onnx', 'models/edgefbg_cnn.onnx'):
        assert config_from_source(name)[0].to_dict() == shipped, name
    assert edgefbg(['train', '--data', str(data_path), '--init-from', str(onnx_path), '-o',
                    str(tmp_path / 'ft'), '--epochs', '1', '--no-progress']) == 0
    err = capsys.readouterr().err
    assert "'finetune' preset" in err and 'do not fit' not in err     # every tensor fits
    assert load_config(tmp_path / 'ft' / 'config.yaml').arch == cfg.arch
    assert edgefbg(['train', '--data', str(data_path), '-o', str(tmp_path / 'none')]) == 2
    assert 'train needs --config' in capsys.readouterr().err
    # input_noise_floor: whitening only, and a kept source scaling is not silently floored
    with pytest.raises(ValueError, match='zscore_multi only'):
        dataclasses.replace(preset('tiny'), input_noise_floor=1.0).validate()
    floored = dataclasses.replace(got, input_noise_floor=3.0, init_from=str(onnx_path), epochs=1)
    assert Trainer(floored, train, val).in_scale.noise_variance is None
    assert 'input_noise_floor 3 does not apply' in capsys.readouterr().err
    refit = Trainer(dataclasses.replace(floored, init_scaling='refit'), train, val)
    assert refit.in_scale.noise_variance > 0
    assert 'does not apply' not in capsys.readouterr().err

    def edited(name: str, value: str):
        proto = onnx.load(str(onnx_path))
        for p in proto.metadata_props:
            if p.key == 'edgefbg.' + name:
                p.value = value
        out = tmp_path / f'{name}.onnx'
        onnx.save(proto, str(out))
        return out

    arch = json.loads(next(p.value for p in onnx.load(str(onnx_path)).metadata_props
                           if p.key == 'edgefbg.architecture'))
    wider = {**arch, 'head_hidden': arch['head_hidden'] + 1}
    with pytest.raises(ValueError, match='does not hold its weights'):
        config_from_source(edited('architecture', json.dumps(wider)))
    for name, value in (('architecture', '{"name": "foreign"}'), ('architecture', 'not json'),
                        ('target_scaling', 'M9')):
        with pytest.raises(ValueError, match='do not describe a network'):
            config_from_source(edited(name, value))
