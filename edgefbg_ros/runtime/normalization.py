"""Per-frame normalization of the spectra: what a lab day multiplies every bin by, cancelled.

The source's power, the connector's loss and the spectrometer's gain change from one lab day
to the next and multiply every bin of a spectrum alike (docs/physics.md §5, "What a new day
changes"). A model whose input scaling was fitted on a few days reads such a factor as a
shape. Dividing each spectrum by its own mean count, and multiplying by the training spectra's
mean count ``r`` so the values stay counts at the training level, cancels it exactly:
``n(x) = x r / max(mean_b x, FRAME_FLOOR r)``. What it gives away is the common mode of all
gratings together (the bend loss summed along the fiber); the edge gratings' shape signal is
in their differences (physics §1a).

A model file says it normalizes with ``edgefbg.input_normalization: frame`` and carries ``r``
as its graph's ``scale_in.frame_reference`` (docs/design.md §4); the graph does it, and the
input score (`input_score`) scores the normalized spectra, the model's own input. numpy only:
the inference node imports it; the training side's torch twin is ``learn.network.InputScaler``.
"""

from __future__ import annotations

import numpy as np

FRAME_FLOOR = 0.05
"""A frame whose mean count is below this fraction of ``r`` is scaled as if it were at it: so
dim (a dark frame, a broken connector) it is not a day's change to compensate, and its noise
is not amplified without bound."""


def frame_normalized(x, reference: float) -> np.ndarray:
    """``x r / max(mean over bins of x, FRAME_FLOOR r)`` for spectra ``[..., bins]`` (float64)."""
    x = np.asarray(x, np.float64)
    level = np.maximum(x.mean(axis=-1, keepdims=True), FRAME_FLOOR * reference)
    return x * (reference / level)
