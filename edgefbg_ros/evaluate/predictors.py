"""Load anything ``edgefbg evaluate --model`` accepts as one kind of predictor.

A predictor is any object with ``predict(spectra float32 [N, 3, 125] counts) -> float32
[N, 21, 3] m``. Three kinds exist, chosen by what the path is:

- ``*.onnx`` — the shipped model format, run by :class:`edgefbg_ros.runtime.ShapeModel`
  (onnxruntime; validates docs/design.md §4 at load);
- ``*.json`` — a fitted baseline (:func:`edgefbg_ros.baselines.load_predictor`);
- a directory — a training run, loaded by ``edgefbg_ros.learn.run_predictor.load_run_predictor``.
  It is imported only here and only then, so evaluating ONNX files and baselines never pulls
  in torch (brief: only ``learn/`` imports torch).

A model file with a recurrent state (docs/design.md §4) predicts a frame from the frames
before it: :func:`predict` then runs each recording frame by frame in stamp order
(`ShapeModel.predict_recordings`) and needs the samples' recordings (``Dataset.recording_keys``)
and stamps.
"""

from __future__ import annotations

from pathlib import Path
from typing import Protocol

import numpy as np

from edgefbg_ros.baselines import load_predictor
from edgefbg_ros.contract import POINTS
from edgefbg_ros.data.dataset.load import Dataset
from edgefbg_ros.errors import ConfigError, ModelContractError
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.smoothing import SmoothingConfig, smooth_recording

DEFAULT_BATCH = 2048
"""Samples per ``predict`` call: bounds memory on large test sets, keeps calls vectorised."""


class Predictor(Protocol):
    """Maps raw spectra triplets to marker positions."""

    def predict(self, spectra: np.ndarray) -> np.ndarray:
        """``[N, 3, 125]`` counts → ``[N, 21, 3]`` m."""
        ...


def model_kind(path: str | Path) -> str:
    """``'onnx'``, ``'baseline'`` or ``'run'`` for a model path; ConfigError otherwise."""
    p = Path(path)
    if p.is_dir():
        return 'run'
    if not p.exists():
        raise FileNotFoundError(f'model {p} does not exist')
    suffix = p.suffix.lower()
    if suffix == '.onnx':
        return 'onnx'
    if suffix == '.json':
        return 'baseline'
    raise ConfigError(f'model {p}: expected a .onnx file, a baseline .json or a training run '
                      'directory')


def load_model(path: str | Path) -> Predictor:
    """Load an ONNX model, a baseline JSON or a training run directory (see module doc)."""
    kind = model_kind(path)
    if kind == 'onnx':
        return ShapeModel(str(path))
    if kind == 'baseline':
        return load_predictor(path)
    try:
        from edgefbg_ros.learn.run_predictor import load_run_predictor
    except ImportError as exc:
        raise ConfigError(f'model {path} is a training run directory, but the training code '
                          f'cannot be imported ({exc}); install the [train] extra or export the '
                          'run to ONNX first') from exc
    return load_run_predictor(path)


def predict(model: Predictor, spectra: np.ndarray, batch: int = DEFAULT_BATCH, *,
            packed: bool = False, recordings: np.ndarray | None = None,
            stamps: np.ndarray | None = None) -> np.ndarray:
    """Run ``model`` on ``spectra`` in batches; float32 ``[N, 21, 3]`` m.

    ``packed``: for a model file with ``points_sigma``, ``[N, 21, 3 + c]``, the sigmas after
    each point (`ShapeModel.predict_packed`); other models give the points alone.
    ``recordings`` (``[N]`` or ``[N, k]`` ids, ``Dataset.recording_keys``) and ``stamps``
    (``[N]`` ns): needed by a model with a recurrent state, which runs each recording in
    stamp order (module docstring; ``batch`` does not apply); other models ignore them.
    """
    spectra = np.asarray(spectra, dtype=np.float32)
    if getattr(model, 'is_stateful', False):
        return _predict_recordings(model, spectra, recordings, stamps, packed)
    run = model.predict_packed if packed and getattr(model, 'has_sigma', False) else model.predict
    parts = [np.asarray(run(spectra[i:i + batch]), dtype=np.float32)
             for i in range(0, len(spectra), batch)]
    if not parts:
        return np.empty((0, POINTS, 3), np.float32)
    out = np.concatenate(parts)
    if out.shape[0] != spectra.shape[0]:
        raise ModelContractError(f'model returned {out.shape[0]} shapes for {spectra.shape[0]} '
                                 'inputs')
    return out


def _predict_recordings(model, spectra: np.ndarray, recordings, stamps,
                        packed: bool) -> np.ndarray:
    """A model with a state over whole recordings (:func:`predict`)."""
    if recordings is None or stamps is None:
        raise ConfigError(f'{getattr(model, "model_id", "the model")} has a recurrent state '
                          '(docs/design.md §4): it runs each recording frame by frame in stamp '
                          'order and needs the recording ids and stamps of the samples')
    out = np.asarray(model.predict_recordings(spectra, recordings, stamps), np.float32)
    return out if packed else out[..., :3]


def smoothed(ds: Dataset, pred: np.ndarray, config: SmoothingConfig) -> np.ndarray:
    """``pred`` on ``ds`` as ``infer`` publishes it with ``config``.

    Each recording (setup, session) is filtered on its own, in stamp order.
    """
    return smooth_recording(pred, ds.stamp_ns, np.stack([ds.setup, ds.session], 1), config)
