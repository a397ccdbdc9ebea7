"""An uncertainty per shape: ``points_sigma`` fitted to a model's errors on new recordings.

``edgefbg uncertainty --model M.onnx --data NEVER_SEEN... -o OUT.onnx`` (docs/design.md §4,
"Uncertainty"). What a controller needs is how far the published tip may be from the fiber's,
on the recordings it is used on. A model's errors on its own training recordings are several
times smaller than on new recordings and new lab days, so a sigma trained beside the points
on the training data learns the wrong errors; here the trained network is frozen and its
sigma is fitted where the errors are honest:

1. The network's penultimate features (the input of its last dense layer, `feature_tensor`:
   what the head maps to the shape) are read with the points for every given sample, in one
   onnxruntime pass (a model of the recent past: along its recordings, each frame with its
   past).
2. A linear map to ``log sigma`` per marker (`SigmaHead`) is fitted by the isotropic
   Gaussian negative log-likelihood of the markers' 3-D errors (a proper scoring rule: it
   is minimized by the errors' true spread), with an L2 pull on the map. It reads what
   ``inputs`` names (`sigma_inputs`): the features' leading principal components (whitened;
   ``components`` of them: a few thousand frames of a handful of recordings do not pin down
   a map from every feature), or the predicted tip's bend (the log of its distance from the
   straight fiber's axis: a bent fiber's errors are larger, and the shape says how bent it
   is), or both.
3. Cross-conformal over whole recordings (neighbouring frames of one recording share their
   error): the recordings are dealt to ``round(1 / holdout)`` folds; each fold's sigmas come
   from a map fitted on the other folds and early-stopped on it. One factor on every sigma
   makes the tip's error lie below ``SIGMA_90`` sigmas for ``coverage`` (0.9) of those
   out-of-fold samples, so the nominal 90 % radius holds on recordings a map did not see,
   whatever the Gaussian misses (heavy tails). Every recording calibrates the factor, not one
   held-out part: the factor of one part of a few dozen recordings varied by ±15 % from one
   draw of the part to the next, and came out low (benchmarks/README.md,
   ``bench_uncertainty``). The map written is fitted on all the recordings for the folds'
   median number of steps.
4. Per group (Mondrian): where the recordings come in groups (``edgefbg uncertainty --data``
   takes one per path: known lab days, new setups), each group's out-of-fold samples give
   their own factor and the largest is written, so the radius holds on each kind of
   recording, not only on their mix (one factor over a mix of known and new setups was too
   small on new setups, where the errors are larger: ``bench_uncertainty``). The folds are
   dealt within each group.

The map and the factor are spliced into the file's graph as a second output ``points_sigma``
``[N, 21]`` (isotropic, metres; the points output and its graph are unchanged) with the
``edgefbg.uncertainty`` metadata: what it was fitted on and what it measured out of fold
(coverage, the rank correlation of the tip's sigma with its error). A file that has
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
SIGMA_INPUTS = ('features', 'bend', 'bend+features')
"""What the sigma's map reads (`UncertaintyConfig.inputs`)."""
BEND_FLOOR_M = 1e-3
"""Added to the predicted tip's distance from the straight fiber's axis before ``bend`` takes
its logarithm (m): a straight fiber's sigma stays finite, and tips a few mm off the axis do
not span decades of the map's input."""


