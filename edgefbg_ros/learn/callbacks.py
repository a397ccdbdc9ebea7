"""Trainer callbacks: what decides to stop, and what watches (minGPT's callback hooks).

A callback sees the running ``Trainer`` (``trainer.py``) at three points; a stopping callback
returns the reason to stop (a ``FitResult.stopped`` value), anything else returns None.
``fit`` installs, in this order, ``StopOnDivergence``, ``EpochHook`` (the caller's
``on_epoch``), ``TimeBudget`` and ``EarlyStopping``; the first reason returned wins.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable

from tqdm import tqdm

from .train_config import SETUP_GROUPS, setup_group_column


class Callback:
    """Base class: every hook does nothing."""

    def on_train_start(self, trainer) -> None:
        """Before the first epoch (after a resume)."""

    def on_batch_end(self, trainer) -> str | None:
        """After each optimizer step; a reason ends the epoch early, then training."""
        return None

    def on_epoch_end(self, trainer, record: dict[str, float]) -> str | None:
        """After validation and checkpointing of epoch ``record['epoch']``."""
        return None

    def on_train_end(self, trainer) -> None:
        """After the loop, before the best weights are restored."""


class StopOnDivergence(Callback):
    """Stop when the training loss or the validation RMSE is not finite."""

    def on_epoch_end(self, trainer, record):
        return None if math.isfinite(record['val_rmse_mm']) else 'diverged'


class EpochHook(Callback):
    """The caller's ``on_epoch(epoch, score_mm) -> stop?``.

    ``score_mm``: the epoch's ``select_on`` score (``Trainer.selection_score``; the validation
    RMSE by default, inf if diverged).

    Its exceptions propagate (Optuna's ``TrialPruned``).
    """

    def __init__(self, fn: Callable[[int, float], bool]):
        self.fn = fn

    def on_epoch_end(self, trainer, record):
        score = trainer.selection_score(record)
        return 'callback' if self.fn(int(record['epoch']), score) else None


class TimeBudget(Callback):
    """Stop after ``minutes`` of wall time since the run started, checked every batch."""

    def __init__(self, minutes: float | None, start: float | None = None):
        start = time.monotonic() if start is None else start
        self.deadline = start + 60.0 * minutes if minutes else math.inf

    def _check(self) -> str | None:
        return 'max_minutes' if time.monotonic() > self.deadline else None

    def on_batch_end(self, trainer):
        return self._check()

    def on_epoch_end(self, trainer, record):
        return self._check()


class EarlyStopping(Callback):
    """Stop after ``patience`` epochs without a better validation score (``select_on``)."""

    def __init__(self, patience: int):
        self.patience = patience

    def on_train_start(self, trainer):
        if trainer.history and trainer.bad_epochs >= self.patience:
            trainer.finished = 'early_stopping'

    def on_epoch_end(self, trainer, record):
        return 'early_stopping' if trainer.bad_epochs >= self.patience else None


class ProgressBar(Callback):
    """A tqdm bar over epochs and one log line per epoch."""

    def __init__(self):
        self.bar = None

    def on_train_start(self, trainer):
        tqdm.write(f'precision {trainer.precision} ({trainer.precision_why})')
        self.bar = tqdm(total=trainer.config.epochs, initial=len(trainer.history),
                        desc='train', unit='epoch', dynamic_ncols=True)

    def on_epoch_end(self, trainer, r):
        self.bar.update(1)
        self.bar.set_postfix(loss=f'{r["train_loss"]:.4g}', val_rmse_mm=f'{r["val_rmse_mm"]:.3f}',
                             **{f'best_{trainer.config.select_on}': f'{trainer.best_val:.3f}'})
        raw = (f' (raw weights {r["val_rmse_raw_mm"]:.3f} mm)' if 'val_rmse_raw_mm' in r
               else '')
        groups = ''.join(f', {g.replace("_", " ")} {r[setup_group_column(g)]:.3f}'
                         for g in SETUP_GROUPS if setup_group_column(g) in r)
        self.bar.write(f'epoch {r["epoch"]}: train_loss {r["train_loss"]:.5g} val_loss '
                       f'{r["val_loss"]:.5g} val_rmse {r["val_rmse_mm"]:.3f} mm{raw} '
                       f'val_tip_median {r["val_tip_median_mm"]:.3f} mm{groups} '
                       f'({r["samples_per_s"]:.0f} samples/s)')

    def on_train_end(self, trainer):
        if self.bar is not None:
            self.bar.close()
