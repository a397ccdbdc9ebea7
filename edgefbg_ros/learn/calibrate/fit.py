"""Day calibration: adapt a shipped model to a new setup from a short recording.

What a new setup changes, and the corrections for it (``bn``: BatchNorm statistics of the
day's spectra, no mocap needed; ``input``: a per-bin gain and offset; ``frame``: a rotation of
the predicted curvature, the day's twist of the fiber in its tube), are in
`edgefbg_ros.learn.calibrate.corrections`. `calibrate` first adapts the BatchNorm statistics on the
spectra, then fits ``input`` and ``frame`` by gradient descent through the frozen graph (run
in torch, `onnx_graph.OnnxGraph`, so no training run is needed) on the recording's markers,
with an L2 pull toward identity, and then (if asked) the last dense layer (``head``) on top of
them, or a fine-tune of every layer (``weights``, pulled toward the shipped weights, within
`CalibrationConfig.compute_s` of wall clock), each kept only where it lowers the held-out
tail. ``auto`` has the fine-tune, kept only where it lowers the tail by
`CalibrationConfig.weights_margin` below the corrections alone: on never-seen setups a
fine-tune that lowered the recording's own tail by less did worse on another recording of
the day than the corrections alone, on the shipped model's own motion and on realistic
motion, with or without the gap before the tail (benchmarks/README.md, `bench_transfer`):
the tail shares the recording's motion, and a fine-tune of the whole network fits that
motion.
The adapted model is the base graph with the corrections spliced in, with the docs/design.md
§4 metadata ``edgefbg.calibrated_on`` and ``edgefbg.base_model`` added;
``calibrated_on.recovered`` says whether the tail came within
`CalibrationConfig.recovered_factor` of the model's known-day figure (its ``edgefbg.metrics``).

A model of the recent past (docs/design.md §4, a state ``state_*``) is calibrated as it runs:
the fit steps chunks of consecutive frames of the recording's runs (the state's past plus the
current frame) from zero states through the corrected graph, and the tail scores every frame
with the frames before it in its run (`predict_points`); the BatchNorm statistics are the
per-frame network's, so a frame without its past gives them. The adapted file keeps the state.

The recording is split in time: the first ``1 - holdout`` part fits (less its last
``holdout_gap_s``, left out so that the tail does not continue the fit's motion), the tail
reports the before/after error and picks the best step (early stopping on held-out data of
the new day).
The tail's predictions are also counted by the plausibility gate of ``infer`` before and after
(`edgefbg_ros.evaluate.output_checks`), and the recording is scored with the base model's
input-distribution score, where it has one (docs/design.md §4): how new the day was. The
adapted file's score knows the day (its mean spectrum is added as a known day), so ``infer``
does not warn on the day it was calibrated for.

What it buys is measured by benchmarks/bench_transfer.py (scored on another recording of
the day; the last tables in benchmarks/README.md and models/README.md): on never-seen
setups, 30 s with the defaults (input + frame) brings the shipped model close to its error on
its own setups and narrows the spread between setups; 5 s was worse than no calibration at
all on the twin (hence `corrections.MIN_RECOMMENDED_S`).
At step size 0.05 the input correction never beat step 0 on the held-out tail.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from torch import nn
from tqdm import tqdm

from edgefbg_ros.contract import METADATA_PREFIX, MODEL_INPUT, MODEL_STATE_PREFIX
from edgefbg_ros.errors import ConfigError, DatasetError, ModelContractError
from edgefbg_ros.evaluate.output_checks import output_checks
from edgefbg_ros.learn.calibrate import corrections
from edgefbg_ros.learn.calibrate.corrections import (
    Correction,
    FrameCorrection,
    InputCorrection,
    WeightCorrection,
)
from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
from edgefbg_ros.learn.graph_layers import state_reset_ms
from edgefbg_ros.learn.sequences import chunk_index
from edgefbg_ros.runtime.input_score import METADATA_KEY as INPUT_SCORE_KEY
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.runs import recording_runs


@dataclass
class CalibrationConfig:
    """Settings of :func:`calibrate`; defaults documented per field."""

    max_seconds: float | None = None
    """Use at most the first this many seconds of the recording (None: all of it)."""
    holdout: float = 0.2
    """Tail fraction of the (time-ordered) recording held out for the before/after line and
    the choice of the best step."""
    holdout_gap_s: float = 1.0
    """Seconds just before the tail left out of the fit (at most a tenth of the fit part), so
    that the tail does not begin with the motion the fit ended on: a shape decorrelates in
    about a second (`sim.recordings`), and a tail that continues the fit's last second
    flatters a correction that learned the recording's motion (issue 34 item 5)."""
    correction: str = corrections.AUTO
    """What is fitted: ``auto`` (all the model supports) or a ``+``-joined list of
    `corrections.Correction` values, e.g. ``bn`` (spectra only) or ``frame+input``."""
    bn_samples: int = 2000
    """At most this many spectra (evenly spaced over the fit part) for the BatchNorm
    statistics, in one batch."""
    steps: int = 300
    """Optimizer steps (Adam, cosine-annealed step size) for ``input``/``frame``."""
    batch: int = 64
    lr: float = 0.01
    """Adam's initial step size (per-bin log gain and offset; radians for the frame). On
    the 24-setup curvature CNN (``edgefbg_cnn@e2c12f2d36da``), 0.05 made every step worse
    than none on the held-out tail (best step 0); 0.01 about halved the error of never-seen
    setups with 30 s (benchmarks/bench_transfer.py; docs/experiments/, 2026-12-17)."""
    l2: float = 1e-3
    """Pull toward identity: ``l2 * penalty`` of each correction added to the loss (mm²)."""
    eval_every: int = 25
    """Steps between held-out evaluations."""
    seed: int = 0
    weight_steps: int = 300
    """Most optimizer steps of the ``weights`` fine-tune (fitted after the other corrections)."""
    weight_lr: float = 0.003
    """Its Adam step size, in units of each layer's weight spread (`WeightCorrection`)."""
    compute_s: float | None = None
    """Wall-clock seconds the ``weights`` fine-tune may take (None: as many as the seconds of
    recording used, so ``--max-seconds`` bounds its compute as well as its data; issue 34
    item 5)."""
    weights_margin: float = 0.25
    """The ``weights`` fine-tune is kept only where it lowers the held-out tail's tip median
    by at least this fraction below the corrections alone. The tail shares the recording's
    motion, and a whole network fitted to the rest of the recording gains on it by that motion
    too: on the twin's never-seen setups, fine-tunes that lowered the tail by 7-21 % were worse
    on another recording of the day (``bench_transfer``, benchmarks/README.md), and the one
    that lowered it by 35 % (a new day of the user's fiber, ``bench_your_fiber``) was better
    there."""
    recovered_factor: float = 1.5
    """The day counts as recovered where the held-out tail is within this factor of the
    model's known-day figure (its ``edgefbg.metrics`` test median), issue 34's target for a
    new day after calibration; else calibrate says so, in its output and in the file's
    ``edgefbg.calibrated_on``, and ``infer`` warns while serving the file."""

    def __post_init__(self) -> None:
        if not 0.0 <= self.weights_margin < 1.0:
            raise ConfigError(f'weights_margin must be in [0, 1), got {self.weights_margin}')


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
        raise DatasetError('the calibration data have no consecutive samples to time them by')
    return float(np.median(d)) * 1e-9