@dataclass
class UncertaintyConfig:
    """How the sigma is fitted (module docstring)."""

    holdout: float = 0.3
    """Fraction of the recordings in each fold: the recordings are cut into
    ``round(1 / holdout)`` folds (at least 2, at most one per recording), each held out once
    (it early-stops the map fitted on the others and gives its out-of-fold sigmas)."""
    coverage: float = 0.9
    """Fraction of the out-of-fold tips within ``SIGMA_90`` sigmas."""
    steps: int = 400
    """Adam steps (0: a sigma per marker alone, the features unused)."""
    lr: float = 0.02
    l2: float = 1e-3
    """Pull of the feature map toward zero (a sigma per marker alone), per weight squared."""
    components: int = 4
    """Principal components of the features the map reads."""
    inputs: str = 'bend'
    """What the map reads (:data:`SIGMA_INPUTS`): ``features``, the ``components`` leading
    principal components of the network's head input; ``bend`` (the default), the logarithm
    of the predicted tip's distance from the straight fiber's axis (the base frame's x,
    :data:`BEND_FLOOR_M` added), read off the points output; ``bend+features``, both. On the
    twin's never-seen sessions and setups the bend ranked the shipped model's tip errors
    better than the features, and its radius held closer to the nominal 90 %
    (``bench_uncertainty``, benchmarks/README.md)."""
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
        if self.inputs not in SIGMA_INPUTS:
            raise ConfigError(f'inputs must be one of {", ".join(SIGMA_INPUTS)}, got '
                              f'{self.inputs!r}')

    @property
    def folds(self) -> int:
        """Folds of the recordings before the cap at their number (`holdout`)."""
        return max(2, int(round(1.0 / self.holdout)))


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

    def whiten(self, f: torch.Tensor) -> torch.Tensor:
        """``[N, K]``: the inputs' whitened principal coordinates, what the map reads."""
        return (f - self.mean) @ self.projection

    def log_sigma(self, f: torch.Tensor) -> torch.Tensor:
        return self.linear(self.whiten(f))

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


def bend_input(points: np.ndarray) -> np.ndarray:
    """``[N, 1]``: log of each predicted tip's distance from the fiber's straight axis (m).

    The points are in the base frame (docs/design.md §3: the fiber leaves the clamp along
    +x), so the distance is that of the tip's y and z; :data:`BEND_FLOOR_M` is added.
    """
    lateral = np.linalg.norm(np.asarray(points, np.float64)[:, -1, 1:3], axis=-1)
    return np.log(lateral + BEND_FLOOR_M).astype(np.float32)[:, None]


def sigma_inputs(features: np.ndarray, points: np.ndarray, inputs: str) -> np.ndarray:
    """What the map of ``inputs`` reads (`UncertaintyConfig.inputs`): ``[N, F']``."""
    if inputs == 'features':
        return np.asarray(features, np.float32)
    bend = bend_input(points)
    if inputs == 'bend':
        return bend
    return np.concatenate([bend, np.asarray(features, np.float32)], axis=1)


def input_basis(x: np.ndarray, inputs: str, k: int) -> tuple[np.ndarray, np.ndarray]:
    """``(mean [F'], P [F', k'])`` the map whitens its inputs ``x`` with.

    The features by their ``k`` leading principal directions (`principal`); the bend by its
    spread alone, beside them where both are read (its own column of ``P``).
    """
    if inputs == 'features':
        return principal(x, k)
    bend = x[:, :1]
    spread = max(float(bend.std()), 1e-6)
    if inputs == 'bend':
        return bend.mean(axis=0), np.array([[1.0 / spread]], np.float32)
    mean, proj = principal(x[:, 1:], k)
    both = np.zeros((x.shape[1], proj.shape[1] + 1), np.float32)
    both[0, 0], both[1:, 1:] = 1.0 / spread, proj
    return np.concatenate([bend.mean(axis=0), mean]), both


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
    """The out-of-fold conformal factor, folded into the spliced graph's sigma."""
    fit_samples: int
    holdout_samples: int
    fit_recordings: int
    holdout_recordings: int
    best_step: int
    """Steps of the map written (the median of the folds' early-stopped steps)."""
    coverage: float
    """Out-of-fold tips within ``SIGMA_90`` sigmas (the factor makes it ``config.coverage``)."""
    spearman: float | None
    """Rank correlation of the held-out tips' sigma and error (None: one sigma for all)."""
    tip_sigma_mm: float
    """Median sigma of the held-out tips."""
    tip_error_mm: float
    """Median error of the held-out tips."""
    inputs: str = 'features'
    """What the map reads (`UncertaintyConfig.inputs`)."""
    folds: int = 2
    """Folds of the recordings the factor was taken out of fold on."""
    group_factors: tuple[float, ...] = ()
    """Each group's out-of-fold factor (`fit_uncertainty` ``groups``); ``factor`` is the
    largest."""

    def sigma(self, features: np.ndarray, points: np.ndarray) -> np.ndarray:
        """``[N, 21]`` sigmas (m) of the head's ``features`` and ``points``, factor applied."""
        x = sigma_inputs(features, points, self.inputs)
        with torch.inference_mode():
            s = self.head(torch.as_tensor(x, dtype=torch.float32)).numpy()
        return s * self.factor


