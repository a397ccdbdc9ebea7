"""Search spaces of Tables A1–A3: every sampled configuration builds and runs."""

import copy

import optuna
import pytest
import torch

from edgefbg_ros.learn.losses import regression_loss
from edgefbg_ros.learn.network import ShapeRegressor
from edgefbg_ros.learn.optim import make_optimizer
from edgefbg_ros.learn.train_config import ArchSpec, ConvLayer, preset
from edgefbg_ros.tune import space as ss
from edgefbg_ros.tune.sampler import TrialSeededRandomSampler

X = torch.randn(2, 3, 125)


def _sample(stage, base, n, seed=0, space=ss.TABLES):
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=seed))
    for _ in range(n):
        trial = study.ask()
        yield trial, ss.suggest(stage, trial, base, space)
        study.tell(trial, 0.0)


def _forward(cfg):
    model = ShapeRegressor(cfg.arch).eval()
    with torch.no_grad():
        out = model(X)
    assert out.shape == (2, 63) and torch.isfinite(out).all()
    return model


def test_layers_stage_samples_table_a1_and_every_config_builds():
    base = preset('paper')
    kernels, pools, optimizers = set(), set(), set()
    for trial, cfg in _sample('layers', base, 40):
        _forward(cfg)
        assert len(cfg.arch.conv) == 7
        assert len({c.kernel for c in cfg.arch.conv}) == 1          # one kernel for all layers
        assert all(8 <= c.channels <= 256 and c.channels % 8 == 0 for c in cfg.arch.conv)
        assert all(c.pool in (0, 2, 3) for c in cfg.arch.conv)
        assert cfg.arch.dropout in (0.0, 0.1, 0.2, 0.3)
        assert cfg.optim.lr in ss.TABLES.lr and cfg.optim.weight_decay in ss.TABLES.weight_decay
        assert ('momentum' in trial.params) == (cfg.optim.name == 'sgdw')
        assert 0.0 <= cfg.optim.momentum <= 0.9
        assert cfg.input_scaling == base.input_scaling and cfg.loss == base.loss
        kernels.add(cfg.arch.conv[0].kernel)
        pools.update(c.pool for c in cfg.arch.conv)
        optimizers.add(cfg.optim.name)
    assert len(kernels) >= 5 and pools == {0, 2, 3} and optimizers == {'sgdw', 'adamw'}
    assert base.arch == preset('paper').arch                        # base is not mutated


def test_training_stage_fixes_layers_and_every_optimizer_and_loss_builds():
    base = preset('tiny')
    seen = set()
    for _, cfg in _sample('training', base, 30, seed=1):
        assert [c for c in cfg.arch.conv] == base.arch.conv
        assert cfg.optim.name in ss.TABLES.training_optimizers
        assert cfg.loss.name in ss.TABLES.losses
        model = _forward(cfg).train()
        opt = make_optimizer(cfg.optim, model.parameters())
        y = torch.randn(2, 63)
        loss = regression_loss(cfg.loss.name, cfg.loss.delta)(model(X), y)
        loss.backward()
        opt.step()
        assert torch.isfinite(loss)
        seen.add((cfg.optim.name, cfg.loss.name))
    assert {o for o, _ in seen} == set(ss.TABLES.training_optimizers)
    assert {loss for _, loss in seen} == set(ss.TABLES.losses)


def test_siamese_stage_samples_table_a3_on_a_siamese_config():
    base = preset('tiny')
    for _, cfg in _sample('siamese', base, 20, seed=2):
        assert cfg.model == 'siamese' and cfg.optim.name == 'rmsprop'
        assert cfg.arch.head_hidden == ss.SIAMESE_HEAD and cfg.arch.dropout == 0.0
        s = cfg.siamese
        assert 0.0 <= s.alpha <= 1.0 and 0.1 <= s.delta <= 5.0 and 0.5 <= s.margin <= 1.0
        assert 0.5 <= cfg.optim.rho <= 0.9 and 0.5 <= cfg.optim.momentum <= 0.9
        assert round(s.delta * 10) == pytest.approx(s.delta * 10)
        _forward(cfg)


def test_paper_params_reproduce_the_paper_architecture():
    base = preset('paper')
    params = ss.paper_layer_params(base.optim, base.arch.dropout)
    cfg = ss.suggest('layers', optuna.trial.FixedTrial(params), base)
    assert cfg.arch == base.arch
    assert [c.pool for c in cfg.arch.conv] == [0, 2, 2, 0, 2, 0, 3]


def test_unbuildable_pooling_is_rejected_before_training():
    base = preset('paper')
    base.arch.conv_padding = base.arch.pool_padding = 'valid'
    params = ss.paper_layer_params(base.optim, 0.0)
    params.update({f'pool_{i}': True for i in range(1, 8)})
    params.update({f'pool_size_{i}': 3 for i in range(1, 8)})
    trial = optuna.trial.FixedTrial(params)
    with pytest.raises(ss.RejectedConfig) as err:
        ss.suggest('layers', trial, base)
    assert isinstance(err.value, optuna.TrialPruned)
    assert 'below 1' in trial.user_attrs['rejected']


