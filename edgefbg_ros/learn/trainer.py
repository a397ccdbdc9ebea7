"""Model-agnostic training loop (minGPT's shape) for the plain CNN and the Siamese network.

``Trainer(config, train, val, ...)`` fits the scalers on ``train`` only, keeps every array as a
tensor in memory (batches are index gathers, no per-sample Python) and ``run()`` trains with
early stopping on a validation score in mm (after inverse target scaling, so runs with
different losses and scalings compare): the global RMSE, the paper's Hyperband objective, or the
median tip error (``TrainConfig.select_on``), then restores the best weights. One epoch is
``train_epoch`` then ``validate``; what to train on each batch is the task's (``tasks.py``),
when to stop is the callbacks' (``callbacks.py``), and the run directory's files are
``run_files.RunArtefacts`` and ``run_files.Checkpoint``.

``fit(config, train, val, ...)`` is the stable entry point (``edgefbg train``, ``compare``,
``tune``): it builds the default callbacks from its arguments and runs a ``Trainer``.

Determinism: each epoch's shuffling, pair sampling and dropout draw from generators seeded by
``(seed, epoch)``, so a resumed run continues exactly as an uninterrupted one would.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from edgefbg_ros.errors import DatasetError
from edgefbg_ros.runtime.noise import METADATA_KEY as NOISE_METADATA_KEY
from edgefbg_ros.runtime.noise import typical_noise

from .callbacks import (
    Callback,
    EarlyStopping,
    EpochHook,
    ProgressBar,
    StopOnDivergence,
    TimeBudget,
)
from .init_source import (
    describe,
    init_weights,
    load_init_source,
    recover_folded,
    station_head_to_code,
)
from .integrator import curvature_decoder
from .network import ShapeNet, ShapeRegressor, TargetInverse
from .optim import make_optimizer
from .precision import resolve_precision
from .run_files import RunArtefacts, best_record_rmse, dataset_id
from .scaling import InputScaling, TargetScaling
from .tasks import epoch_seed, make_task
from .train_config import (
    CURVATURE_TARGET,
    SELECT_ON,
    SETUP_GROUPS,
    TrainConfig,
    setup_group_column,
)

RECOVERY_SAMPLES = 512
"""Training samples on which an exported source's folded parameters are recovered."""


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
    best_score_mm: float = math.nan
    """The best epoch's ``config.select_on`` score (the RMSE again where it selects on it):
    what ``edgefbg tune`` minimizes."""


def val_scores_mm(pred: torch.Tensor, truth: torch.Tensor) -> tuple[float, float]:
    """(global RMSE over markers 1..20, median tip error) in mm; NaN markers left out."""
    d2 = ((pred - truth) ** 2).sum(-1)
    mask = torch.isfinite(d2)
    d2 = torch.where(mask, d2, torch.zeros_like(d2))
    m = mask[:, 1:].to(d2.dtype)
    rmse = torch.sqrt((d2[:, 1:] * m).sum() / m.sum().clamp_min(1.0))
    tip = torch.sqrt(d2[:, -1][mask[:, -1]])
    tip_med = tip.median() if len(tip) else torch.tensor(float('nan'))
    return 1e3 * float(rmse), 1e3 * float(tip_med)


def setup_groups(train, val) -> dict[str, np.ndarray]:
    """Boolean masks over ``val`` by whether a sample's (sensor, setup) is in ``train``.

    Empty when every validation sample is of one group (a random or sessions split, or data
    without setup ids): then the pooled tip median says it all. Why: a continuation trades
    the setups it keeps seeing for new ones (seen on 2026-12-22, 7517b25), which a pooled
    score hides.
    """
    def ids(d) -> np.ndarray:
        sensor = np.asarray(getattr(d, 'sensor', 0), np.int64)
        return np.asarray(d.setup, np.int64) + (sensor << 32)

    if not (hasattr(train, 'setup') and hasattr(val, 'setup')):
        return {}
    known = np.isin(ids(val), np.unique(ids(train)))
    if known.all() or not known.any():
        return {}
    return dict(zip(SETUP_GROUPS, (known, ~known)))


