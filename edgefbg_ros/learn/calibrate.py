"""Day calibration: adapt a shipped model to a new setup from a short recording with mocap.

A new setup (fiber re-routed, connectors re-mated: docs/design.md §5) changes, on the twin,
each grating line's height (polarization state of lead fiber and connector, connector
loss), the continuum (back-reflection), slightly the wavelength calibration, and the fiber's
twist in its tube: a base twist (s.d. 15°) and a uniform twist rate (s.d. 30°/m), physics
§1d. The twist rotates the bend direction each plane's gratings read (``plane_curvature``):
the spectra see the curvature in the fiber's material frame, the markers move in the Bishop
frame, and which rotation links them is a property of the day that no spectrum shows. Two
corrections are fitted, by gradient descent through the frozen network on the recording's
markers, each identity at the start and pulled toward identity by ``l2``:

- ``frame`` (models whose graph predicts Bishop curvature at K stations, target scaling
  ``curvature_bishop``): the predicted curvature at station u in [0, 1] is rotated by
  ``θ(u) = θ0 + θ1 u`` before the integrator, which is what a base twist and a uniform twist
  rate do (2 numbers);
- ``input``: a per-bin gain and offset in front of the network,
  ``x' = x * exp(g) + o * scale`` (250 numbers): a line's height change is a gain on its
  bins, the continuum an offset, a sub-bin line shift mostly a gain/offset pattern across
  its flanks.

`Correction.AUTO` takes both where the model has the curvature frame, else ``input``.

The ONNX graph runs in torch (`onnx_graph.OnnxGraph`), so no training run is needed. The
adapted model is the base graph with the corrections spliced in (`splice_correction`), with
the docs/design.md §4 metadata ``edgefbg.calibrated_on`` and ``edgefbg.base_model`` added.

The recording is split in time: the first ``1 - holdout`` part fits, the tail reports the
before/after error and picks the best step (early stopping on held-out data of the new day).

Measured (benchmarks/bench_transfer.py; numbers in models/README.md): the input correction
alone never improved the held-out tail for the 24-setup curvature CNN (best step 0 at every
length); on the 2-setup CNN it took 203 mm to 78 mm with 30 s, while the classical method
fitted on the same 30 s got 14 mm.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from enum import Enum
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import helper, numpy_helper
from torch import nn
from tqdm import tqdm

from edgefbg_ros.contract import BINS, METADATA_PREFIX, MODEL_INPUT, MODEL_OUTPUT

from .onnx_graph import OnnxGraph

CURVATURE_EINSUM = 'mk,nkc->nmc'
"""Equation of the exported `integrator.CurvatureDecoder` step that interpolates the
station curvature ``[N, K, 2]`` (its second input) to the integration segments."""


class Correction(str, Enum):
    """What `calibrate` fits (module docstring)."""

    AUTO = 'auto'
    INPUT = 'input'
    FRAME = 'frame'
    BOTH = 'frame+input'


class InputCorrection(nn.Module):
    """``x * exp(log_gain) + offset * scale`` per wavelength bin (identity at the start)."""

    def __init__(self, scale: float):
        super().__init__()
        self.log_gain = nn.Parameter(torch.zeros(BINS))
        self.offset = nn.Parameter(torch.zeros(BINS))
        self.scale = float(scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Corrected counts, same shape as ``x`` ``[N, 3, 125]``."""
        return x * torch.exp(self.log_gain) + self.offset * self.scale

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(gain, offset in counts), float32 ``[125]`` each."""
        with torch.no_grad():
            return (torch.exp(self.log_gain).numpy().astype(np.float32),
                    (self.offset * self.scale).numpy().astype(np.float32))

    def penalty(self) -> torch.Tensor:
        """Squared distance from identity."""
        return self.log_gain.square().sum() + self.offset.square().sum()


class FrameCorrection(nn.Module):
    """Rotation of the station curvature ``[N, K, 2]`` by ``θ0 + θ1 u``.

    u = 0 at the base, 1 at the tip; radians; identity at the start.
    """

    def __init__(self, stations: int):
        super().__init__()
        self.angle = nn.Parameter(torch.zeros(2))
        self.register_buffer('u', torch.linspace(0.0, 1.0, stations))

    def rotations(self) -> torch.Tensor:
        """``[K, 2, 2]`` rotation matrices, one per station."""
        th = self.angle[0] + self.angle[1] * self.u
        c, s = torch.cos(th), torch.sin(th)
        return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)

    def forward(self, kappa: torch.Tensor) -> torch.Tensor:
        """Rotated curvature, same shape as ``kappa``."""
        return torch.einsum('kcd,nkd->nkc', self.rotations(), kappa)

    def penalty(self) -> torch.Tensor:
        """Squared distance from identity (rad²)."""
        return self.angle.square().sum()

    def degrees(self) -> tuple[float, float]:
        """(rotation at the base, at the tip) in degrees."""
        a = self.angle.detach().numpy().astype(float)
        return float(np.degrees(a[0])), float(np.degrees(a[0] + a[1]))


def curvature_tensor(proto: onnx.ModelProto) -> tuple[str, int] | None:
    """(name, K) of the graph's station-curvature tensor ``[N, K, 2]``, or None without one."""
    inits = {i.name: i for i in proto.graph.initializer}
    for node in proto.graph.node:
        attrs = {a.name: helper.get_attribute_value(a) for a in node.attribute}
        eq = attrs.get('equation', b'')
        if (node.op_type == 'Einsum' and len(node.input) == 2 and node.input[0] in inits
                and (eq.decode() if isinstance(eq, bytes) else eq) == CURVATURE_EINSUM):
            return node.input[1], int(inits[node.input[0]].dims[1])
    return None


