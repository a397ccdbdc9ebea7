"""One training experiment on a data set: split, fit, score on the held-out test part.

Shared by ``edgefbg train`` (single ``--data``) and ``edgefbg compare``. The split comes from
``edgefbg_ros.data.dataset.splits.split_indices`` (``random`` is the paper's 80/10/10; ``sessions``
and ``setups`` hold out whole recordings / lab days); the test part is never seen by training
or early stopping. ``run_dir/split.json`` names the sessions of each part and
``run_dir/test_metrics.json`` holds the docs/design.md §8 metrics on the test part (which the ONNX
export copies into ``edgefbg.metrics``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.evaluate.metrics import shape_metrics

from .sequences import predict_dataset
from .train_config import TrainConfig
from .trainer import FitResult, fit


@dataclass
class Experiment:
    """A fitted run with its test part and predictions on it (points in m)."""

    result: FitResult
    test: Any
    pred: np.ndarray
    metrics: dict[str, Any]


def _ids(ds, idx: np.ndarray) -> list[list[int]]:
    pairs = np.unique(np.stack([ds.setup[idx], ds.session[idx]], axis=1), axis=0)
    return pairs.tolist()


def train_on_split(config: TrainConfig, ds, split: str = 'sessions', *, seed: int = 0,
                   run_dir: str | Path | None = None, device: str = 'cpu',
                   max_minutes: float | None = None, progress: bool = True,
                   on_epoch=None) -> Experiment:
    """Split ``ds`` by ``split``, fit on train (early stopping on val), score the test part."""
    parts = split_indices(ds, split, seed=seed)
    if len(parts.val) == 0 or len(parts.test) == 0:
        raise DatasetError(f'the {split} split of {len(ds)} samples leaves an empty val or test '
                           'part')
    train, val, test = (ds.subset(p) for p in (parts.train, parts.val, parts.test))
    run = Path(run_dir) if run_dir is not None else None
    if run is not None:
        run.mkdir(parents=True, exist_ok=True)
        (run / 'split.json').write_text(json.dumps(
            {'kind': split, 'seed': seed, 'n': {k: int(len(v)) for k, v in
                                                parts.parts().items()},
             'setup_session': {k: _ids(ds, v) for k, v in parts.parts().items()}}, indent=1))
    result = fit(config, train, val, run_dir=run, device=device, max_minutes=max_minutes,
                 progress=progress, on_epoch=on_epoch)
    return score_test(result, test, run, {'split': split, 'seed': seed})


def score_test(result: FitResult, test, run_dir: str | Path | None,
               label: dict[str, Any]) -> Experiment:
    """Score the fitted model on ``test`` (never seen by training or early stopping).

    ``label`` says what the test part is (a split and its seed, or held-out data by source
    and hash); with ``run_dir`` the metrics go to ``test_metrics.json``.
    """
    pred = predict_dataset(result.model, test)
    metrics = {**label, **shape_metrics(pred, test.points)}
    if run_dir is not None:
        (Path(run_dir) / 'test_metrics.json').write_text(json.dumps(metrics, indent=2))
    return Experiment(result, test, pred, metrics)
