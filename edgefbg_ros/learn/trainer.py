"""Model-agnostic training loop (minGPT style) for the plain CNN and the Siamese network.

``fit(config, train, val)`` fits the scalers on ``train`` only, keeps every array as a tensor
in memory (batches are index gathers, no per-sample Python), trains with early stopping on the
validation RMSE in mm (after inverse target scaling, so runs with different losses and
scalings compare, as the paper's Hyperband objective does), restores the best weights, and —
with a ``run_dir`` — writes:

- ``config.yaml``, ``scalers.npz``, ``model.pt`` (best regressor ``state_dict``),
  ``checkpoint.pt`` (latest state for resuming), all loadable with ``weights_only=True``;
- ``history.csv`` and ``history.png`` (train/validation loss and validation RMSE per epoch,
  like the paper's Fig. 6); ``result.json`` (best epoch and score, data ids, timings).

Determinism: each epoch's shuffling, pair sampling and dropout draw from generators seeded by
``(seed, epoch)``, so a resumed run continues exactly as an uninterrupted one would.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from .config import TrainConfig, save_config
from .losses import regression_loss, siamese_loss
from .model import ShapeNet, ShapeRegressor, TargetInverse
from .optim import make_optimizer
from .pairs import PairPool, build_pairs
from .scaling import InputScaling, TargetScaling
from .siamese import SiameseNet

RESUME_IGNORED = ('epochs', 'max_minutes', 'device', 'threads', 'patience', 'precision')
"""Config fields that may change between an interrupted run and its resumption."""


@dataclass
class FitResult:
    """What ``fit`` returns; ``model`` maps raw spectra to points in metres."""

    best_val_rmse_mm: float
    best_epoch: int
    history: list[dict[str, float]]
    run_dir: Path | None
    model: ShapeNet | None = None
    config: TrainConfig | None = None
    stopped: str = ''
    """Why training ended: ``early_stopping``, ``epochs``, ``max_minutes``, ``callback``,
    ``diverged``."""
    info: dict[str, Any] = field(default_factory=dict)


def dataset_id(ds) -> dict[str, Any]:
    """Identity of a data set (its meta id/hash if any, plus a hash of the arrays used)."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(ds.spectra, np.float32).tobytes())
    h.update(np.ascontiguousarray(ds.points, np.float32).tobytes())
    meta = getattr(ds, 'meta', None) or {}
    if isinstance(meta, str):
        meta = json.loads(meta) if meta.strip().startswith('{') else {}
    keep = {k: meta[k] for k in ('id', 'hash', 'preset', 'seed', 'source') if k in meta}
    return {'n': len(ds.spectra), 'sha256': h.hexdigest()[:16], **keep}


def _val_rmse_mm(pred: torch.Tensor, truth: torch.Tensor) -> tuple[float, float]:
    """(global RMSE over markers 1..20, median tip error) in mm; NaN markers left out."""
    d2 = ((pred - truth) ** 2).sum(-1)
    mask = torch.isfinite(d2)
    d2 = torch.where(mask, d2, torch.zeros_like(d2))
    m = mask[:, 1:].to(d2.dtype)
    rmse = torch.sqrt((d2[:, 1:] * m).sum() / m.sum().clamp_min(1.0))
    tip = torch.sqrt(d2[:, -1][mask[:, -1]])
    tip_med = tip.median() if len(tip) else torch.tensor(float('nan'))
    return 1e3 * float(rmse), 1e3 * float(tip_med)


class _PlainTask:
    """Regression on single samples with a Table A2 loss."""

    def __init__(self, cfg: TrainConfig, x, y, xv, yv):
        self.cfg, self.x, self.y, self.xv, self.yv = cfg, x, y, xv, yv
        self.loss_fn = regression_loss(cfg.loss.name, cfg.loss.delta)
        self.model = ShapeRegressor(cfg.arch)

    def regressor(self) -> ShapeRegressor:
        return self.model

    def batches(self, epoch: int):
        g = torch.Generator().manual_seed(_epoch_seed(self.cfg.seed, epoch))
        perm = torch.randperm(len(self.x), generator=g).to(self.x.device)
        for idx in perm.split(self.cfg.batch_size):
            if len(idx) > 1:
                yield (idx,)

    def loss(self, idx) -> torch.Tensor:
        return self.loss_fn(self.model(self.x[idx]).float(), self.y[idx])

    def val_loss(self, pred_val: torch.Tensor) -> float:
        return float(self.loss_fn(pred_val, self.yv))


