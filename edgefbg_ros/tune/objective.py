"""One trial of the Hyperband search: sample, train with per-epoch reports, measure the cost.

Objective: the best validation RMSE in mm after inverse target scaling (``fit`` computes it),
so scores compare across losses and scalings (the base configuration's ``select_on:
tip_median`` makes it, and each epoch's Hyperband report, the median tip error instead); on
the ``sessions`` split by default (``random`` reproduces the paper's 80/10/10). The test part
of the split is never touched.

Every trial stores ``macs`` (``search_space.arch_macs``) and, when it trained the full budget,
``ort_ms`` (``tune_latency``) of its exported ONNX model (``export_onnx``).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import optuna

from edgefbg_ros.learn.export import export_onnx
from edgefbg_ros.learn.trainer import fit
from edgefbg_ros.tune import space as search_space
from edgefbg_ros.tune.latency import onnx_latency_ms
from edgefbg_ros.tune.plan import StudyPlan, TuneOptions
from edgefbg_ros.tune.recovery import WORKER_ATTR, worker_id
from edgefbg_ros.tune.states import DIVERGED_ATTR

TrainFn = Callable[..., object]
"""``fit(config, train, val, *, run_dir, device, on_epoch, max_minutes) -> FitResult``."""
ExportFn = Callable[[object, Path], object]
"""``export_onnx(fit_result_or_run_dir, onnx_path)``."""


class Objective:
    """One trial: sample, train with per-epoch Hyperband reports, measure inference cost.

    ``trainer``/``exporter`` are injectable (``learn.trainer.fit`` and
    ``learn.export.export_onnx`` by default).

    A trial re-queued after its worker died inherits the dead trial's user attributes, its
    intermediate values and its run directory, so ``fit`` resumes from the last epoch's
    checkpoint instead of starting over. A run that diverges before its first finite score
    ends PRUNED (``diverged`` attribute): a bad configuration, not a broken worker. Optuna's
    Hyperband also prunes at the last rung (= ``max_epochs``) a trial that trained the whole
    budget but ranks below its bracket's top third; such a trial keeps its full-budget score
    (``full_budget_mm``) and gets its inference cost measured too, for the Pareto table.
    """

    def __init__(self, opts: TuneOptions, plan: StudyPlan, train, val, *,
                 trainer: TrainFn | None = None, exporter: ExportFn | None = None) -> None:
        self.opts, self.plan, self.train, self.val = opts, plan, train, val
        self.trainer = trainer or fit
        self.exporter = exporter or export_onnx
        self.trial_root = opts.run_dir / 'trials' / plan.name
        self.space = search_space.load_space(opts.space)

    def __call__(self, trial: optuna.Trial) -> float:
        """Train one sampled configuration; return its best validation score (mm)."""
        trial.set_user_attr(WORKER_ATTR, worker_id())
        cfg = search_space.suggest(self.opts.stage, trial, self.plan.base, self.space)
        trial.set_user_attr('config', cfg.to_dict())
        trial.set_user_attr('macs', search_space.arch_macs(cfg.arch, cfg.input_scaling))
        run_dir = Path(trial.user_attrs.get('run_dir')
                       or self.trial_root / f'{trial.number:05d}')
        trial.set_user_attr('run_dir', str(run_dir))
        reference = 'reference' in trial.user_attrs
        t0 = time.monotonic()

        scores: list[float] = []

        def on_epoch(epoch: int, score_mm: float) -> bool:
            trial.report(float(score_mm), epoch)
            trial.set_user_attr('epochs', epoch)
            scores.append(float(score_mm))
            if not reference and trial.should_prune():
                if epoch >= cfg.epochs:
                    self._measure(trial, run_dir, run_dir)
                    trial.set_user_attr('full_budget_mm', min(scores))
                raise optuna.TrialPruned(f'pruned by Hyperband after epoch {epoch}')
            return False

        try:
            result = self.trainer(cfg, self.train, self.val, run_dir=run_dir,
                                  device=self.opts.device, on_epoch=on_epoch, max_minutes=None,
                                  progress=False)
        except optuna.TrialPruned:
            self._drop_checkpoints(run_dir)
            raise
        finally:
            trial.set_user_attr('train_s', round(time.monotonic() - t0, 2))
        value = float(result.best_score_mm)
        trial.set_user_attr('epochs', len(result.history))
        if not np.isfinite(value):
            trial.set_user_attr(DIVERGED_ATTR, f'validation {cfg.select_on} {value} '
                                f'({result.stopped})')
            raise optuna.TrialPruned(f'trial {trial.number} diverged')
        trial.set_user_attr('best_epoch', int(result.best_epoch))
        self._measure(trial, result, run_dir)
        self._drop_checkpoints(run_dir)
        return value

    def _measure(self, trial: optuna.Trial, source, run_dir: Path) -> None:
        """Export ``source`` (a FitResult or run directory) to ONNX and time it."""
        onnx_path = run_dir / 'model.onnx'
        self.exporter(source, onnx_path)
        trial.set_user_attr('onnx', str(onnx_path))
        trial.set_user_attr('ort_ms', round(onnx_latency_ms(onnx_path, self.val.spectra), 4))

    def _drop_checkpoints(self, run_dir: Path) -> None:
        if not self.opts.keep_checkpoints:
            for f in run_dir.glob('*.pt'):
                f.unlink()
