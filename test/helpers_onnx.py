"""Dummy ONNX shape models that follow docs/design.md §4, for tests (numpy + onnx.helper only).

``build_dummy_model(path, **overrides)`` writes a model whose output is a fixed deterministic
function of its input (a fixed linear map onto a straight 30 cm fiber bent by a few mm);
:func:`dummy_points` computes the same in numpy. Keyword arguments change the graph
(``input_name``, ``output_name``, ``bins``, ``spectra``, ``points``, ``batch=1``,
``input_dtype=TensorProto.DOUBLE``, ``extra_output``, ``state=(K, D)`` for a recurrent state,
whose step :func:`dummy_step` computes in numpy) or the metadata (``trained_on='x'``
sets a key, ``metrics=None`` drops it) so that contract checks can be exercised. The builder
lives in :mod:`edgefbg_ros.runtime.dummy` (the demo falls back to it).
"""

from edgefbg_ros.runtime.dummy import (
    BINS,
    DEFAULT_METADATA,
    POINTS,
    SPECTRA,
    build_dummy_model,
    dummy_points,
    dummy_step,
    dummy_weights,
)

__all__ = ['BINS', 'DEFAULT_METADATA', 'POINTS', 'SPECTRA', 'build_dummy_model',
           'dummy_points', 'dummy_step', 'dummy_weights']
