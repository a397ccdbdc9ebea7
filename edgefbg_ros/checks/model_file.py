"""Rules of the model file (docs/design.md §4), as a list of violations.

:func:`io_violations` and :func:`metadata_violations` are pure functions of what onnxruntime
reports, shared by ``edgefbg check model`` and the inference node's load-time check
(`runtime.onnx_model`), so the node refuses exactly what the check reports. :func:`check_model`
also runs the file once on a batch of 4 constant spectra: a graph that loads but fails or
gives non-finite points when run is refused before it reaches a robot.
"""

from __future__ import annotations

import json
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


def io_violations(inputs: Sequence, outputs: Sequence) -> list[str]:
    """Rules on the graph's inputs and outputs (onnxruntime ``NodeArg`` lists)."""
    out = []
    names = [i.name for i in inputs]
    if names != [MODEL_INPUT]:
        out.append(f"expected one input named '{MODEL_INPUT}', found {names}")
    else:
        inp = inputs[0]
        if inp.type != 'tensor(float)':
            out.append(f"input '{MODEL_INPUT}' must be tensor(float) (float32), found {inp.type}")
        shape = list(inp.shape)
        if len(shape) != 3 or shape[1:] != [SPECTRA_PER_SAMPLE, BINS]:
            out.append(f"input '{MODEL_INPUT}' must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], "
                       f'found {shape}')
        elif not _is_dynamic(shape[0]):
            out.append(f"input '{MODEL_INPUT}' must have a dynamic batch dimension, "
                       f'found {shape[0]}')
    onames = [o.name for o in outputs]
    if not onames or onames[0] != MODEL_OUTPUT:
        out.append(f"expected the first output named '{MODEL_OUTPUT}', found {onames}")
    else:
        o = outputs[0]
        if o.type != 'tensor(float)':
            out.append(f"output '{MODEL_OUTPUT}' must be tensor(float), found {o.type}")
        if len(o.shape) != 3 or list(o.shape)[1:] != [POINTS, 3]:
            out.append(f"output '{MODEL_OUTPUT}' must be [N, {POINTS}, 3], found {list(o.shape)}")
    for o in outputs[1:]:
        if o.name != MODEL_SIGMA_OUTPUT:
            out.append(f"outputs are '{MODEL_OUTPUT}' and optionally '{MODEL_SIGMA_OUTPUT}', "
                       f'found {onames}')
        elif o.type != 'tensor(float)':
            out.append(f"output '{MODEL_SIGMA_OUTPUT}' must be tensor(float), found {o.type}")
        elif len(o.shape) not in (2, 3) or list(o.shape)[1:] not in ([POINTS], [POINTS, 3]):
            out.append(f"output '{MODEL_SIGMA_OUTPUT}' must be [N, {POINTS}] or "
                       f'[N, {POINTS}, 3], found {list(o.shape)}')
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


def run_violations(session: ort.InferenceSession) -> list[str]:
    """Run a batch of 4 constant spectra; the output must be ``[4, 21, 3]`` and finite."""
    x = np.full((4, SPECTRA_PER_SAMPLE, BINS), PROBE_COUNTS, np.float32)
    names = [o.name for o in session.get_outputs()]
    try:
        y, *sigma = session.run(names, {MODEL_INPUT: x})
    except Exception as exc:  # onnxruntime raises its own exception types
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        return [f'the graph fails when run on a batch of 4: {first}']
    if y.shape != (4, POINTS, 3):
        return [f'a batch of 4 gives output shape {list(y.shape)}, not [4, {POINTS}, 3]']
    if not np.isfinite(y).all():
        return ['a batch of 4 constant spectra gives non-finite points']
    for s in sigma:
        if s.shape[:2] != (4, POINTS):
            return [f"a batch of 4 gives '{MODEL_SIGMA_OUTPUT}' of shape {list(s.shape)}"]
        if not (np.isfinite(s).all() and (s >= 0).all()):
            return [f"a batch of 4 constant spectra gives '{MODEL_SIGMA_OUTPUT}' that is not "
                    'finite and >= 0']
    return []


def check_model(path: Path) -> list[str]:
    """Violations of §4 by the ONNX file at ``path`` (loads it with onnxruntime on the CPU)."""
    if not path.is_file():
        return [f'{path}: no such model file']
    try:
        session = ort.InferenceSession(str(path), providers=['CPUExecutionProvider'])
    except Exception as exc:  # onnxruntime raises its own exception types
        return [f'{path}: not a loadable ONNX model: {str(exc).strip().splitlines()[0]}']
    out = io_violations(session.get_inputs(), session.get_outputs())
    out += metadata_violations(session.get_modelmeta().custom_metadata_map)
    if not out:
        out += run_violations(session)
    return out
