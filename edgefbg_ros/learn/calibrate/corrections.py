"""The corrections `edgefbg calibrate` fits for a new day, and how they enter the ONNX graph.

A new setup (fiber re-routed, connectors re-mated: docs/design.md §5) changes, on the twin,
each grating line's height (polarization state of lead fiber and connector, connector loss),
the continuum (back-reflection), slightly the wavelength calibration, and the fiber's twist
in its tube: a base twist (s.d. 15°) and a uniform twist rate (s.d. 30°/m), physics §1d. The
twist rotates the bend direction each plane's gratings read (``sim.optics.plane_curvature``):
the spectra see the curvature in the fiber's material frame, the markers move in the Bishop
frame, and which rotation links them is a property of the day that no spectrum shows.

- ``bn`` (spectra only, no mocap): every BatchNormalization of the network normalizes with
  the statistics of the new day's spectra instead of the training ones (AdaBN, Li et al.
  2016, "Revisiting Batch Normalization for Practical Domain Adaptation"); one pass over the
  recording, in which each layer sees the already adapted layers before it.
- ``input``: a per-bin gain and offset in front of the network (250 numbers): a line's height
  change is a gain on its bins, the continuum an offset, a sub-bin line shift mostly a
  gain/offset pattern across its flanks. Each bin's two numbers are in the units of the
  model's own input scaling (`input_bin_scale`), so one optimizer step moves what the network
  sees by the same amount in every bin and for either scaling kind: a whitening model
  (``zscore_multi``) is tens to hundreds of times more sensitive to a count than a z-scored
  one, and steps sized for the latter left a whitening CNN (``multi_scratch``, 2026-12-18) at
  its uncalibrated error (best step 0 on most new setups); in these units it calibrates
  about as well as the z-scored model did (b007ac4; benchmarks/bench_transfer.py,
  docs/experiments/).
  On a *linear* whitening model the raw-count steps converge faster (a convex fit); the
  network's nonlinearity is what the smaller steps are for.
- ``frame`` (models that predict Bishop curvature at K stations, target scaling
  ``curvature_bishop``): the station curvature at u in [0, 1] (base to tip) is rotated by
  ``θ(u) = θ0 + θ1 u`` before the integrator, what a base twist and a uniform twist rate do
  (2 numbers).

- ``head``: the network's last dense layer (the last Gemm: for curvature models the map
  from features to the station curvature) re-trained, its weights pulled toward the
  shipped ones: "the last layers" of issue 13, for what the day changes that neither a
  per-bin input correction nor a rotation expresses. Fitted after the others, kept only
  where it lowers the held-out tail; not in ``auto``: on never-seen setups at 30 s adding it
  tied the calibration without it (no significant difference, Tukey;
  benchmarks/bench_transfer.py, models/README.md).

- ``weights``: a short fine-tune of every layer of the network (each Conv, Gemm and MatMul
  with stored weights, `weight_layers`; not the input scaling), the weights pulled toward
  the shipped ones (L2-SP: Li, Grandvalet & Davoine 2018, "Explicit Inductive Bias for
  Transfer Learning with Convolutional Networks"), within the compute budget
  `calibrate.CalibrationConfig.compute_s`: for a day that changed more than a per-bin
  correction and a rotation express (issue 34 item 5: a fiber's own third lab day, where a
  plain fine-tune on its 30 s recovered what the corrections could not). Fitted last, kept
  only where it lowers the held-out tail by ``CalibrationConfig.weights_margin`` (a quarter)
  below the other corrections: on never-seen setups of the twin, fine-tunes that lowered the
  tail by less raised the error on another recording of the day (benchmarks/README.md,
  `bench_transfer`), while the one that recovered a fiber's third day lowered it by more.

``input``, ``frame``, ``head`` and ``weights`` start at identity and are fitted through the
graph on the recording's markers (`calibrate.calibrate`); `splice` writes them into a copy of
the model's graph, so the adapted file needs nothing but onnxruntime.
"""

from __future__ import annotations

from collections.abc import Iterable
from enum import Enum

import numpy as np
import onnx
import torch
from onnx import helper, numpy_helper
from torch import nn

from edgefbg_ros.contract import BINS, MODEL_INPUT, MODEL_OUTPUT
from edgefbg_ros.errors import ConfigError, ModelContractError
from edgefbg_ros.learn.calibrate.onnx_graph import OnnxGraph
from edgefbg_ros.learn.graph_layers import SIGMA_PREFIX, head_layer
from edgefbg_ros.learn.init_source import exported_input_scaling