def select_seconds(ds, max_seconds: float | None) -> tuple[np.ndarray, float]:
    """Indices of the first ``max_seconds`` of the recording (time order) and the seconds."""
    order = _time_order(ds)
    period = frame_period_s(ds)
    if max_seconds is not None:
        if not max_seconds > 0:
            raise ConfigError(f'--max-seconds must be positive, got {max_seconds}')
        order = order[:max(int(round(max_seconds / period)), 1)]
    return order, len(order) * period


@dataclass
class Frames:
    """Samples of the calibration recording in time order, and what a state model runs by.

    ``keys`` ``[N, 3]`` (sensor, setup, session) and ``stamp_ns`` cut the samples into the
    runs a model of the recent past steps through from zero states, as ``evaluate`` and the
    node do (`edgefbg_ros.runtime.runs`); ``reset_after_ms``: the model's (None: a model of
    one frame, each sample alone).
    """

    spectra: np.ndarray
    points: np.ndarray
    keys: np.ndarray
    stamp_ns: np.ndarray
    reset_after_ms: float | None = None

    def __len__(self) -> int:
        return len(self.spectra)

    def part(self, start: int, stop: int | None = None) -> Frames:
        """The samples ``start:stop``."""
        sl = slice(start, stop)
        return Frames(self.spectra[sl], self.points[sl], self.keys[sl], self.stamp_ns[sl],
                      self.reset_after_ms)


