"""A live digital twin for the driver's ``sim`` backend: one new spectrum per call.

The forward model is vectorized, so frames are computed in small blocks and served one by one;
a block of ``block`` frames costs a few milliseconds, i.e. well under 1 ms per call on
average at 100 Hz, while the shape advances smoothly by 1/rate_hz s each call.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.errors import ConfigError

from ..contract import wavelength_grid
from .presets import get_preset
from .twin import SessionStream, Twin


class LiveTwin:
    """Endless recording of one session of setup ``setup`` of ``sensor`` (`.step()` at 100 Hz).

    ``setup`` is the setup's index within its sensor (`sessions.global_setup_id`).
    """

    def __init__(self, preset: str = 'paper', seed: int = 0, rate_hz: float = 100.0, *,
                 setup: int = 0, session: int = 0, block: int = 20, sensor: int = 0,
                 **overrides):
        if not rate_hz > 0:
            raise ConfigError(f'rate_hz must be positive, got {rate_hz}')
        if block < 1:
            raise ConfigError(f'block must be at least 1, got {block}')
        self.cfg = get_preset(preset, **overrides)
        self.rate_hz = float(rate_hz)
        self.wavelengths = wavelength_grid()
        twin = Twin(self.cfg, sensor)
        self.setup_id = twin.setup_id(setup)
        self.sensor_id = twin.sensor
        self._stream = SessionStream(twin, self.setup_id, seed, session, self.rate_hz)
        self.session_id = self._stream.session.session_id
        self._block = block
        self._spectra = np.empty((0, len(self.wavelengths)), np.float32)
        self._markers = np.empty((0, self.cfg.mocap.markers, 3), np.float32)
        self._truth = self._markers
        self._i = 0
        self.frames = 0
        """Frames served so far."""
        self.truth = None
        """Noise-free markers of the last frame served (m)."""

    def step(self) -> tuple[np.ndarray, np.ndarray]:
        """The next frame: ``(spectrum float32[125] counts, markers float32[21, 3] m)``."""
        if self._i >= len(self._spectra):
            f = self._stream.next(self._block)
            self._spectra, self._markers, self._truth = f.spectra, f.markers, f.truth_markers
            self._i = 0
        i = self._i
        self._i += 1
        self.frames += 1
        self.truth = self._truth[i]
        return self._spectra[i], self._markers[i]

    @property
    def time_s(self) -> float:
        """Simulated time of the last frame served (s since the session started)."""
        return (self.frames - 1) / self.rate_hz