def recording_folds(recording: np.ndarray, folds: int, seed: int,
                    groups: np.ndarray | None = None) -> np.ndarray:
    """``[N]`` fold of each sample: its recording's, recordings dealt to ``folds`` at random.

    ``groups`` (``[N]``, constant within a recording): the recordings are dealt group by
    group, so each fold holds its share of every group. At most one fold per recording;
    :class:`DatasetError` below :data:`MIN_RECORDINGS`.
    """
    ids, first = np.unique(recording, return_index=True)
    if len(ids) < MIN_RECORDINGS:
        raise DatasetError(f'the uncertainty needs at least {MIN_RECORDINGS} recordings (one to '
                           f'fit, one to calibrate on), got {len(ids)}')
    k = min(folds, len(ids))
    group = np.zeros(len(ids), np.int64) if groups is None else np.asarray(groups)[first]
    order = np.lexsort((np.random.default_rng(seed).permutation(len(ids)), group))
    dealt = np.empty(len(ids), np.int64)
    dealt[order] = np.arange(len(ids)) % k
    return dealt[np.searchsorted(ids, recording)]


def _fit_map(x: np.ndarray, sq: np.ndarray, valid: np.ndarray, fit: np.ndarray,
             stop: np.ndarray | None, cfg: UncertaintyConfig, steps: int
             ) -> tuple[SigmaHead, int]:
    """The map fitted by the Gaussian NLL on the samples ``fit``: (head, its step).

    ``stop``: the samples whose NLL picks the best of ``steps`` steps (step 0 included);
    None: the map after ``steps`` steps.
    """
    mean, projection = input_basis(x[fit], cfg.inputs, cfg.components)
    rms = np.sqrt(np.nanmean(np.where(valid[fit], sq[fit], np.nan), axis=0) / 3.0)
    head = SigmaHead(mean, projection, np.log(np.maximum(np.nan_to_num(rms, nan=1e-3), 1e-6)))
    torch.manual_seed(cfg.seed)
    with torch.no_grad():                 # the whitening is fixed: project once, fit the map
        z = head.whiten(torch.as_tensor(x, dtype=torch.float32))
    sq_t = torch.as_tensor(np.nan_to_num(sq), dtype=torch.float32)
    v_t = torch.as_tensor(valid, dtype=torch.float32)
    parts = {'fit': torch.as_tensor(fit)}
    if stop is not None:
        parts['stop'] = torch.as_tensor(stop)
    z, sq_t, v_t = ({k: t[m] for k, m in parts.items()} for t in (z, sq_t, v_t))
    opt = torch.optim.Adam(head.parameters(), lr=cfg.lr)
    best = (float('inf'), 0, {k: v.clone() for k, v in head.state_dict().items()})
    for step in range(steps + 1):
        if stop is not None:
            with torch.no_grad():
                held_nll = float(gaussian_nll(head.linear(z['stop']), sq_t['stop'],
                                              v_t['stop']))
            if held_nll < best[0]:
                best = (held_nll, step, {k: v.clone() for k, v in head.state_dict().items()})
        if step == steps:
            break
        opt.zero_grad()
        loss = (gaussian_nll(head.linear(z['fit']), sq_t['fit'], v_t['fit'])
                + cfg.l2 * head.linear.weight.pow(2).sum())
        loss.backward()
        opt.step()
    if stop is None:
        return head, steps
    head.load_state_dict(best[2])
    return head, best[1]