def resolve_correction(proto: onnx.ModelProto, correction: Correction | str
                       ) -> tuple[Correction, tuple[str, int] | None]:
    """The concrete correction for ``proto`` and its curvature tensor (None: input only)."""
    correction = Correction(correction)
    found = curvature_tensor(proto)
    if correction in (Correction.FRAME, Correction.BOTH) and found is None:
        raise ValueError(f"correction '{correction.value}' needs a model that predicts "
                         'curvature along the fiber (target scaling curvature_bishop); this '
                         "one does not: use 'input'")
    if correction is Correction.AUTO:
        correction = Correction.INPUT if found is None else Correction.BOTH
    return correction, (None if correction is Correction.INPUT else found)


@dataclass
class CalibrationConfig:
    """Settings of :func:`calibrate`; defaults documented per field."""

    max_seconds: float | None = None
    """Use at most the first this many seconds of the recording (None: all of it)."""
    holdout: float = 0.2
    """Tail fraction of the (time-ordered) recording held out for the before/after line and
    the choice of the best step."""
    correction: Correction = Correction.AUTO
    """What is fitted (`Correction`)."""
    steps: int = 300
    """Optimizer steps (Adam, cosine-annealed step size)."""
    batch: int = 64
    lr: float = 0.01
    """Adam's initial step size (per-bin log gain and offset; radians for the frame). On
    the 24-setup curvature CNN, 0.05 made every step worse than none on the held-out tail
    (best step 0); 0.01 took never-seen setups 24/25 from 57.8 to 27.6 mm with 30 s."""
    l2: float = 1e-3
    """Pull toward identity: ``l2 * penalty`` of each correction added to the loss (mm²)."""
    eval_every: int = 25
    """Steps between held-out evaluations."""
    seed: int = 0


def _time_order(ds) -> np.ndarray:
    """Sample indices in recording order: sessions by their first stamp, then by stamp."""
    stamp, sess = np.asarray(ds.stamp_ns), np.asarray(ds.session)
    first = {s: stamp[sess == s].min() for s in np.unique(sess)}
    key = np.array([first[s] for s in sess])
    return np.lexsort((stamp, key))


def frame_period_s(ds) -> float:
    """Median spacing of consecutive samples within sessions (s)."""
    order = _time_order(ds)
    stamp, sess = np.asarray(ds.stamp_ns)[order], np.asarray(ds.session)[order]
    d = np.diff(stamp)[np.diff(sess) == 0]
    if not len(d) or np.median(d) <= 0:
        raise ValueError('the calibration data have no consecutive samples to time them by')
    return float(np.median(d)) * 1e-9


def select_seconds(ds, max_seconds: float | None) -> tuple[np.ndarray, float]:
    """Indices of the first ``max_seconds`` of the recording (time order) and the seconds."""
    order = _time_order(ds)
    period = frame_period_s(ds)
    if max_seconds is not None:
        if not max_seconds > 0:
            raise ValueError(f'--max-seconds must be positive, got {max_seconds}')
        order = order[:max(int(round(max_seconds / period)), 1)]
    return order, len(order) * period