def _make_scheduler(config: TrainConfig, optimizer):
    """The learning-rate schedule of ``config.lr_schedule`` (validated), None for ``constant``."""
    if config.lr_schedule != 'plateau':
        return None
    return torch.optim.lr_scheduler.ReduceLROnPlateau(
        optimizer, mode='min', factor=config.lr_factor, patience=config.lr_patience,
        min_lr=config.min_lr)


def _make_average(config: TrainConfig, regressor: ShapeRegressor) -> AveragedModel | None:
    """The exponential average of ``regressor``'s weights (``config.ema_decay``), None if off."""
    if config.ema_decay <= 0.0:
        return None
    avg = AveragedModel(regressor, multi_avg_fn=get_ema_multi_avg_fn(config.ema_decay),
                        use_buffers=True)
    avg.update_parameters(regressor)
    return avg


def _init_output_bias(regressor: ShapeRegressor, y: torch.Tensor) -> None:
    """Start the output layer at the mean scaled target.

    M4's relative coordinates have a mean of ~15 mm along the fiber per marker; from a zero
    bias a 1e-4 learning rate needs 10^5 steps just to learn that offset. M1–M3 targets are
    centred, so for them this changes almost nothing.
    """
    mean = torch.nanmean(y, dim=0)
    with torch.no_grad():
        regressor.head[-1].bias.copy_(torch.nan_to_num(mean.to(regressor.head[-1].bias)))


def _to_tensor(a: np.ndarray, device) -> torch.Tensor:
    return torch.as_tensor(np.ascontiguousarray(a, np.float32), device=device)


