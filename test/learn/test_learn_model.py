"""Architecture spec, parameter count, config round trip and the decoupled optimizers."""

import copy

import pytest
import torch

from edgefbg_ros.learn.network import ShapeRegressor, count_parameters
from edgefbg_ros.learn.optim import SGDW, make_optimizer
from edgefbg_ros.learn.siamese import SiameseNet
from edgefbg_ros.learn.train_config import (
    ArchSpec,
    ConvLayer,
    OptimConfig,
    TrainConfig,
    load_config,
    preset,
    save_config,
)

PAPER_CHANNELS = (176, 120, 48, 96, 48, 232, 224)


def _conv_params():
    # Conv1D(c_in -> c_out, kernel 10): c_in * c_out * 10 weights + c_out biases
    conv = (3 * 176 * 10 + 176) + (176 * 120 * 10 + 120) + (120 * 48 * 10 + 48) \
        + (48 * 96 * 10 + 96) + (96 * 48 * 10 + 48) + (48 * 232 * 10 + 232) \
        + (232 * 224 * 10 + 224)
    batchnorm = 2 * sum(PAPER_CHANNELS)          # gamma and beta per channel
    return conv + batchnorm


def test_paper_cnn_matches_fig3_and_hand_count():
    arch = ArchSpec()
    assert [c.channels for c in arch.conv] == list(PAPER_CHANNELS)
    assert {c.kernel for c in arch.conv} == {10}
    assert [c.pool for c in arch.conv] == [0, 2, 2, 0, 2, 0, 3]
    # 'same' padding everywhere: 125 -> 63 -> 32 -> 16 -> 6; 224 x 6 = 1344 (Fig. 5's width)
    assert arch.lengths() == [125, 63, 32, 32, 16, 16, 6]
    assert arch.feature_dim() == 1344
    model = ShapeRegressor(arch)
    assert count_parameters(model) == _conv_params() + (1344 * 63 + 63) == 1_084_847
    out = model.eval()(torch.zeros(5, 3, 125))
    assert out.shape == (5, 63)
    kinds = [type(m).__name__ for m in model.features.blocks[:4]]
    assert kinds == ['ConstantPad1d', 'Conv1d', 'Sigmoid', 'BatchNorm1d']


def test_even_kernel_same_padding_matches_torch_same():
    torch.manual_seed(0)
    model = ShapeRegressor(ArchSpec(conv=[ConvLayer(4, 10, 0)], dropout=0.0)).eval()
    conv = model.features.blocks[1]
    ref = torch.nn.Conv1d(3, 4, 10, padding='same')
    ref.load_state_dict(conv.state_dict())
    x = torch.randn(2, 3, 125)
    torch.testing.assert_close(conv(model.features.blocks[0](x)), ref(x))


def test_siamese_parameter_count_and_outputs():
    net = SiameseNet(preset('paper_siamese').arch)
    arm = _conv_params() + (1344 * 1344 + 1344) + (1344 * 63 + 63)
    assert count_parameters(net) == arm + 2 + 2      # BatchNorm(1) + Dense(1)
    ya, yb, s = net.eval()(torch.randn(4, 3, 125), torch.randn(4, 3, 125))
    assert ya.shape == yb.shape == (4, 63) and s.shape == (4,)
    assert ((s > 0) & (s < 1)).all()


def test_shared_weights_identical_inputs_give_identical_arms():
    net = SiameseNet(preset('tiny_siamese').arch).eval()
    x = torch.randn(3, 3, 125)
    ya, yb, _ = net(x, x)
    torch.testing.assert_close(ya, yb)


def _grads(net, loss_of, partner_grad):
    net.zero_grad()
    gen = torch.Generator().manual_seed(3)
    xa, xb = torch.randn(4, 3, 125, generator=gen), torch.randn(4, 3, 125, generator=gen)
    loss = loss_of(*net(xa, xb, partner_grad))
    if loss.requires_grad:
        loss.backward()
    return [p.grad.clone() if p.grad is not None else torch.zeros_like(p)
            for p in net.parameters()]


def test_partner_without_backward_trains_through_the_anchor_only():
    """``partner_grad=False``: the partner's outputs are constants; what reaches the weights is
    exactly the anchor's part of the gradient (eval mode: no batch statistics in the way)."""
    net = SiameseNet(preset('tiny_siamese').arch).eval()
    ya, yb, s = net(torch.randn(4, 3, 125), torch.randn(4, 3, 125), partner_grad=False)
    assert ya.requires_grad and s.requires_grad and not yb.requires_grad
    on_anchor = _grads(net, lambda ya, yb, s: ya.square().sum(), True)
    torch.testing.assert_close(_grads(net, lambda ya, yb, s: ya.square().sum(), False),
                               on_anchor)
    assert any(g.abs().sum() > 0 for g in on_anchor)
    on_partner = _grads(net, lambda ya, yb, s: yb.square().sum(), True)
    assert any(g.abs().sum() > 0 for g in on_partner)
    assert all((g == 0).all() for g in _grads(net, lambda ya, yb, s: yb.square().sum(), False))
    full = _grads(net, lambda ya, yb, s: s.sum(), True)
    half = _grads(net, lambda ya, yb, s: s.sum(), False)
    conv = 0      # the first conv weight: both arms' paths to the distance run through it
    assert 0 < half[conv].abs().sum() and not torch.allclose(half[conv], full[conv])


