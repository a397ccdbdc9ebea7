"""Day calibration: adapt a shipped model to a new setup from a short recording with mocap.

A new setup (fiber re-routed, connectors re-mated: docs/design.md §5) changes, on the twin,
mostly each grating line's height (polarization state of lead fiber and connector, connector
loss), the continuum (back-reflection) and, slightly, the wavelength calibration; the physical
fiber and so the map from line pattern to shape stay. The simplest robust correction undoes
that at the input: a per-bin gain and offset in front of the frozen network,
``x' = x * exp(g) + o * scale`` (250 numbers, identity at the start), fitted by gradient
descent through the frozen graph on the recording's markers, with an L2 pull toward identity.
A line's height change is a gain on its bins, the continuum an offset, a sub-bin line shift
mostly a gain/offset pattern across its flanks.

The ONNX file is self-describing, so no training run is needed: `OnnxGraph` executes the
model's own ONNX graph with torch operators (initializers as frozen buffers), which gives
gradients through any exported architecture built from the operators in ``_OPS``
(``onnx2torch`` does this too but requires torchvision, which pins torch). The adapted model
is the base graph with the correction spliced in front (`splice_correction`), with the
docs/design.md §4 metadata ``edgefbg.calibrated_on`` and ``edgefbg.base_model`` added.

The recording is split in time: the first ``1 - holdout`` part fits, the tail reports the
before/after error and picks the best step (early stopping on held-out data of the new day).

Measured (benchmarks/bench_transfer.py, twin setup 2, never seen by the shipped models,
test on another recording of it): the shipped CNN goes from 203 mm tip median to 78 mm
with 30 s (60 steps of 16), 59 mm with 60 s; 240 steps take the calibration recording's
own tail to 19 mm but the other recording only to 86 mm: the tail shares its recording's
shapes and nuisances, so it flatters, and the correction learns part of the session. A
stronger pull (``l2=1``, 120 steps) gives 59 mm at 30 s. The classical method fitted on the
same 30 s gets 14 mm: a per-bin input correction does not undo what a new setup changes for
models trained on two setups (the twist of the fiber in its tube rotates the bend
directions, which no per-bin map can express).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import helper, numpy_helper
from torch import nn
from tqdm import tqdm

from edgefbg_ros.contract import BINS, METADATA_PREFIX, MODEL_INPUT, MODEL_OUTPUT

_DTYPES = {1: torch.float32, 6: torch.int32, 7: torch.int64, 9: torch.bool, 11: torch.float64}


def _attrs(node) -> dict:
    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _ints(t) -> list[int]:
    return [int(v) for v in t.reshape(-1).tolist()]


def _pad(x, pads, value=None, axes=None, *, mode=b'constant'):
    if axes is not None or mode not in (b'constant', 'constant'):
        raise ValueError('Pad with axes or a non-constant mode is not supported')
    p = _ints(pads)
    r = len(p) // 2
    torch_pads = [v for d in reversed(range(r)) for v in (p[d], p[d + r])]
    return F.pad(x, torch_pads, value=0.0 if value is None else float(value))


def _slice(x, starts, ends, axes=None, steps=None):
    axes = range(len(starts)) if axes is None else _ints(axes)
    steps = [1] * len(starts) if steps is None else _ints(steps)
    for a, s, e, st in zip(axes, _ints(starts), _ints(ends), steps):
        keep = list(range(x.shape[a]))[slice(s, e, st)]
        x = torch.index_select(x, a, torch.tensor(keep, dtype=torch.int64))
    return x


def _conv(x, w, b=None, *, dilations=(1,), group=1, pads=None, strides=(1,),
          auto_pad=b'NOTSET', **_):
    rank = w.dim() - 2
    dilations, strides = list(dilations), list(strides)
    if auto_pad in (b'SAME_UPPER', b'SAME_LOWER', 'SAME_UPPER', 'SAME_LOWER'):
        pads = [0] * (2 * rank)
        for d in range(rank):
            size, k = x.shape[2 + d], w.shape[2 + d]
            out = -(-size // strides[d])
            total = max((out - 1) * strides[d] + (k - 1) * dilations[d] + 1 - size, 0)
            low = total // 2 if auto_pad in (b'SAME_UPPER', 'SAME_UPPER') else total - total // 2
            pads[d], pads[d + rank] = low, total - low
    pads = [0] * (2 * rank) if pads is None else list(pads)
    if pads[:rank] != pads[rank:]:
        x = F.pad(x, [v for d in reversed(range(rank)) for v in (pads[d], pads[d + rank])])
        pads = [0] * (2 * rank)
    conv = (F.conv1d, F.conv2d)[rank - 1]
    return conv(x, w, b, stride=strides, padding=pads[:rank], dilation=dilations,
                groups=group)


def _maxpool(x, *, kernel_shape, strides=None, pads=None, ceil_mode=0, **_):
    rank = len(kernel_shape)
    pool = (F.max_pool1d, F.max_pool2d)[rank - 1]
    pads = [0] * (2 * rank) if pads is None else list(pads)
    return pool(x, list(kernel_shape), list(strides or kernel_shape), padding=pads[:rank],
                ceil_mode=bool(ceil_mode))


def _gemm(a, b, c=None, *, alpha=1.0, beta=1.0, transA=0, transB=0):  # noqa: N803
    y = alpha * ((a.T if transA else a) @ (b.T if transB else b))
    return y if c is None else y + beta * c


def _reshape(x, shape, *, allowzero=0):
    s = _ints(shape)
    s = [x.shape[i] if v == 0 and not allowzero else v for i, v in enumerate(s)]
    return x.reshape(s)


def _reduce_sum(x, axes=None, *, keepdims=1, noop_with_empty_axes=0):
    if axes is None or not len(_ints(axes)):
        return x if noop_with_empty_axes else x.sum().reshape([1] * x.dim() if keepdims else [])
    return x.sum(dim=tuple(_ints(axes)), keepdim=bool(keepdims))


def _einsum(*xs, equation):
    return torch.einsum(equation.decode() if isinstance(equation, bytes) else equation, *xs)


def _cumsum(x, axis, *, exclusive=0, reverse=0):
    if exclusive or reverse:
        raise ValueError('CumSum with exclusive/reverse is not supported')
    return torch.cumsum(x, int(axis))


_OPS = {
    'Add': lambda a, b: a + b, 'Sub': lambda a, b: a - b, 'Mul': lambda a, b: a * b,
    'Div': lambda a, b: a / b, 'MatMul': torch.matmul, 'Sigmoid': torch.sigmoid,
    'Relu': torch.relu, 'Tanh': torch.tanh, 'Exp': torch.exp, 'Neg': torch.neg,
    'Identity': lambda x: x, 'Sqrt': torch.sqrt,
    'Conv': _conv, 'MaxPool': _maxpool, 'Gemm': _gemm, 'Pad': _pad, 'Slice': _slice,
    'Reshape': _reshape, 'CumSum': _cumsum, 'ReduceSum': _reduce_sum, 'Einsum': _einsum,
    'Sin': torch.sin, 'Cos': torch.cos, 'Less': torch.lt, 'Equal': torch.eq,
    'Where': torch.where,
    'Expand': lambda x, shape: x.expand(torch.broadcast_shapes(x.shape, tuple(_ints(shape)))),
    'BatchNormalization': lambda x, w, b, m, v, *, epsilon=1e-5, **_: F.batch_norm(
        x, m, v, w, b, training=False, eps=epsilon),
    'Flatten': lambda x, *, axis=1: x.reshape(int(np.prod(x.shape[:axis])), -1),
    'Transpose': lambda x, *, perm=None: x.permute(*(perm or reversed(range(x.dim())))),
    'Concat': lambda *xs, axis: torch.cat(xs, dim=axis),
    'Cast': lambda x, *, to, **_: x.to(_DTYPES[to]),
    'ConstantOfShape': lambda s, *, value=None: torch.full(
        _ints(s), 0.0 if value is None else numpy_helper.to_array(value).item(),
        dtype=torch.float32 if value is None else _DTYPES[value.data_type]),
    'Unsqueeze': lambda x, axes: x.reshape(_unsqueezed(x.shape, _ints(axes))),
    'Squeeze': lambda x, axes=None: (x.squeeze() if axes is None
                                     else x.squeeze(tuple(_ints(axes)))),
    'Shape': lambda x, **_: torch.tensor(x.shape, dtype=torch.int64),
    'Gather': lambda x, i, *, axis=0: torch.index_select(x, axis, i.reshape(-1)).reshape(
        x.shape[:axis] + i.shape + x.shape[axis + 1:]),
}


def _unsqueezed(shape, axes):
    out = list(shape)
    for a in sorted(a % (len(shape) + len(axes)) for a in axes):
        out.insert(a, 1)
    return out


class OnnxGraph(nn.Module):
    """The ONNX model's graph as a torch module (frozen initializers, eval semantics)."""

    def __init__(self, proto: onnx.ModelProto):
        super().__init__()
        g = proto.graph
        unknown = sorted({n.op_type for n in g.node} - set(_OPS) - {'Constant'})
        if unknown:
            raise ValueError(f'the model uses ONNX operators calibrate cannot run: {unknown}')
        self.consts: dict[str, torch.Tensor] = {}
        for i, init in enumerate(g.initializer):
            name = f'init_{i}'
            self.register_buffer(name, torch.from_numpy(numpy_helper.to_array(init).copy()))
            self.consts[init.name] = name
        self.nodes = [(n.op_type, list(n.input), list(n.output), _attrs(n)) for n in g.node]
        self.input_name = g.input[0].name
        self.output_name = g.output[0].name

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Run the graph on ``x``; returns its first output."""
        env = {k: getattr(self, v) for k, v in self.consts.items()}
        env[self.input_name] = x
        for op, ins, outs, attrs in self.nodes:
            if op == 'Constant':
                env[outs[0]] = torch.from_numpy(numpy_helper.to_array(attrs['value']).copy())
                continue
            args = [env[i] if i else None for i in ins]
            while args and args[-1] is None:
                args.pop()
            env[outs[0]] = _OPS[op](*args, **attrs)
        return env[self.output_name]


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


@dataclass
class CalibrationConfig:
    """Settings of :func:`calibrate`; defaults documented per field."""

    max_seconds: float | None = None
    """Use at most the first this many seconds of the recording (None: all of it)."""
    holdout: float = 0.2
    """Tail fraction of the (time-ordered) recording held out for the before/after line and
    the choice of the best step."""
    steps: int = 300
    """Optimizer steps (Adam)."""
    batch: int = 64
    lr: float = 0.05
    """Adam step size; on the twin's setup 2 with the shipped CNN, 80 steps x 32 took the
    held-out tail from 290 to 24 mm (lr 0.01 needs several times more steps)."""
    l2: float = 1e-3
    """Pull toward identity: ``l2 * (|log_gain|² + |offset|²)`` added to the loss (mm²)."""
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


def _tip_median_mm(model: nn.Module, spectra: np.ndarray, points: np.ndarray) -> float:
    with torch.no_grad():
        pred = torch.cat([model(torch.from_numpy(spectra[k:k + 512]))
                          for k in range(0, len(spectra), 512)]).numpy()
    err = np.linalg.norm(pred[:, -1] - points[:, -1], axis=-1) * 1e3
    return float(np.nanmedian(err))


@dataclass
class CalibrationResult:
    """What :func:`calibrate` fitted and measured."""

    gain: np.ndarray
    offset: np.ndarray
    seconds: float
    fit_samples: int
    holdout_samples: int
    before_mm: float
    after_mm: float
    best_step: int


def calibrate(base: onnx.ModelProto, ds, config: CalibrationConfig | None = None,
              progress: bool = True) -> CalibrationResult:
    """Fit the input correction of ``base`` on data set ``ds`` (spectra and mocap markers)."""
    cfg = config or CalibrationConfig()
    if not 0.0 < cfg.holdout < 1.0:
        raise ValueError(f'holdout must be in (0, 1), got {cfg.holdout}')
    idx, seconds = select_seconds(ds, cfg.max_seconds)
    spectra = np.asarray(ds.spectra, np.float32)[idx]
    points = np.asarray(ds.points, np.float32)[idx]
    n_fit = int(round(len(idx) * (1.0 - cfg.holdout)))
    if n_fit < 10 or len(idx) - n_fit < 5:
        raise ValueError(f'{len(idx)} calibration samples are too few (need >= 15); '
                         'record or allow more seconds')
    torch.manual_seed(cfg.seed)
    net = OnnxGraph(base).eval()
    for p in net.parameters():
        p.requires_grad_(False)
    corr = InputCorrection(scale=float(spectra[:n_fit].std()))
    model = nn.Sequential(corr, net)
    x_fit, y_fit = torch.from_numpy(spectra[:n_fit]), torch.from_numpy(points[:n_fit])
    mask = torch.isfinite(y_fit)
    y_fit = torch.nan_to_num(y_fit)
    x_val, y_val = spectra[n_fit:], points[n_fit:]
    before = best = _tip_median_mm(model, x_val, y_val)
    best_state, best_step = {k: v.clone() for k, v in corr.state_dict().items()}, 0
    opt = torch.optim.Adam(corr.parameters(), lr=cfg.lr)
    gen = torch.Generator().manual_seed(cfg.seed)
    bar = tqdm(range(1, cfg.steps + 1), desc='calibrate', unit='step', disable=not progress)
    for step in bar:
        b = torch.randint(0, n_fit, (min(cfg.batch, n_fit),), generator=gen)
        diff = (model(x_fit[b]) - y_fit[b]) * 1e3 * mask[b]
        loss = (F.huber_loss(diff, torch.zeros_like(diff), delta=1.0)
                + cfg.l2 * (corr.log_gain.square().sum() + corr.offset.square().sum()))
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step % cfg.eval_every == 0 or step == cfg.steps:
            tip = _tip_median_mm(model, x_val, y_val)
            if tip < best:
                best, best_step = tip, step
                best_state = {k: v.clone() for k, v in corr.state_dict().items()}
            bar.set_postfix(loss=f'{loss.item():.3f}', tail_mm=f'{tip:.1f}')
    corr.load_state_dict(best_state)
    gain, offset = corr.arrays()
    return CalibrationResult(gain, offset, seconds, n_fit, len(idx) - n_fit, before, best,
                             best_step)


def splice_correction(base: onnx.ModelProto, gain: np.ndarray, offset: np.ndarray
                      ) -> onnx.ModelProto:
    """``base`` with ``spectra * gain + offset`` (per bin) in front of its graph."""
    model = onnx.ModelProto()
    model.CopyFrom(base)
    g = model.graph
    inner = 'calibrate/corrected_spectra'
    for node in g.node:
        node.input[:] = [inner if i == MODEL_INPUT else i for i in node.input]
    g.initializer.extend([numpy_helper.from_array(gain.astype(np.float32), 'calibrate/gain'),
                          numpy_helper.from_array(offset.astype(np.float32),
                                                  'calibrate/offset')])
    front = [helper.make_node('Mul', [MODEL_INPUT, 'calibrate/gain'], ['calibrate/scaled'],
                              name='calibrate/Mul'),
             helper.make_node('Add', ['calibrate/scaled', 'calibrate/offset'], [inner],
                              name='calibrate/Add')]
    nodes = front + list(g.node)
    del g.node[:]
    g.node.extend(nodes)
    if g.output[0].name != MODEL_OUTPUT:
        raise ValueError(f"the base model's output is {g.output[0].name!r}, not "
                         f"'{MODEL_OUTPUT}'")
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
    out = splice_correction(base, result.gain, result.offset)
    meta = {p.key: p.value for p in out.metadata_props}
    meta[METADATA_PREFIX + 'calibrated_on'] = json.dumps({
        'data': data_id, 'hash': ds.hash, 'seconds': round(result.seconds, 3),
        'fit_samples': result.fit_samples, 'holdout_samples': result.holdout_samples,
        'holdout_tip_median_mm': {'before': round(result.before_mm, 3),
                                  'after': round(result.after_mm, 3)},
        'method': 'input gain+offset per bin', 'config': asdict(cfg)}, separators=(',', ':'))
    meta[METADATA_PREFIX + 'base_model'] = model_id(model_path)
    del out.metadata_props[:]
    for k, v in meta.items():
        out.metadata_props.add(key=k, value=v)
    onnx.checker.check_model(out)
    Path(out_path).parent.mkdir(parents=True, exist_ok=True)
    onnx.save(out, str(out_path))
    return result
