"""``seabreeze`` backend: an Ocean Insight spectrometer through python-seabreeze.

Opens the device by serial number (or the first available), sets the integration time,
reads raw counts (optionally with the device's electric-dark and nonlinearity corrections),
subtracts a dark spectrum when one is given, and resamples the device's pixel wavelengths
onto the contract's 125-bin grid (812–871 nm) by overlap averaging: each bin is the mean of the
pixels it covers, weighted by the covered width, so counts keep their per-pixel scale and no
pixel is counted twice (a 2048-pixel, ~0.3 nm/pixel device gives ~1.6 pixels per 0.47 nm bin;
point interpolation would throw a third of the light away). A device error or unplug surfaces
as :class:`DeviceError`; the acquisition loop closes and reopens with back-off.

Not yet run against hardware: tested against a fake with the API of
``seabreeze.spectrometers.Spectrometer`` (``from_serial_number``, ``integration_time_micros``,
``integration_time_micros_limits``, ``wavelengths``, ``intensities``, ``max_intensity``,
``model``, ``serial_number``, ``close``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.drivers.acquisition import now_ns
from edgefbg_ros.drivers.base import Backend, DeviceError, Sample
from edgefbg_ros.errors import FileContentError


def bin_edges(centers: np.ndarray) -> np.ndarray:
    """Cell edges ``[n+1]`` of increasing centers: midpoints, ends mirrored."""
    c = np.asarray(centers, np.float64)
    mid = 0.5 * (c[1:] + c[:-1])
    return np.concatenate([[c[0] - (mid[0] - c[0])], mid, [c[-1] + (c[-1] - mid[-1])]])


def rebin_matrix(src_centers: np.ndarray, dst_centers: np.ndarray) -> tuple[np.ndarray, slice]:
    """Overlap-averaging matrix ``R [len(dst), k]`` and the source slice it applies to.

    ``dst = R @ src[slice]``; each row sums to 1. Raises :class:`DeviceError` when the source
    does not cover the destination range or is not increasing.
    """
    src = np.asarray(src_centers, np.float64)
    if src.ndim != 1 or len(src) < 2 or not np.all(np.diff(src) > 0):
        raise DeviceError('device pixel wavelengths must be a strictly increasing 1-D array')
    se, de = bin_edges(src), bin_edges(dst_centers)
    if se[0] > de[0] or se[-1] < de[-1]:
        raise DeviceError(f'device covers {se[0]:.1f}–{se[-1]:.1f} nm, the grid needs '
                          f'{de[0]:.1f}–{de[-1]:.1f} nm')
    lo = max(int(np.searchsorted(se, de[0], side='right')) - 1, 0)
    hi = min(int(np.searchsorted(se, de[-1], side='left')), len(src))
    cells = se[lo:hi + 1]
    overlap = np.clip(np.minimum(de[1:, None], cells[None, 1:])
                      - np.maximum(de[:-1, None], cells[None, :-1]), 0.0, None)
    return overlap / overlap.sum(axis=1, keepdims=True), slice(lo, hi)


def _spectrometer_class():
    try:
        from seabreeze.spectrometers import Spectrometer
    except ImportError as exc:
        raise RuntimeError(f'the seabreeze backend needs python-seabreeze: {exc}') from exc
    return Spectrometer


class SeabreezeBackend(Backend):
    """A real spectrometer; ``spectrometer_cls`` replaces ``seabreeze``'s class in tests.

    ``dark``: a ``.npy`` file or array of 125 counts on the grid, subtracted after resampling.
    The stamp is the middle of the exposure: the time ``intensities()`` returned less half the
    integration time.
    """

    name = 'seabreeze'

    def __init__(self, serial: str = '', integration_time_us: int = 10_000,
                 correct_dark_counts: bool = False, correct_nonlinearity: bool = False,
                 dark=None, *, clock: Callable[[], int] = now_ns,
                 spectrometer_cls=None) -> None:
        self.serial = serial
        self.integration_time_us = int(integration_time_us)
        self.correct_dark_counts = bool(correct_dark_counts)
        self.correct_nonlinearity = bool(correct_nonlinearity)
        self.clock = clock
        self._cls = spectrometer_cls or _spectrometer_class()
        self.wavelengths = wavelength_grid()
        self.dark = self._load_dark(dark)
        self.device = None
        self.hardware_id = f'seabreeze:{serial or "first"}'
        self._matrix = None
        self._roi = slice(0, 0)
        self._max = np.inf

    def _load_dark(self, dark) -> np.ndarray | None:
        if dark is None or (isinstance(dark, str) and not dark):
            return None
        try:
            arr = np.load(dark) if isinstance(dark, (str, Path)) else np.asarray(dark)
        except (ValueError, EOFError) as exc:  # not a .npy file (numpy says which), truncated
            raise FileContentError(f'dark spectrum {dark}: not a readable .npy file ({exc})') \
                from None
        arr = np.asarray(arr, np.float32).ravel()
        if arr.shape != self.wavelengths.shape:
            raise FileContentError(f'dark spectrum must have {self.wavelengths.size} bins on the '
                                   f'grid, got {arr.size}')
        return arr

    def open(self) -> None:
        """Connect, set the integration time, and build the resampling matrix."""
        try:
            dev = (self._cls.from_serial_number(self.serial) if self.serial
                   else self._cls.from_first_available())
        except Exception as exc:  # seabreeze raises SeaBreezeError, pyusb USBError, ...
            raise DeviceError(f'no spectrometer {self.serial or "(first available)"}: '
                              f'{exc}') from exc
        try:
            lo, hi = dev.integration_time_micros_limits
            if not lo <= self.integration_time_us <= hi:
                raise DeviceError(f'integration time {self.integration_time_us} µs outside '
                                  f'the device limits {lo}–{hi} µs')
            dev.integration_time_micros(self.integration_time_us)
            self._matrix, self._roi = rebin_matrix(dev.wavelengths(), self.wavelengths)
            self._max = float(dev.max_intensity)
            self.hardware_id = f'{dev.model}:{dev.serial_number}'
        except DeviceError:
            dev.close()
            raise
        except Exception as exc:
            dev.close()
            raise DeviceError(f'configuring the spectrometer failed: {exc}') from exc
        self.device = dev

    def read_grid(self) -> tuple[np.ndarray, bool]:
        """One reading resampled onto the grid (dark not subtracted) and whether it clipped."""
        if self.device is None:
            raise DeviceError('spectrometer not open')
        try:
            raw = np.asarray(self.device.intensities(
                correct_dark_counts=self.correct_dark_counts,
                correct_nonlinearity=self.correct_nonlinearity), np.float64)
        except Exception as exc:
            raise DeviceError(f'reading the spectrometer failed: {exc}') from exc
        roi = raw[self._roi]
        if roi.shape[0] != self._matrix.shape[1]:
            raise DeviceError(f'device returned {raw.size} pixels, expected '
                              f'{len(self.device.wavelengths())}')
        return (self._matrix @ roi).astype(np.float32), bool(roi.max() >= self._max)

    def acquire(self) -> Sample:
        """Block for one exposure; resample, subtract the dark."""
        spectrum, clipped = self.read_grid()
        stamp = self.clock() - self.integration_time_us * 500
        if self.dark is not None:
            spectrum = spectrum - self.dark
        return Sample(spectrum, stamp, None, clipped)

    def capture_dark(self, n: int = 20, path: str | Path | None = None) -> np.ndarray:
        """Average ``n`` readings (light source off) as the dark spectrum; optionally save .npy."""
        dark = np.mean([self.read_grid()[0] for _ in range(n)], axis=0).astype(np.float32)
        self.dark = dark
        if path:
            np.save(path, dark)
        return dark

    def close(self) -> None:
        """Release the USB device."""
        dev, self.device = self.device, None
        if dev is not None:
            dev.close()

    def info(self) -> dict:
        """Integration time, corrections and the device's full-scale count."""
        return {'integration_time_us': self.integration_time_us,
                'correct_dark_counts': self.correct_dark_counts,
                'dark_subtracted': self.dark is not None, 'max_intensity': self._max}
