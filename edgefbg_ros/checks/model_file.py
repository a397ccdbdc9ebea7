"""Rules of the model file (docs/design.md §4), as a list of violations.

:func:`io_violations` and :func:`metadata_violations` are pure functions of what onnxruntime
reports, shared by ``edgefbg check model`` and the inference node's load-time check
(`runtime.onnx_model`), so the node refuses exactly what the check reports. :func:`check_model`
also runs the file once on a batch of 4 constant spectra: a graph that loads but fails or
gives non-finite points when run is refused before it reaches a robot.

A model of the recent past with a recurrent state (§4) has, beside ``spectra``, inputs
``state_<name>`` listed in ``edgefbg.state`` (:func:`declared_states`), each fed back from an
output ``state_<name>_out`` of the same shape: the inputs are checked against that list (every
other input is a listed state, every listed state has its input and output, float32, the same
fixed shape after a dynamic batch), and the probe runs it from zero states, as the node starts
it, then once more on the state it gave (the node's second frame).
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
import onnxruntime as ort

from edgefbg_ros.contract import (
    BINS,
    INPUT_NORMALIZATIONS,
    INPUT_SCALINGS,
    METADATA_PREFIX,
    MODEL_FORMAT_VERSION,
    MODEL_INPUT,
    MODEL_METADATA_KEYS,
    MODEL_OUTPUT,
    MODEL_SIGMA_OUTPUT,
    MODEL_STATE_KEY,
    MODEL_STATE_OUTPUT_SUFFIX,
    MODEL_STATE_PREFIX,
    POINTS,
    SPECTRA_PER_SAMPLE,
    TARGET_SCALINGS,
    WAVELENGTH_MAX_NM,
    WAVELENGTH_MIN_NM,
)
from edgefbg_ros.errors import ModelContractError
from edgefbg_ros.runtime.input_score import METADATA_KEY as INPUT_SCORE_KEY
from edgefbg_ros.runtime.input_score import InputScore
from edgefbg_ros.runtime.plausibility import METADATA_KEY as SHAPE_LIMITS_KEY
from edgefbg_ros.runtime.plausibility import ShapeLimits

WAVELENGTH_TOL_NM = 0.01
"""Tolerance on the wavelength axis: far below the 0.47 nm bin spacing, above float32 noise."""
PROBE_COUNTS = 1000.0
"""Constant intensity of the probe batch that :func:`check_model` runs."""


def _is_dynamic(dim) -> bool:
    return not isinstance(dim, int) or dim <= 0


STATE_KEY = METADATA_PREFIX + MODEL_STATE_KEY
"""``edgefbg.state``, the list of a model's recurrent states (docs/design.md §4)."""


def declared_states(custom: Mapping[str, str]) -> tuple[dict[str, float | None], list[str]]:
    """The states ``edgefbg.state`` lists, ``{name: reset_after_ms}``, and what is wrong with it.

    ``custom``: the raw ``metadata_props`` (prefixed keys). No key is no state. A listed name
    with a bad ``reset_after_ms`` maps to None (still listed, so the inputs are judged
    against it); the problems name each bad entry (docs/design.md §4).
    """
    text = custom.get(STATE_KEY)
    if text is None:
        return {}, []
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        return {}, [f'{STATE_KEY} is not JSON: {exc}']
    form = '{"name": "state_<name>", "reset_after_ms": ms}'
    if not isinstance(value, list):
        return {}, [f'{STATE_KEY} must be a JSON list of {form}, found {text[:80]!r}']
    states: dict[str, float | None] = {}
    out = []
    for item in value:
        name = item.get('name') if isinstance(item, dict) else None
        if not isinstance(name, str):
            out.append(f'{STATE_KEY} entry {item!r} is not {form}')
            continue
        if name in states:
            out.append(f"{STATE_KEY} lists '{name}' twice")
            continue
        if not name.startswith(MODEL_STATE_PREFIX):
            out.append(f"{STATE_KEY} names '{name}': a state's name starts with "
                       f"'{MODEL_STATE_PREFIX}'")
        ms = item.get('reset_after_ms')
        good = (isinstance(ms, (int, float)) and not isinstance(ms, bool)
                and math.isfinite(ms) and ms > 0)
        if not good:
            out.append(f"{STATE_KEY} '{name}': reset_after_ms must be a positive number of "
                       f'milliseconds, found {ms!r}')
        states[name] = float(ms) if good else None
    return states, out