class _SiameseTask:
    """Pairs of samples with the Eq. 2 loss.

    Validation pairs are labelled with the training thresholds and drawn once.
    """

    def __init__(self, cfg: TrainConfig, x, y, xv, yv, train, val):
        self.cfg, self.x, self.y, self.xv, self.yv = cfg, x, y, xv, yv
        rng = np.random.default_rng([cfg.seed, 1])
        self.pool: PairPool = build_pairs(train.points, cfg.siamese, rng,
                                          sessions=train.session)
        val_pool = build_pairs(val.points, cfg.siamese, rng, (self.pool.low, self.pool.high),
                               sessions=val.session)
        anchors = np.arange(len(val.points))
        partners, labels = val_pool.sample(anchors, rng)
        dev = x.device
        self.val_pairs = (torch.as_tensor(anchors, device=dev),
                          torch.as_tensor(partners, device=dev),
                          torch.as_tensor(labels, device=dev))
        self.model = SiameseNet(cfg.arch)
        s = cfg.siamese
        self.kw = {'alpha': s.alpha, 'delta': s.delta, 'margin': s.margin}

    def regressor(self) -> ShapeRegressor:
        return self.model.arm

    def batches(self, epoch: int):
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
        ya, yb, s = (v.float() for v in self.model(x[a], x[b]))
        return siamese_loss(s, t, ya, y[a], yb, y[b], **self.kw)

    def loss(self, a, b, t) -> torch.Tensor:
        return self._pair_loss(self.x, self.y, a, b, t)

    def val_loss(self, pred_val: torch.Tensor) -> float:
        a, b, t = self.val_pairs
        total, n = 0.0, 0
        for k in range(0, len(a), 512):
            sl = slice(k, k + 512)
            total += float(self._pair_loss(self.xv, self.yv, a[sl], b[sl], t[sl])) * len(a[sl])
            n += len(a[sl])
        return total / max(n, 1)


def _epoch_seed(seed: int, epoch: int) -> int:
    return (seed * 1_000_003 + epoch * 7919) % (2 ** 63)


def _make_scheduler(config: TrainConfig, optimizer):
    """The learning-rate schedule of ``config.lr_schedule`` (validated), None for ``constant``."""
    if config.lr_schedule != 'plateau':
        return None
    return torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode='min', factor=config.lr_factor, patience=config.lr_patience,
        min_lr=config.min_lr)


def _init_output_bias(regressor: ShapeRegressor, y: torch.Tensor) -> None:
    """Start the output layer at the mean scaled target.

    M4's relative coordinates have a mean of ~15 mm along the fiber per marker; from a zero
    bias a 1e-4 learning rate needs 10^5 steps just to learn that offset. M1–M3 targets are
    centred, so for them this changes almost nothing.
    """
    mean = torch.nanmean(y, dim=0)
    with torch.no_grad():
        regressor.head[-1].bias.copy_(torch.nan_to_num(mean.to(regressor.head[-1].bias)))


def _init_from(model: torch.nn.Module, run_dir: str) -> int:
    """Copy matching tensors from another run's best regressor; returns how many."""
    state = torch.load(Path(run_dir) / 'model.pt', map_location='cpu', weights_only=True)
    target = model.state_dict()
    prefix = 'arm.' if any(k.startswith('arm.') for k in target) else ''
    copied = {prefix + k: v for k, v in state.items()
              if prefix + k in target and target[prefix + k].shape == v.shape}
    target.update(copied)
    model.load_state_dict(target)
    return len(copied)


def _check_resume(run_dir: Path, config: TrainConfig) -> None:
    saved = (run_dir / 'config.yaml')
    if not saved.exists():
        return
    from .config import load_config
    old, new = load_config(saved).to_dict(), config.to_dict()
    diff = sorted(k for k in set(old) | set(new)
                  if k not in RESUME_IGNORED and old.get(k) != new.get(k))
    if diff:
        raise ValueError(f'{run_dir} holds a checkpoint of a different configuration '
                         f'(fields {diff} differ); use a new run directory')


def _write_history(run_dir: Path, history: list[dict[str, float]]) -> None:
    if not history:
        return
    with open(run_dir / 'history.csv', 'w', newline='') as fh:
        writer = csv.DictWriter(fh, fieldnames=list(history[0]))
        writer.writeheader()
        writer.writerows(history)


