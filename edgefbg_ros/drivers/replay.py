"""``replay`` backend: triplets from a data set (``.npz``, a directory of them, or a bag).

Loaded through DATA's ``load_dataset``, which pairs a bag's spectra with its mocap frames, so
``.npz`` files and bags replay the same way. Each sample is already a triplet and goes out
unchanged, with its markers (if finite anywhere) on ``/mocap/markers``. Timing: the recorded
stamps' spacing (``rate_hz=0``) or a fixed rate; ``loop`` starts over at the end. With
``restamp`` (default) each triplet is stamped with the time it is due (``Pacer.stamp``), as a
live driver would; without it the recorded stamps go out.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.drivers.acquisition import now_ns
from edgefbg_ros.drivers.base import Backend, Pacer, Sample

MAX_GAP_S = 1.0
"""Recorded gaps longer than this (session boundaries) are replayed as one median period."""


class ReplayBackend(Backend):
    """Replays ``source``: a path for ``load_dataset`` or an object with ``spectra`` etc."""

    name = 'replay'

    def __init__(self, source, rate_hz: float = 0.0, loop: bool = True, restamp: bool = True,
                 *, clock: Callable[[], int] = now_ns) -> None:
        if isinstance(source, (str, Path)):
            self.hardware_id = f'replay:{Path(source).name}'
            source = load_dataset(source)
        else:
            self.hardware_id = 'replay:arrays'
        self.spectra = np.asarray(source.spectra, np.float32)
        if self.spectra.ndim != 3 or len(self.spectra) == 0:
            raise ValueError(f'replay needs a non-empty [N, 3, 125] spectra array, got '
                             f'{self.spectra.shape}')
        n = len(self.spectra)
        self.points = getattr(source, 'points', None)
        stamps = getattr(source, 'stamp_ns', None)
        self.stamp_ns = (np.asarray(stamps, np.int64) if stamps is not None
                         else np.arange(n, dtype=np.int64) * 10_000_000)
        wl = getattr(source, 'wavelengths', None)
        self.wavelengths = np.asarray(wavelength_grid() if wl is None else wl, np.float32)
        gaps = np.diff(self.stamp_ns) * 1e-9
        ok = (gaps > 0) & (gaps < MAX_GAP_S)
        median = float(np.median(gaps[ok])) if ok.any() else 0.01
        self.periods = np.where(ok, gaps, median) if n > 1 else np.zeros(0)
        self.rate_hz, self.loop, self.restamp, self.clock = float(rate_hz), loop, restamp, clock
        self.pacer = Pacer(self.rate_hz if self.rate_hz > 0 else 1.0 / median)
        self._k = 0
        self.loops = 0

    def open(self) -> None:
        """Restart the schedule where the replay stands."""
        self.pacer.reset()

    def acquire(self) -> Sample:
        """The next recorded triplet at its due time."""
        if self._k >= len(self.spectra):
            if not self.loop:
                raise StopIteration
            self._k = 0
            self.loops += 1
            self.pacer.reset()
        k = self._k
        period = None if self.rate_hz > 0 or k == 0 else float(self.periods[k - 1])
        self.pacer.wait(period)
        self._k += 1
        stamp = self.pacer.stamp(self.clock) if self.restamp else int(self.stamp_ns[k])
        markers = None
        if self.points is not None and np.isfinite(self.points[k]).any():
            markers = self.points[k]
        return Sample(self.spectra[k], stamp, markers)

    def info(self) -> dict:
        """Position in the replay and loop count."""
        return {'samples': len(self.spectra), 'position': self._k, 'loops': self.loops,
                'rate_hz': self.rate_hz or 'recorded', 'overruns': self.pacer.overruns,
                'skipped': self.pacer.skipped}