def io_violations(inputs: Sequence, outputs: Sequence,
                  custom: Mapping[str, str] | None = None) -> list[str]:
    """Rules on the graph's inputs and outputs (onnxruntime ``NodeArg`` lists).

    ``custom``: the raw ``metadata_props``, for the states ``edgefbg.state`` lists (none
    without it).
    """
    states = declared_states(custom or {})[0]
    out = []
    names = [i.name for i in inputs]
    by_name = {i.name: i for i in inputs}
    if MODEL_INPUT not in by_name:
        out.append(f"expected an input named '{MODEL_INPUT}', found {names}")
    else:
        inp = by_name[MODEL_INPUT]
        if inp.type != 'tensor(float)':
            out.append(f"input '{MODEL_INPUT}' must be tensor(float) (float32), found {inp.type}")
        shape = list(inp.shape)
        if len(shape) != 3 or shape[1:] != [SPECTRA_PER_SAMPLE, BINS]:
            out.append(f"input '{MODEL_INPUT}' must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], "
                       f'found {shape}')
        elif not _is_dynamic(shape[0]):
            out.append(f"input '{MODEL_INPUT}' must have a dynamic batch dimension, "
                       f'found {shape[0]}')
    unlisted = [n for n in names if n != MODEL_INPUT and n not in states]
    if unlisted:
        out.append(f"inputs besides '{MODEL_INPUT}' must be recurrent states listed in "
                   f'{STATE_KEY}, found {unlisted} (listed: {sorted(states)})')
    onames = [o.name for o in outputs]
    by_out = {o.name: o for o in outputs}
    for name in states:
        out += _state_violations(name, by_name.get(name),
                                 by_out.get(name + MODEL_STATE_OUTPUT_SUFFIX))
    if not onames or onames[0] != MODEL_OUTPUT:
        out.append(f"expected the first output named '{MODEL_OUTPUT}', found {onames}")
    else:
        o = outputs[0]
        if o.type != 'tensor(float)':
            out.append(f"output '{MODEL_OUTPUT}' must be tensor(float), found {o.type}")
        if len(o.shape) != 3 or list(o.shape)[1:] != [POINTS, 3]:
            out.append(f"output '{MODEL_OUTPUT}' must be [N, {POINTS}, 3], found {list(o.shape)}")
    state_outputs = {n + MODEL_STATE_OUTPUT_SUFFIX for n in states}
    for o in outputs[1:]:
        if o.name in state_outputs:
            continue
        if o.name != MODEL_SIGMA_OUTPUT:
            fed = f', the state outputs {sorted(state_outputs)} of {STATE_KEY}' if states else ''
            out.append(f"outputs are '{MODEL_OUTPUT}'{fed} and optionally "
                       f"'{MODEL_SIGMA_OUTPUT}', found {onames}")
        elif o.type != 'tensor(float)':
            out.append(f"output '{MODEL_SIGMA_OUTPUT}' must be tensor(float), found {o.type}")
        elif len(o.shape) not in (2, 3) or list(o.shape)[1:] not in ([POINTS], [POINTS, 3]):
            out.append(f"output '{MODEL_SIGMA_OUTPUT}' must be [N, {POINTS}] or "
                       f'[N, {POINTS}, 3], found {list(o.shape)}')
    return out


def _state_violations(name: str, inp, outp) -> list[str]:
    """Rules on one listed state: its input ``inp`` and output ``outp`` (None: missing)."""
    feed = name + MODEL_STATE_OUTPUT_SUFFIX
    if inp is None:
        return [f"{STATE_KEY} lists '{name}', but the graph has no input '{name}'"]
    if outp is None:
        return [f"state input '{name}' has no output '{feed}' to feed it back"]
    out = [f"state '{arg.name}' must be tensor(float) (float32), found {arg.type}"
           for arg in (inp, outp) if arg.type != 'tensor(float)']
    shape, fed = list(inp.shape), list(outp.shape)
    if len(shape) < 2 or not _is_dynamic(shape[0]) or any(_is_dynamic(d) for d in shape[1:]):
        out.append(f"state input '{name}' must be [N, ...] with a dynamic batch and fixed "
                   f'dimensions after it, found {shape}')
    elif fed[1:] != shape[1:] or len(fed) != len(shape):
        out.append(f"state output '{feed}' is {fed}, its input '{name}' {shape}: they must "
                   'have the same shape after the batch')
    return out


