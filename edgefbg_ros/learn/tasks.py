"""What the trainer optimises: batches, loss and validation loss of the plain CNN and the Siamese.

A task owns the model and the tensors it trains on; ``Trainer`` (``trainer.py``) only runs the
loop. Both tasks draw their randomness from generators seeded by ``(seed, epoch)``, so an epoch
is the same whether the run was interrupted before it or not.
"""

from __future__ import annotations

import numpy as np
import torch

from .losses import regression_loss, siamese_loss
from .network import ShapeRegressor
from .pairs import PairPool, build_pairs, pair_groups
from .sequences import chunk_index, dataset_runs, predict_runs
from .siamese import SiameseNet
from .temporal import regressor_of
from .train_config import TrainConfig


def epoch_seed(seed: int, epoch: int) -> int:
    """The torch seed of one epoch's shuffling and dropout."""
    return (seed * 1_000_003 + epoch * 7919) % (2 ** 63)


VAL_BATCH = 1024
"""Validation samples per forward pass of a single-frame model."""


class Task:
    """What every task gives the trainer by default: training mode, validation predictions."""

    model: torch.nn.Module

    def train_mode(self) -> None:
        """Put the model in training mode for an epoch."""
        self.model.train()

    def predict(self, reg, xv) -> torch.Tensor:
        """``reg``'s predictions of the validation samples ``xv``, each sample alone."""
        return torch.cat([reg(xv[k:k + VAL_BATCH]) for k in range(0, len(xv), VAL_BATCH)])


class PlainTask(Task):
    """Regression on single samples with a Table A2 loss (on chunks: :class:`SequenceTask`)."""

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, decoder=None):
        self.cfg, self.x, self.y, self.xv, self.yv = cfg, x, y, xv, yv
        self.loss_fn = regression_loss(cfg.loss.name, cfg.loss.delta)
        self.model = regressor_of(cfg, decoder)

    def regressor(self) -> ShapeRegressor:
        """The part that is exported (here the whole model)."""
        return self.model

    def stats(self) -> dict:
        """Task facts for ``result.json``."""
        return {}

    def refresh(self, x, y, train, epoch: int) -> None:
        """Train on new samples from now on (``Trainer``'s ``train_source``)."""
        self.x, self.y = x, y

    def batches(self, epoch: int):
        """Index batches of one epoch (a batch of one is dropped: BatchNorm needs two)."""
        g = torch.Generator().manual_seed(epoch_seed(self.cfg.seed, epoch))
        perm = torch.randperm(len(self.x), generator=g).to(self.x.device)
        for idx in perm.split(self.cfg.batch_size):
            if len(idx) > 1:
                yield (idx,)

    def loss(self, idx) -> torch.Tensor:
        """Training loss of one batch."""
        return self.loss_fn(self.model(self.x[idx]).float(), self.y[idx])

    def val_loss(self, pred_val: torch.Tensor) -> float:
        """Loss of the validation predictions (scaled targets)."""
        return float(self.loss_fn(pred_val, self.yv))


class SiameseTask(Task):
    """Pairs of samples with the Eq. 2 loss.

    Validation pairs are labelled with the training thresholds and drawn once.
    """

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
        self.cfg, self.x, self.y, self.xv, self.yv = cfg, x, y, xv, yv
        rng = np.random.default_rng([cfg.seed, 1])
        self.pool: PairPool = build_pairs(train.points, cfg.siamese, rng,
                                          groups=pair_groups(cfg.siamese, train))
        val_pool = build_pairs(val.points, cfg.siamese, rng, (self.pool.low, self.pool.high),
                               groups=pair_groups(cfg.siamese, val))
        anchors = np.arange(len(val.points))
        partners, labels = val_pool.sample(anchors, rng)
        dev = x.device
        self.val_pairs = (torch.as_tensor(anchors, device=dev),
                          torch.as_tensor(partners, device=dev),
                          torch.as_tensor(labels, device=dev))
        self.model = SiameseNet(cfg.arch, decoder)
        s = cfg.siamese
        self.kw = {'alpha': s.alpha, 'delta': s.delta, 'margin': s.margin}

    def regressor(self) -> ShapeRegressor:
        """The regression arm (what is exported)."""
        return self.model.arm

    def stats(self) -> dict:
        """Pair statistics for ``result.json``."""
        return {'pairs': self.pool.stats()}

    def refresh(self, x, y, train, epoch: int) -> None:
        """Train on new samples from now on: their pairs, labelled with the first thresholds."""
        self.x, self.y = x, y
        rng = np.random.default_rng([self.cfg.seed, 3, epoch])
        self.pool = build_pairs(train.points, self.cfg.siamese, rng,
                                (self.pool.low, self.pool.high),
                                groups=pair_groups(self.cfg.siamese, train))

    def batches(self, epoch: int):
        """(anchor, partner, label) batches of one epoch."""
        rng = np.random.default_rng([self.cfg.seed, 2, epoch])
        anchors = rng.permutation(len(self.x))
        partners, labels = self.pool.sample(anchors, rng)
        dev = self.x.device
        a, b = torch.as_tensor(anchors, device=dev), torch.as_tensor(partners, device=dev)
        t = torch.as_tensor(labels, device=dev)
        bs = self.cfg.batch_size
        for k in range(0, len(a), bs):
            if len(a[k:k + bs]) > 1:
                yield a[k:k + bs], b[k:k + bs], t[k:k + bs]

    def _pair_loss(self, x, y, a, b, t) -> torch.Tensor:
        grad = self.cfg.siamese.partner_grad or not torch.is_grad_enabled()
        ya, yb, s = (v.float() for v in self.model(x[a], x[b], grad))
        return siamese_loss(s, t, ya, y[a], yb, y[b], **self.kw)

    def loss(self, a, b, t) -> torch.Tensor:
        """Eq. 2 loss of one batch of pairs."""
        return self._pair_loss(self.x, self.y, a, b, t)

    def val_loss(self, pred_val: torch.Tensor) -> float:
        """Eq. 2 loss over the fixed validation pairs."""
        a, b, t = self.val_pairs
        total, n = 0.0, 0
        for k in range(0, len(a), 512):
            sl = slice(k, k + 512)
            total += float(self._pair_loss(self.xv, self.yv, a[sl], b[sl], t[sl])) * len(a[sl])
            n += len(a[sl])
        return total / max(n, 1)


