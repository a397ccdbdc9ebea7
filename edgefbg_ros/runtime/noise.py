"""The read-out noise of a stream of spectra, against the noise a model was trained at.

A learned model reads the spectra at the noise level of its training recordings: at twice
the twin's read-out noise the shipped model's tip error doubles (models/README.md,
``bench_noise.py``), while a spectrometer's noise changes with its unit, integration time and
scans to average. The exported model carries its training recordings' noise
(``edgefbg.input_noise_counts2``, written by ``learn.export``); the inference node estimates
the live stream's with the same estimator (`frame_noise_variance`) and says on
``/diagnostics`` when it is well above (`NoiseMonitor`).

The estimator: half the variance of the difference of consecutive spectra (10 ms apart the
shape hardly moves, so the difference is mostly the two frames' noise), median over the 125
bins (physics note §1(f): Poisson shot and read noise, independent between frames).
"""

from __future__ import annotations

import math

import numpy as np

METADATA_KEY = 'input_noise_counts2'
"""``edgefbg.`` metadata key (without the prefix): the training recordings' noise, counts²."""
MIN_FRAMES = 20
"""Frames before the live estimate is reported (fewer give a median of few differences)."""


def frame_noise_variance(spectra: np.ndarray) -> float:
    """Noise variance per bin (counts²) of samples ``[N, k >= 2, bins]`` of consecutive spectra.

    The median over bins of half the variance of consecutive spectra's differences.
    """
    x = np.asarray(spectra, np.float64)
    if x.ndim != 3 or x.shape[1] < 2:
        raise ValueError(f'noise estimate: needs samples of consecutive spectra '
                         f'[N, k >= 2, bins], got {x.shape}')
    diff = np.diff(x, axis=1).reshape(-1, x.shape[-1])
    var = float(np.median(diff.var(axis=0)) / 2.0)
    if not var > 0:
        raise ValueError('noise estimate: consecutive spectra are identical (no noise to '
                         'estimate from)')
    return var


def training_noise(metadata: dict[str, str]) -> float | None:
    """The model's training noise (counts²) from its metadata (keys without the prefix).

    None if the file does not say (files exported before session 22) or says nonsense.
    """
    try:
        value = float(metadata[METADATA_KEY])
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0 else None


class NoiseMonitor:
    """The noise of the last ``frames`` accepted frames ``[k, bins]``, against ``reference``.

    ``add`` keeps each frame's consecutive differences in a ring buffer (no per-frame
    statistics); `estimate` computes the median over bins of their variance on demand, once
    per diagnostics period.
    """

    def __init__(self, reference_counts2: float | None, frames: int = 200,
                 spectra: int = 3, bins: int = 125):
        if frames < MIN_FRAMES:
            raise ValueError(f'noise monitor: frames must be >= {MIN_FRAMES}, got {frames}')
        self.reference = reference_counts2
        self._diffs = np.zeros((frames, spectra - 1, bins))
        self._count = 0

    def add(self, frame: np.ndarray) -> None:
        """One accepted frame ``[k, bins]`` (already checked finite)."""
        self._diffs[self._count % len(self._diffs)] = np.diff(frame, axis=0)
        self._count += 1

    def estimate(self) -> float:
        """Noise variance per bin (counts²) of the recent frames; nan before `MIN_FRAMES`."""
        n = min(self._count, len(self._diffs))
        if n < MIN_FRAMES:
            return math.nan
        diff = self._diffs[:n].reshape(-1, self._diffs.shape[-1])
        return float(np.median(diff.var(axis=0)) / 2.0)

    def ratio(self) -> float:
        """The recent noise's standard deviation over the training's; nan if either is unknown."""
        var = self.estimate()
        if self.reference is None or not math.isfinite(var):
            return math.nan
        return math.sqrt(var / self.reference)