CURVATURE_EINSUM = 'mk,nkc->nmc'
"""Equation of the exported `integrator.CurvatureDecoder` step that interpolates the
station curvature ``[N, K, 2]`` (its second input) to the integration segments."""
AUTO = 'auto'
"""``input``, ``frame`` where the model supports it, and ``weights`` (a fine-tune of every
layer, kept only where it beats the others on the held-out tail by
``CalibrationConfig.weights_margin``). Not ``bn``: on never-seen setups
with 30 s (benchmarks/bench_transfer.py) ``bn+frame+input`` tied ``frame+input`` (no
significant difference), and where ``bn`` was kept the markers' fit could no longer improve
on it (on one setup it ended worse than without ``bn``). Not ``head``: ``weights`` includes
it."""
MIN_RECOMMENDED_S = 15.0
"""Below this many seconds of recording a calibration was worse than none on the twin (5 s
ended above the uncalibrated error, and its 1-s held-out tail could not tell;
benchmarks/bench_transfer.py measures it, ``--lengths``)."""


class Correction(str, Enum):
    """One correction (module docstring); `parse` reads ``auto`` or ``a+b`` lists."""

    BN = 'bn'
    INPUT = 'input'
    FRAME = 'frame'
    HEAD = 'head'
    WEIGHTS = 'weights'

    @staticmethod
    def parse(text: str) -> frozenset[Correction] | None:
        """``'frame+input'`` -> the set; ``'auto'`` -> None (`resolve` picks)."""
        if text == AUTO:
            return None
        names = [t.strip() for t in str(text).split('+')]
        valid = [c.value for c in Correction]
        bad = [n for n in names if n not in valid]
        if bad or not names:
            raise ConfigError(f"unknown correction {text!r}: give '{AUTO}' or a '+'-joined "
                              f'list of {valid}')
        return frozenset(Correction(n) for n in names)


def describe(corrections: Iterable[Correction]) -> str:
    """``'bn+frame+input'``: a set in a fixed order."""
    return '+'.join(c.value for c in Correction if c in set(corrections))


FOLDED_PREFIX = 'onnx::'
"""How torch's exporter names a constant it folded from an expression, not a parameter."""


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


def weight_layers(proto: onnx.ModelProto) -> list[tuple[str, str | None]]:
    """(weight, bias or None) initializer names of every Conv, Gemm and MatMul of the network.

    Those whose weight is stored in the file, in graph order, up to the network's head (the
    last Gemm, `head_layer`, where it has one): what follows it is the target scaling's fixed
    geometry (the station-to-marker integration of ``curvature_bishop``, docs/design.md §4),
    not a learned layer. The input scaling's matrix (``scale_in.*``) is the ``input``
    correction's business and left out, and so is a constant the exporter folded from an
    expression (named ``onnx::*``, such as a model of the recent past's filter taps, docs/design.md
    §4, which reach the graph in several folds): changing one fold alone is no layer's change.
    """
    inits = {i.name for i in proto.graph.initializer}
    out = []
    for node in proto.graph.node:
        if (node.op_type in ('Conv', 'Gemm', 'MatMul') and len(node.input) > 1
                and node.input[1] in inits and not node.input[1].startswith('scale_in')
                and not node.input[1].startswith(FOLDED_PREFIX)
                and not node.name.startswith(SIGMA_PREFIX)):
            ins = list(node.input)
            bias = ins[2] if node.op_type != 'MatMul' and len(ins) > 2 and ins[2] in inits \
                else None
            out.append((ins[1], bias))
    head = head_layer(proto)
    return out[:out.index(head) + 1] if head in out else out


def has_batchnorm(proto: onnx.ModelProto) -> bool:
    """Whether the graph has a BatchNormalization node to adapt."""
    return any(n.op_type == 'BatchNormalization' for n in proto.graph.node)