class SequenceTask(PlainTask):
    """Regression on chunks of consecutive frames, for a model of the recent past.

    A batch is ``batch_size / temporal.chunk`` chunks of ``temporal.chunk`` frames of one run
    each (``sequences.chunk_index``; -1 past a short run's end, left out of the loss), every
    frame's prediction in the loss; the validation samples are predicted run by run
    (:meth:`predict`) as the node would.
    """

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
        super().__init__(cfg, x, y, xv, yv, decoder)
        self.runs = dataset_runs(train, cfg.temporal.reset_after_ms)
        self.val_runs = dataset_runs(val, cfg.temporal.reset_after_ms)

    def train_mode(self) -> None:
        """Training mode; BatchNorm keeps its running statistics with ``freeze_norm``."""
        super().train_mode()
        if self.cfg.temporal.freeze_norm:
            for m in self.model.modules():
                if isinstance(m, torch.nn.modules.batchnorm._BatchNorm):
                    m.eval()

    def stats(self) -> dict:
        """Runs of consecutive frames, for ``result.json``."""
        return {'runs': {'train': len(self.runs), 'val': len(self.val_runs)}}

    def refresh(self, x, y, train, epoch: int) -> None:
        """Train on new samples from now on (``Trainer``'s ``train_source``)."""
        self.x, self.y = x, y
        self.runs = dataset_runs(train, self.cfg.temporal.reset_after_ms)

    def batches(self, epoch: int):
        """Chunk index batches ``[B, chunk]`` of one epoch, shuffled."""
        rng = np.random.default_rng([self.cfg.seed, 4, epoch])
        length = self.cfg.temporal.chunk
        idx = chunk_index(self.runs, length, rng)
        idx = torch.as_tensor(idx[rng.permutation(len(idx))], device=self.x.device)
        per_batch = max(1, round(self.cfg.batch_size / length))
        for part in idx.split(per_batch):
            if int((part >= 0).sum()) > 1:
                yield (part,)

    def loss(self, idx) -> torch.Tensor:
        """Training loss over every frame of a batch of chunks."""
        pred = self.model(self.x[idx.clamp_min(0)]).float()
        real = idx >= 0
        return self.loss_fn(pred[real], self.y[idx[real]])

    def predict(self, reg, xv) -> torch.Tensor:
        """``reg``'s predictions of the validation samples, run by run."""
        return predict_runs(reg, xv, self.val_runs, reg.temporal.past)


def make_task(cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
    """The task of ``cfg.model`` on scaled tensors ``x, y`` (train) and ``xv, yv`` (val).

    ``decoder`` (``integrator.CurvatureDecoder``) ends the regressor for the curvature target;
    ``cfg.temporal`` with more than one frame makes it a model of the recent past.
    """
    if cfg.temporal.enabled:
        return SequenceTask(cfg, x, y, xv, yv, train, val, decoder)
    if cfg.model == 'siamese':
        return SiameseTask(cfg, x, y, xv, yv, train, val, decoder)
    return PlainTask(cfg, x, y, xv, yv, decoder)
