"""Per-grating peak power from raw spectra (docs/physics.md §2, step 1).

The gratings' positions are not taken from any simulator or datasheet: they are found in the
training recordings, as the peaks of the mean spectrum (``scipy.signal.find_peaks``, the
``n_gratings`` most prominent), with a band around each peak from ``scipy.signal.peak_widths``.
A grating's power is the band's area above a linear local background drawn between the two
bins just outside the band, so an additive floor (connector reflection, Rayleigh) does not
dilute the intensity ratios; the signal is then ``s_j = ln(P_j / P_j,ref)`` with the training
median as reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.signal import find_peaks, peak_widths

from edgefbg_ros.errors import ConfigError, DatasetError

MIN_POWER = 1.0
"""Floor (counts·bins) of a band power before the logarithm, so a dark band stays finite."""


@dataclass
class Bands:
    """Where each grating sits on the bin axis; inclusive bin ranges ``[lo, hi]``."""

    peak: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

    def to_dict(self) -> dict:
        """JSON-ready lists of ints."""
        return {k: [int(v) for v in getattr(self, k)] for k in ('peak', 'lo', 'hi')}

    @classmethod
    def from_dict(cls, d: dict) -> Bands:
        """Inverse of :meth:`to_dict`."""
        return cls(**{k: np.asarray(d[k], dtype=np.int64) for k in ('peak', 'lo', 'hi')})


def find_bands(mean_spectrum: np.ndarray, n_gratings: int, width_factor: float = 1.5) -> Bands:
    """The ``n_gratings`` most prominent peaks of a mean spectrum, in wavelength order.

    Each band spans ``width_factor`` times the peak's full width at half prominence, at least
    one bin either side, and never crosses the midpoint to a neighbouring peak.
    """
    m = np.asarray(mean_spectrum, dtype=np.float64)
    peaks, props = find_peaks(m, prominence=0.0)
    if len(peaks) < n_gratings:
        raise DatasetError(f'found only {len(peaks)} peaks in the mean training spectrum, the '
                           f'sensor has {n_gratings} gratings')
    keep = np.sort(peaks[np.argsort(props['prominences'])[::-1][:n_gratings]])
    widths = peak_widths(m, keep, rel_height=0.5)[0]
    half = np.maximum(np.ceil(0.5 * width_factor * widths), 1).astype(np.int64)
    mids = (keep[:-1] + keep[1:]) // 2
    left_limit = np.concatenate([[1], mids + 1])
    right_limit = np.concatenate([mids, [len(m) - 2]])
    lo = np.clip(keep - half, left_limit, keep)
    hi = np.clip(keep + half, keep, right_limit)
    return Bands(peak=keep, lo=lo, hi=hi)


def band_powers(spectra: np.ndarray, bands: Bands) -> np.ndarray:
    """Band area above the linear edge background, ``[..., n_gratings]``, floored at 1.

    ``spectra`` is ``[..., bins]`` counts.
    """
    x = np.asarray(spectra, dtype=np.float64)
    cs = np.concatenate([np.zeros(x.shape[:-1] + (1,)), np.cumsum(x, axis=-1)], axis=-1)
    area = cs[..., bands.hi + 1] - cs[..., bands.lo]
    left = x[..., np.maximum(bands.lo - 1, 0)]
    right = x[..., np.minimum(bands.hi + 1, x.shape[-1] - 1)]
    width = (bands.hi - bands.lo + 1).astype(np.float64)
    return np.maximum(area - 0.5 * (left + right) * width, MIN_POWER)


def triplet_signal(spectra: np.ndarray, frames: str) -> np.ndarray:
    """The spectrum the classical method reads from a ``[N, 3, bins]`` sample.

    ``'mean'`` averages the three consecutive spectra (√3 less noise, shape lag of one frame);
    ``'last'`` takes the newest, the one the sample's stamp and markers belong to.
    """
    s = np.asarray(spectra, dtype=np.float64)
    if s.ndim != 3:
        raise ValueError(f'spectra must be [N, 3, bins], got {s.shape}')
    if frames == 'mean':
        return s.mean(axis=1)
    if frames == 'last':
        return s[:, -1]
    raise ConfigError(f"frames must be 'mean' or 'last', got {frames!r}")
