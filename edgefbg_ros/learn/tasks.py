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


class Pairs:
    """The pairs of a Siamese task: the training pool and the fixed validation pairs.

    Validation pairs are labelled with the training thresholds and drawn once; a new training
    stream (``refresh``) is labelled with the first thresholds too.
    """

    def __init__(self, cfg: TrainConfig, train, val, device):
        self.cfg = cfg
        rng = np.random.default_rng([cfg.seed, 1])
        self.pool: PairPool = build_pairs(train.points, cfg.siamese, rng,
                                          groups=pair_groups(cfg.siamese, train))
        val_pool = build_pairs(val.points, cfg.siamese, rng, (self.pool.low, self.pool.high),
                               groups=pair_groups(cfg.siamese, val))
        anchors = np.arange(len(val.points))
        partners, labels = val_pool.sample(anchors, rng)
        self.val = tuple(torch.as_tensor(v, device=device) for v in (anchors, partners, labels))
        s = cfg.siamese
        self.kw = {'alpha': s.alpha, 'delta': s.delta, 'margin': s.margin}

    def refresh(self, train, epoch: int) -> None:
        """The pool of a new training stream."""
        rng = np.random.default_rng([self.cfg.seed, 3, epoch])
        self.pool = build_pairs(train.points, self.cfg.siamese, rng,
                                (self.pool.low, self.pool.high),
                                groups=pair_groups(self.cfg.siamese, train))


class SiameseTask(Task):
    """Pairs of samples with the Eq. 2 loss (:class:`Pairs`)."""

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
        self.cfg, self.x, self.y, self.xv, self.yv = cfg, x, y, xv, yv
        self.pairs = Pairs(cfg, train, val, x.device)
        self.model = SiameseNet(cfg.arch, decoder)

    def regressor(self) -> ShapeRegressor:
        """The regression arm (what is exported)."""
        return self.model.arm

    def stats(self) -> dict:
        """Pair statistics for ``result.json``."""
        return {'pairs': self.pairs.pool.stats()}

    def refresh(self, x, y, train, epoch: int) -> None:
        """Train on new samples from now on: their pairs, labelled with the first thresholds."""
        self.x, self.y = x, y
        self.pairs.refresh(train, epoch)

    def batches(self, epoch: int):
        """(anchor, partner, label) batches of one epoch."""
        rng = np.random.default_rng([self.cfg.seed, 2, epoch])
        anchors = rng.permutation(len(self.x))
        partners, labels = self.pairs.pool.sample(anchors, rng)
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
        return siamese_loss(s, t, ya, y[a], yb, y[b], **self.pairs.kw)

    def loss(self, a, b, t) -> torch.Tensor:
        """Eq. 2 loss of one batch of pairs."""
        return self._pair_loss(self.x, self.y, a, b, t)

    def val_loss(self, pred_val: torch.Tensor) -> float:
        """Eq. 2 loss over the fixed validation pairs."""
        a, b, t = self.pairs.val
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
        """Training mode; the arm's BatchNorm keeps its statistics with ``freeze_norm``."""
        super().train_mode()
        if self.cfg.temporal.freeze_norm:
            for m in self.regressor().modules():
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


