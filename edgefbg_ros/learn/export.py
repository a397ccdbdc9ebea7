"""ONNX export of one Siamese/CNN regression arm with the scalers inside (docs/design.md §4).

The graph is ``ShapeNet``: input scaling (1-D or Eq. 1 multi-dim z-scaling) -> conv features
-> regression head -> inverse target scaling (M1–M4, with the cumulative sum of M4). Input
``spectra`` float32 ``[N, 3, 125]`` raw counts, output ``points`` float32 ``[N, 21, 3]`` m,
dynamic batch N, and every ``edgefbg.*`` metadata key of docs/design.md §4. Given the training
data set, :func:`training_metadata` adds the optional keys learned from it: the shape limits of
the plausibility gate (``edgefbg.shape_limits``) and the input-distribution score
(``edgefbg.input_score``); :func:`stamp_onnx` writes them into an existing model file.

torch's default exporter in 2.9+ (``dynamo=True``) needs ``onnxscript``, which this project
does not pin; the TorchScript exporter (``dynamo=False``) handles this static graph fully.
"""

from __future__ import annotations

import copy
import dataclasses
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import torch

from edgefbg_ros.contract import (
    BINS,
    METADATA_PREFIX,
    MODEL_FORMAT_VERSION,
    MODEL_INPUT,
    MODEL_METADATA_KEYS,
    MODEL_OUTPUT,
    MODEL_STATE_KEY,
    MODEL_STATE_OUTPUT_SUFFIX,
    MODEL_STATE_PREFIX,
    POINTS,
    SPECTRA_PER_SAMPLE,
    WAVELENGTH_MAX_NM,
    WAVELENGTH_MIN_NM,
)
from edgefbg_ros.runtime.input_score import METADATA_KEY as INPUT_SCORE_KEY
from edgefbg_ros.runtime.input_score import fit_input_score
from edgefbg_ros.runtime.noise import METADATA_KEY as NOISE_METADATA_KEY
from edgefbg_ros.runtime.plausibility import (
    DEFAULT_MARGIN,
    FIT_PERCENTILE,
    fit_shape_limits,
)
from edgefbg_ros.runtime.plausibility import METADATA_KEY as SHAPE_LIMITS_KEY

from .init_source import source_input_scaling
from .network import ShapeNet, predict_points
from .run_files import load_json, run_info
from .run_predictor import load_run_weights
from .sequences import is_temporal
from .temporal import TemporalStepNet
from .train_config import CURVATURE_TARGET, SPLINE_PRIOR, TrainConfig

OPSET = 17


def _run_metrics(run: Path | None, result_info: dict[str, Any],
                 last: dict[str, float] | None = None) -> dict[str, Any]:
    """Test metrics of a run's weights, else their validation score, labelled with the split.

    ``last``: the history record of the last epoch where its weights are exported, else None.
    ``test_metrics.json`` is written by ``edgefbg train`` when it holds out a test split, for
    the best weights; it speaks for the last ones only where its ``weights`` says ``last``.
    """
    weights = 'best' if last is None else 'last'
    if run is not None and (run / 'test_metrics.json').exists():
        metrics = load_json(run / 'test_metrics.json')
        if metrics.get('weights', 'best') == weights:
            return metrics
    if last is not None:
        return {'split': 'validation', 'weights': 'last',
                'rmse_mm': {'global': last['val_rmse_mm']}}
    return {'split': 'validation', 'rmse_mm': {'global': result_info.get('best_val_rmse_mm')}}


def model_metadata(config: TrainConfig, trained_on: Any, metrics: dict[str, Any],
                   extra: dict[str, Any] | None = None) -> dict[str, str]:
    """The docs/design.md §4 ``metadata_props`` (prefixed keys, string values).

    ``edgefbg.architecture`` holds the network's layers and, for the ``curvature_bishop``
    target, its stations and segments (and a learned prior's ``prior`` and ``components``),
    and for a model of the recent past its ``temporal``
    settings, so that the file alone rebuilds the configuration.
    """
    arch = {'model': config.model, 'exported': 'regression arm',
            **dataclasses.asdict(config.arch)}
    if config.target_scaling == CURVATURE_TARGET:
        arch['curvature'] = dataclasses.asdict(config.curvature)
        if config.curvature.prior == SPLINE_PRIOR:     # the keys files had before the prior
            for key in ('prior', 'components'):
                arch['curvature'].pop(key)
    if config.temporal.enabled:
        arch['temporal'] = dataclasses.asdict(config.temporal)
    meta = {'format_version': MODEL_FORMAT_VERSION, 'wavelength_min_nm': str(WAVELENGTH_MIN_NM),
            'wavelength_max_nm': str(WAVELENGTH_MAX_NM), 'bins': str(BINS),
            'spectra_per_sample': str(SPECTRA_PER_SAMPLE), 'points': str(POINTS),
            'input_scaling': config.input_scaling,
            'input_normalization': config.input_normalization,
            'target_scaling': config.target_scaling,
            'architecture': json.dumps(arch, separators=(',', ':')),
            'trained_on': trained_on if isinstance(trained_on, str) else json.dumps(trained_on),
            'metrics': json.dumps(metrics, separators=(',', ':'))}
    for key, value in (extra or {}).items():
        key = key.removeprefix(METADATA_PREFIX)
        meta[key] = value if isinstance(value, str) else json.dumps(value)
    missing = [k for k in MODEL_METADATA_KEYS if k not in meta]
    if missing:
        raise ValueError(f'model metadata lacks {missing}')
    return {METADATA_PREFIX + k: v for k, v in meta.items()}


