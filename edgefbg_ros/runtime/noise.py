"""The read-out noise of a stream of spectra, against the noise a model was trained at.

A learned model reads the spectra at the noise level of its training recordings: at twice
the twin's read-out noise the shipped model's tip error doubles (models/README.md,
``bench_noise.py``), while a spectrometer's noise changes with its unit, integration time and
scans to average. The exported model carries its training recordings' noise
(``edgefbg.input_noise_fano``, written by ``learn.export``); the inference node estimates
the live stream's with the same estimator (`noise_fano`) and says on ``/diagnostics`` when
it is well above (`NoiseMonitor`).

The noise of a frame is half the variance of the difference of consecutive spectra (10 ms
apart the shape hardly moves, so the difference is mostly the two frames' noise:
`frame_noise_variance`, which the input scaling's noise floor also uses). Shot noise grows
with the light (physics note §1(f): Poisson shot noise plus read noise, independent between
frames), and bending changes the light: over 2-s windows of one twin recording that variance
ranged 528–1023 counts². `noise_fano` divides each bin's variance by its mean counts first
(a Fano factor, in counts) and takes the median over bins: 0.79–0.99 over the same windows.
"""

from __future__ import annotations

import math

import numpy as np

METADATA_KEY = 'input_noise_fano'
"""``edgefbg.`` metadata key (without the prefix): the training recordings' `noise_fano`."""
MIN_FRAMES = 20
"""Frames before the live estimate is reported (fewer give a median of few differences)."""


def _frame_noise(spectra: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(x, var)``: the samples as float64 and each bin's half variance of differences.

    ``spectra`` ``[N, k >= 2, bins]`` of consecutive spectra; the two estimators' common part.
    """
    x = np.asarray(spectra, np.float64)
    if x.ndim != 3 or x.shape[1] < 2:
        raise ValueError(f'noise estimate: needs samples of consecutive spectra '
                         f'[N, k >= 2, bins], got {x.shape}')
    return x, np.diff(x, axis=1).reshape(-1, x.shape[-1]).var(axis=0) / 2.0


def bin_noise_variance(spectra: np.ndarray) -> np.ndarray:
    """Each bin's noise variance ``[bins]`` (counts²) from samples ``[N, k >= 2, bins]``.

    Half the variance of consecutive spectra's differences, bin by bin: the weights of the
    twin fit's residuals (`sim.twin_fit`).
    """
    return _frame_noise(spectra)[1]


def frame_noise_variance(spectra: np.ndarray) -> float:
    """Noise variance per bin (counts²) of samples ``[N, k >= 2, bins]`` of consecutive spectra.

    The median over bins of half the variance of consecutive spectra's differences.
    """
    var = float(np.median(_frame_noise(spectra)[1]))
    if not var > 0:
        raise ValueError('noise estimate: consecutive spectra are identical (no noise to '
                         'estimate from)')
    return var


def noise_fano(spectra: np.ndarray) -> float:
    """Noise of samples ``[N, k >= 2, bins]`` of consecutive spectra relative to their light.

    The median over bins of half the variance of consecutive spectra's differences divided by
    the bin's mean counts (floored at 1 count): for shot noise alone the detector's counts per
    electron, whatever the light level.
    """
    x, var = _frame_noise(spectra)
    light = np.maximum(x.reshape(-1, x.shape[-1]).mean(axis=0), 1.0)
    return float(np.median(var / light))


def typical_noise(spectra: np.ndarray, recordings: np.ndarray) -> float:
    """The median over recordings of each one's `noise_fano`: a typical training recording's.

    ``recordings`` ``[N, ...]``: the recording of each sample (e.g. its sensor, setup and
    session); a pooled estimate would weigh a noisier recording by its variance.
    """
    _, which = np.unique(np.asarray(recordings).reshape(len(spectra), -1), axis=0,
                         return_inverse=True)
    which = which.reshape(-1)
    return float(np.median([noise_fano(spectra[which == k]) for k in range(which.max() + 1)]))


def training_noise(metadata: dict[str, str]) -> float | None:
    """The model's training noise (`noise_fano`, counts) from its metadata (no key prefix).

    None if the file does not say (files exported before 852395a, 2026-12-23) or says nonsense.
    """
    try:
        value = float(metadata[METADATA_KEY])
    except (KeyError, ValueError):
        return None
    return value if math.isfinite(value) and value > 0 else None


class NoiseMonitor:
    """The `noise_fano` of the last ``frames`` accepted frames against the model's.

    ``add`` keeps each frame in a ring buffer (no per-frame statistics); `estimate` computes
    the statistic on demand, once per diagnostics period.
    """

    def __init__(self, reference: float | None, frames: int = 200,
                 spectra: int = 3, bins: int = 125):
        if frames < MIN_FRAMES:
            raise ValueError(f'noise monitor: frames must be >= {MIN_FRAMES}, got {frames}')
        self.reference = reference
        self._frames = np.zeros((frames, spectra, bins))
        self._count = 0

    def add(self, frame: np.ndarray) -> None:
        """One accepted frame ``[k, bins]`` (already checked finite)."""
        self._frames[self._count % len(self._frames)] = frame
        self._count += 1

    def estimate(self) -> float:
        """`noise_fano` of the recent frames (counts); nan before `MIN_FRAMES`."""
        n = min(self._count, len(self._frames))
        if n < MIN_FRAMES:
            return math.nan
        return noise_fano(self._frames[:n])

    def ratio(self, estimate: float | None = None) -> float:
        """The recent noise's standard deviation over the training's; nan if either is unknown.

        ``estimate``: `estimate`'s value where the caller has it already (computed otherwise).
        """
        var = self.estimate() if estimate is None else estimate
        if self.reference is None or not math.isfinite(var):
            return math.nan
        return math.sqrt(var / self.reference)
