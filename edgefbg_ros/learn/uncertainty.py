"""An uncertainty per shape: ``points_sigma`` fitted to a model's errors on new recordings.

``edgefbg uncertainty --model M.onnx --data NEVER_SEEN... -o OUT.onnx`` (docs/design.md §4,
"Uncertainty"). What a controller needs is how far the published tip may be from the fiber's,
on the recordings it is used on. A model's errors on its own training recordings are several
times smaller than on new recordings and new lab days, so a sigma trained beside the points
on the training data learns the wrong errors; here the trained network is frozen and its
sigma is fitted where the errors are honest:

1. The network's penultimate features (the input of its last dense layer, `feature_tensor`:
   what the head maps to the shape) are read with the points for every given sample, in one
   onnxruntime pass.
2. A linear map from the features' leading principal components (whitened; ``components``
   of them: a few thousand frames of a handful of recordings do not pin down a map from
   every feature) to ``log sigma`` per marker (`SigmaHead`) is fitted by the isotropic
   Gaussian negative log-likelihood of the markers' 3-D errors (a proper scoring rule: it
   is minimized by the errors' true spread), with an L2 pull on the map, on ``1 - holdout``
   of the recordings (whole recordings: neighbouring frames of one recording share their
   error), early-stopped on the others.
3. The held-out recordings then set one factor on every sigma so that the tip's error is below
   ``SIGMA_90`` sigmas for ``coverage`` (0.9) of their samples: the split-conformal step, so
   the nominal 90 % radius holds on recordings the fit did not see, whatever the Gaussian
   misses (heavy tails).

The map and the factor are spliced into the file's graph as a second output ``points_sigma``
``[N, 21]`` (isotropic, metres; the points output and its graph are unchanged) with the
``edgefbg.uncertainty`` metadata: what it was fitted on and what it measured on the held-out
recordings (coverage, the rank correlation of the tip's sigma with its error). A file that has
a sigma already gets the new one instead. Give it recordings like those it will serve: new
sessions and, where there are some, new days; a sigma fitted on known days only is too narrow
on a new day (the input score, §4, is the warning there).
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from onnx import TensorProto, helper, numpy_helper
from torch import nn

from edgefbg_ros.contract import (
    METADATA_PREFIX,
    MODEL_INPUT,
    MODEL_OUTPUT,
    MODEL_SIGMA_OUTPUT,
    MODEL_STATE_OUTPUT_SUFFIX,
    MODEL_STATE_PREFIX,
    POINTS,
    SIGMA_90,
)
from edgefbg_ros.errors import ConfigError, DatasetError, ModelContractError
from edgefbg_ros.evaluate.output_checks import uncertainty_summary
from edgefbg_ros.learn.graph_layers import SIGMA_PREFIX as PREFIX
from edgefbg_ros.learn.graph_layers import head_layer, state_reset_ms
from edgefbg_ros.runtime.recurrent import step_recordings

METADATA_KEY = 'uncertainty'
"""``edgefbg.uncertainty`` (docs/design.md §4)."""
SIGMA_RANGE_M = (1e-5, 1.0)
"""The graph clips each sigma to this (m): an input far from every recording the map saw
(a dark or saturated frame) must give a large finite sigma, not an overflow; 1 m, three
fibers' length, already says the shape is unknown."""
MIN_RECORDINGS = 2
"""Recordings needed: at least one to fit and one to calibrate on."""


@dataclass
class UncertaintyConfig:
    """How the sigma is fitted (module docstring)."""

    holdout: float = 0.3
    """Fraction of the recordings (at least one) that calibrates the factor and early-stops."""
    coverage: float = 0.9
    """Fraction of held-out tips within ``SIGMA_90`` sigmas."""
    steps: int = 400
    """Adam steps (0: a sigma per marker alone, the features unused)."""
    lr: float = 0.02
    l2: float = 1e-3
    """Pull of the feature map toward zero (a sigma per marker alone), per weight squared."""
    components: int = 4
    """Principal components of the features the map reads."""
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0.0 < self.holdout < 1.0:
            raise ConfigError(f'holdout must be in (0, 1), got {self.holdout}')
        if not 0.5 <= self.coverage < 1.0:
            raise ConfigError(f'coverage must be in [0.5, 1), got {self.coverage}')
        if self.steps < 0:
            raise ConfigError(f'steps must be >= 0, got {self.steps}')
        if self.components < 1:
            raise ConfigError(f'components must be >= 1, got {self.components}')


