"""Load a training run directory as a predictor (``edgefbg evaluate --model RUN_DIR``).

A run directory (written by ``trainer.fit``) holds ``config.yaml``, ``scalers.npz`` and
``model.pt`` (the best regressor's ``state_dict``, read with ``weights_only=True``). The
predictor runs the same ``ShapeNet`` graph that ``export.py`` writes to ONNX.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edgefbg_ros.contract import BINS, SPECTRA_PER_SAMPLE
from edgefbg_ros.errors import RunFileError
from edgefbg_ros.learn.integrator import curvature_decoder
from edgefbg_ros.learn.network import ShapeNet, ShapeRegressor, predict_points
from edgefbg_ros.learn.run_files import load_json, load_scalers, load_torch_file
from edgefbg_ros.learn.scaling import InputScaling, TargetScaling
from edgefbg_ros.learn.sequences import is_temporal, predict_recordings
from edgefbg_ros.learn.temporal import regressor_of
from edgefbg_ros.learn.train_config import CURVATURE_TARGET, TrainConfig, load_config

WEIGHTS = ('best', 'last')
"""Which weights of a run: ``best`` (``model.pt``, the epoch with the best validation RMSE) or
``last`` (the last finished epoch's, from ``checkpoint.pt``: its weight average where the run
kept one, else the optimizer's weights). Why ``last`` exists: validation RMSE kept epoch 1 of
a continuation whose last epoch scored clearly lower on never-seen sessions (the Siamese file
``edgefbg_siamese@0d815ee89e48``, dd86bc1; models/README.md, docs/experiments/)."""


def last_weights(run_dir: str | Path, keys) -> tuple[dict, dict[str, float]]:
    """(regressor ``state_dict``, history record) of a run's last finished epoch.

    ``keys``: the regressor's tensor names; the checkpoint's model is the task's (the Siamese
    network holds the regressor as ``arm``), its average is the regressor's own (``module.``).
    """
    path = Path(run_dir) / 'checkpoint.pt'
    if not path.exists():
        raise FileNotFoundError(f'{path} is missing: a run\'s last weights are in its checkpoint')
    ck = load_torch_file(path)
    average = {k.removeprefix('module.'): v for k, v in ck.get('average', {}).items()
               if k.startswith('module.')}
    if average:
        return average, ck['history'][-1]
    for prefix in ('', 'arm.'):
        if all(prefix + k in ck['model'] for k in keys):
            return {k: ck['model'][prefix + k] for k in keys}, ck['history'][-1]
    raise RunFileError(f'{path}: its model holds no regressor of this run\'s configuration')


def regressor_for(config: TrainConfig) -> ShapeRegressor:
    """An untrained regressor of ``config``'s network, curvature decoder unfitted.

    It has the tensor names and shapes of the network's trained weights.
    """
    decoder = (curvature_decoder(config.curvature) if config.target_scaling == CURVATURE_TARGET
               else None)
    return regressor_of(config, decoder)


def load_shape_model(run_dir: str | Path, weights: str = 'best') -> tuple[ShapeNet, TrainConfig]:
    """(``ShapeNet`` in eval mode on CPU, its ``TrainConfig``) from a run directory.

    ``weights``: one of ``WEIGHTS``.
    """
    model, config, _ = load_run_weights(run_dir, weights)
    return model, config


def load_run_weights(run_dir: str | Path, weights: str = 'best'
                     ) -> tuple[ShapeNet, TrainConfig, dict[str, float] | None]:
    """``load_shape_model`` plus the history record of the weights' epoch (``last``).

    None for ``best``; for ``last`` one read of the checkpoint gives weights and record.
    """
    if weights not in WEIGHTS:
        raise ValueError(f'weights must be one of {WEIGHTS}, got {weights!r}')
    run = Path(run_dir)
    missing = [n for n in ('config.yaml', 'scalers.npz', 'model.pt') if not (run / n).exists()]
    if missing:
        raise FileNotFoundError(f'{run} is not a training run directory (missing '
                                f'{", ".join(missing)})')
    config = load_config(run / 'config.yaml')
    state = load_scalers(run / 'scalers.npz')
    regressor = regressor_for(config)
    source, record = run / ('model.pt' if weights == 'best' else 'checkpoint.pt'), None
    try:
        if weights == 'best':
            regressor.load_state_dict(load_torch_file(source))
        else:
            last, record = last_weights(run, regressor.state_dict())
            regressor.load_state_dict(last)
    except RuntimeError as exc:  # torch names every missing/unexpected/mis-shaped tensor
        raise RunFileError(f"{source} does not fit the network of "
                           f"{run / 'config.yaml'} ({str(exc).splitlines()[0]} ...); was the "
                           'configuration edited or damaged?') from None
    model = ShapeNet(regressor, InputScaling.from_state(config.input_scaling, state),
                     TargetScaling.from_state(config.target_scaling, state))
    return model.eval(), config, record


class RunPredictor:
    """``.predict(spectra [N,3,125] counts) -> points [N,21,3] m`` for a run directory."""

    def __init__(self, run_dir: str | Path, batch: int = 1024):
        self.run_dir = Path(run_dir)
        self.model, self.config = load_shape_model(run_dir)
        self.batch = batch
        result = self.run_dir / 'result.json'
        self.info = load_json(result) if result.exists() else {}
        self.name = f'{self.config.model}:{self.run_dir.name}'

    @property
    def is_stateful(self) -> bool:
        """Whether the run's model reads the recent past (then use :meth:`predict_recordings`)."""
        return is_temporal(self.model)

    def predict_recordings(self, spectra: np.ndarray, recording: np.ndarray,
                           stamp_ns: np.ndarray) -> np.ndarray:
        """Points of recordings, as ``ShapeModel.predict_recordings``.

        Each sample alone for a 3-spectra model; run by run for a model of the recent past.
        """
        return predict_recordings(self.model, self._checked(spectra), recording, stamp_ns)

    def predict(self, spectra: np.ndarray) -> np.ndarray:
        """Predict absolute marker positions in metres (float32); each sample without a past."""
        return predict_points(self.model, self._checked(spectra), self.batch)

    @staticmethod
    def _checked(spectra: np.ndarray) -> np.ndarray:
        x = np.asarray(spectra, np.float32)
        if x.ndim == 2:
            x = x[None]
        if x.ndim != 3 or x.shape[1:] != (SPECTRA_PER_SAMPLE, BINS):
            raise ValueError(f'spectra must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], '
                             f'got {list(x.shape)}')
        if not np.isfinite(x).all():
            raise ValueError('spectra contain NaN or inf')
        return x


def load_run_predictor(run_dir: str | Path) -> RunPredictor:
    """The predictor of a training run directory."""
    return RunPredictor(run_dir)