def resolve(proto: onnx.ModelProto, spec: str) -> frozenset[Correction]:
    """The corrections ``spec`` names for ``proto`` (``auto``: see `AUTO`)."""
    able = {Correction.INPUT}
    if curvature_tensor(proto) is not None:
        able.add(Correction.FRAME)
    if has_batchnorm(proto):
        able.add(Correction.BN)
    if head_layer(proto) is not None:
        able.add(Correction.HEAD)
    if weight_layers(proto):
        able.add(Correction.WEIGHTS)
    wanted = Correction.parse(spec)
    if wanted is None:
        return frozenset(able - {Correction.BN, Correction.HEAD})
    if Correction.FRAME in wanted - able:
        raise ConfigError("correction 'frame' needs a model that predicts curvature along the "
                          'fiber (target scaling curvature_bishop); this one does not')
    if Correction.BN in wanted - able:
        raise ConfigError("correction 'bn' needs a model with BatchNormalization layers; this "
                          'one has none')
    if Correction.HEAD in wanted - able:
        raise ConfigError("correction 'head' needs a model whose last dense layer is a Gemm "
                          'with stored weights; this one has none')
    if Correction.WEIGHTS in wanted - able:
        raise ConfigError("correction 'weights' needs a model with stored layer weights; this "
                          'one has none')
    if {Correction.HEAD, Correction.WEIGHTS} <= wanted:
        raise ConfigError("give 'head' or 'weights', not both: 'weights' fine-tunes the head "
                          'with every other layer')
    return wanted


def input_bin_scale(proto: onnx.ModelProto) -> np.ndarray | None:
    """Counts per unit of the network's scaled input, per bin ``[125]``, or None.

    For the graph's input scaling ``z = W (x - μ)`` (`scaling.InputScaling`) a change of ``d``
    counts in bin b moves ``z`` by ``d ||W[:, b]||``; this is ``1 / ||W[:, b]||``: the
    training spectra's standard deviation in every bin for ``zscore1d``, each bin's whitened
    spread for ``zscore_multi``. None for a graph without the exporter's ``scale_in``.
    """
    scaling = exported_input_scaling(proto)
    if scaling is None:
        return None
    return 1.0 / np.maximum(np.linalg.norm(scaling.matrix, axis=0), np.finfo(np.float64).tiny)