class Trainer:
    """One training run; ``run()`` returns a ``FitResult``. See the module docstring.

    State that callbacks and the checkpoint read: ``epoch`` (last finished), ``history``,
    ``steps`` (optimizer steps taken), ``best_val`` (the best epoch's ``select_on`` score),
    ``best_epoch``, ``bad_epochs`` (epochs since the best), ``best_state``, ``model``,
    ``optimizer``, ``scheduler``, ``precision``;
    ``finished`` set by a callback's ``on_train_start`` ends the run before the first epoch
    (a resumed run that had stopped).
    """

    def __init__(self, config: TrainConfig, train, val, *, run_dir: str | Path | None = None,
                 device: str = 'cpu', callbacks: Sequence[Callback] = (), resume: bool = True,
                 train_source: Callable[[int], Any] | None = None):
        config.validate()
        self.t_start = time.monotonic()
        if config.threads:
            torch.set_num_threads(config.threads)
        if len(train.spectra) < 2 or len(val.spectra) < 1:
            raise DatasetError(f'need >= 2 training and >= 1 validation samples, got '
                               f'{len(train.spectra)} and {len(val.spectra)}')
        self.config, self.device = config, torch.device(device)
        self.callbacks = list(callbacks)
        self.train_source = train_source
        self.source = load_init_source(config.init_from) if config.init_from else None
        self._fit_scalers(train, val)
        torch.manual_seed(config.seed)
        decoder = (curvature_decoder(config.curvature, train.points)
                   if config.target_scaling == CURVATURE_TARGET else None)
        self.task = make_task(config, self.x, self.y, self.xv, self.yv, train, val, decoder)
        self.model = self.task.model
        if decoder is None:
            _init_output_bias(self.task.regressor(), self.y)
        self.info: dict[str, Any] = {
            'train': dataset_id(train), 'val': dataset_id(val),
            'parameters': sum(p.numel() for p in self.model.parameters()), **self.task.stats()}
        prior = getattr(decoder, 'prior_info', None)
        if prior is not None:
            self.info['shape_prior'] = prior
        noise = _recordings_noise(train)
        if noise is not None:
            self.info[NOISE_METADATA_KEY] = noise
        if self.source is not None:
            self._start_from_source(train)
        self.model.to(self.device)
        self.inverse = TargetInverse(self.out_scale).to(self.device)
        self.ema = _make_average(config, self.task.regressor())
        self.optimizer = make_optimizer(config.optim, self.model.parameters())
        self.scheduler = _make_scheduler(config, self.optimizer)
        self.history: list[dict[str, float]] = []
        self.best_val, self.best_epoch, self.bad_epochs, self.epoch = math.inf, 0, 0, 0
        self.steps = 0
        self.best_state = self._regressor_state()
        self.finished = ''
        self.artefacts = RunArtefacts(run_dir) if run_dir is not None else None
        if self.artefacts is not None:
            if resume and self.artefacts.checkpoint.exists():
                self.artefacts.check_resume(config)
                self.artefacts.checkpoint.load(self)
                self.info['resumed_at_epoch'] = self.epoch + 1
                if not math.isfinite(self.history[-1]['val_rmse_mm']):
                    self.finished = 'early_stopping'
            self.artefacts.start(config, {**self.in_scale.state(), **self.out_scale.state()})
        self.precision, self.precision_why = resolve_precision(config.precision, self.device)
        self.info['precision'] = {'used': self.precision, 'why': self.precision_why}

    def _start_from_source(self, train) -> None:
        """Copy ``init_from``'s weights; recover what an exported graph folded away.

        Only when every source tensor fitted: otherwise this is not the source's model (a new
        head, another target space) and its new parameters start fresh.
        """
        arm = self.task.regressor()
        self.source = station_head_to_code(self.source, arm)
        copied, skipped = init_weights(self.model, self.source, self.config.arch.activation)
        # a temporal filter is new by design (it starts as the identity), not folded away
        missing = sorted(n for n, _ in arm.named_parameters()
                         if n not in self.source.state and not n.startswith('temporal.'))
        residual = None
        if missing and self.source.exported and not skipped and self.source.scaling:
            idx = np.linspace(0, len(train.spectra) - 1,
                              min(RECOVERY_SAMPLES, len(train.spectra))).astype(int)
            residual = recover_folded(arm, missing, self.source, train.spectra[idx],
                                      TargetInverse(self.out_scale))
        adopted = self._source_scaling() is not None
        if (self.source.scaling is not None and not adopted
                and self.config.init_scaling == 'source'):
            src, cfg = self.source.scaling, self.config
            print(f'edgefbg train: warning: init_from {self.source.path}: its input scaling is '
                  f'{src.kind} (normalization {src.normalization}), this configuration\'s '
                  f'{cfg.input_scaling} (normalization {cfg.input_normalization}): the copied '
                  'weights see inputs scaled unlike those they learned on; set input_scaling: '
                  f'{src.kind} and input_normalization: {src.normalization} to fine-tune it, '
                  'or --init-scaling refit', file=sys.stderr)
        if adopted and self.config.input_noise_floor > 0:
            print(f'edgefbg train: warning: init_from {self.source.path}: its input scaling is '
                  f'kept (init_scaling source), so input_noise_floor '
                  f'{self.config.input_noise_floor:g} does not apply; --init-scaling refit '
                  'fits the floored whitening', file=sys.stderr)
        self.info['init_from'] = describe(self.source, adopted, copied, skipped, missing,
                                          residual)

    def _source_scaling(self) -> InputScaling | None:
        """The ``init_from`` source's input scaling where the run keeps it (``init_scaling``)."""
        if self.source is None or self.config.init_scaling != 'source':
            return None
        return self.source.scaling_for(self.config.input_scaling,
                                       self.config.input_normalization)

    def _fit_scalers(self, train, val) -> None:
        dev, cfg = self.device, self.config
        adopted = self._source_scaling()
        self.in_scale = adopted or InputScaling(
            cfg.input_scaling, noise_floor=cfg.input_noise_floor,
            normalization=cfg.input_normalization).fit(train.spectra)
        self.out_scale = TargetScaling(cfg.target_scaling).fit(train.points)
        (self.x, self.y), (self.xv, self.yv) = self._scaled(train), self._scaled(val)
        self.truth_val = _to_tensor(val.points, dev)
        self.val_groups = {k: torch.as_tensor(m, device=dev)
                           for k, m in setup_groups(train, val).items()}

    def _scaled(self, d) -> tuple[torch.Tensor, torch.Tensor]:
        """``(inputs, flattened targets)`` of a data set in the fitted scalings."""
        x = _to_tensor(self.in_scale.transform(d.spectra), self.device)
        y = _to_tensor(self.out_scale.transform(d.points).reshape(len(d.points), -1),
                       self.device)
        return x, y

    def _refresh(self, epoch: int) -> None:
        """Epoch ``epoch``'s samples from ``train_source``, scaled as the first ones."""
        d = self.train_source(epoch)
        self.task.refresh(*self._scaled(d), d, epoch)

    def scored(self) -> ShapeRegressor:
        """The weights validation scores and the run keeps: the average where one is kept."""
        return self.ema.module if self.ema is not None else self.task.regressor()

    def _regressor_state(self) -> dict[str, torch.Tensor]:
        return {k: v.detach().clone() for k, v in self.scored().state_dict().items()}

    def _stop_reason(self, hook: str, *args) -> str | None:
        for cb in self.callbacks:
            reason = getattr(cb, hook)(self, *args)
            if reason:
                return reason
        return None

    def train_epoch(self, epoch: int) -> tuple[float, int, str | None]:
        """One pass over the task's batches: (mean loss, samples, stop reason or None)."""
        torch.manual_seed(epoch_seed(self.config.seed, epoch))
        self.task.train_mode()
        autocast = torch.autocast(self.device.type, dtype=torch.bfloat16,
                                  enabled=self.precision == 'bf16')
        total, count = 0.0, 0
        for batch in self.task.batches(epoch):
            self.optimizer.zero_grad(set_to_none=True)
            with autocast:
                loss = self.task.loss(*batch)
            loss.backward()
            self._warm_up()
            self.optimizer.step()
            if self.ema is not None:
                self.ema.update_parameters(self.task.regressor())
            samples = int((batch[0] >= 0).sum())      # a chunk batch pads with -1
            total += float(loss.detach()) * samples
            count += samples
            reason = self._stop_reason('on_batch_end')
            if reason:
                return total / max(count, 1), count, reason
        return total / max(count, 1), count, None

    def _warm_up(self) -> None:
        """Count the step; during ``config.warmup_steps`` set its linearly rising rate."""
        n = self.config.warmup_steps
        if self.steps < n:
            for group in self.optimizer.param_groups:
                group['lr'] = self.config.optim.lr * (self.steps + 1) / n
        self.steps += 1

    @torch.inference_mode()
    def validate(self, reg: ShapeRegressor | None = None
                 ) -> tuple[float, float, float, dict[str, float]]:
        """Validation scores of ``reg`` (default ``scored()``).

        (loss, RMSE mm, median tip error mm, ``{val_tip_median_<group>_mm: mm}`` of the
        `setup_groups`).
        """
        self.model.eval()
        reg = reg if reg is not None else self.scored()
        reg.eval()
        pred = self.task.predict(reg, self.xv)
        points = self.inverse(pred)
        rmse, tip = val_scores_mm(points, self.truth_val)
        groups = {setup_group_column(k): val_scores_mm(points[m], self.truth_val[m])[1]
                  for k, m in self.val_groups.items()}
        return self.task.val_loss(pred), rmse, tip, groups

    def _end_epoch(self, record: dict[str, float]) -> None:
        self.history.append(record)
        self.epoch = int(record['epoch'])
        score = self.selection_score(record)
        if score < self.best_val:
            self.best_val, self.best_epoch, self.bad_epochs = score, self.epoch, 0
            self.best_state = self._regressor_state()
            if self.artefacts is not None:
                self.artefacts.save_best(self.best_state)
        else:
            self.bad_epochs += 1
        if self.scheduler is not None and math.isfinite(score):
            self.scheduler.step(score)
        if self.artefacts is not None:
            self.artefacts.checkpoint.save(self)
            self.artefacts.write_history(self.history)

    def selection_score(self, record: dict[str, float]) -> float:
        """The ``select_on`` score of an epoch's record; inf for a diverged or empty one."""
        score = record[SELECT_ON[self.config.select_on]]
        finite = math.isfinite(record['val_rmse_mm']) and math.isfinite(score)
        return score if finite else math.inf

    def best_val_rmse(self) -> float:
        """The validation RMSE (mm) of the best epoch; inf before any finished epoch."""
        return best_record_rmse(self.history, self.best_epoch)

    def run(self) -> FitResult:
        """Train until a callback stops it or ``config.epochs`` are done."""
        for cb in self.callbacks:
            cb.on_train_start(self)
        stopped = self.finished or 'epochs'
        for epoch in range(self.epoch + 1, self.config.epochs + 1) if not self.finished else ():
            t0 = time.monotonic()
            if self.train_source is not None and epoch > 1:
                self._refresh(epoch)
            train_loss, count, batch_stop = self.train_epoch(epoch)
            val_loss, val_rmse, val_tip, val_groups = self.validate()
            if not math.isfinite(val_rmse) or not math.isfinite(train_loss):
                val_rmse = math.inf
            seconds = time.monotonic() - t0
            record = {'epoch': epoch, 'train_loss': train_loss, 'val_loss': val_loss,
                      'val_rmse_mm': val_rmse, 'val_tip_median_mm': val_tip, **val_groups,
                      'lr': self.optimizer.param_groups[0]['lr'], 'seconds': seconds,
                      'samples_per_s': count / max(seconds, 1e-9)}
            if self.ema is not None:
                record['val_rmse_raw_mm'] = self.validate(self.task.regressor())[1]
            self._end_epoch(record)
            reason = self._stop_reason('on_epoch_end', record) or batch_stop
            if reason:
                stopped = reason
                break
        for cb in self.callbacks:
            cb.on_train_end(self)
        return self._result(stopped)

    def provenance(self) -> dict[str, Any]:
        """What the run was trained on so far: ``info``, the data stream's description, the time.

        ``result.json``'s facts, also kept in every checkpoint so that an interrupted run
        still names its data (``edgefbg.trained_on``).
        """
        info = {**self.info, 'wall_s': time.monotonic() - self.t_start}
        describe = getattr(self.train_source, 'describe', None)
        if describe is not None:
            info['train_source'] = describe(len(self.history))
        return info

    def _result(self, stopped: str) -> FitResult:
        regressor = self.task.regressor()
        regressor.load_state_dict(self.best_state)
        net = ShapeNet(regressor, self.in_scale, self.out_scale).cpu().eval()
        self.info = self.provenance()
        run = self.artefacts.dir if self.artefacts is not None else None
        result = FitResult(self.best_val_rmse(), self.best_epoch, self.history, run, net,
                           self.config, stopped, self.info, self.best_val)
        if self.artefacts is not None:
            self.artefacts.finish(result, self.best_state)
        return result