class SiameseSequenceTask(SequenceTask):
    """The Eq. 2 loss for a model of the recent past, on chunks of consecutive frames.

    Each frame is paired with a partner from the pool (:class:`Pairs`, the same pairs as
    `SiameseTask`). The contrastive term compares the per-frame encoder's features of a frame
    and its partner (the encoder is what the pairs shape, as in the 3-spectra network); the
    anchor's
    regression is the arm's over its chunk (the filter reads the chunk's past frames, as in
    :class:`SequenceTask`), the partner's is the arm's on the partner alone (no past: the
    prediction right after a state reset, docs/design.md §4). The validation predictions run
    along the runs; the validation loss is Eq. 2 over the fixed validation pairs with those
    predictions for the anchors.
    """

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
        super().__init__(cfg, x, y, xv, yv, train, val, decoder)
        self.pairs = Pairs(cfg, train, val, x.device)
        self.model = SiameseNet(cfg.arch, arm=self.model)

    def regressor(self) -> ShapeRegressor:
        """The regression arm (what is exported)."""
        return self.model.arm

    def stats(self) -> dict:
        """Runs and pair statistics for ``result.json``."""
        return super().stats() | {'pairs': self.pairs.pool.stats()}

    def refresh(self, x, y, train, epoch: int) -> None:
        """Train on new samples from now on: their runs and pairs."""
        super().refresh(x, y, train, epoch)
        self.pairs.refresh(train, epoch)

    def batches(self, epoch: int):
        """(chunks ``[B, chunk]``, each frame's partner and label) batches of one epoch."""
        rng = np.random.default_rng([self.cfg.seed, 5, epoch])
        for (part,) in super().batches(epoch):
            real = (part >= 0).cpu().numpy()
            partner = np.full(real.shape, -1, np.int64)
            label = np.zeros(real.shape, np.float32)
            partner[real], label[real] = self.pairs.pool.sample(part.cpu().numpy()[real], rng)
            dev = part.device
            yield part, torch.as_tensor(partner, device=dev), torch.as_tensor(label, device=dev)

    def _alone(self, f: torch.Tensor) -> torch.Tensor:
        """The arm's output for frames without a past, from their features ``[N, D]``."""
        arm = self.model.arm
        return arm.output(arm.temporal(f.unsqueeze(1)).squeeze(1))

    def _partner_loss(self, f_a, y_a, t_a, xb, t_b, label) -> torch.Tensor:
        """Eq. 2 from the anchors' features and outputs and the partners' inputs."""
        arm = self.model.arm
        with torch.set_grad_enabled(self.cfg.siamese.partner_grad and torch.is_grad_enabled()):
            f_b = arm.features(xb)
            y_b = self._alone(f_b)
        distance = torch.linalg.vector_norm(f_a - f_b, dim=1, keepdim=True)
        s = self.model.similarity(distance).squeeze(1)
        return siamese_loss(s.float(), label, y_a.float(), t_a, y_b.float(), t_b,
                            **self.pairs.kw)

    def loss(self, part, partner, label) -> torch.Tensor:
        """Eq. 2 over every real frame of a batch of chunks."""
        arm = self.model.arm
        b, length = part.shape
        f = arm.features(self.x[part.clamp_min(0)].flatten(0, 1)).view(b, length, -1)
        y = arm.output(arm.temporal(f).flatten(0, 1)).view(b, length, -1)
        real = part >= 0
        a, p = part[real], partner[real]
        return self._partner_loss(f[real], y[real], self.y[a], self.x[p], self.y[p], label[real])

    def val_loss(self, pred_val: torch.Tensor) -> float:
        """Eq. 2 over the fixed validation pairs, the anchors predicted along their runs."""
        a, b, t = self.pairs.val
        total = 0.0
        with torch.no_grad():
            for k in range(0, len(a), VAL_BATCH):
                sl = slice(k, k + VAL_BATCH)
                f_a = self.model.arm.features(self.xv[a[sl]])
                total += float(self._partner_loss(f_a, pred_val[a[sl]], self.yv[a[sl]],
                                                  self.xv[b[sl]], self.yv[b[sl]], t[sl])
                               ) * len(a[sl])
        return total / max(len(a), 1)


def make_task(cfg: TrainConfig, x, y, xv, yv, train, val, decoder=None):
    """The task of ``cfg.model`` on scaled tensors ``x, y`` (train) and ``xv, yv`` (val).

    ``decoder`` (``integrator.CurvatureDecoder``) ends the regressor for the curvature target;
    ``cfg.temporal`` with more than one frame makes it a model of the recent past (the
    Siamese one: :class:`SiameseSequenceTask`).
    """
    if cfg.temporal.enabled:
        task = SiameseSequenceTask if cfg.model == 'siamese' else SequenceTask
        return task(cfg, x, y, xv, yv, train, val, decoder)
    if cfg.model == 'siamese':
        return SiameseTask(cfg, x, y, xv, yv, train, val, decoder)
    return PlainTask(cfg, x, y, xv, yv, decoder)