class CalibratedModel(nn.Module):
    """The frozen base graph with the corrections in place (any may be None).

    For a model of the recent past (`OnnxGraph.stateful`) :meth:`step` runs one frame per
    stream with its state; the input correction applies to every frame before the network,
    so the past the state carries is of corrected frames, as in the spliced file.
    """

    def __init__(self, graph: OnnxGraph, inp: InputCorrection | None,
                 frame: FrameCorrection | None, curvature: str | None,
                 layers: WeightCorrection | None = None):
        super().__init__()
        self.graph, self.inp, self.frame, self.curvature = graph, inp, frame, curvature
        self.layers = layers

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Marker positions ``[N, 21, 3]`` (m) of spectra ``x [N, 3, 125]``."""
        x = x if self.inp is None else self.inp(x)
        taps = {} if self.frame is None else {self.curvature: self.frame}
        return self.graph(x, taps, initializers=self._initializers())

    @property
    def stateful(self) -> bool:
        return self.graph.stateful

    def zero_states(self, n: int) -> dict[str, torch.Tensor]:
        return self.graph.zero_states(n)

    def step(self, x: torch.Tensor, states) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One frame of each stream: (points ``[n, 21, 3]`` m, the next states)."""
        x = x if self.inp is None else self.inp(x)
        taps = {} if self.frame is None else {self.curvature: self.frame}
        return self.graph.step(x, states, taps, initializers=self._initializers())

    def _initializers(self) -> dict[str, torch.Tensor] | None:
        return None if self.layers is None else self.layers.initializers()

    def penalty(self) -> torch.Tensor:
        """Sum of the corrections' distances from identity."""
        return sum((c.penalty() for c in (self.inp, self.frame, self.layers) if c is not None),
                   torch.zeros(()))


def predict_points(model: nn.Module, frames: Frames) -> np.ndarray:
    """``model``'s points ``[N, 21, 3]`` (m) of ``frames``.

    A model of one frame: batches of 512. A model of the recent past (an `OnnxGraph` or
    `CalibratedModel` with a state): every frame with the frames before it in its run, up to
    the past its state holds (`state_window`), stepped from zero states, many frames at once
    (`window_rows`). For the exporter's state (docs/design.md §4 ``state_past``: the features
    of that many past frames) that is the frame as ``evaluate`` and the node compute it along
    the whole run; a state that remembered further back would see a reset that many frames
    before.
    """
    if not getattr(model, 'stateful', False):
        with torch.no_grad():
            return torch.cat([model(torch.from_numpy(frames.spectra[k:k + 512]))
                              for k in range(0, len(frames), 512)]).numpy()
    past = state_window(model.graph if isinstance(model, CalibratedModel) else model)
    runs = recording_runs(frames.keys, frames.stamp_ns, frames.reset_after_ms)
    rows, scored = window_rows(runs, past, past + 1)
    x = torch.from_numpy(frames.spectra)
    out = np.full((len(frames), *frames.points.shape[1:]), np.nan, np.float32)
    with torch.no_grad():
        for k in range(0, len(rows), 512):
            r, keep = rows[k:k + 512], scored[k:k + 512]
            out[r[keep]] = step_rows(model, x, r)[torch.from_numpy(keep)].numpy()
    return out