def _recordings_noise(train) -> float | None:
    """The training recordings' read-out noise (`runtime.noise.typical_noise`).

    The level the model learned at, which ``infer`` compares the live stream's with. None
    where it cannot be estimated (one spectrum per sample).
    """
    try:
        return typical_noise(train.spectra, train.recording_keys())
    except ValueError:
        return None


def fit(config: TrainConfig, train, val, *, run_dir: str | Path | None = None,
        device: str = 'cpu', on_epoch: Callable[[int, float], bool] | None = None,
        max_minutes: float | None = None, resume: bool = True,
        progress: bool = True, train_source: Callable[[int], Any] | None = None) -> FitResult:
    """Train ``config`` on ``train``, early-stop on ``val``; see the module docstring.

    ``train``/``val`` are data sets with ``spectra [N,3,125]`` and ``points [N,21,3]`` (DATA's
    ``Dataset``). ``on_epoch(epoch, score_mm)`` is called after every epoch with its
    ``config.select_on`` score (the validation RMSE by default); returning True
    stops training, and exceptions it raises (Optuna's ``TrialPruned``) propagate.
    ``max_minutes`` (or ``config.max_minutes``) bounds the wall time, checked every batch.
    An existing ``run_dir/checkpoint.pt`` of the same configuration is resumed.
    ``train_source(epoch)``: the training samples of epoch 2, 3, ... (``train`` is epoch 1's
    and fixes the scalings); a deterministic function of the epoch keeps a resumed run exact.
    """
    start = time.monotonic()
    budget = max_minutes if max_minutes is not None else config.max_minutes
    callbacks: list[Callback] = [StopOnDivergence()]
    if on_epoch is not None:
        callbacks.append(EpochHook(on_epoch))
    callbacks += [TimeBudget(budget, start), EarlyStopping(config.patience)]
    if progress:
        callbacks.append(ProgressBar())
    trainer = Trainer(config, train, val, run_dir=run_dir, device=device,
                      callbacks=callbacks, resume=resume, train_source=train_source)
    return trainer.run()