class CalibratedModel(nn.Module):
    """The frozen base graph with the corrections in place (either may be None)."""

    def __init__(self, graph: OnnxGraph, inp: InputCorrection | None,
                 frame: FrameCorrection | None, curvature: str | None):
        super().__init__()
        self.graph, self.inp, self.frame, self.curvature = graph, inp, frame, curvature

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Marker positions ``[N, 21, 3]`` (m) of spectra ``x [N, 3, 125]``."""
        x = x if self.inp is None else self.inp(x)
        taps = {} if self.frame is None else {self.curvature: self.frame}
        return self.graph(x, taps)

    def penalty(self) -> torch.Tensor:
        """Sum of the corrections' distances from identity."""
        return sum((c.penalty() for c in (self.inp, self.frame) if c is not None),
                   torch.zeros(()))

    def tip_median_mm(self, spectra: np.ndarray, points: np.ndarray) -> float:
        """Median tip error (mm) on ``spectra``/``points``."""
        with torch.no_grad():
            pred = torch.cat([self(torch.from_numpy(spectra[k:k + 512]))
                              for k in range(0, len(spectra), 512)]).numpy()
        return float(np.nanmedian(np.linalg.norm(pred[:, -1] - points[:, -1], axis=-1)) * 1e3)


@dataclass
class CalibrationResult:
    """What :func:`calibrate` fitted and measured."""

    correction: Correction
    seconds: float
    fit_samples: int
    holdout_samples: int
    before_mm: float
    after_mm: float
    best_step: int
    gain: np.ndarray | None = None
    """Per-bin gain ``[125]`` (``input``), else None."""
    offset: np.ndarray | None = None
    """Per-bin offset in counts ``[125]`` (``input``), else None."""
    rotations: np.ndarray | None = None
    """``[K, 2, 2]`` station-curvature rotations (``frame``), else None."""
    frame_deg: tuple[float, float] | None = None
    """The frame rotation at the base and at the tip (degrees), else None."""
    curvature: str | None = field(default=None, repr=False)
    """Name of the tensor the rotations apply to."""


def calibrate(base: onnx.ModelProto, ds, config: CalibrationConfig | None = None,
              progress: bool = True) -> CalibrationResult:
    """Fit the corrections of ``base`` on data set ``ds`` (spectra and mocap markers)."""
    cfg = config or CalibrationConfig()
    if not 0.0 < cfg.holdout < 1.0:
        raise ValueError(f'holdout must be in (0, 1), got {cfg.holdout}')
    correction, found = resolve_correction(base, cfg.correction)
    idx, seconds = select_seconds(ds, cfg.max_seconds)
    spectra = np.asarray(ds.spectra, np.float32)[idx]
    points = np.asarray(ds.points, np.float32)[idx]
    n_fit = int(round(len(idx) * (1.0 - cfg.holdout)))
    if n_fit < 10 or len(idx) - n_fit < 5:
        raise ValueError(f'{len(idx)} calibration samples are too few (need >= 15); '
                         'record or allow more seconds')
    torch.manual_seed(cfg.seed)
    graph = OnnxGraph(base).eval()
    for p in graph.parameters():
        p.requires_grad_(False)
    inp = (None if correction is Correction.FRAME
           else InputCorrection(scale=float(spectra[:n_fit].std())))
    frame = None if found is None else FrameCorrection(found[1])
    model = CalibratedModel(graph, inp, frame, None if found is None else found[0])
    x_fit, y_fit = torch.from_numpy(spectra[:n_fit]), torch.from_numpy(points[:n_fit])
    mask = torch.isfinite(y_fit)
    y_fit = torch.nan_to_num(y_fit)
    x_val, y_val = spectra[n_fit:], points[n_fit:]
    params = [p for p in model.parameters() if p.requires_grad]
    before = best = model.tip_median_mm(x_val, y_val)
    best_state, best_step = _state(model), 0
    opt = torch.optim.Adam(params, lr=cfg.lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=cfg.steps)
    gen = torch.Generator().manual_seed(cfg.seed)
    bar = tqdm(range(1, cfg.steps + 1), desc='calibrate', unit='step', disable=not progress)
    for step in bar:
        b = torch.randint(0, n_fit, (min(cfg.batch, n_fit),), generator=gen)
        diff = (model(x_fit[b]) - y_fit[b]) * 1e3 * mask[b]
        loss = F.huber_loss(diff, torch.zeros_like(diff), delta=1.0) + cfg.l2 * model.penalty()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % cfg.eval_every == 0 or step == cfg.steps:
            tip = model.tip_median_mm(x_val, y_val)
            if tip < best:
                best, best_step, best_state = tip, step, _state(model)
            bar.set_postfix(loss=f'{loss.item():.3f}', tail_mm=f'{tip:.1f}')
    model.load_state_dict(best_state, strict=False)
    res = CalibrationResult(correction, seconds, n_fit, len(idx) - n_fit, before, best,
                            best_step)
    if inp is not None:
        res.gain, res.offset = inp.arrays()
    if frame is not None:
        with torch.no_grad():
            res.rotations = frame.rotations().numpy().astype(np.float32)
        res.frame_deg, res.curvature = frame.degrees(), found[0]
    return res