def export_onnx(run_dir_or_result, out_path: str | Path,
                metadata_extra: dict[str, Any] | None = None, weights: str = 'best') -> Path:
    """Write the ONNX file for a run directory or a ``FitResult``; returns ``out_path``.

    ``weights`` (a run directory only): ``best`` or ``last`` (``predictor.WEIGHTS``);
    ``edgefbg.trained_on`` names them with their epoch (and for ``best`` the ``select_on``
    score that chose it): ``train_source`` describes the run's whole stream, of which the
    weights saw the epochs up to theirs.
    """
    if hasattr(run_dir_or_result, 'model') and run_dir_or_result.model is not None:
        model, config = run_dir_or_result.model, run_dir_or_result.config
        run, info = run_dir_or_result.run_dir, run_dir_or_result.info
        info = {**info, 'best_val_rmse_mm': run_dir_or_result.best_val_rmse_mm,
                'best_epoch': run_dir_or_result.best_epoch}
        last = None
    else:
        run = Path(run_dir_or_result)
        model, config, last = load_run_weights(run, weights)
        info = run_info(run)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    model = model.cpu().eval()
    state_meta = _export_graph(model, out)
    proto = onnx.load(str(out))
    trained_on = {'train': info.get('train'), 'val': info.get('val')}
    if info.get('train_source'):
        trained_on['train_source'] = info['train_source']
    if info.get('init_from'):
        trained_on['init_from'] = {k: info['init_from'][k] for k in ('run', 'sha256')
                                   if k in info['init_from']}
    if last is not None:
        trained_on['weights'] = {'state': 'last', 'epoch': int(last['epoch'])}
    elif info.get('best_epoch'):
        trained_on['weights'] = {'state': 'best', 'epoch': int(info['best_epoch']),
                                 'select_on': config.select_on}
    extra = dict(metadata_extra or {})
    if state_meta:
        extra[MODEL_STATE_KEY] = state_meta
    if info.get(NOISE_METADATA_KEY):
        extra.setdefault(NOISE_METADATA_KEY, f'{float(info[NOISE_METADATA_KEY]):.6g}')
    meta = model_metadata(config, trained_on, _run_metrics(run, info, last), extra)
    del proto.metadata_props[:]
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    proto.producer_name = 'edgefbg_ros.learn'
    onnx.checker.check_model(proto)
    onnx.save(proto, str(out))
    return out


def _export_graph(model: ShapeNet, out: Path) -> list[dict[str, Any]]:
    """Write ``model``'s graph to ``out``; the ``edgefbg.state`` list (empty: no state).

    A model of the recent past (``temporal.TemporalRegressor``) is exported one frame at a
    time, its past in the state ``state_past`` (docs/design.md §4).
    """
    dummy = torch.full((2, SPECTRA_PER_SAMPLE, BINS), 1000.0)
    names, outputs, args, graph, states = [MODEL_INPUT], [MODEL_OUTPUT], (dummy,), model, []
    if is_temporal(model):
        reg = model.regressor
        state = f'{MODEL_STATE_PREFIX}past'
        names, outputs = names + [state], outputs + [state + MODEL_STATE_OUTPUT_SUFFIX]
        args, graph = (dummy, reg.zero_state(2)), TemporalStepNet(model).eval()
        states = [{'name': state, 'reset_after_ms': reg.reset_after_ms}]
    with warnings.catch_warnings():
        warnings.simplefilter('ignore')
        torch.onnx.export(graph, args, str(out), input_names=names, output_names=outputs,
                          opset_version=OPSET, dynamo=False,
                          dynamic_axes={n: {0: 'N'} for n in names + outputs},
                          do_constant_folding=True)
    return states


def training_metadata(ds, margin: float = DEFAULT_MARGIN,
                      frame_reference: float | None = None) -> dict[str, str]:
    """The optional §4 keys learned from a model's training data set ``ds``.

    ``edgefbg.shape_limits`` from its markers (:func:`~edgefbg_ros.runtime.plausibility.
    fit_shape_limits`, ``margin`` on the percentile) and ``edgefbg.input_score`` from its
    spectra, one day per sensor and setup, recordings by session (:func:`~edgefbg_ros.
    runtime.input_score.fit_input_score`), normalized per frame to ``frame_reference`` for a
    model that does so (:func:`frame_reference_of`). Keys prefixed, values strings.
    """
    limits = fit_shape_limits(ds.points, margin)
    score = fit_input_score(ds.spectra, np.stack([ds.sensor, ds.setup], axis=1),
                            ds.recording_keys(),
                            frame_reference=frame_reference)
    provenance = {'margin': margin, 'percentile': FIT_PERCENTILE, 'shapes': len(ds.points),
                  'data_hash': ds.hash}
    score.provenance['data_hash'] = ds.hash
    return {METADATA_PREFIX + SHAPE_LIMITS_KEY: limits.to_json(**provenance),
            METADATA_PREFIX + INPUT_SCORE_KEY: score.to_json()}