def fit_uncertainty(proto: onnx.ModelProto, ds, config: UncertaintyConfig | None = None,
                    threads: int = 0, outputs: tuple[np.ndarray, np.ndarray] | None = None,
                    groups: np.ndarray | None = None) -> UncertaintyResult:
    """Fit the sigma of ``proto`` on the recordings ``ds`` (never seen by it; docstring).

    ``outputs``: `features_and_points` of ``ds.spectra``, where the caller has them already.
    ``groups``: ``[N]`` integers, the kind of recording of each sample (item 4 of the module
    docstring); None: one group.
    """
    cfg = config or UncertaintyConfig()
    if not np.isfinite(ds.points).any():
        raise DatasetError('the data have no mocap markers: the uncertainty is fitted to errors')
    feats, pred = outputs if outputs is not None else features_and_points(
        proto, ds.spectra, threads, recording=ds.recording_keys(), stamp_ns=ds.stamp_ns)
    x = sigma_inputs(feats, pred, cfg.inputs)
    sq = np.sum((pred - ds.points) ** 2, axis=-1)                     # [N, 21], NaN where lost
    valid = np.isfinite(sq)
    groups = np.zeros(len(ds), np.int64) if groups is None else np.asarray(groups)
    if groups.shape != (len(ds),):
        raise DatasetError(f'groups: one per sample ({len(ds)}), got shape {groups.shape}')
    # two groups' files may reuse (sensor, setup, session): a recording is one of a group
    recording = np.unique(np.column_stack([ds.recording_keys(), groups]), axis=0,
                          return_inverse=True)[1].ravel()
    fold = recording_folds(recording, cfg.folds, cfg.seed, groups)
    folds = int(fold.max()) + 1
    if not np.isfinite(sq[:, -1]).any() or any(not valid[fold != k].any()
                                               for k in range(folds)):
        raise DatasetError('a part of the recordings has no marker to fit or calibrate on')
    oof = np.empty(sq.shape, np.float32)                     # each sample's out-of-fold sigma
    steps = []
    for k in range(folds):
        held = fold == k
        head, step = _fit_map(x, sq, valid, ~held, held, cfg, cfg.steps)
        with torch.inference_mode():
            oof[held] = head(torch.as_tensor(x[held])).numpy()
        steps.append(step)
    err_tip = np.sqrt(sq[:, -1])
    ok = np.isfinite(err_tip)
    scores = err_tip / (SIGMA_90 * oof[:, -1])
    group_factors = tuple(float(np.quantile(scores[ok & (groups == g)], cfg.coverage))
                          for g in np.unique(groups) if (ok & (groups == g)).any())
    factor = max(group_factors)
    best_step = int(round(float(np.median(steps))))
    head, _ = _fit_map(x, sq, valid, np.ones(len(x), bool), None, cfg, best_step)
    held_out = uncertainty_summary(pred, (oof * factor)[..., None], ds.points)
    n_rec = len(np.unique(recording))
    return UncertaintyResult(
        head=head, feature=feature_tensor(proto), factor=factor,
        fit_samples=len(x), holdout_samples=len(x), fit_recordings=n_rec,
        holdout_recordings=n_rec, best_step=best_step,
        coverage=held_out['within_90'], spearman=held_out['spearman'],
        tip_sigma_mm=held_out['tip_sigma_median_mm'],
        tip_error_mm=held_out['tip_error_median_mm'], inputs=cfg.inputs, folds=folds,
        group_factors=group_factors)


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
    g.node.extend(_input_nodes(g, result.feature, result.inputs))
    g.node.extend([
        helper.make_node('Sub', [PREFIX + 'inputs', PREFIX + 'mean'], [PREFIX + 'centered'],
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
        'version': 1, 'kind': 'isotropic', 'feature': result.feature, 'inputs': result.inputs,
        'folds': result.folds,
        'sigma_90': SIGMA_90, 'coverage_target': config.coverage,
        'factor': round(result.factor, 6),
        'group_factors': [round(f, 6) for f in result.group_factors], 'fitted_on': fitted_on,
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


def _input_nodes(g, feature: str, inputs: str) -> list:
    """Nodes computing the map's input ``uncertainty/inputs`` (`sigma_inputs`) in the graph.

    ``bend`` reads the points output: the tip's (marker 20) y and z, their length, plus
    :data:`BEND_FLOOR_M`, its logarithm, ``[N, 1]``.
    """
    if inputs == 'features':
        return [helper.make_node('Identity', [feature], [PREFIX + 'inputs'],
                                 name=PREFIX + 'Inputs')]
    g.initializer.extend([
        numpy_helper.from_array(np.array(POINTS - 1, np.int64), PREFIX + 'tip'),
        numpy_helper.from_array(np.array([1], np.int64), PREFIX + 'lateral_start'),
        numpy_helper.from_array(np.array([3], np.int64), PREFIX + 'lateral_end'),
        numpy_helper.from_array(np.array([1], np.int64), PREFIX + 'axis'),
        numpy_helper.from_array(np.array(BEND_FLOOR_M, np.float32), PREFIX + 'bend_floor')])
    bend = PREFIX + ('inputs' if inputs == 'bend' else 'bend')
    nodes = [
        helper.make_node('Gather', [MODEL_OUTPUT, PREFIX + 'tip'], [PREFIX + 'tip_point'],
                         axis=1, name=PREFIX + 'Tip'),
        helper.make_node('Slice', [PREFIX + 'tip_point', PREFIX + 'lateral_start',
                                   PREFIX + 'lateral_end', PREFIX + 'axis'],
                         [PREFIX + 'lateral'], name=PREFIX + 'Lateral'),
        helper.make_node('Mul', [PREFIX + 'lateral', PREFIX + 'lateral'],
                         [PREFIX + 'lateral_sq'], name=PREFIX + 'Square'),
        helper.make_node('ReduceSum', [PREFIX + 'lateral_sq', PREFIX + 'axis'],
                         [PREFIX + 'deflection_sq'], keepdims=1, name=PREFIX + 'Sum'),
        helper.make_node('Sqrt', [PREFIX + 'deflection_sq'], [PREFIX + 'deflection'],
                         name=PREFIX + 'Sqrt'),
        helper.make_node('Add', [PREFIX + 'deflection', PREFIX + 'bend_floor'],
                         [PREFIX + 'deflection_floored'], name=PREFIX + 'Floor'),
        helper.make_node('Log', [PREFIX + 'deflection_floored'], [bend], name=PREFIX + 'Log')]
    if inputs == 'bend+features':
        nodes.append(helper.make_node('Concat', [bend, feature], [PREFIX + 'inputs'], axis=1,
                                      name=PREFIX + 'Inputs'))
    return nodes


def uncertainty_file(model_path: str | Path, ds, out_path: str | Path, data_id: str,
                     config: UncertaintyConfig | None = None, threads: int = 0,
                     groups: np.ndarray | None = None) -> UncertaintyResult:
    """Fit the sigma of the file ``model_path`` on ``ds`` and write the file with it.

    ``groups``: each sample's group (`fit_uncertainty`).
    """
    cfg = config or UncertaintyConfig()
    try:
        proto = onnx.load(str(model_path))
    except Exception as exc:  # protobuf's DecodeError, a truncated file
        raise ModelContractError(f'{model_path}: not a readable ONNX model '
                                 f'({type(exc).__name__})') from None
    result = fit_uncertainty(proto, ds, cfg, threads, groups=groups)
    out = with_sigma(proto, result, {'data': data_id, 'hash': ds.hash, 'samples': len(ds)}, cfg)
    path = Path(out_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(out, str(path))
    return result
