"""The learning pipeline of the paper (§2–§3): scaling, CNN, Siamese, training, ONNX export.

The only package of the project that imports torch. Its stable API (used by ``edgefbg tune``,
``edgefbg train/export/compare`` and ``edgefbg evaluate --model RUN_DIR``)::

    from edgefbg_ros.learn import (TrainConfig, ArchSpec, ConvLayer, OptimConfig, LossConfig,
                                   SiameseConfig, preset, load_config, save_config,
                                   fit, FitResult, export_onnx, load_run_predictor)

    cfg = preset('paper')                       # or 'paper_siamese', 'tiny', 'tiny_siamese'
    cfg.arch.validate()                         # ValueError if pooling/conv shrink below 1
    res = fit(cfg, train_ds, val_ds, run_dir='runs/x', device='cpu',
              on_epoch=lambda epoch, score_mm: False, max_minutes=None)
    res.best_val_rmse_mm, res.best_epoch, res.history, res.run_dir   # + res.model (torch)
    export_onnx(res, 'model.onnx', metadata_extra=None)   # or export_onnx('runs/x', ...)
    load_run_predictor('runs/x').predict(spectra)          # [N,3,125] counts -> [N,21,3] m

- ``fit(config, train, val, *, run_dir=None, device='cpu', on_epoch=None, max_minutes=None,
  resume=True, progress=True)``: ``train``/``val`` are ``edgefbg_ros.data.dataset.load.Dataset``
  (anything with ``spectra`` and ``points``). ``on_epoch(epoch, score_mm)`` runs after each
  epoch; returning True stops training; its exceptions (``optuna.TrialPruned``) propagate.
  The score is the validation RMSE in mm over markers 1..20 (after inverse target scaling),
  or the median tip error where ``config.select_on`` is ``tip_median``.
- ``save_config(config, path)`` / ``load_config(path_or_preset)``: YAML round trip;
  ``TrainConfig.to_dict()/from_dict()`` for plain dicts; unknown keys raise ValueError.
- ``ArchSpec``: ``conv`` (list of ``ConvLayer(channels, kernel, pool)``, pool 0 = none),
  ``dropout``, ``head_hidden`` (0 plain; 1344 Siamese arm), ``conv_padding``/``pool_padding``
  (``same`` default, ``valid``); ``validate()``, ``feature_dim()``.
- ``OptimConfig(name=, lr=, weight_decay=, momentum=, rho=)`` (by keyword) with names
  ``sgdw adamw rmsprop adadelta adamax``; ``LossConfig(name, delta)`` with
  ``mae mse msle huber mape cosine``;
  ``SiameseConfig(margin, alpha, delta, ...)`` (Eq. 2); ``TrainConfig.model`` ``cnn|siamese``,
  ``input_scaling`` ``zscore1d|zscore_multi``, ``target_scaling`` ``M1..M4`` or
  ``curvature_bishop`` (curvature at ``curvature.stations`` integrated in the graph),
  ``precision`` ``auto|fp32|bf16`` (bf16 autocast: faster on CPUs with AMX/AVX512-BF16,
  emulated and several times slower without; ``auto`` picks bf16 only where it is native;
  ``benchmarks/bench_train.py --precision``),
  ``init_from`` (a run directory whose matching weights initialise the model).
- ``FitResult.stopped``: ``early_stopping | epochs | max_minutes | callback | diverged``;
  ``FitResult.info``: data ids/hashes, parameter count, pair statistics, wall time.
- Run directory: ``config.yaml``, ``scalers.npz``, ``model.pt`` (best weights),
  ``checkpoint.pt`` (resume), ``history.csv``/``history.png``, ``result.json``; with a split
  (``learn.experiment.train_on_split``) also ``split.json`` and ``test_metrics.json``.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    'TrainConfig': 'train_config', 'ArchSpec': 'train_config', 'ConvLayer': 'train_config',
    'OptimConfig': 'train_config', 'LossConfig': 'train_config', 'SiameseConfig': 'train_config',
    'preset': 'train_config', 'load_config': 'train_config', 'save_config': 'train_config',
    'PRESETS': 'train_config',
    'fit': 'trainer', 'FitResult': 'trainer',
    'export_onnx': 'export',
    'load_run_predictor': 'run_predictor',
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    """Import the API lazily, so reading a config does not pay for torch."""
    if name not in _EXPORTS:
        raise AttributeError(f'module {__name__!r} has no attribute {name!r}')
    return getattr(importlib.import_module(f'{__name__}.{_EXPORTS[name]}'), name)
