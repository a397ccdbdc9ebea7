"""The files of a run directory: the resumable checkpoint and the run's artefacts.

- ``Checkpoint`` (``checkpoint.pt``): the latest model, optimizer and scheduler state, the best
  weights so far and the history, so an interrupted run resumes exactly (``weights_only``).
- ``RunArtefacts``: ``config.yaml``, ``scalers.npz``, ``model.pt`` (best regressor
  ``state_dict``), ``history.csv``/``history.png`` (like the paper's Fig. 6) and
  ``result.json`` (best epoch and score, why it stopped, data ids, timings).
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np
import torch

from edgefbg_ros.errors import FileContentError, RunFileError  # noqa: F401 (re-exported)

from ..checks.dataset import read_npz
from .train_config import TrainConfig, load_config, save_config

RESUME_IGNORED = ('epochs', 'max_minutes', 'device', 'threads', 'patience', 'precision')
"""Config fields that may change between an interrupted run and its resumption."""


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


def load_torch_file(path: Path, map_location='cpu') -> Any:
    """``torch.load`` of tensors only; a truncated or foreign file is a RunFileError naming it."""
    try:
        return torch.load(path, map_location=map_location, weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:  # torch raises pickle, zip and runtime errors alike
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else ''
        raise RunFileError(f'{path}: not a readable torch file, truncated or corrupt '
                         f'({type(exc).__name__}: {first[:120]})') from None


def load_json(path: Path) -> Any:
    """A JSON file of a run (``result.json``, ``test_metrics.json``); RunFileError if corrupt."""
    try:
        return json.loads(path.read_text('utf8'))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise RunFileError(f'{path}: not a readable JSON file, truncated or corrupt '
                           f'({exc})') from None


def load_scalers(path: Path) -> dict[str, np.ndarray]:
    """The fitted scalers of a run (``scalers.npz``), read without unpickling (or RunFileError)."""
    try:
        return read_npz(path, what='scalers file')
    except FileContentError as exc:
        raise RunFileError(str(exc)) from None


def _save_atomically(obj, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename: a kill mid-write leaves the old file."""
    tmp = path.with_name(path.name + '.tmp')
    torch.save(obj, tmp)
    os.replace(tmp, path)


class Checkpoint:
    """``run_dir/checkpoint.pt``: save after every epoch, load to resume."""

    def __init__(self, run_dir: Path):
        self.path = Path(run_dir) / 'checkpoint.pt'

    def exists(self) -> bool:
        """True when there is a checkpoint to resume."""
        return self.path.exists()

    def save(self, trainer) -> None:
        """Write the trainer's state after an epoch."""
        sched = trainer.scheduler
        _save_atomically({'model': trainer.model.state_dict(),
                    'optimizer': trainer.optimizer.state_dict(),
                    'scheduler': sched.state_dict() if sched is not None else {},
                    'average': trainer.ema.state_dict() if trainer.ema is not None else {},
                    'best_state': trainer.best_state, 'best_val': trainer.best_val,
                    'best_epoch': trainer.best_epoch, 'bad_epochs': trainer.bad_epochs,
                    'history': trainer.history, 'epoch': trainer.epoch, 'steps': trainer.steps,
                    'info': trainer.provenance()}, self.path)

    def load(self, trainer) -> None:
        """Restore the trainer's state; the next epoch is the one after the saved one.

        RunFileError, before anything is restored, when the checkpoint was trained on other
        data or started from another ``init_from`` source than ``trainer`` (`check_same_inputs`).
        """
        ck = load_torch_file(self.path, map_location=trainer.device)
        check_same_inputs(self.path, ck.get('info') or {}, trainer.info)
        trainer.model.load_state_dict(ck['model'])
        trainer.optimizer.load_state_dict(ck['optimizer'])
        if trainer.scheduler is not None and ck.get('scheduler'):
            trainer.scheduler.load_state_dict(ck['scheduler'])
        if trainer.ema is not None and ck.get('average'):
            trainer.ema.load_state_dict(ck['average'])
        trainer.best_state = ck['best_state']
        trainer.best_val, trainer.best_epoch = ck['best_val'], ck['best_epoch']
        trainer.bad_epochs, trainer.history = ck['bad_epochs'], ck['history']
        trainer.epoch = ck['epoch']
        trainer.steps = ck.get('steps', trainer.config.warmup_steps)


RESUME_INPUTS = ('train', 'val')
"""``info`` entries (`dataset_id`) whose ``n`` and ``sha256`` a resumed run must match."""


