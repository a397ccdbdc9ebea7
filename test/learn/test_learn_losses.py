"""Each loss against a direct numpy evaluation of its formula (Keras definitions, Eq. 2)."""

import numpy as np
import pytest
import torch

from edgefbg_ros.learn import losses


@pytest.fixture(scope='module')
def data():
    rng = np.random.default_rng(0)
    pred = rng.normal(0, 2, (16, 63))
    target = rng.normal(0.5, 2, (16, 63))
    target[3, 5] = target[7, 40] = np.nan
    return pred, target


def _t(a):
    return torch.as_tensor(a, dtype=torch.float64)


def _valid(pred, target):
    m = np.isfinite(target)
    return pred[m], target[m]


def test_mae_mse(data):
    p, y = _valid(*data)
    assert float(losses.mae(_t(data[0]), _t(data[1]))) == pytest.approx(np.mean(np.abs(y - p)))
    assert float(losses.mse(_t(data[0]), _t(data[1]))) == pytest.approx(np.mean((y - p) ** 2))


def test_msle_clips_like_keras(data):
    p, y = _valid(*data)
    want = np.mean((np.log(np.maximum(y, 1e-7) + 1) - np.log(np.maximum(p, 1e-7) + 1)) ** 2)
    assert float(losses.msle(_t(data[0]), _t(data[1]))) == pytest.approx(want)


@pytest.mark.parametrize('delta', [0.5, 1.0, 2.2])
def test_huber(data, delta):
    p, y = _valid(*data)
    a = np.abs(y - p)
    want = np.mean(np.where(a <= delta, 0.5 * a ** 2, delta * a - 0.5 * delta ** 2))
    assert float(losses.huber(_t(data[0]), _t(data[1]), delta)) == pytest.approx(want)


def test_mape(data):
    p, y = _valid(*data)
    want = 100 * np.mean(np.abs(y - p) / np.maximum(np.abs(y), 1e-7))
    assert float(losses.mape(_t(data[0]), _t(data[1]))) == pytest.approx(want)


def test_cosine(data):
    pred, target = data
    m = np.isfinite(target)
    y, p = np.where(m, target, 0), np.where(m, pred, 0)
    cos = (y * p).sum(1) / np.linalg.norm(y, axis=1) / np.linalg.norm(p, axis=1)
    assert float(losses.cosine(_t(pred), _t(target))) == pytest.approx(-cos.mean())
    assert float(losses.cosine(_t(target[:2] * 3), _t(target[:2]))) == pytest.approx(-1.0)


def test_modified_huber_eq2():
    a = np.linspace(-6, 6, 241)
    for delta in (0.3, 2.2):
        want = np.where(np.abs(a) <= delta, 0.5 * a ** 2 / delta,
                        0.5 * delta + (np.abs(a) - delta))
        np.testing.assert_allclose(losses.modified_huber(_t(a), delta).numpy(), want)
        # continuous at |a| = δ
        eps = 1e-9
        lo, hi = losses.modified_huber(_t([delta - eps, delta + eps]), delta).numpy()
        assert abs(hi - lo) < 1e-6


@pytest.mark.parametrize('alpha,delta,margin', [(0.7, 2.2, 0.5), (0.0, 1.0, 1.0),
                                                (1.0, 0.1, 0.8), (0.3, 5.0, 0.6)])
def test_siamese_loss_eq2(data, alpha, delta, margin):
    rng = np.random.default_rng(1)
    pa, ya = data
    pb, yb = rng.normal(size=pa.shape), rng.normal(size=pa.shape)
    s = rng.uniform(0, 1, len(pa))
    t = (rng.random(len(pa)) < 0.5).astype(float)

    def L(a):
        a = np.abs(a)
        return np.where(a <= delta, 0.5 * a ** 2 / delta, 0.5 * delta + (a - delta))

    def per_sample(p, y):
        m = np.isfinite(y)
        return np.array([L(y[i][m[i]] - p[i][m[i]]).mean() for i in range(len(y))])

    contrastive = (1 - t) * s ** 2 + t * np.maximum(0, margin - s) ** 2
    want = np.mean(alpha * contrastive + (1 - alpha) * (per_sample(pa, ya) + per_sample(pb, yb)))
    got = losses.siamese_loss(_t(s), _t(t), _t(pa), _t(ya), _t(pb), _t(yb),
                              alpha=alpha, delta=delta, margin=margin)
    assert float(got) == pytest.approx(want)


def test_losses_give_finite_gradients_with_nan_targets(data):
    pred = _t(data[0]).requires_grad_(True)
    for name in ('mae', 'mse', 'msle', 'huber', 'mape', 'cosine'):
        loss = losses.regression_loss(name)(pred, _t(data[1]))
        (g,) = torch.autograd.grad(loss, pred)
        assert torch.isfinite(loss) and torch.isfinite(g).all(), name
        assert g[3, 5] == 0 and g[7, 40] == 0, name


def test_unknown_loss_named():
    with pytest.raises(ValueError, match='unknown loss'):
        losses.regression_loss('hinge')