def state_window(graph: OnnxGraph) -> int:
    """Past frames a state model's state holds: its states' first dimension (the largest)."""
    return max(shape[0] for shape in graph.state_shapes.values())


def window_rows(runs: list[np.ndarray], past: int, span: int) -> tuple[np.ndarray, np.ndarray]:
    """``(rows [C, past + span], scored [C, past + span])``: every frame of ``runs`` scored once.

    Each row is ``span`` consecutive frames of one run after the (up to) ``past`` frames
    before them in it, left-aligned (a run's first frames have fewer before them), -1 after
    its end; ``scored`` marks the ``span`` frames.
    """
    rows, scored = [], []
    for run in runs:
        for a in range(0, len(run), span):
            lead = min(past, a)
            seg = run[a - lead:a + span]
            row = np.full(past + span, -1, np.int64)
            row[:len(seg)] = seg
            mark = np.zeros(past + span, bool)
            mark[lead:len(seg)] = True
            rows.append(row)
            scored.append(mark)
    if not rows:
        return np.zeros((0, past + span), np.int64), np.zeros((0, past + span), bool)
    return np.stack(rows), np.stack(scored)


def step_rows(model, x: torch.Tensor, rows: np.ndarray | torch.Tensor) -> torch.Tensor:
    """Points ``[C, L, 21, 3]`` of the frames ``rows [C, L]`` of ``x``, rows from zero states.

    A -1 after a row's end runs frame 0, for the caller to mask out.
    """
    idx = torch.as_tensor(rows).clamp_min(0)
    states, pred = model.zero_states(len(idx)), []
    for t in range(idx.shape[1]):
        p, states = model.step(x[idx[:, t]], states)
        pred.append(p)
    return torch.stack(pred, 1)


def tip_median_mm(model: nn.Module, frames: Frames) -> float:
    """Median tip error (mm) of ``model`` on ``frames``."""
    pred = predict_points(model, frames)
    return float(np.nanmedian(np.linalg.norm(pred[:, -1] - frames.points[:, -1], axis=-1))
                 * 1e3)


def model_metadata(proto: onnx.ModelProto) -> dict[str, str]:
    """The ``edgefbg.*`` metadata of a model, without the prefix."""
    return {p.key.removeprefix(METADATA_PREFIX): p.value for p in proto.metadata_props
            if p.key.startswith(METADATA_PREFIX)}