def test_validate_rejects_shrinking_configurations():
    arch = ArchSpec(conv=[ConvLayer(8, 3, 3)] * 7, pool_padding='valid')
    with pytest.raises(ValueError, match='below 1'):
        arch.validate()
    with pytest.raises(ValueError, match='below 1'):
        ArchSpec(conv=[ConvLayer(8, 10, 0)] * 14, conv_padding='valid').validate()
    with pytest.raises(ValueError, match='below 1'):
        ShapeRegressor(arch)
    ok = ArchSpec(conv=[ConvLayer(8, 3, 3)] * 7)      # 'same' pooling never drops below 1
    assert ok.validate().lengths()[-1] == 1
    assert ShapeRegressor(ok).eval()(torch.zeros(2, 3, 125)).shape == (2, 63)
    for bad in (ArchSpec(dropout=1.0), ArchSpec(conv=[]), ArchSpec(conv=[ConvLayer(0)])):
        with pytest.raises(ValueError):
            bad.validate()


def test_valid_padding_lengths_match_torch():
    arch = ArchSpec(conv=[ConvLayer(4, 5, 2), ConvLayer(4, 3, 3), ConvLayer(6, 2, 0)],
                    conv_padding='valid', pool_padding='valid')
    model = ShapeRegressor(arch)
    assert model.features(torch.zeros(1, 3, 125)).shape[1] == arch.feature_dim() == 6 * 18


def test_config_yaml_round_trip(tmp_path):
    for name in ('paper', 'paper_siamese', 'tiny', 'tiny_siamese'):
        cfg = preset(name)
        cfg.optim.lr = 0.01
        path = save_config(cfg, tmp_path / f'{name}.yaml')
        assert load_config(path) == cfg
    assert load_config('paper') == preset('paper')
    data = preset('tiny').to_dict()
    data['arch']['conv'][0]['channelz'] = 3
    with pytest.raises(ValueError, match='unknown keys'):
        TrainConfig.from_dict(data)
    with pytest.raises(ValueError, match='target_scaling'):
        TrainConfig(target_scaling='M9').validate()
    with pytest.raises(FileNotFoundError, match='preset'):
        load_config(tmp_path / 'missing.yaml')


def test_paper_siamese_defaults_are_section3():
    cfg = preset('paper_siamese')
    assert (cfg.optim.name, cfg.optim.lr, cfg.optim.momentum, cfg.optim.rho) == \
        ('rmsprop', 1e-4, 0.9, 0.7)
    assert (cfg.siamese.margin, cfg.siamese.alpha, cfg.siamese.delta) == (0.5, 0.7, 2.2)
    assert cfg.arch.head_hidden == 1344 and (cfg.input_scaling, cfg.target_scaling) == \
        ('zscore1d', 'M4')


@pytest.mark.parametrize('name', ['sgdw', 'adamw', 'rmsprop', 'adadelta', 'adamax'])
def test_weight_decay_is_decoupled(name):
    """With a zero gradient only the decoupled decay acts: w <- w (1 - lr wd)."""
    w = torch.nn.Parameter(torch.linspace(-2, 2, 7, dtype=torch.float64))
    w0 = w.detach().clone()
    opt = make_optimizer(OptimConfig(name, lr=0.1, weight_decay=0.05, momentum=0.5), [w])
    for _ in range(3):
        opt.zero_grad()
        (0.0 * w).sum().backward()
        opt.step()
    torch.testing.assert_close(w.detach(), w0 * (1 - 0.1 * 0.05) ** 3)


def test_sgdw_update_differs_from_coupled_l2():
    g = torch.tensor([0.3, -1.0, 2.0], dtype=torch.float64)
    lr, wd, mom = 0.1, 0.2, 0.9
    w = torch.nn.Parameter(torch.tensor([1.0, 2.0, -3.0], dtype=torch.float64))
    coupled = copy.deepcopy(w)
    opt = SGDW([w], lr=lr, momentum=mom, decoupled_weight_decay=wd)
    opt_c = torch.optim.SGD([coupled], lr=lr, momentum=mom, weight_decay=wd)
    want = w.detach().clone()
    buf = torch.zeros(3, dtype=torch.float64)
    for step in range(3):
        for o, p in ((opt, w), (opt_c, coupled)):
            o.zero_grad()
            (g * p).sum().backward()
            o.step()
        want = want * (1 - lr * wd)
        buf = g.clone() if step == 0 else mom * buf + g
        want = want - lr * buf
    torch.testing.assert_close(w.detach(), want)
    assert not torch.allclose(w.detach(), coupled.detach())


def test_activation_is_validated_and_used():
    with pytest.raises(ValueError, match='activation must be one of'):
        ArchSpec(activation='tanh').validate()
    arch = ArchSpec(conv=[ConvLayer(4, 3, 2), ConvLayer(4, 3, 0)], head_hidden=8,
                    activation='relu')
    kinds = [type(m).__name__ for m in ShapeRegressor(arch).modules()]
    assert kinds.count('ReLU') == 3 and 'Sigmoid' not in kinds
    paper = [type(m).__name__ for m in ShapeRegressor(ArchSpec()).modules()]
    assert paper.count('Sigmoid') == 7 and 'ReLU' not in paper