def _integer(md: Mapping, key: str, want: int, out: list[str]) -> None:
    try:
        got = int(md[key])
    except ValueError:
        out.append(f"edgefbg.{key} '{md[key]}' is not an integer")
        return
    if got != want:
        out.append(f'edgefbg.{key} is {got}, the node feeds/expects {want}')


def _number(md: Mapping, key: str, want: float, out: list[str]) -> None:
    try:
        got = float(md[key])
    except ValueError:
        out.append(f"edgefbg.{key} '{md[key]}' is not a number")
        return
    if not abs(got - want) <= WAVELENGTH_TOL_NM:
        out.append(f'edgefbg.{key} is {got} nm, the wavelength grid has {want} nm')


def _json(md: Mapping, key: str, out: list[str]) -> None:
    try:
        json.loads(md[key])
    except json.JSONDecodeError as exc:
        out.append(f'edgefbg.{key} is not JSON: {exc}')


def _names_its_data(trained_on: str) -> bool:
    """Whether ``edgefbg.trained_on`` names a data set.

    A plain id, or JSON whose ``train`` or ``train_source`` (a simulated stream) is given.
    """
    try:
        value = json.loads(trained_on)
    except json.JSONDecodeError:
        return bool(trained_on.strip())
    if isinstance(value, dict):
        return any(value.get(k) for k in ('train', 'train_source'))
    return bool(value)


def metadata_violations(custom: Mapping[str, str]) -> list[str]:
    """Rules on ``metadata_props`` (the ``edgefbg.*`` keys, all strings)."""
    md = {k[len(METADATA_PREFIX):]: v for k, v in custom.items() if k.startswith(METADATA_PREFIX)}
    missing = [k for k in MODEL_METADATA_KEYS if k not in md]
    if missing:
        return ['metadata_props lack ' + ', '.join(f"'{METADATA_PREFIX}{k}'" for k in missing)]
    out = []
    if md['format_version'] != MODEL_FORMAT_VERSION:
        out.append(f"edgefbg.format_version is '{md['format_version']}', this package reads "
                   f"'{MODEL_FORMAT_VERSION}'")
    for key, want in (('bins', BINS), ('spectra_per_sample', SPECTRA_PER_SAMPLE),
                      ('points', POINTS)):
        _integer(md, key, want, out)
    _number(md, 'wavelength_min_nm', WAVELENGTH_MIN_NM, out)
    _number(md, 'wavelength_max_nm', WAVELENGTH_MAX_NM, out)
    if md['input_scaling'] not in INPUT_SCALINGS:
        out.append(f"edgefbg.input_scaling '{md['input_scaling']}' is not one of "
                   f'{INPUT_SCALINGS}')
    if md.get('input_normalization', 'none') not in INPUT_NORMALIZATIONS:
        out.append(f"edgefbg.input_normalization '{md['input_normalization']}' is not one of "
                   f'{INPUT_NORMALIZATIONS}')
    if md['target_scaling'] not in TARGET_SCALINGS:
        out.append(f"edgefbg.target_scaling '{md['target_scaling']}' is not one of "
                   f'{TARGET_SCALINGS}')
    for key in ('architecture', 'metrics'):
        _json(md, key, out)
    if not _names_its_data(md['trained_on']):
        out.append(f"edgefbg.trained_on {md['trained_on'][:80]!r} names no training data (a "
                   'data set id and hash, docs/design.md §4)')
    calibrated = [k in md for k in ('calibrated_on', 'base_model')]
    if any(calibrated) and not all(calibrated):
        out.append('a calibrated model carries both edgefbg.calibrated_on and '
                   'edgefbg.base_model')
    if 'calibrated_on' in md:
        _json(md, 'calibrated_on', out)
    out += declared_states(custom)[1]
    out += optional_violations(md)
    return out


