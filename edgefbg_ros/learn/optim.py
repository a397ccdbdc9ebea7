"""Optimizers of Tables A1–A2 with decoupled weight decay (Loshchilov & Hutter, "AdamW").

torch ships AdamW (decoupled); its SGD, RMSprop, Adadelta and Adamax only have coupled L2
``weight_decay``. Keras (≥ 2.11, what the authors' Keras tuner drove) applies weight decay to
every optimizer in decoupled form, ``w <- w - lr * wd * w`` before the update, so the same is
done here for all of them: ``SGDW`` & co. shrink the weights by ``(1 - lr * wd)`` and then take
the base optimizer's step with its own (coupled) decay off. Note that TensorFlow Addons' SGDW
does not multiply by lr (``wd_tfa = lr * wd`` here).
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from .train_config import OptimConfig


def _decoupled(base: type[torch.optim.Optimizer]) -> type[torch.optim.Optimizer]:
    class Decoupled(base):
        def __init__(self, params, *args, decoupled_weight_decay: float = 0.0, **kwargs):
            super().__init__(params, *args, **kwargs)
            for group in self.param_groups:
                group.setdefault('decoupled_weight_decay', decoupled_weight_decay)

        @torch.no_grad()
        def step(self, closure=None):
            for group in self.param_groups:
                factor = 1.0 - group['lr'] * group['decoupled_weight_decay']
                if factor != 1.0:
                    for p in group['params']:
                        if p.grad is not None:
                            p.mul_(factor)
            return super().step(closure)

    Decoupled.__name__ = Decoupled.__qualname__ = f'{base.__name__}W'
    Decoupled.__doc__ = f'{base.__name__} with decoupled weight decay (w *= 1 - lr * wd).'
    return Decoupled


SGDW = _decoupled(torch.optim.SGD)
RMSpropW = _decoupled(torch.optim.RMSprop)
AdadeltaW = _decoupled(torch.optim.Adadelta)
AdamaxW = _decoupled(torch.optim.Adamax)


def make_optimizer(cfg: OptimConfig,
                   params: Iterable[torch.nn.Parameter]) -> torch.optim.Optimizer:
    """Build the optimizer named in ``cfg`` (sgdw | adamw | rmsprop | adadelta | adamax).

    Keras' epsilon (1e-7) is used where torch's default differs, and Keras' ``rho`` is torch's
    RMSprop ``alpha``.
    """
    wd = cfg.weight_decay
    if cfg.name == 'sgdw':
        return SGDW(params, lr=cfg.lr, momentum=cfg.momentum, decoupled_weight_decay=wd)
    if cfg.name == 'adamw':
        return torch.optim.AdamW(params, lr=cfg.lr, weight_decay=wd, eps=1e-7)
    if cfg.name == 'rmsprop':
        return RMSpropW(params, lr=cfg.lr, alpha=cfg.rho, momentum=cfg.momentum, eps=1e-7,
                        decoupled_weight_decay=wd)
    if cfg.name == 'adadelta':
        return AdadeltaW(params, lr=cfg.lr, rho=cfg.rho, eps=1e-7, decoupled_weight_decay=wd)
    if cfg.name == 'adamax':
        return AdamaxW(params, lr=cfg.lr, eps=1e-7, decoupled_weight_decay=wd)
    raise ValueError(f'unknown optimizer {cfg.name!r} '
                     '(sgdw | adamw | rmsprop | adadelta | adamax)')