def frame_reference_of(source: str | Path) -> float | None:
    """The frame reference of a run's or model file's input scaling, None for raw counts.

    ``runtime.normalization``; what the input score of its training data is fitted on.
    """
    scaling = source_input_scaling(source)
    return None if scaling is None else scaling.frame_reference


def stamp_onnx(model_path: str | Path, out_path: str | Path, metadata: dict[str, str]) -> Path:
    """Copy the model file ``model_path`` to ``out_path`` with ``metadata`` keys set.

    The graph is unchanged (its predictions too); keys already there are replaced, the others
    kept. For a shipped model exported before a key existed (docs/design.md §4).
    """
    proto = onnx.load(str(model_path))
    meta = {p.key: p.value for p in proto.metadata_props}
    meta.update(metadata)
    del proto.metadata_props[:]
    for key, value in meta.items():
        proto.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(proto)
    out = Path(out_path)
    out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(proto, str(out))
    return out


PARITY_MM = 1e-3
"""ONNX parity bound (mm): onnxruntime and torch agree to 1 µm on every coordinate ..."""
FP32_NOISE_FACTOR = 2.0
"""... or to twice torch's own fp32 rounding of the same model, where that is larger."""


@dataclasses.dataclass(frozen=True)
class Parity:
    """How far an exported graph is from its torch model, and the bound it is held to.

    Both in mm, the max over the coordinates of some spectra.

    A graph that integrates curvature (``curvature_bishop``) multiplies the network's fp32
    rounding of its outputs by the fiber's lever arm: on a twin-trained model torch fp32 itself
    was farther than ``PARITY_MM`` from the same model in fp64, so no fp32 runtime can meet
    that fixed bound.
    The bound is therefore ``max(PARITY_MM, FP32_NOISE_FACTOR x fp32_noise_mm)``: onnxruntime
    must agree with torch as closely as torch agrees with itself in double precision. A wrong
    graph (a lost scaler, a changed weight) is off by far more than either.
    """

    ort_mm: float
    fp32_noise_mm: float

    @property
    def bound_mm(self) -> float:
        return max(PARITY_MM, FP32_NOISE_FACTOR * self.fp32_noise_mm)

    @property
    def ok(self) -> bool:
        return self.ort_mm <= self.bound_mm

    def line(self, n: int) -> str:
        return (f'parity onnxruntime vs torch on {n} samples: max {self.ort_mm:.2e} mm, bound '
                f'{self.bound_mm:.2e} mm (1e-3 mm or {FP32_NOISE_FACTOR:g} x torch fp32 vs '
                f'fp64, {self.fp32_noise_mm:.2e} mm)')


def _ort_points(onnx_path: str | Path, x: np.ndarray) -> np.ndarray:
    """Points of ``x`` by onnxruntime, each sample alone (a state input starts from zeros)."""
    import onnxruntime as ort
    sess = ort.InferenceSession(str(onnx_path), providers=['CPUExecutionProvider'])
    feeds = {i.name: np.zeros((len(x), *i.shape[1:]), np.float32)
             for i in sess.get_inputs() if i.name != MODEL_INPUT}
    return sess.run([MODEL_OUTPUT], {MODEL_INPUT: x, **feeds})[0].astype(np.float64)


def _max_mm(a: np.ndarray, b: np.ndarray) -> float:
    return float(1e3 * np.abs(np.asarray(a, np.float64) - b).max())


def parity_mm(model: ShapeNet, onnx_path: str | Path, spectra: np.ndarray) -> float:
    """Max |onnxruntime - torch| over ``spectra``'s predicted coordinates, in mm."""
    x = np.asarray(spectra, np.float32)
    return _max_mm(predict_points(model, x), _ort_points(onnx_path, x))


def parity(model: ShapeNet, onnx_path: str | Path, spectra: np.ndarray) -> Parity:
    """:class:`Parity` of ``onnx_path`` against ``model`` on ``spectra``.

    torch fp32 runs once; it is compared with onnxruntime and with the same model in fp64.
    """
    x = np.asarray(spectra, np.float32)
    want = predict_points(model, x)
    twin = copy.deepcopy(model).double().eval()
    with torch.inference_mode():
        exact = twin(torch.as_tensor(x, dtype=torch.float64)).cpu().numpy()
    return Parity(_max_mm(want, _ort_points(onnx_path, x)), _max_mm(want, exact))