def check_same_inputs(path: Path, saved: dict[str, Any], now: dict[str, Any]) -> None:
    """RunFileError when a checkpoint's run saw other data or another ``init_from`` source.

    The configuration names its data and source by path only (`RunArtefacts.check_resume`);
    the same command after the data set was re-simulated, or after the ``init_from`` file was
    replaced, would otherwise continue the old run and export it as if trained on the new.
    Checkpoints that predate an entry are not refused for lacking it.
    """
    differ = [name for name in RESUME_INPUTS if name in saved and name in now
              and any(saved[name].get(k) != now[name].get(k) for k in ('n', 'sha256'))]
    old, new = ((info.get('init_from') or {}).get('sha256') for info in (saved, now))
    if old is not None and old != new:
        differ.append(f'init_from (weights {old}, now {new})')
    if differ:
        raise RunFileError(f'{path}: the checkpoint\'s run was trained on other inputs '
                           f'({", ".join(differ)} differ): it cannot be resumed with these; '
                           'use a new run directory')


def epoch_record(history: list[dict[str, float]], epoch: int) -> dict[str, float]:
    """The ``history`` record of ``epoch``; empty if there is none (no epoch finished)."""
    return next((r for r in history if int(r['epoch']) == epoch), {})


def best_record_rmse(history: list[dict[str, float]], best_epoch: int) -> float:
    """The validation RMSE (mm) that ``history`` records for ``best_epoch``; inf if none.

    Not the checkpoint's ``best_val``: that is the ``select_on`` score, the tip median where
    a run selects on it.
    """
    return epoch_record(history, best_epoch).get('val_rmse_mm', math.inf)


def run_info(run_dir: str | Path) -> dict[str, Any]:
    """A run's ``result.json``; for an interrupted run, the same facts from its last checkpoint.

    A run killed before it finished (out of time, out of fresh setups) has no ``result.json``
    but its checkpoint keeps what it was trained on (`Trainer.provenance`); that is said on
    stderr. A run with neither cannot name its data: RunFileError (an exported model must, in
    ``edgefbg.trained_on``; docs/design.md §4).
    """
    run = Path(run_dir)
    if (run / 'result.json').exists():
        return load_json(run / 'result.json')
    ck = Checkpoint(run)
    saved = load_torch_file(ck.path) if ck.exists() else {}
    if not saved.get('info'):
        raise RunFileError(f'{run}: no result.json and no checkpoint that names the training '
                           'data (checkpoints of earlier versions kept none): its model '
                           'cannot say what it was trained on')
    print(f'{run}: no result.json (interrupted at epoch {saved["epoch"]}); what it was trained '
          'on is taken from its last checkpoint', file=sys.stderr)
    rmse = best_record_rmse(saved['history'], saved['best_epoch'])
    return {'best_val_rmse_mm': rmse, 'best_epoch': saved['best_epoch'],
            'stopped': 'interrupted', 'epochs_run': len(saved['history']), **saved['info']}


class RunArtefacts:
    """Everything else a run directory holds; see the module docstring."""

    def __init__(self, run_dir: str | Path):
        self.dir = Path(run_dir)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.checkpoint = Checkpoint(self.dir)

    def check_resume(self, config: TrainConfig) -> None:
        """RunFileError when the directory holds a run of a different configuration."""
        saved = self.dir / 'config.yaml'
        if not saved.exists():
            return
        old, new = load_config(saved).to_dict(), config.to_dict()
        diff = sorted(k for k in set(old) | set(new)
                      if k not in RESUME_IGNORED and old.get(k) != new.get(k))
        if diff:
            raise RunFileError(f'{self.dir} holds a checkpoint of a different configuration '
                             f'(fields {diff} differ); use a new run directory')

    def start(self, config: TrainConfig, scalers: dict[str, np.ndarray]) -> None:
        """Write the configuration and the fitted scalers."""
        save_config(config, self.dir / 'config.yaml')
        np.savez(self.dir / 'scalers.npz', **scalers)

    def save_best(self, state: dict[str, torch.Tensor]) -> None:
        """The best regressor weights so far (``model.pt``)."""
        _save_atomically(state, self.dir / 'model.pt')

    def write_history(self, history: list[dict[str, float]]) -> None:
        """``history.csv``, one row per epoch.

        A column that only later epochs have (a run resumed by a newer version) is left
        empty in the earlier rows.
        """
        if not history:
            return
        columns = list(dict.fromkeys(k for record in history for k in record))
        with open(self.dir / 'history.csv', 'w', newline='') as fh:
            writer = csv.DictWriter(fh, fieldnames=columns)
            writer.writeheader()
            writer.writerows(history)

    def finish(self, result, best_state: dict[str, torch.Tensor]) -> None:
        """``model.pt`` (if no epoch improved), history, plot and ``result.json``."""
        if not (self.dir / 'model.pt').exists():
            self.save_best(best_state)
        self.write_history(result.history)
        if result.history:
            plot_history(result.history, self.dir / 'history.png')
        (self.dir / 'result.json').write_text(json.dumps(
            {'best_val_rmse_mm': result.best_val_rmse_mm, 'best_epoch': result.best_epoch,
             'stopped': result.stopped, 'epochs_run': len(result.history), **result.info},
            indent=2, default=float))
