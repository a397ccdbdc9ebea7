"""Losses of Table A2 and the Siamese loss of Eq. 2, with NaN-target masking.

The formulas follow the Keras definitions the authors used (``tf.keras.losses``):

- MAE ``mean|y - p|``; MSE ``mean (y - p)^2``;
- MSLE ``mean (log(1 + max(y, ε)) - log(1 + max(p, ε)))^2`` (Keras clips at ε = 1e-7, which
  makes it a poor fit for zero-centred targets — kept as the paper's search space had it);
- Huber ``0.5 a^2`` for ``|a| <= δ`` else ``δ (|a| - 0.5 δ)``;
- MAPE ``100 mean |y - p| / max(|y|, ε)``;
- cosine similarity ``-mean_n <y_n/|y_n|, p_n/|p_n|>`` (Keras' loss is the negative cosine).

Targets may hold NaN where the motion capture lost a marker: those elements are left out of
every loss (means are taken over the valid elements only; the cosine zeroes them in both
vectors).

Eq. 2 (Siamese)::

    Loss = mean( α ((1 - t) s^2 + t max(0, M - s)^2) + (1 - α) (L(y_A - y_a) + L(y_B - y_b)) )
    L(a) = 0.5 a^2 / δ  if |a| <= δ,  else 0.5 δ + (|a| - δ)

with t the pair label (0 genuine, 1 imposter), s the similarity arm's output. The L terms are
averaged over each sample's 63 coordinates (as a Keras loss reduces the last axis) before the
batch mean.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

EPS = 1e-7


def _masked(target: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mask = torch.isfinite(target)
    return torch.where(mask, target, torch.zeros_like(target)), mask.to(target.dtype)


def _mean(values: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return (values * mask).sum() / mask.sum().clamp_min(1.0)


def mae(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute error over valid elements."""
    y, m = _masked(target)
    return _mean((y - pred).abs(), m)


def mse(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared error over valid elements."""
    y, m = _masked(target)
    return _mean((y - pred) ** 2, m)


def msle(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean squared logarithmic error (Keras: both arguments clipped at ε before log1p)."""
    y, m = _masked(target)
    return _mean((torch.log1p(y.clamp_min(EPS)) - torch.log1p(pred.clamp_min(EPS))) ** 2, m)


def huber_elementwise(a: torch.Tensor, delta: float) -> torch.Tensor:
    """Keras Huber: ``0.5 a^2`` inside ``|a| <= δ``, ``δ(|a| - 0.5 δ)`` outside."""
    abs_a = a.abs()
    return torch.where(abs_a <= delta, 0.5 * a ** 2, delta * (abs_a - 0.5 * delta))


def huber(pred: torch.Tensor, target: torch.Tensor, delta: float = 1.0) -> torch.Tensor:
    """Huber loss over valid elements."""
    y, m = _masked(target)
    return _mean(huber_elementwise(y - pred, delta), m)


def mape(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Mean absolute percentage error (Keras: denominator clipped at ε)."""
    y, m = _masked(target)
    return _mean(100.0 * (y - pred).abs() / y.abs().clamp_min(EPS), m)


def cosine(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """Negative cosine similarity per sample (flattened), batch mean (Keras' loss form)."""
    y, m = _masked(target)
    y, p = y.flatten(1), (pred * m).flatten(1)
    cos = (torch.nn.functional.normalize(y, dim=1, eps=1e-12)
           * torch.nn.functional.normalize(p, dim=1, eps=1e-12)).sum(dim=1)
    return -cos.mean()


def modified_huber(a: torch.Tensor, delta: float) -> torch.Tensor:
    """Eq. 2's L(a): ``0.5 a^2 / δ`` for ``|a| <= δ``, ``0.5 δ + (|a| - δ)`` otherwise."""
    abs_a = a.abs()
    return torch.where(abs_a <= delta, 0.5 * a ** 2 / delta, 0.5 * delta + (abs_a - delta))


def _per_sample_l(pred: torch.Tensor, target: torch.Tensor, delta: float) -> torch.Tensor:
    y, m = _masked(target)
    y, p, m = y.flatten(1), pred.flatten(1), m.flatten(1)
    return (modified_huber(y - p, delta) * m).sum(1) / m.sum(1).clamp_min(1.0)


def siamese_loss(similarity: torch.Tensor, label: torch.Tensor, pred_a: torch.Tensor,
                 target_a: torch.Tensor, pred_b: torch.Tensor, target_b: torch.Tensor, *,
                 alpha: float = 0.7, delta: float = 2.2, margin: float = 0.5) -> torch.Tensor:
    """Eq. 2: contrastive term on the similarity arm + modified Huber on both regression arms.

    ``similarity`` and ``label`` are ``[B]`` (label 0 genuine, 1 imposter); predictions and
    targets ``[B, 63]`` or ``[B, 21, 3]`` in scaled target units.
    """
    s = similarity.reshape(-1)
    t = label.reshape(-1).to(s.dtype)
    contrastive = (1.0 - t) * s ** 2 + t * (margin - s).clamp_min(0.0) ** 2
    regression = _per_sample_l(pred_a, target_a, delta) + _per_sample_l(pred_b, target_b, delta)
    return (alpha * contrastive + (1.0 - alpha) * regression).mean()


def regression_loss(name: str, delta: float = 1.0) -> Callable[[torch.Tensor, torch.Tensor],
                                                               torch.Tensor]:
    """The Table A2 loss ``name`` as ``f(pred, target) -> scalar``."""
    table = {'mae': mae, 'mse': mse, 'msle': msle, 'mape': mape, 'cosine': cosine,
             'huber': lambda p, t: huber(p, t, delta)}
    if name not in table:
        raise ValueError(f'unknown loss {name!r}; choose one of {", ".join(table)}')
    return table[name]
