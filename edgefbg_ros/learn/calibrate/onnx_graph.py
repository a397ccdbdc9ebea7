"""An ONNX model's graph executed with torch operators, so gradients flow through it.

The ONNX file is self-describing (architecture in its metadata, weights as initializers), so
`edgefbg calibrate` needs no training run: `OnnxGraph` runs the file's own graph with torch
operators (initializers as frozen buffers, eval semantics), which gives gradients through
any exported architecture built from the operators in ``_OPS``. ``onnx2torch`` does this too
but requires torchvision, which pins torch to another version than the project's.

``OnnxGraph.forward`` takes optional *taps*: a function per intermediate tensor name that
replaces the tensor when it is computed (how calibration inserts a correction inside the
graph, e.g. on the predicted curvature before the integrator), and can normalize every
BatchNormalization with the statistics of the batch it is given instead of the stored ones,
reporting them (AdaBN, Li et al. 2016: how calibration adapts to a new day's spectra
without labels).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping

import numpy as np
import onnx
import torch
import torch.nn.functional as F
from onnx import helper, numpy_helper
from torch import nn

from edgefbg_ros.contract import MODEL_STATE_OUTPUT_SUFFIX, MODEL_STATE_PREFIX
from edgefbg_ros.errors import ModelContractError

_DTYPES = {1: torch.float32, 6: torch.int32, 7: torch.int64, 9: torch.bool, 11: torch.float64}


def _attrs(node) -> dict:
    return {a.name: helper.get_attribute_value(a) for a in node.attribute}


def _ints(t) -> list[int]:
    return [int(v) for v in t.reshape(-1).tolist()]


def _pad(x, pads, value=None, axes=None, *, mode=b'constant'):
    if axes is not None or mode not in (b'constant', 'constant'):
        raise ModelContractError('Pad with axes or a non-constant mode is not supported')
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


def _reduce_mean(x, axes_input=None, *, axes=None, keepdims=1, noop_with_empty_axes=0):
    """ReduceMean of opset 17 (``axes`` an attribute) and 18+ (an input)."""
    dims = _ints(axes_input) if axes_input is not None else (list(axes) if axes else [])
    if not dims:
        return x if noop_with_empty_axes else x.mean().reshape([1] * x.dim() if keepdims else [])
    return x.mean(dim=tuple(dims), keepdim=bool(keepdims))


def _einsum(*xs, equation):
    return torch.einsum(equation.decode() if isinstance(equation, bytes) else equation, *xs)


def _cumsum(x, axis, *, exclusive=0, reverse=0):
    if exclusive or reverse:
        raise ModelContractError('CumSum with exclusive/reverse is not supported')
    return torch.cumsum(x, int(axis))


_OPS = {
    'Add': lambda a, b: a + b, 'Sub': lambda a, b: a - b, 'Mul': lambda a, b: a * b,
    'Div': lambda a, b: a / b, 'MatMul': torch.matmul, 'Sigmoid': torch.sigmoid,
    'Relu': torch.relu, 'Tanh': torch.tanh, 'Exp': torch.exp, 'Neg': torch.neg,
    'Identity': lambda x: x, 'Sqrt': torch.sqrt, 'Log': torch.log,
    'Clip': lambda x, lo=None, hi=None: torch.clamp(x, lo, hi),
    'Conv': _conv, 'MaxPool': _maxpool, 'Gemm': _gemm, 'Pad': _pad, 'Slice': _slice,
    'Reshape': _reshape, 'CumSum': _cumsum, 'ReduceSum': _reduce_sum, 'Einsum': _einsum,
    'ReduceMean': _reduce_mean,
    'Max': lambda *xs: torch.stack(torch.broadcast_tensors(*xs)).amax(0),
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
    'Gather': lambda x, i, *, axis=0: torch.index_select(  # ONNX counts negatives from the end
        x, axis, i.reshape(-1) % x.shape[axis]).reshape(
        x.shape[:axis] + i.shape + x.shape[axis + 1:]),
}


def _unsqueezed(shape, axes):
    out = list(shape)
    for a in sorted(a % (len(shape) + len(axes)) for a in axes):
        out.insert(a, 1)
    return out


class OnnxGraph(nn.Module):
    """The ONNX model's graph as a torch module (frozen initializers, eval semantics).

    A model of the recent past (docs/design.md §4: inputs ``state_*`` besides ``spectra``,
    outputs ``state_*_out``) runs one frame per stream with :meth:`step`; its
    :meth:`forward` is a frame without a past (zero states), as the node's first frame.
    """

    def __init__(self, proto: onnx.ModelProto):
        super().__init__()
        g = proto.graph
        unknown = sorted({n.op_type for n in g.node} - set(_OPS) - {'Constant'})
        if unknown:
            raise ModelContractError(f'the model uses ONNX operators calibrate cannot run: '
                                     f'{unknown}')
        self.consts: dict[str, torch.Tensor] = {}
        for i, init in enumerate(g.initializer):
            name = f'init_{i}'
            self.register_buffer(name, torch.from_numpy(numpy_helper.to_array(init).copy()))
            self.consts[init.name] = name
        self.nodes = [(n.op_type, list(n.input), list(n.output), _attrs(n)) for n in g.node]
        self.constants = {outs[0]: torch.from_numpy(numpy_helper.to_array(attrs['value']).copy())
                          for op, _, outs, attrs in self.nodes if op == 'Constant'}
        """The ``Constant`` nodes' values, converted once (a state model runs the graph once per
        frame)."""
        self.input_name = g.input[0].name
        self.output_name = g.output[0].name
        self.state_shapes = {
            i.name: tuple(int(d.dim_value) for d in i.type.tensor_type.shape.dim[1:])
            for i in g.input if i.name.startswith(MODEL_STATE_PREFIX)}
        """Each state input's dimensions after the batch (empty: a model of one frame)."""
        outputs = {o.name for o in g.output}
        missing = [s + MODEL_STATE_OUTPUT_SUFFIX for s in self.state_shapes
                   if s + MODEL_STATE_OUTPUT_SUFFIX not in outputs]
        bad = [s for s, shape in self.state_shapes.items() if not all(d > 0 for d in shape)]
        if missing or bad:
            raise ModelContractError(f'the model\'s state inputs {sorted(self.state_shapes)} '
                                     f'need outputs {missing} and fixed shapes (not {bad}) '
                                     '(docs/design.md §4)')
        self.tensor_names = {o for n in g.node for o in n.output}

    @property
    def stateful(self) -> bool:
        """Whether the graph takes a recurrent state (docs/design.md §4)."""
        return bool(self.state_shapes)

    def zero_states(self, n: int) -> dict[str, torch.Tensor]:
        """Every state of ``n`` streams at zero: a stream's start, and after a reset."""
        return {k: torch.zeros(n, *shape) for k, shape in self.state_shapes.items()}

    def initializer(self, name: str) -> torch.Tensor:
        """The stored value of initializer ``name``."""
        return getattr(self, self.consts[name])

    def forward(self, x: torch.Tensor,
                taps: Mapping[str, Callable[[torch.Tensor], torch.Tensor]] | None = None,
                batch_statistics: dict[str, torch.Tensor] | None = None,
                initializers: Mapping[str, torch.Tensor] | None = None) -> torch.Tensor:
        """Run the graph on ``x``; returns its first output.

        ``taps``: tensor name -> function applied to that tensor where it is computed.
        ``initializers``: initializer name -> the value used instead of the stored one (how
        calibration trains a layer's weights through the graph).
        ``batch_statistics``: when given (a dict, filled here), each BatchNormalization
        normalizes with its input's per-channel mean and (biased) variance over this batch,
        stored under the names of the node's mean and variance initializers.
        A state model's frames run from zero states (each without a past).
        """
        env = self._run(x, self.zero_states(len(x)), taps, batch_statistics, initializers)
        return env[self.output_name]

    def step(self, x: torch.Tensor, states: Mapping[str, torch.Tensor],
             taps: Mapping[str, Callable[[torch.Tensor], torch.Tensor]] | None = None,
             initializers: Mapping[str, torch.Tensor] | None = None
             ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One frame of each of ``n`` streams: (first output, the next states ``state_*``)."""
        env = self._run(x, states, taps, None, initializers)
        return env[self.output_name], {k: env[k + MODEL_STATE_OUTPUT_SUFFIX]
                                       for k in self.state_shapes}

    def _run(self, x, states, taps, batch_statistics, initializers) -> dict:
        taps = taps or {}
        unknown = sorted(set(taps) - self.tensor_names)
        if unknown:
            raise ValueError(f'the graph has no tensor(s) {unknown} to tap')
        unknown = sorted(set(initializers or {}) - set(self.consts))
        if unknown:
            raise ValueError(f'the graph has no initializer(s) {unknown}')
        missing = sorted(set(self.state_shapes) - set(states))
        if missing:
            raise ValueError(f'the graph needs the states {missing}')
        env = {k: getattr(self, v) for k, v in self.consts.items()}
        env.update(initializers or {})
        env[self.input_name] = x
        env.update({k: states[k] for k in self.state_shapes})
        for op, ins, outs, attrs in self.nodes:
            if op == 'Constant':
                env[outs[0]] = self.constants[outs[0]]
                continue
            args = [env[i] if i else None for i in ins]
            while args and args[-1] is None:
                args.pop()
            if op == 'BatchNormalization' and batch_statistics is not None:
                dims = [d for d in range(args[0].dim()) if d != 1]
                var, mean = torch.var_mean(args[0], dim=dims, correction=0)
                batch_statistics[ins[3]], batch_statistics[ins[4]] = mean, var
                args[3:5] = mean, var
            env[outs[0]] = _OPS[op](*args, **attrs)
            if outs[0] in taps:
                env[outs[0]] = taps[outs[0]](env[outs[0]])
        return env