def plot_history(history: list[dict[str, float]], path: Path) -> None:
    """Training history like Fig. 6: train/val loss and validation RMSE per epoch."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    epochs = [h['epoch'] for h in history]
    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3.5))
    ax1.plot(epochs, [h['train_loss'] for h in history], label='train')
    ax1.plot(epochs, [h['val_loss'] for h in history], label='validation')
    ax1.set_xlabel('epoch')
    ax1.set_ylabel('loss')
    ax1.legend()
    ax2.plot(epochs, [h['val_rmse_mm'] for h in history], color='C2')
    ax2.set_xlabel('epoch')
    ax2.set_ylabel('validation RMSE [mm]')
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def _to_tensor(a: np.ndarray, device) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(a, np.float32), device=device)


def fit(config: TrainConfig, train, val, *, run_dir: str | Path | None = None,
        device: str = 'cpu', on_epoch: Callable[[int, float], bool] | None = None,
        max_minutes: float | None = None, resume: bool = True,
        progress: bool = True) -> FitResult:
    """Train ``config`` on ``train``, early-stop on ``val``; see the module docstring.

    ``train``/``val`` are data sets with ``spectra [N,3,125]`` and ``points [N,21,3]`` (DATA's
    ``Dataset``). ``on_epoch(epoch, val_rmse_mm)`` is called after every epoch; returning True
    stops training, and exceptions it raises (Optuna's ``TrialPruned``) propagate.
    ``max_minutes`` (or ``config.max_minutes``) bounds the wall time, checked every batch.
    An existing ``run_dir/checkpoint.pt`` of the same configuration is resumed.
    """
    config.validate()
    t_start = time.monotonic()
    budget = max_minutes if max_minutes is not None else config.max_minutes
    deadline = t_start + 60.0 * budget if budget else math.inf
    if config.threads:
        torch.set_num_threads(config.threads)
    dev = torch.device(device)
    if len(train.spectra) < 2 or len(val.spectra) < 1:
        raise ValueError(f'need >= 2 training and >= 1 validation samples, got '
                         f'{len(train.spectra)} and {len(val.spectra)}')

    in_scale = InputScaling(config.input_scaling).fit(train.spectra)
    out_scale = TargetScaling(config.target_scaling).fit(train.points)
    x, xv = (_to_tensor(in_scale.transform(d.spectra), dev) for d in (train, val))
    y = _to_tensor(out_scale.transform(train.points).reshape(len(train.points), -1), dev)
    yv = _to_tensor(out_scale.transform(val.points).reshape(len(val.points), -1), dev)
    truth_val = _to_tensor(val.points, dev)

    torch.manual_seed(config.seed)
    if config.model == 'siamese':
        task = _SiameseTask(config, x, y, xv, yv, train, val)
    else:
        task = _PlainTask(config, x, y, xv, yv)
    model = task.model
    _init_output_bias(task.regressor(), y)
    info: dict[str, Any] = {'train': dataset_id(train), 'val': dataset_id(val),
                            'parameters': sum(p.numel() for p in model.parameters())}
    if config.model == 'siamese':
        info['pairs'] = task.pool.stats()
    if config.init_from:
        info['init_from'] = {'run': str(config.init_from),
                             'tensors': _init_from(model, config.init_from)}
    model.to(dev)
    inverse = TargetInverse(out_scale).to(dev)
    optimizer = make_optimizer(config.optim, model.parameters())
    scheduler = _make_scheduler(config, optimizer)

    run = Path(run_dir) if run_dir is not None else None
    history: list[dict[str, float]] = []
    best_val, best_epoch, bad, start_epoch = math.inf, 0, 0, 1
    best_state = {k: v.detach().clone() for k, v in task.regressor().state_dict().items()}
    if run is not None:
        run.mkdir(parents=True, exist_ok=True)
        ckpt_path = run / 'checkpoint.pt'
        if resume and ckpt_path.exists():
            _check_resume(run, config)
            ck = torch.load(ckpt_path, map_location=dev, weights_only=True)
            model.load_state_dict(ck['model'])
            optimizer.load_state_dict(ck['optimizer'])
            if scheduler is not None and 'scheduler' in ck:
                scheduler.load_state_dict(ck['scheduler'])
            best_state = ck['best_state']
            best_val, best_epoch, bad = ck['best_val'], ck['best_epoch'], ck['bad_epochs']
            history, start_epoch = ck['history'], ck['epoch'] + 1
            info['resumed_at_epoch'] = start_epoch
        save_config(config, run / 'config.yaml')
        np.savez(run / 'scalers.npz', **in_scale.state(), **out_scale.state())

    autocast = torch.autocast(dev.type, dtype=torch.bfloat16,
                              enabled=config.precision == 'bf16')
    stopped = 'epochs'
    if history and (bad >= config.patience or not math.isfinite(history[-1]['val_rmse_mm'])):
        stopped = 'early_stopping'
        start_epoch = config.epochs + 1
    bar = tqdm(range(start_epoch, config.epochs + 1), desc='train', unit='epoch',
               disable=not progress, dynamic_ncols=True)
    for epoch in bar:
        t0 = time.monotonic()
        torch.manual_seed(_epoch_seed(config.seed, epoch))
        model.train()
        total, count, out_of_time = 0.0, 0, False
        for batch in task.batches(epoch):
            optimizer.zero_grad(set_to_none=True)
            with autocast:
                loss = task.loss(*batch)
            loss.backward()
            optimizer.step()
            total += float(loss.detach()) * len(batch[0])
            count += len(batch[0])
            if time.monotonic() > deadline:
                out_of_time = True
                break
        model.eval()
        with torch.inference_mode():
            pred_v = torch.cat([task.regressor()(xv[k:k + 1024])
                                for k in range(0, len(xv), 1024)])
            val_loss = task.val_loss(pred_v)
            val_rmse, val_tip = _val_rmse_mm(inverse(pred_v), truth_val)
        train_loss = total / max(count, 1)
        if not math.isfinite(val_rmse) or not math.isfinite(train_loss):
            val_rmse = math.inf
        seconds = time.monotonic() - t0
        history.append({'epoch': epoch, 'train_loss': train_loss, 'val_loss': val_loss,
                        'val_rmse_mm': val_rmse, 'val_tip_median_mm': val_tip,
                        'lr': optimizer.param_groups[0]['lr'], 'seconds': seconds,
                        'samples_per_s': count / max(seconds, 1e-9)})
        if val_rmse < best_val:
            best_val, best_epoch, bad = val_rmse, epoch, 0
            best_state = {k: v.detach().clone() for k, v in task.regressor().state_dict().items()}
            if run is not None:
                torch.save(best_state, run / 'model.pt')
        else:
            bad += 1
        if scheduler is not None and math.isfinite(val_rmse):
            scheduler.step(val_rmse)
        if run is not None:
            torch.save({'model': model.state_dict(), 'optimizer': optimizer.state_dict(),
                        'scheduler': scheduler.state_dict() if scheduler is not None else {},
                        'best_state': best_state, 'best_val': best_val,
                        'best_epoch': best_epoch, 'bad_epochs': bad, 'history': history,
                        'epoch': epoch}, run / 'checkpoint.pt')
            _write_history(run, history)
        bar.set_postfix(loss=f'{train_loss:.4g}', val_rmse_mm=f'{val_rmse:.3f}',
                        best=f'{best_val:.3f}')
        if progress:
            bar.write(f'epoch {epoch}: train_loss {train_loss:.5g} val_loss {val_loss:.5g} '
                      f'val_rmse {val_rmse:.3f} mm val_tip_median {val_tip:.3f} mm '
                      f'({count / max(seconds, 1e-9):.0f} samples/s)')
        if not math.isfinite(val_rmse):
            stopped = 'diverged'
            break
        if on_epoch is not None and on_epoch(epoch, val_rmse):
            stopped = 'callback'
            break
        if out_of_time or time.monotonic() > deadline:
            stopped = 'max_minutes'
            break
        if bad >= config.patience:
            stopped = 'early_stopping'
            break
    bar.close()

    regressor = task.regressor()
    regressor.load_state_dict(best_state)
    shape_model = ShapeNet(regressor, in_scale, out_scale).cpu().eval()
    info['wall_s'] = time.monotonic() - t_start
    result = FitResult(best_val, best_epoch, history, run, shape_model, config, stopped, info)
    if run is not None:
        if not (run / 'model.pt').exists():
            torch.save(best_state, run / 'model.pt')
        _write_history(run, history)
        if history:
            plot_history(history, run / 'history.png')
        (run / 'result.json').write_text(json.dumps(
            {'best_val_rmse_mm': best_val, 'best_epoch': best_epoch, 'stopped': stopped,
             'epochs_run': len(history), **info}, indent=2, default=float))
    return result

