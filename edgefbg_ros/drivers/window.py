"""The sliding window of the last three spectra (docs/design.md §3: a triplet per spectrum)."""

from __future__ import annotations

import numpy as np

from edgefbg_ros.contract import BINS, SPECTRA_PER_SAMPLE


class SlidingWindow:
    """Holds the last three spectra, oldest first; ``push`` returns a triplet once full."""

    def __init__(self, size: int = SPECTRA_PER_SAMPLE, bins: int = BINS) -> None:
        self._buf = np.zeros((size, bins), np.float32)
        self._count = 0

    def push(self, spectrum: np.ndarray) -> np.ndarray | None:
        """Add the newest spectrum; return a copy of the window ``[3, 125]`` or None if short."""
        self._buf[:-1] = self._buf[1:]
        self._buf[-1] = spectrum
        self._count = min(self._count + 1, len(self._buf))
        return self._buf.copy() if self._count == len(self._buf) else None

    def clear(self) -> None:
        """Forget the window (after a reconnect: never mix spectra across a gap)."""
        self._count = 0