class InputCorrection(nn.Module):
    """``x exp(g c) + o e`` per wavelength bin, identity at the start.

    ``e`` [125]: counts per unit of the model's scaled input (`input_bin_scale`; ``scale``
    in every bin where the graph does not say); ``c = e / scale``, so a log gain step moves
    the scaled input by ``x / scale`` in every bin, what it does for a z-scored model.
    ``scale``: the overall standard deviation of the day's spectra (counts).
    """

    def __init__(self, scale: float, bin_scale: np.ndarray | None = None):
        super().__init__()
        self.log_gain = nn.Parameter(torch.zeros(BINS))
        self.offset = nn.Parameter(torch.zeros(BINS))
        e = np.full(BINS, float(scale)) if bin_scale is None else np.asarray(bin_scale)
        self.register_buffer('offset_unit', torch.as_tensor(e, dtype=torch.float32))
        self.register_buffer('gain_unit', torch.as_tensor(e / float(scale), dtype=torch.float32))

    def _gain(self) -> torch.Tensor:
        return torch.exp(self.log_gain * self.gain_unit)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Corrected counts, same shape as ``x`` ``[N, 3, 125]``."""
        return x * self._gain() + self.offset * self.offset_unit

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """(gain, offset in counts), float32 ``[125]`` each."""
        with torch.no_grad():
            return (self._gain().numpy().astype(np.float32),
                    (self.offset * self.offset_unit).numpy().astype(np.float32))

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


class WeightCorrection(nn.Module):
    """A change of some layers' weights, in units of each layer's weight spread (zero at first).

    ``layers``: (weight, bias or None) initializer names. ``weight + delta * spread`` (and the
    bias in its weight's spread): with Adam's step in those units, one step moves every weight
    by about ``lr`` of its layer's typical weight, whatever its fan-in. The last dense layer
    alone is ``head``; every layer, ``weights`` (module docstring).
    """

    def __init__(self, layers, graph: OnnxGraph):
        super().__init__()
        self.names, spreads = [], []
        for weight, bias in layers:
            spread = float(graph.initializer(weight).detach().std())
            for name in (weight, bias):
                if name is not None:
                    self.names.append(name)
                    spreads.append(spread)
        self.spreads = spreads
        for k, n in enumerate(self.names):
            self.register_buffer(f'base_{k}', graph.initializer(n).detach().clone())
        self.delta = nn.ParameterList(nn.Parameter(torch.zeros_like(getattr(self, f'base_{k}')))
                                      for k in range(len(self.names)))

    def initializers(self) -> dict[str, torch.Tensor]:
        """Initializer name -> its corrected value."""
        return {n: getattr(self, f'base_{k}') + d * self.spreads[k]
                for k, (n, d) in enumerate(zip(self.names, self.delta))}

    def penalty(self) -> torch.Tensor:
        """Sum of the squared changes, in units of the weights' spread."""
        return sum((d.square().sum() for d in self.delta), torch.zeros(()))

    def arrays(self) -> dict[str, np.ndarray]:
        """Initializer name -> corrected value (float32), for `with_initializers`."""
        with torch.no_grad():
            return {n: v.numpy().astype(np.float32) for n, v in self.initializers().items()}


def batchnorm_statistics(graph: OnnxGraph, spectra: np.ndarray) -> dict[str, np.ndarray]:
    """AdaBN: initializer name -> the new day's BatchNorm mean / variance (float32).

    One pass of ``spectra [N, 3, 125]`` through the model's ``graph`` as a single batch, each
    layer normalized with the statistics of its input over it (so later layers see adapted
    earlier ones).
    """
    if len(spectra) < 2:
        raise ValueError('BatchNorm statistics need at least two spectra')
    stats: dict[str, torch.Tensor] = {}
    with torch.no_grad():
        graph(torch.from_numpy(np.asarray(spectra, np.float32)), batch_statistics=stats)
    return {k: v.numpy().astype(np.float32) for k, v in stats.items()}


def with_initializers(proto: onnx.ModelProto, values: dict[str, np.ndarray]
                      ) -> onnx.ModelProto:
    """A copy of ``proto`` whose initializers named in ``values`` hold those arrays."""
    model = onnx.ModelProto()
    model.CopyFrom(proto)
    inits = {i.name: i for i in model.graph.initializer}
    for name, value in values.items():
        old = numpy_helper.to_array(inits[name])
        if old.shape != value.shape:
            raise ValueError(f'initializer {name}: shape {value.shape}, expected {old.shape}')
        inits[name].CopyFrom(numpy_helper.from_array(value.astype(old.dtype), name))
    return model


def _rewire(nodes: Iterable[onnx.NodeProto], old: str, new: str) -> None:
    """Make every node that reads tensor ``old`` read ``new``."""
    for node in nodes:
        node.input[:] = [new if i == old else i for i in node.input]


def splice(base: onnx.ModelProto, *, initializers: dict[str, np.ndarray] | None = None,
           gain: np.ndarray | None = None, offset: np.ndarray | None = None,
           rotations: np.ndarray | None = None, curvature: str | None = None
           ) -> onnx.ModelProto:
    """``base`` with the given corrections inside its graph.

    ``initializers``: new values by name (BatchNorm statistics from `batchnorm_statistics`,
    the head's weights); ``gain``/``offset``:
    ``spectra * gain + offset`` (per bin) in front; ``rotations`` ``[K, 2, 2]``: an Einsum
    rotating the station curvature ``curvature`` right after the node that computes it.
    """
    if base.graph.output[0].name != MODEL_OUTPUT:
        raise ModelContractError(f"the base model's output is {base.graph.output[0].name!r}, not "
                                 f"'{MODEL_OUTPUT}'")
    model = with_initializers(base, initializers or {})
    g = model.graph
    nodes = list(g.node)
    if rotations is not None:
        rotated = 'calibrate/rotated_curvature'
        _rewire(nodes, curvature, rotated)
        g.initializer.append(numpy_helper.from_array(rotations.astype(np.float32),
                                                     'calibrate/rotations'))
        at = next(k for k, n in enumerate(nodes) if curvature in n.output) + 1
        nodes.insert(at, helper.make_node('Einsum', ['calibrate/rotations', curvature],
                                          [rotated], equation='kcd,nkd->nkc',
                                          name='calibrate/Rotate'))
    if gain is not None:
        inner = 'calibrate/corrected_spectra'
        _rewire(nodes, MODEL_INPUT, inner)
        g.initializer.extend([
            numpy_helper.from_array(gain.astype(np.float32), 'calibrate/gain'),
            numpy_helper.from_array(offset.astype(np.float32), 'calibrate/offset')])
        nodes = [helper.make_node('Mul', [MODEL_INPUT, 'calibrate/gain'], ['calibrate/scaled'],
                                  name='calibrate/Mul'),
                 helper.make_node('Add', ['calibrate/scaled', 'calibrate/offset'], [inner],
                                  name='calibrate/Add')] + nodes
    del g.node[:]
    g.node.extend(nodes)
    return model