def feature_tensor(proto: onnx.ModelProto) -> str:
    """The name of the tensor that feeds the graph's last dense layer (its head)."""
    head = head_layer(proto)
    if head is None:
        raise ModelContractError('the model has no dense layer (Gemm) whose input could carry '
                                 'an uncertainty')
    node = next(n for n in proto.graph.node if n.op_type == 'Gemm' and n.input[1] == head[0])
    return node.input[0]


def without_sigma(proto: onnx.ModelProto) -> onnx.ModelProto:
    """A copy of ``proto`` without the ``points_sigma`` output and what computes it."""
    model = onnx.ModelProto()
    model.CopyFrom(proto)
    g = model.graph
    keep_nodes = [n for n in g.node if not n.name.startswith(PREFIX)]
    keep_inits = [i for i in g.initializer if not i.name.startswith(PREFIX)]
    keep_outputs = [o for o in g.output if o.name != MODEL_SIGMA_OUTPUT]
    del g.node[:], g.initializer[:], g.output[:]
    g.node.extend(keep_nodes)
    g.initializer.extend(keep_inits)
    g.output.extend(keep_outputs)
    return model


def features_and_points(proto: onnx.ModelProto, spectra: np.ndarray, threads: int = 0,
                        batch: int = 4096, recording: np.ndarray | None = None,
                        stamp_ns: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """The head's input features ``[N, F]`` and the points ``[N, 21, 3]`` of ``spectra``.

    A model of the recent past (docs/design.md §4) runs along its recordings as ``evaluate``
    and the node run it (`edgefbg_ros.runtime.recurrent.step_recordings`; ``recording``
    ``[N]`` or ``[N, k]`` ids and ``stamp_ns`` needed): its features are those of each frame
    with the past it had, which is what the spliced sigma reads in the node.
    """
    model = without_sigma(proto)
    name = feature_tensor(model)
    model.graph.output.append(helper.make_tensor_value_info(name, TensorProto.FLOAT, None))
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = int(threads)
    session = ort.InferenceSession(model.SerializeToString(), sess_options=opts,
                                   providers=['CPUExecutionProvider'])
    states = {i.name: tuple(i.shape[1:]) for i in session.get_inputs()
              if i.name.startswith(MODEL_STATE_PREFIX)}
    if states:
        if recording is None or stamp_ns is None:
            raise ValueError('a model of the recent past runs along recordings: give their '
                             'ids and stamps')
        return _features_along_recordings(session, name, states, state_reset_ms(proto),
                                          spectra, recording, stamp_ns, batch)
    feats, points = [], []
    for k in range(0, len(spectra), batch):
        x = np.ascontiguousarray(spectra[k:k + batch], np.float32)
        p, f = session.run([MODEL_OUTPUT, name], {MODEL_INPUT: x})
        feats.append(f.reshape(len(x), -1))
        points.append(p)
    return np.concatenate(feats), np.concatenate(points)


def _features_along_recordings(session, name: str, states: dict[str, tuple], reset_ms: float,
                               spectra, recording, stamp_ns, batch: int):
    """`features_and_points` of a model with a state: one call per frame of every run."""
    outputs = [MODEL_OUTPUT, name, *(k + MODEL_STATE_OUTPUT_SUFFIX for k in states)]

    def step(x: np.ndarray, state: dict[str, np.ndarray]):
        got = session.run(outputs, {MODEL_INPUT: x, **state})
        packed = np.concatenate([got[0].reshape(len(x), -1), got[1].reshape(len(x), -1)], 1)
        return packed, dict(zip(states, got[2:]))

    def zeros(n: int) -> dict[str, np.ndarray]:
        return {k: np.zeros((n, *shape), np.float32) for k, shape in states.items()}
    packed = step_recordings(step, zeros, spectra, recording, stamp_ns, reset_ms, chunk=batch)
    return packed[:, POINTS * 3:], packed[:, :POINTS * 3].reshape(len(packed), POINTS, 3)


class SigmaHead(nn.Module):
    """``sigma = exp(b + W P (f - mean))`` per marker: ``[N, F]`` features -> ``[N, 21]``.

    ``P`` ``[F, K]``: the whitened principal directions of the fit's features (`principal`).
    """

    def __init__(self, mean: np.ndarray, projection: np.ndarray, log_sigma: np.ndarray):
        super().__init__()
        self.register_buffer('mean', torch.as_tensor(mean, dtype=torch.float32))
        self.register_buffer('projection', torch.as_tensor(projection, dtype=torch.float32))
        self.linear = nn.Linear(projection.shape[1], POINTS)
        nn.init.zeros_(self.linear.weight)
        with torch.no_grad():
            self.linear.bias.copy_(torch.as_tensor(log_sigma, dtype=torch.float32))

    def log_sigma(self, f: torch.Tensor) -> torch.Tensor:
        return self.linear((f - self.mean) @ self.projection)

    def forward(self, f: torch.Tensor) -> torch.Tensor:
        return torch.exp(self.log_sigma(f))


def principal(features: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(mean [F], P [F, k'])``: the ``k' <= k`` leading principal directions, whitened."""
    mean = features.mean(axis=0)
    _, sv, vt = np.linalg.svd(features - mean, full_matrices=False)
    keep = sv > sv[0] * 1e-6
    k = min(k, int(keep.sum()))
    scale = sv[:k] / np.sqrt(max(len(features) - 1, 1))
    return mean, (vt[:k].T / scale).astype(np.float32)


def gaussian_nll(log_sigma: torch.Tensor, sq_error: torch.Tensor, valid: torch.Tensor
                 ) -> torch.Tensor:
    """Mean isotropic 3-D Gaussian NLL (constant dropped) of the valid markers' squared errors."""
    nll = 3.0 * log_sigma + 0.5 * sq_error * torch.exp(-2.0 * log_sigma)
    return (nll * valid).sum() / valid.sum().clamp_min(1.0)


@dataclass
class UncertaintyResult:
    """What `fit_uncertainty` fitted and measured (tip figures on the held-out recordings)."""

    head: SigmaHead
    feature: str
    factor: float
    """The held-out recordings' conformal factor, folded into the spliced graph's sigma."""
    fit_samples: int
    holdout_samples: int
    fit_recordings: int
    holdout_recordings: int
    best_step: int
    coverage: float
    """Held-out tips within ``SIGMA_90`` sigmas (the factor makes it ``config.coverage``)."""
    spearman: float | None
    """Rank correlation of the held-out tips' sigma and error (None: one sigma for all)."""
    tip_sigma_mm: float
    """Median sigma of the held-out tips."""
    tip_error_mm: float
    """Median error of the held-out tips."""

    def sigma(self, features: np.ndarray) -> np.ndarray:
        """``[N, 21]`` sigmas (m) of ``features``, the factor applied."""
        with torch.inference_mode():
            s = self.head(torch.as_tensor(features, dtype=torch.float32)).numpy()
        return s * self.factor


def recording_ids(ds) -> np.ndarray:
    """One integer per sample naming its recording (sensor, setup and session together)."""
    return np.unique(ds.recording_keys(), axis=0, return_inverse=True)[1].ravel()


def holdout_recordings(recording: np.ndarray, fraction: float, seed: int) -> np.ndarray:
    """Boolean mask of the samples of ``fraction`` of the recordings (at least one), drawn."""
    ids = np.unique(recording)
    if len(ids) < MIN_RECORDINGS:
        raise DatasetError(f'the uncertainty needs at least {MIN_RECORDINGS} recordings (one to '
                           f'fit, one to calibrate on), got {len(ids)}')
    n = min(len(ids) - 1, max(1, int(round(fraction * len(ids)))))
    held = np.random.default_rng(seed).choice(ids, n, replace=False)
    return np.isin(recording, held)


def fit_uncertainty(proto: onnx.ModelProto, ds, config: UncertaintyConfig | None = None,
                    threads: int = 0, outputs: tuple[np.ndarray, np.ndarray] | None = None
                    ) -> UncertaintyResult:
    """Fit the sigma of ``proto`` on the recordings ``ds`` (never seen by it; docstring).

    ``outputs``: `features_and_points` of ``ds.spectra``, where the caller has them already.
    """
    cfg = config or UncertaintyConfig()
    if not np.isfinite(ds.points).any():
        raise DatasetError('the data have no mocap markers: the uncertainty is fitted to errors')
    feats, pred = outputs if outputs is not None else features_and_points(
        proto, ds.spectra, threads, recording=ds.recording_keys(), stamp_ns=ds.stamp_ns)
    sq = np.sum((pred - ds.points) ** 2, axis=-1)                     # [N, 21], NaN where lost
    valid = np.isfinite(sq)
    recording = recording_ids(ds)
    held = holdout_recordings(recording, cfg.holdout, cfg.seed)
    fit = ~held
    if not valid[fit].any() or not np.isfinite(sq[held, -1]).any():
        raise DatasetError('a part of the recordings has no marker to fit or calibrate on')
    mean, projection = principal(feats[fit], cfg.components)
    rms = np.sqrt(np.nanmean(np.where(valid[fit], sq[fit], np.nan), axis=0) / 3.0)
    head = SigmaHead(mean, projection, np.log(np.maximum(np.nan_to_num(rms, nan=1e-3), 1e-6)))
    torch.manual_seed(cfg.seed)
    f_t = torch.as_tensor(feats, dtype=torch.float32)
    sq_t = torch.as_tensor(np.nan_to_num(sq), dtype=torch.float32)
    v_t = torch.as_tensor(valid, dtype=torch.float32)
    fit_t, held_t = torch.as_tensor(fit), torch.as_tensor(held)
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    best = (float('inf'), 0, {k: v.clone() for k, v in head.state_dict().items()})
    for step in range(cfg.steps + 1):
        with torch.no_grad():
            held_nll = float(gaussian_nll(head.log_sigma(f_t[held_t]), sq_t[held_t],
                                          v_t[held_t]))
        if held_nll < best[0]:
            best = (held_nll, step, {k: v.clone() for k, v in head.state_dict().items()})
        if step == cfg.steps:
            break
        opt.zero_grad()
        loss = (gaussian_nll(head.log_sigma(f_t[fit_t]), sq_t[fit_t], v_t[fit_t])
                + cfg.l2 * head.linear.weight.pow(2).sum())
        loss.backward()
        opt.step()
    head.load_state_dict(best[2])
    with torch.inference_mode():
        sigma_held = head(f_t[held_t]).numpy()
    err_tip = np.sqrt(sq[held, -1])
    ok = np.isfinite(err_tip)
    factor = float(np.quantile(err_tip[ok] / (SIGMA_90 * sigma_held[ok, -1]), cfg.coverage))
    held_out = uncertainty_summary(pred[held], (sigma_held * factor)[..., None],
                                   ds.points[held])
    return UncertaintyResult(
        head=head, feature=feature_tensor(proto), factor=factor,
        fit_samples=int(fit.sum()), holdout_samples=int(held.sum()),
        fit_recordings=len(np.unique(recording[fit])),
        holdout_recordings=len(np.unique(recording[held])), best_step=best[1],
        coverage=held_out['within_90'], spearman=held_out['spearman'],
        tip_sigma_mm=held_out['tip_sigma_median_mm'],
        tip_error_mm=held_out['tip_error_median_mm'])


def with_sigma(proto: onnx.ModelProto, result: UncertaintyResult, fitted_on: dict,
               config: UncertaintyConfig) -> onnx.ModelProto:
    """``proto`` with the fitted sigma as its ``points_sigma`` output and its metadata."""
    model = without_sigma(proto)
    g = model.graph
    head = result.head
    weight = head.linear.weight.detach().numpy().astype(np.float32)
    bias = (head.linear.bias.detach().numpy() + np.log(result.factor)).astype(np.float32)
    g.initializer.extend([
        numpy_helper.from_array(head.mean.numpy().astype(np.float32), PREFIX + 'mean'),
        numpy_helper.from_array(head.projection.numpy().astype(np.float32),
                                PREFIX + 'projection'),
        numpy_helper.from_array(weight, PREFIX + 'weight'),
        numpy_helper.from_array(bias, PREFIX + 'bias'),
        numpy_helper.from_array(np.array(np.log(SIGMA_RANGE_M[0]), np.float32),
                                PREFIX + 'log_min'),
        numpy_helper.from_array(np.array(np.log(SIGMA_RANGE_M[1]), np.float32),
                                PREFIX + 'log_max')])
    g.node.extend([
        helper.make_node('Sub', [result.feature, PREFIX + 'mean'], [PREFIX + 'centered'],
                         name=PREFIX + 'Sub'),
        helper.make_node('MatMul', [PREFIX + 'centered', PREFIX + 'projection'],
                         [PREFIX + 'components'], name=PREFIX + 'MatMul'),
        helper.make_node('Gemm', [PREFIX + 'components', PREFIX + 'weight', PREFIX + 'bias'],
                         [PREFIX + 'log_sigma'], transB=1, name=PREFIX + 'Gemm'),
        helper.make_node('Clip', [PREFIX + 'log_sigma', PREFIX + 'log_min', PREFIX + 'log_max'],
                         [PREFIX + 'log_sigma_clipped'], name=PREFIX + 'Clip'),
        helper.make_node('Exp', [PREFIX + 'log_sigma_clipped'], [MODEL_SIGMA_OUTPUT],
                         name=PREFIX + 'Exp')])
    batch = g.output[0].type.tensor_type.shape.dim[0]
    out = helper.make_tensor_value_info(MODEL_SIGMA_OUTPUT, TensorProto.FLOAT, ['N', POINTS])
    out.type.tensor_type.shape.dim[0].CopyFrom(batch)
    g.output.append(out)
    meta = {p.key: p.value for p in model.metadata_props}
    meta[METADATA_PREFIX + METADATA_KEY] = json.dumps({
        'version': 1, 'kind': 'isotropic', 'feature': result.feature,
        'sigma_90': SIGMA_90, 'coverage_target': config.coverage,
        'factor': round(result.factor, 6), 'fitted_on': fitted_on,
        'fit': {'samples': result.fit_samples, 'recordings': result.fit_recordings,
                'best_step': result.best_step},
        'holdout': {'samples': result.holdout_samples, 'recordings': result.holdout_recordings,
                    'coverage': round(result.coverage, 4),
                    'spearman_tip': (None if result.spearman is None
                                     else round(result.spearman, 4)),
                    'tip_sigma_median_mm': round(result.tip_sigma_mm, 3),
                    'tip_error_median_mm': round(result.tip_error_mm, 3)},
        'config': asdict(config)}, separators=(',', ':'))
    del model.metadata_props[:]
    for key, value in meta.items():
        model.metadata_props.add(key=key, value=value)
    onnx.checker.check_model(model)
    return model


def uncertainty_file(model_path: str | Path, ds, out_path: str | Path, data_id: str,
                     config: UncertaintyConfig | None = None, threads: int = 0
                     ) -> UncertaintyResult:
    """Fit the sigma of the file ``model_path`` on ``ds`` and write the file with it."""
    cfg = config or UncertaintyConfig()
    try:
        proto = onnx.load(str(model_path))
    except Exception as exc:  # protobuf's DecodeError, a truncated file
        raise ModelContractError(f'{model_path}: not a readable ONNX model '
                                 f'({type(exc).__name__})') from None
    result = fit_uncertainty(proto, ds, cfg, threads)
    out = with_sigma(proto, result, {'data': data_id, 'hash': ds.hash, 'samples': len(ds)}, cfg)
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(out, str(path))
    return result