def optional_violations(md: Mapping[str, str]) -> list[str]:
    """Rules on the optional keys learned from the training data, where a file has them.

    ``edgefbg.shape_limits`` (the plausibility gate's limits) and ``edgefbg.input_score``
    (the input-distribution score, over the contract's bins); ``md`` without the prefix.
    """
    out = []
    if SHAPE_LIMITS_KEY in md:
        try:
            ShapeLimits.from_json(md[SHAPE_LIMITS_KEY])
        except ModelContractError as exc:
            out.append(str(exc))
    if INPUT_SCORE_KEY in md:
        try:
            score = InputScore.from_json(md[INPUT_SCORE_KEY])
        except ModelContractError as exc:
            out.append(str(exc))
        else:
            if score.bins != BINS:
                out.append(f'edgefbg.{INPUT_SCORE_KEY} is over {score.bins} bins, the node '
                           f'feeds {BINS}')
    return out


def probe_feeds(inputs: Sequence, n: int, value: float = PROBE_COUNTS) -> dict[str, np.ndarray]:
    """A probe batch: ``n`` constant spectra and every other input (the states) zeros."""
    feeds = {MODEL_INPUT: np.full((n, SPECTRA_PER_SAMPLE, BINS), value, np.float32)}
    for arg in inputs:
        if arg.name != MODEL_INPUT:
            feeds[arg.name] = np.zeros((n, *(int(d) for d in arg.shape[1:])), np.float32)
    return feeds


def run_violations(session: ort.InferenceSession) -> list[str]:
    """Run a batch of 4 constant spectra; the output must be ``[4, 21, 3]`` and finite.

    A model with states runs from zero states, then again on the states it gave (the node's
    first two frames); the states too must come back finite and of their input's shape.
    """
    names = [o.name for o in session.get_outputs()]
    feeds = probe_feeds(session.get_inputs(), 4)
    states = [k for k in feeds if k != MODEL_INPUT]
    for rnd in range(2 if states else 1):
        what = 'a batch of 4 constant spectra' + ('' if not states else
                                 ' from zero states' if rnd == 0 else ' on its own state')
        try:
            got = dict(zip(names, session.run(names, feeds)))
        except Exception as exc:  # onnxruntime raises its own exception types
            first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            return [f'the graph fails when run on {what}: {first}']
        problems = _probe_violations(got, what, {k: feeds[k].shape for k in states})
        if problems:
            return problems
        feeds.update({k: got[k + MODEL_STATE_OUTPUT_SUFFIX] for k in states})
    return []


def _probe_violations(got: dict[str, np.ndarray], what: str,
                      state_shapes: dict[str, tuple]) -> list[str]:
    """What is wrong with the outputs ``got`` of the probe ``what``."""
    y = got[MODEL_OUTPUT]
    if y.shape != (4, POINTS, 3):
        return [f'{what} gives output shape {list(y.shape)}, not [4, {POINTS}, 3]']
    if not np.isfinite(y).all():
        return [f'{what} gives non-finite points']
    s = got.get(MODEL_SIGMA_OUTPUT)
    if s is not None:
        if s.shape[:2] != (4, POINTS):
            return [f"{what} gives '{MODEL_SIGMA_OUTPUT}' of shape {list(s.shape)}"]
        if not (np.isfinite(s).all() and (s >= 0).all()):
            return [f"{what} gives '{MODEL_SIGMA_OUTPUT}' that is not finite and >= 0"]
    for name, shape in state_shapes.items():
        fed = got[name + MODEL_STATE_OUTPUT_SUFFIX]
        if fed.shape != shape:
            return [f"{what} gives '{name}{MODEL_STATE_OUTPUT_SUFFIX}' of shape "
                    f"{list(fed.shape)}, its input '{name}' is {list(shape)}"]
        if not np.isfinite(fed).all():
            return [f"{what} gives a non-finite '{name}{MODEL_STATE_OUTPUT_SUFFIX}'"]
    return []


def check_model(path: Path) -> list[str]:
    """Violations of §4 by the ONNX file at ``path`` (loads it with onnxruntime on the CPU)."""
    if not path.is_file():
        return [f'{path}: no such model file']
    try:
        session = ort.InferenceSession(str(path), providers=['CPUExecutionProvider'])
    except Exception as exc:  # onnxruntime raises its own exception types
        return [f'{path}: not a loadable ONNX model: {str(exc).strip().splitlines()[0]}']
    custom = session.get_modelmeta().custom_metadata_map
    out = io_violations(session.get_inputs(), session.get_outputs(), custom)
    out += metadata_violations(custom)
    if not out:
        out += run_violations(session)
    return out
