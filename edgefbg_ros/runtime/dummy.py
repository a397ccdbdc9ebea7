"""A stand-in ONNX shape model that follows docs/design.md §4, built with ``onnx.helper``.

NOT a trained model: its output is a fixed linear map of the spectra onto a straight 30 cm
fiber along +x (21 markers, 15 mm apart, in meters), swung by a millimeter or two. Tests use it
wherever the contract matters and the physics does not (``test/helpers_onnx.py`` re-exports
it), and ``edgefbg demo`` falls back to it, with a warning, when no trained model is shipped.
:func:`dummy_points` computes the same function in numpy.

Keyword arguments change the graph (wrong names, shapes, dtypes, fixed batch) or the metadata
(``trained_on='x'`` sets a key, ``metrics=None`` drops it) so that contract checks can be
exercised. Two faults that no static check sees: ``flat_batch=1`` hides a fixed batch of 1 in
the first Reshape (the file declares a dynamic batch, a batch of 2 fails when run), and
``work=K`` adds K square MatMuls per sample whose result is multiplied by zero (same output,
a deliberately slow model: its cost grows with the batch, for the latency-budget tests).
``fail_above=C`` makes the first Reshape fail whenever a count in the batch exceeds C (the
load-time probe and warm-up pass; a frame with a bright bin makes the call fail).

``state=(K, D)`` makes a model of the recent past with a recurrent state (docs/design.md §4):
an input ``state_past`` ``[N, K, D]`` fed back from ``state_past_out``, listed in
``edgefbg.state`` with ``reset_after_ms``. The state holds a D-number summary of each of the
last K frames (oldest first; each step drops the oldest and appends the current frame's), and
the points are the stateless dummy's moved by a linear map of the state's mean over its K
frames: from zero states they are :func:`dummy_points`, so a test tells a reset from a
carried state. :func:`dummy_step` is the same step in numpy. ``state_fault`` breaks it for the
refusal tests: ``'shape'`` (``state_past_out`` ``[N, K + 1, D]``), ``'unlisted'`` (the input
is not in ``edgefbg.state``), ``'no_output'`` (no ``state_past_out``).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import BINS, POINTS
from edgefbg_ros.contract import SPECTRA_PER_SAMPLE as SPECTRA

LENGTH_M = 0.30
COUNTS_SCALE = 1.0e4
"""Input scaling of the dummy graph: counts / 1e4, so 0..65535 counts map to 0..6.5."""

DEFAULT_METADATA = {
    'format_version': '1',
    'wavelength_min_nm': '812.0',
    'wavelength_max_nm': '871.0',
    'bins': str(BINS),
    'spectra_per_sample': str(SPECTRA),
    'points': str(POINTS),
    'input_scaling': 'zscore1d',
    'target_scaling': 'M1',
    'architecture': json.dumps({'name': 'dummy_linear', 'layers': []}),
    'trained_on': 'dummy:untrained-linear-stand-in',
    'metrics': json.dumps({'tip_mm': {'median': 0.0, 'iqr': 0.0},
                           'rmse_mm': {'median': 0.0, 'iqr': 0.0}}),
}


def dummy_weights(bins: int = BINS, spectra: int = SPECTRA,
                  points: int = POINTS) -> tuple[np.ndarray, np.ndarray]:
    """The fixed weights ``W [spectra*bins, points*3]`` and bias ``b [points*3]`` (seed 0)."""
    rng = np.random.default_rng(0)
    # one direction per input, growing along the fiber: the line swings as a whole, so its
    # markers stay evenly spaced and every shape passes the plausibility gate (runtime/
    # plausibility.py) like a real fiber's; independent offsets per marker would kink it
    w = rng.normal(0.0, 1.0e-4, size=(spectra * bins, 1, 3)).astype(np.float32)
    base = np.zeros((points, 3), np.float32)
    base[:, 0] = np.linspace(0.0, LENGTH_M, points)
    ramp = np.linspace(0.0, 1.0, points, dtype=np.float32)[:, None]
    w = (w * ramp).reshape(spectra * bins, points * 3)
    return w.astype(np.float32), base.reshape(-1)


def dummy_points(spectra: np.ndarray) -> np.ndarray:
    """What the default dummy model computes, in numpy: ``[N,3,125] -> [N,21,3]`` meters."""
    x = np.asarray(spectra, np.float32).reshape(len(spectra), -1) / np.float32(COUNTS_SCALE)
    w, b = dummy_weights()
    return (x @ w + b).reshape(len(spectra), POINTS, 3).astype(np.float32)


STATE_NAME = 'state_past'
"""The state input of a stateful dummy (``state=(K, D)``); its output adds ``_out``."""
STATE_FAULTS = ('shape', 'unlisted', 'no_output')


def dummy_state_weights(dim: int) -> tuple[np.ndarray, np.ndarray]:
    """A stateful dummy's weights ``P [3*125, D]`` and ``V [D, 21*3]`` (seed 1).

    ``P``: a frame's D-number summary; ``V``: the state's move of the points, a swing of the
    whole line by millimetres, as the stateless dummy's.
    """
    rng = np.random.default_rng(1)
    summary = rng.uniform(0.0, 2.0 / (SPECTRA * BINS), size=(SPECTRA * BINS, dim))
    ramp = np.linspace(0.0, 1.0, POINTS, dtype=np.float32)[:, None]
    move = rng.normal(0.0, 2.0e-3, size=(dim, 1, 3)) * ramp
    return summary.astype(np.float32), move.reshape(dim, POINTS * 3).astype(np.float32)


def dummy_step(spectra: np.ndarray, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """What a stateful dummy computes, in numpy (module docstring).

    ``(spectra [N,3,125], state [N,K,D]) -> (points [N,21,3] m, next state [N,K,D])``.
    """
    state = np.asarray(state, np.float32)
    n, _, dim = state.shape
    p, v = dummy_state_weights(dim)
    x = np.asarray(spectra, np.float32).reshape(n, -1) / np.float32(COUNTS_SCALE)
    points = dummy_points(spectra) + (state.mean(axis=1) @ v).reshape(n, POINTS, 3)
    nxt = np.concatenate([state[:, 1:], (x @ p)[:, None]], axis=1)
    return points.astype(np.float32), nxt.astype(np.float32)


def _state_graph(past: int, dim: int, batch, fault: str | None):
    """Nodes, initializers, input and outputs of the state part of a stateful dummy.

    Reads ``scaled`` (the frame's counts / 1e4, ``[N, 375]``) and ``lin_b`` (the stateless
    points, ``[N, 63]``); gives ``lin_s``, the points moved by the state.
    """
    from onnx import TensorProto, helper, numpy_helper

    p, v = dummy_state_weights(dim)
    inits = [numpy_helper.from_array(p, 'state_P'), numpy_helper.from_array(v, 'state_V'),
             numpy_helper.from_array(np.array([1], np.int64), 'state_one')]
    nodes = [helper.make_node('ReduceMean', [STATE_NAME], ['state_mean'], axes=[1], keepdims=0),
             helper.make_node('MatMul', ['state_mean', 'state_V'], ['state_move']),
             helper.make_node('Add', ['lin_b', 'state_move'], ['lin_s']),
             helper.make_node('MatMul', ['scaled', 'state_P'], ['state_now']),
             helper.make_node('Unsqueeze', ['state_now', 'state_one'], ['state_row'])]
    rows = past + 1 if fault == 'shape' else past
    if fault == 'shape':
        nodes.append(helper.make_node('Concat', [STATE_NAME, 'state_row'], ['state_next'],
                                      axis=1))
    else:
        inits.append(numpy_helper.from_array(np.array([past], np.int64), 'state_k'))
        nodes += [helper.make_node('Slice', [STATE_NAME, 'state_one', 'state_k', 'state_one'],
                                   ['state_kept']),
                  helper.make_node('Concat', ['state_kept', 'state_row'], ['state_next'],
                                   axis=1)]
    outputs = []
    if fault != 'no_output':
        nodes.append(helper.make_node('Identity', ['state_next'], [STATE_NAME + '_out']))
        outputs.append(helper.make_tensor_value_info(STATE_NAME + '_out', TensorProto.FLOAT,
                                                     [batch, rows, dim]))
    inp = helper.make_tensor_value_info(STATE_NAME, TensorProto.FLOAT, [batch, past, dim])
    return nodes, inits, inp, outputs


def build_dummy_model(path: str | Path, *, input_name: str = 'spectra',
                      output_name: str = 'points', bins: int = BINS, spectra: int = SPECTRA,
                      points: int = POINTS, batch: int | str = 'N',
                      input_dtype: int = 1, extra_output: bool = False,
                      opset: int = 17, flat_batch: int = -1, work: int = 0,
                      fail_above: float | None = None, sigma: float | None = None,
                      state: tuple[int, int] | None = None, reset_after_ms: float = 50.0,
                      state_fault: str | None = None,
                      **metadata_overrides: str | None) -> Path:
    """Write a dummy model to ``path`` and return the path.

    ``metadata_overrides`` are keys without the ``edgefbg.`` prefix; ``None`` removes a key.
    ``input_dtype=onnx.TensorProto.DOUBLE`` makes a float64 input (default 1 = FLOAT);
    ``batch=1`` fixes the batch; ``flat_batch``, ``work``, ``fail_above``: see the module
    docstring; ``sigma=S`` adds a ``points_sigma`` output ``[N, 21]`` of S m everywhere
    (negative: ``[N, 20]``, a wrong shape); ``extra_output`` an output §4 does not have;
    ``state=(K, D)``, ``reset_after_ms`` and ``state_fault``: a recurrent state (module
    docstring).
    """
    if state_fault is not None and (state is None or state_fault not in STATE_FAULTS):
        raise ValueError(f'state_fault is one of {STATE_FAULTS} and needs state=(K, D)')
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    path = Path(path)
    w, b = dummy_weights(bins, spectra, points)
    nodes = []
    inp = input_name
    if input_dtype != TensorProto.FLOAT:
        nodes.append(helper.make_node('Cast', [input_name], ['x_f'], to=TensorProto.FLOAT))
        inp = 'x_f'
    flat_shape = 'flat_shape'
    if fail_above is not None:
        nodes += [helper.make_node('ReduceMax', [inp], ['peak'], keepdims=0),
                  helper.make_node('Greater', ['peak', 'fail_above'], ['bright']),
                  helper.make_node('Cast', ['bright'], ['bright_i'], to=TensorProto.INT64),
                  helper.make_node('Unsqueeze', ['bright_i', 'axis0'], ['bright_v']),
                  helper.make_node('Concat', ['batch_dim', 'bright_v'], ['bright_2'], axis=0),
                  helper.make_node('Add', ['flat_shape', 'bright_2'], ['flat_shape_f'])]
        flat_shape = 'flat_shape_f'
    nodes += [
        helper.make_node('Reshape', [inp, flat_shape], ['flat']),
        helper.make_node('Div', ['flat', 'scale'], ['scaled']),
        helper.make_node('MatMul', ['scaled', 'W'], ['lin']),
        helper.make_node('Add', ['lin', 'b'], ['lin_b']),
    ]
    inits = [
        numpy_helper.from_array(np.array([flat_batch, spectra * bins], np.int64), 'flat_shape'),
        numpy_helper.from_array(np.array(COUNTS_SCALE, np.float32), 'scale'),
        numpy_helper.from_array(w, 'W'),
        numpy_helper.from_array(b.astype(np.float32), 'b'),
        numpy_helper.from_array(np.array([-1, points, 3], np.int64), 'out_shape'),
    ]
    if fail_above is not None:
        inits += [numpy_helper.from_array(np.array(fail_above, np.float32), 'fail_above'),
                  numpy_helper.from_array(np.array([0], np.int64), 'axis0'),
                  numpy_helper.from_array(np.array([0], np.int64), 'batch_dim')]
    out_in = 'lin_b'
    inputs = [helper.make_tensor_value_info(input_name, input_dtype, [batch, spectra, bins])]
    state_outputs = []
    if state is not None:
        s_nodes, s_inits, s_input, state_outputs = _state_graph(*state, batch, state_fault)
        nodes += s_nodes
        inits += s_inits
        inputs.append(s_input)
        out_in = 'lin_s'
    if work > 0:
        side = spectra * bins
        inits += [numpy_helper.from_array(np.eye(side, dtype=np.float32), 'work_W'),
                  numpy_helper.from_array(np.array(0.0, np.float32), 'zero')]
        prev = 'scaled'
        for k in range(int(work)):
            nodes.append(helper.make_node('MatMul', [prev, 'work_W'], [f'work_{k}']))
            prev = f'work_{k}'
        nodes += [helper.make_node('ReduceSum', [prev], ['work_sum'], keepdims=1),
                  helper.make_node('Mul', ['work_sum', 'zero'], ['work_zero']),
                  helper.make_node('Add', [out_in, 'work_zero'], ['lin_w'])]
        out_in = 'lin_w'
    nodes.append(helper.make_node('Reshape', [out_in, 'out_shape'], [output_name]))
    outputs = [helper.make_tensor_value_info(output_name, TensorProto.FLOAT, [batch, points, 3])]
    if extra_output:
        nodes.append(helper.make_node('Identity', [out_in], ['features']))
        outputs.append(helper.make_tensor_value_info('features', TensorProto.FLOAT,
                                                     [batch, points * 3]))
    if sigma is not None:
        # points_sigma (§4): |lin_b| per coordinate's first column + sigma, per point
        width = points if sigma >= 0 else points - 1
        inits += [numpy_helper.from_array(np.array([-1, points, 3], np.int64), 'sig_shape'),
                  numpy_helper.from_array(np.array([0], np.int64), 'sig_start'),
                  numpy_helper.from_array(np.array([width], np.int64), 'sig_end'),
                  numpy_helper.from_array(np.array([1], np.int64), 'sig_axis'),
                  numpy_helper.from_array(np.array(abs(sigma), np.float32), 'sig_floor'),
                  numpy_helper.from_array(np.array([2], np.int64), 'sig_red')]
        nodes += [helper.make_node('Reshape', [out_in, 'sig_shape'], ['sig_pts']),
                  helper.make_node('ReduceSum', ['sig_pts', 'sig_red'], ['sig_sum'], keepdims=0),
                  helper.make_node('Slice', ['sig_sum', 'sig_start', 'sig_end', 'sig_axis'],
                                   ['sig_cut']),
                  helper.make_node('Mul', ['sig_cut', 'zero_s'], ['sig_zero']),
                  helper.make_node('Add', ['sig_zero', 'sig_floor'], ['points_sigma'])]
        inits.append(numpy_helper.from_array(np.array(0.0, np.float32), 'zero_s'))
        outputs.append(helper.make_tensor_value_info('points_sigma', TensorProto.FLOAT,
                                                     [batch, width]))
    graph = helper.make_graph(nodes, 'edgefbg_dummy', inputs, outputs + state_outputs,
                              initializer=inits)
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid('', opset)],
                              producer_name='edgefbg_ros.runtime.dummy')
    model.ir_version = 8
    meta = dict(DEFAULT_METADATA)
    if state is not None and state_fault != 'unlisted':
        meta['state'] = json.dumps([{'name': STATE_NAME, 'reset_after_ms': reset_after_ms}])
    for key, value in metadata_overrides.items():
        if value is None:
            meta.pop(key, None)
        else:
            meta[key] = str(value)
    helper.set_model_props(model, {f'edgefbg.{k}': v for k, v in meta.items()})
    onnx.checker.check_model(model)
    path.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(path))
    return path