def _state(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items() if not k.startswith('graph.')}


def _rewire(graph: onnx.GraphProto, old: str, new: str) -> None:
    for node in graph.node:
        node.input[:] = [new if i == old else i for i in node.input]


def splice_correction(base: onnx.ModelProto, result: CalibrationResult) -> onnx.ModelProto:
    """``base`` with the fitted corrections of ``result`` inside its graph.

    ``input``: ``spectra * gain + offset`` (per bin) in front; ``frame``: an Einsum rotating
    the station curvature right after the node that computes it.
    """
    model = onnx.ModelProto()
    model.CopyFrom(base)
    g = model.graph
    if g.output[0].name != MODEL_OUTPUT:
        raise ValueError(f"the base model's output is {g.output[0].name!r}, not "
                         f"'{MODEL_OUTPUT}'")
    nodes = list(g.node)
    if result.rotations is not None:
        rotated = 'calibrate/rotated_curvature'
        _rewire(g, result.curvature, rotated)
        g.initializer.append(numpy_helper.from_array(result.rotations.astype(np.float32),
                                                     'calibrate/rotations'))
        nodes = list(g.node)
        at = next(k for k, n in enumerate(nodes) if result.curvature in n.output) + 1
        nodes.insert(at, helper.make_node('Einsum', ['calibrate/rotations', result.curvature],
                                          [rotated], equation='kcd,nkd->nkc',
                                          name='calibrate/Rotate'))
    if result.gain is not None:
        inner = 'calibrate/corrected_spectra'
        for node in nodes:
            node.input[:] = [inner if i == MODEL_INPUT else i for i in node.input]
        g.initializer.extend([
            numpy_helper.from_array(result.gain.astype(np.float32), 'calibrate/gain'),
            numpy_helper.from_array(result.offset.astype(np.float32), 'calibrate/offset')])
        nodes = [helper.make_node('Mul', [MODEL_INPUT, 'calibrate/gain'], ['calibrate/scaled'],
                                  name='calibrate/Mul'),
                 helper.make_node('Add', ['calibrate/scaled', 'calibrate/offset'], [inner],
                                  name='calibrate/Add')] + nodes
    del g.node[:]
    g.node.extend(nodes)
    return model


def model_id(path: str | Path) -> str:
    """``stem@sha256[:12]`` of a model file, as the runtime names it."""
    p = Path(path)
    return f'{p.stem}@{hashlib.sha256(p.read_bytes()).hexdigest()[:12]}'


def calibrate_file(model_path: str | Path, ds, out_path: str | Path, data_id: str,
                   config: CalibrationConfig | None = None, progress: bool = True,
                   threads: int = 0) -> CalibrationResult:
    """Calibrate the ONNX file ``model_path`` on ``ds`` and write the adapted model.

    ``threads``: torch intra-op threads for the fit (0 = torch's default).
    """
    cfg = config or CalibrationConfig()
    if threads > 0:
        torch.set_num_threads(threads)
    base = onnx.load(str(model_path))
    if len(base.graph.input) != 1 or base.graph.input[0].name != MODEL_INPUT:
        raise ValueError(f"{model_path}: expected one input named '{MODEL_INPUT}'")
    result = calibrate(base, ds, cfg, progress)
    out = splice_correction(base, result)
    meta = {p.key: p.value for p in out.metadata_props}
    fitted = {'input': 'gain+offset per bin' if result.gain is not None else None,
              'frame_deg': (None if result.frame_deg is None
                            else {'base': round(result.frame_deg[0], 3),
                                  'tip': round(result.frame_deg[1], 3)})}
    meta[METADATA_PREFIX + 'calibrated_on'] = json.dumps({
        'data': data_id, 'hash': ds.hash, 'seconds': round(result.seconds, 3),
        'fit_samples': result.fit_samples, 'holdout_samples': result.holdout_samples,
        'holdout_tip_median_mm': {'before': round(result.before_mm, 3),
                                  'after': round(result.after_mm, 3)},
        'best_step': result.best_step, 'method': result.correction.value, 'fitted': fitted,
        'config': {**asdict(cfg), 'correction': Correction(cfg.correction).value}},
        separators=(',', ':'))
    meta[METADATA_PREFIX + 'base_model'] = model_id(model_path)
    del out.metadata_props[:]
    for k, v in meta.items():
        out.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(out)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(out, str(out_path))
    return result