@dataclass
class CalibrationResult:
    """What :func:`calibrate` fitted and measured (a correction not fitted is None)."""

    corrections: frozenset[Correction]
    seconds: float
    fit_samples: int
    holdout_samples: int
    before_mm: float
    """Held-out tail tip median of the base model."""
    after_mm: float
    """... of the adapted model."""
    best_step: int
    gap_samples: int = 0
    """Samples between the fit part and the tail, in neither (`CalibrationConfig.holdout_gap_s`).
    """
    batchnorm: dict[str, np.ndarray] | None = None
    """New BatchNorm statistics by initializer name (``bn``, where it helped)."""
    bn_tail_mm: float | None = None
    """Held-out tail tip median with the new BatchNorm statistics alone (``bn`` asked)."""
    gain: np.ndarray | None = None
    """Per-bin gain ``[125]`` (``input``)."""
    offset: np.ndarray | None = None
    """Per-bin offset in counts ``[125]`` (``input``)."""
    rotations: np.ndarray | None = None
    """``[K, 2, 2]`` station-curvature rotations (``frame``)."""
    frame_deg: tuple[float, float] | None = None
    """The frame rotation at the base and at the tip (degrees)."""
    curvature: str | None = field(default=None, repr=False)
    """Name of the tensor the rotations apply to."""
    head: dict[str, np.ndarray] | None = field(default=None, repr=False)
    """The last dense layer's new weights by initializer name (``head``, where it helped)."""
    head_best_step: int | None = None
    """Best step of the ``head`` stage (fitted after the others; 0: dropped)."""
    weights: dict[str, np.ndarray] | None = field(default=None, repr=False)
    """Every layer's fine-tuned weights by initializer name (``weights``, where it helped)."""
    weights_best_step: int | None = None
    """Best step of the ``weights`` fine-tune (fitted last; 0: dropped)."""
    weights_tail_mm: float | None = None
    """The held-out tail's tip median with the fine-tune's best step, kept or not."""
    weights_steps: int | None = None
    """Steps it ran within its compute budget."""
    fine_tune: str | None = None
    """What became of the ``weights`` fine-tune (None: not asked): kept, or not kept."""
    known_mm: float | None = None
    """The model's known-day figure: its ``edgefbg.metrics`` test tip median (None: none)."""
    recovered: bool | None = None
    """Whether the tail came within `CalibrationConfig.recovered_factor` of ``known_mm``
    (None: the file states no known-day figure)."""
    implausible_before: dict | None = None
    """The base model's held-out predictions that ``infer`` would refuse, per reason
    (`edgefbg_ros.evaluate.output_checks`)."""
    implausible_after: dict | None = None
    """... the adapted model's."""
    input_score: dict | None = None
    """The recording under the base model's input-distribution score (None: it has none)."""
    known_score: InputScore | None = field(default=None, repr=False)
    """That score with the recording's day added, for the adapted file."""

    @property
    def method(self) -> str:
        """The corrections kept, e.g. ``'bn+frame+input'`` (``'none'``: the base model)."""
        return corrections.describe(self.corrections) or 'none'

    def adapted(self, base: onnx.ModelProto) -> onnx.ModelProto:
        """``base`` with these corrections spliced into its graph."""
        return corrections.splice(base, initializers={**(self.batchnorm or {}),
                                                      **(self.head or {}),
                                                      **(self.weights or {})}, gain=self.gain,
                                  offset=self.offset, rotations=self.rotations,
                                  curvature=self.curvature)