def test_with_same_padding_nothing_in_table_a1_is_rejected():
    worst = ArchSpec(conv=[ConvLayer(8, 10, 3) for _ in range(7)])
    worst.validate()
    assert worst.lengths()[-1] == 1


def _hook_macs(arch):
    model, macs = ShapeRegressor(arch).eval(), []

    def hook(mod, inp, out):
        if isinstance(mod, torch.nn.Conv1d):
            macs.append(out.shape[-1] * mod.in_channels * mod.out_channels * mod.kernel_size[0])
        elif isinstance(mod, torch.nn.Linear):
            macs.append(mod.in_features * mod.out_features)

    for m in model.modules():
        m.register_forward_hook(hook)
    with torch.no_grad():
        model(torch.zeros(1, 3, 125))
    return sum(macs)


@pytest.mark.parametrize('padding', ['same', 'valid'])
def test_analytic_macs_match_the_built_network(padding):
    base = preset('paper')
    base.arch.conv_padding = base.arch.pool_padding = padding
    checked = 0
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=3))
    while checked < 12:
        trial = study.ask()
        try:
            cfg = ss.suggest('layers', trial, base)
        except ss.RejectedConfig:
            study.tell(trial, state=optuna.trial.TrialState.PRUNED)
            continue
        study.tell(trial, 0.0)
        cfg.arch.head_hidden = 0 if checked % 2 else 64
        assert ss.arch_macs(cfg.arch) == _hook_macs(cfg.arch)
        checked += 1
    assert ss.arch_macs(preset('paper').arch, 'zscore_multi') - ss.arch_macs(
        preset('paper').arch) == 375 ** 2


def test_paper_cnn_macs_by_hand():
    lengths = [125, 125, 63, 32, 32, 16, 16]
    ch = [3, 176, 120, 48, 96, 48, 232, 224]
    conv = sum(n * ch[i] * ch[i + 1] * 10 for i, n in enumerate(lengths))
    assert ss.arch_macs(preset('paper').arch) == conv + 224 * 6 * 63


def test_trial_seeded_sampler_is_distinct_per_trial_and_reproducible():
    def draw(study, n):
        out = []
        for _ in range(n):
            t = study.ask()
            out.append(ss.suggest('layers', t, preset('paper')).to_dict())
            study.tell(t, 1.0)
        return out

    storage = optuna.storages.InMemoryStorage()
    a = optuna.create_study(storage=storage, study_name='s', sampler=TrialSeededRandomSampler(7))
    b = optuna.load_study(storage=storage, study_name='s', sampler=TrialSeededRandomSampler(7))
    first, second = draw(a, 3), draw(b, 3)                 # two "workers", same seed
    assert len({str(c) for c in first + second}) == 6
    again = draw(optuna.create_study(sampler=TrialSeededRandomSampler(7)), 3)
    assert again == first


def test_space_yaml_narrows_and_rejects_unknown_keys(tmp_path):
    p = tmp_path / 'space.yaml'
    p.write_text('channels: [8, 16, 8]\nkernel: [3, 3]\n')
    space = ss.load_space(p)
    for _, cfg in _sample('layers', preset('paper'), 10, space=space):
        assert {c.channels for c in cfg.arch.conv} <= {8, 16}
        assert {c.kernel for c in cfg.arch.conv} == {3}
    p.write_text('chanels: [8, 16, 8]\n')
    with pytest.raises(ValueError, match='chanels'):
        ss.load_space(p)


def test_as_siamese_keeps_layers_and_preprocessing():
    base = copy.deepcopy(preset('paper'))
    base.input_scaling, base.target_scaling = 'zscore_multi', 'M2'
    cfg = ss.as_siamese(base)
    assert cfg.arch.conv == base.arch.conv
    assert (cfg.input_scaling, cfg.target_scaling) == ('zscore_multi', 'M2')
    assert (cfg.optim.name, cfg.optim.lr) == ('rmsprop', ss.SIAMESE_LR)
    cfg.validate()


@pytest.mark.parametrize('stage', ['layers', 'training', 'siamese'])
def test_every_stage_keeps_the_bases_activation(stage):
    """Tables A1–A3 do not search the nonlinearity: a base with ``activation: silu`` gives
    SiLU networks in every stage (``edgefbg tune --base``)."""
    base = preset('tiny')
    base.arch.activation = 'silu'
    for _, cfg in _sample(stage, base, 5, seed=3):
        assert cfg.arch.activation == 'silu'
        kinds = {type(m).__name__ for m in _forward(cfg).modules()}
        assert 'SiLU' in kinds and 'Sigmoid' not in kinds