def calibrate(base: onnx.ModelProto, ds, config: CalibrationConfig | None = None,
              progress: bool = True) -> CalibrationResult:
    """Fit the corrections of ``base`` on data set ``ds`` (spectra and mocap markers).

    ``bn`` is kept only where it lowers the held-out tail's error (it needs no markers
    itself, but alone it helped on two never-seen setups of three and hurt on the third:
    models/README.md), so every adapted file is checked against markers of its day.
    """
    cfg = config or CalibrationConfig()
    if not 0.0 < cfg.holdout < 1.0:
        raise ConfigError(f'holdout must be in (0, 1), got {cfg.holdout}')
    chosen = corrections.resolve(base, cfg.correction)
    idx, seconds = select_seconds(ds, cfg.max_seconds)
    spectra = np.asarray(ds.spectra, np.float32)[idx]
    points = np.asarray(ds.points, np.float32)[idx]
    whole = Frames(spectra, points, ds.recording_keys()[idx], np.asarray(ds.stamp_ns)[idx],
                   state_reset_ms(base))
    tail = int(round(len(idx) * (1.0 - cfg.holdout)))
    if tail < 10 or len(idx) - tail < 5:
        raise DatasetError(f'{len(idx)} calibration samples are too few (need >= 15); '
                           'record or allow more seconds')
    if not cfg.holdout_gap_s >= 0:
        raise ConfigError(f'holdout_gap_s must be >= 0, got {cfg.holdout_gap_s}')
    gap = min(int(round(cfg.holdout_gap_s * len(idx) / seconds)), tail // 10)
    n_fit = tail - gap
    held = whole.part(tail)
    for part, y in (('fitted part', points[:n_fit]), ('held-out tail', held.points)):
        if not np.isfinite(y[:, -1]).all(axis=-1).any():
            raise DatasetError(f"the recording's {part} has no mocap markers of the tip: "
                               'calibration fits and checks itself on them')
    graph = OnnxGraph(base).eval()
    before = tip_median_mm(graph, held)
    res = CalibrationResult(chosen, seconds, n_fit, len(idx) - tail, before, before, 0,
                            gap_samples=gap)
    meta = model_metadata(base)
    res.implausible_before = output_checks(predict_points(graph, held), None,
                                           meta)['implausible']
    score = InputScore.from_metadata(meta)
    if score is not None:
        res.input_score = score.summary(spectra)
        res.known_score = score.with_day(spectra)
    proto = base
    if Correction.BN in chosen:
        pick = np.unique(np.linspace(0, n_fit - 1, min(cfg.bn_samples, n_fit)).astype(int))
        stats = corrections.batchnorm_statistics(graph, spectra[pick])
        adapted = corrections.with_initializers(base, stats)
        adapted_graph = OnnxGraph(adapted).eval()
        res.bn_tail_mm = tip_median_mm(adapted_graph, held)
        if res.bn_tail_mm < before:
            res.batchnorm, proto, graph = stats, adapted, adapted_graph
            res.after_mm = res.bn_tail_mm
        else:
            res.corrections = chosen - {Correction.BN}
    graded = chosen - {Correction.BN}
    torch.manual_seed(cfg.seed)
    found = corrections.curvature_tensor(proto) if Correction.FRAME in chosen else None
    inp = (InputCorrection(float(spectra[:n_fit].std()), corrections.input_bin_scale(proto))
           if Correction.INPUT in chosen else None)
    frame = None if found is None else FrameCorrection(found[1])
    head = (WeightCorrection([corrections.head_layer(proto)], graph)
            if Correction.HEAD in chosen else None)
    weights = (WeightCorrection(corrections.weight_layers(proto), graph)
               if Correction.WEIGHTS in chosen else None)
    layers = head or weights
    model = CalibratedModel(graph, inp, frame, None if found is None else found[0], layers)
    fit = (whole.part(0, n_fit), held)
    if graded - {Correction.HEAD, Correction.WEIGHTS}:
        _train_only(model, (inp, frame))
        res.best_step, res.after_mm = _fit(model, *fit, res.after_mm, cfg, progress)
    if head is not None:
        _train_only(model, (head,))
        res.head_best_step, res.after_mm = _fit(model, *fit, res.after_mm, cfg, progress)
        if res.head_best_step == 0:
            head, res.corrections = None, res.corrections - {Correction.HEAD}
    res.known_mm = known_day_mm(meta)
    if weights is not None:
        # the fine-tune on top of the corrections, chosen against them on the tail
        _train_only(model, (weights,))
        corrected_mm = res.after_mm
        budget = seconds if cfg.compute_s is None else cfg.compute_s
        res.weights_best_step, res.after_mm, res.weights_steps = _fit(
            model, *fit, res.after_mm, cfg, progress, steps=cfg.weight_steps, lr=cfg.weight_lr,
            budget_s=budget, count=True)
        res.fine_tune = 'kept'
        if res.weights_best_step == 0:
            res.fine_tune = 'not kept: no step beat the tail'
        elif res.after_mm > (1.0 - cfg.weights_margin) * corrected_mm:
            res.fine_tune = (f'not kept: the tail {corrected_mm:.1f} -> {res.after_mm:.1f} mm, '
                             f'less than {100 * cfg.weights_margin:.0f} % lower')
            res.weights_tail_mm, res.after_mm = res.after_mm, corrected_mm
            with torch.no_grad():
                for d in weights.delta:
                    d.zero_()
        if res.fine_tune != 'kept':
            weights, res.corrections = None, res.corrections - {Correction.WEIGHTS}
        else:
            res.weights_tail_mm = res.after_mm

    if inp is not None:
        res.gain, res.offset = inp.arrays()
    if head is not None:
        res.head = head.arrays()
    if weights is not None:
        res.weights = weights.arrays()
    if frame is not None:
        with torch.no_grad():
            res.rotations = frame.rotations().numpy().astype(np.float32)
        res.frame_deg, res.curvature = frame.degrees(), found[0]
    res.implausible_after = output_checks(predict_points(model, held), None,
                                          meta)['implausible']
    if res.known_mm is not None:
        res.recovered = bool(res.after_mm <= cfg.recovered_factor * res.known_mm)
    return res


def known_day_mm(meta: dict[str, str]) -> float | None:
    """The tip median of a model's ``edgefbg.metrics`` (its card's test figure), or None."""
    try:
        value = float(json.loads(meta['metrics'])['tip_mm']['median'])
    except (KeyError, TypeError, ValueError):
        return None
    return value if np.isfinite(value) and value > 0 else None


def _train_only(model: CalibratedModel, parts: tuple[nn.Module | None, ...]) -> None:
    """Make only the corrections ``parts`` trainable."""
    keep = {id(p) for m in parts if m is not None for p in m.parameters()}
    for p in model.parameters():
        p.requires_grad_(id(p) in keep)


def _batches(model: CalibratedModel, part: Frames, cfg: CalibrationConfig):
    """The fit's batches: ``draw()`` -> (points, markers, mask) of ``cfg.batch`` frames.

    A model of one frame: frames drawn at random. A model of the recent past: chunks of
    consecutive frames of the fit part's runs (`edgefbg_ros.learn.sequences.chunk_index`),
    each stepped from zero states, as training ran it (`temporal`), ``cfg.batch`` frames in
    all; a chunk is as long as the state's past plus the current frame, so its last frame
    sees the whole window the node's state holds.
    """
    x, y = torch.from_numpy(part.spectra), torch.from_numpy(part.points)
    mask = torch.isfinite(y)
    y = torch.nan_to_num(y)
    gen = torch.Generator().manual_seed(cfg.seed)
    if not model.stateful:
        def draw():
            b = torch.randint(0, len(x), (min(cfg.batch, len(x)),), generator=gen)
            return model(x[b]), y[b], mask[b]
        return draw
    length = state_window(model.graph) + 1
    runs = recording_runs(part.keys, part.stamp_ns, part.reset_after_ms)
    rows = torch.from_numpy(chunk_index(runs, length, np.random.default_rng(cfg.seed)))
    per_step = min(len(rows), -(-cfg.batch // length))

    def draw_chunks():
        chunk = rows[torch.randint(0, len(rows), (per_step,), generator=gen)]   # [B, L]
        idx = chunk.clamp_min(0)
        keep = mask[idx] & (chunk >= 0)[:, :, None, None]    # padding after a run's end
        return step_rows(model, x, chunk), y[idx], keep
    return draw_chunks


def _fit(model: CalibratedModel, part: Frames, held: Frames, start_mm: float,
         cfg: CalibrationConfig, progress: bool, steps: int | None = None,
         lr: float | None = None, budget_s: float | None = None, count: bool = False) -> tuple:
    """Adam on ``part``'s markers; keeps the step with the best tail ``held`` (step 0 too).

    ``steps``/``lr``: the stage's (default the config's); ``budget_s``: stop after this many
    wall-clock seconds (the tail is evaluated at the last step run). Returns (best step, its
    tail tip median), and the steps run where ``count``.
    """
    steps = cfg.steps if steps is None else steps
    deadline = None if budget_s is None else time.perf_counter() + budget_s
    draw = _batches(model, part, cfg)
    params = [p for p in model.parameters() if p.requires_grad]
    best, best_step, best_state = start_mm, 0, _state(model)
    opt = torch.optim.Adam(params, lr=cfg.lr if lr is None else lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=steps)
    bar = tqdm(range(1, steps + 1), desc='calibrate', unit='step', disable=not progress)
    ran = 0
    for step in bar:
        pred, y, mask = draw()
        diff = (pred - y) * 1e3 * mask
        loss = F.huber_loss(diff, torch.zeros_like(diff), delta=1.0) + cfg.l2 * model.penalty()
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        ran = step
        late = deadline is not None and time.perf_counter() > deadline
        if step % cfg.eval_every == 0 or step == steps or late:
            tip = tip_median_mm(model, held)
            if tip < best:
                best, best_step, best_state = tip, step, _state(model)
            bar.set_postfix(loss=f'{loss.item():.3f}', tail_mm=f'{tip:.1f}')
        if late:
            break
    model.load_state_dict(best_state, strict=False)
    return (best_step, best, ran) if count else (best_step, best)


def _state(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.clone() for k, v in model.state_dict().items() if not k.startswith('graph.')}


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
    try:
        base = onnx.load(str(model_path))
    except Exception as exc:  # protobuf's DecodeError, a truncated file
        raise ModelContractError(f'{model_path}: not a readable ONNX model '
                                 f'({type(exc).__name__})') from None
    names = [i.name for i in base.graph.input]
    if (not names or names[0] != MODEL_INPUT
            or not all(n.startswith(MODEL_STATE_PREFIX) for n in names[1:])):
        raise ModelContractError(f"{model_path}: expected the input '{MODEL_INPUT}' and "
                                 f"recurrent states '{MODEL_STATE_PREFIX}*' only, found "
                                 f'{names} (docs/design.md §4)')
    result = calibrate(base, ds, cfg, progress)
    out = result.adapted(base)
    meta = {p.key: p.value for p in out.metadata_props}
    fitted = {'batchnorm_layers': (None if result.batchnorm is None
                                   else len(result.batchnorm) // 2),
              'input': 'gain+offset per bin' if result.gain is not None else None,
              'head': None if result.head is None else sorted(result.head),
              'weights': None if result.weights is None else len(result.weights),
              'frame_deg': (None if result.frame_deg is None
                            else {'base': round(result.frame_deg[0], 3),
                                  'tip': round(result.frame_deg[1], 3)})}
    meta[METADATA_PREFIX + 'calibrated_on'] = json.dumps({
        'data': data_id, 'hash': ds.hash, 'seconds': round(result.seconds, 3),
        'fit_samples': result.fit_samples, 'holdout_samples': result.holdout_samples,
        'holdout_gap_samples': result.gap_samples,
        'holdout_tip_median_mm': {
            'before': round(result.before_mm, 3), 'after': round(result.after_mm, 3),
            'bn_alone': None if result.bn_tail_mm is None else round(result.bn_tail_mm, 3),
            'fine_tune': (None if result.weights_tail_mm is None
                          else round(result.weights_tail_mm, 3))},
        'best_step': result.best_step, 'head_best_step': result.head_best_step,
        'weights_best_step': result.weights_best_step, 'weights_steps': result.weights_steps,
        'fine_tune': result.fine_tune,
        'method': result.method, 'fitted': fitted,
        'known_day_tip_median_mm': (None if result.known_mm is None
                                    else round(result.known_mm, 3)),
        'recovered': result.recovered,
        'holdout_implausible': {'before': result.implausible_before,
                                'after': result.implausible_after},
        'input_score': result.input_score,
        'config': asdict(cfg)}, separators=(',', ':'))
    if result.known_score is not None:
        meta[METADATA_PREFIX + INPUT_SCORE_KEY] = result.known_score.to_json()
    meta[METADATA_PREFIX + 'base_model'] = model_id(model_path)
    del out.metadata_props[:]
    for k, v in meta.items():
        out.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(out)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(out, str(out_path))
    return result
