"""``sim`` backend: the digital twin (``edgefbg_ros.sim.live.LiveTwin``) running live.

One ``twin.step()`` per period of ``rate_hz`` gives the next spectrum and the ground-truth
markers of the same instant; the driver publishes the markers on ``/mocap/markers`` with the
triplet's stamp, so the whole pipeline can be checked live.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from edgefbg_ros.drivers.acquisition import now_ns
from edgefbg_ros.drivers.base import Backend, Pacer, Sample
from edgefbg_ros.sim.live import LiveTwin


class SimBackend(Backend):
    """The twin at ``rate_hz`` with a named preset and seed; ``twin_factory`` for tests.

    The twin is built here, not in the acquisition thread, so a bad preset or rate stops the
    driver at start with the twin's ConfigError (exit 2) instead of a thread dying later.
    """

    name = 'sim'

    def __init__(self, preset: str = 'paper', seed: int = 0, rate_hz: float = 100.0, *,
                 sensor: int = 0, setup: int = 0, clock: Callable[[], int] = now_ns,
                 twin_factory=None) -> None:
        self.preset, self.seed, self.rate_hz = preset, int(seed), float(rate_hz)
        self.sensor, self.setup = int(sensor), int(setup)
        self.clock = clock
        self._factory = twin_factory or LiveTwin
        self.pacer = Pacer(self.rate_hz)
        self.twin = self._factory(preset=self.preset, seed=self.seed, rate_hz=self.rate_hz,
                                  sensor=self.sensor, setup=self.setup)
        self.wavelengths = np.asarray(self.twin.wavelengths, np.float32)
        self.hardware_id = f'sim:{preset}:seed{seed}' + (
            f':sensor{self.sensor}:setup{self.setup}' if self.sensor or self.setup else '')

    def open(self) -> None:
        """Restart the schedule (the twin and its shape state survive a reconnect)."""
        self.pacer.reset()

    def acquire(self) -> Sample:
        """Wait for the next period, step the twin, stamp with the period's deadline."""
        self.pacer.wait()
        spectrum, markers = self.twin.step()
        return Sample(np.asarray(spectrum, np.float32), self.pacer.stamp(self.clock),
                      np.asarray(markers, np.float32))

    def info(self) -> dict:
        """Preset, seed, sensor, setup, rate and how often the loop fell behind."""
        return {'preset': self.preset, 'seed': self.seed, 'sensor': self.sensor,
                'setup': self.setup, 'configured_rate_hz': self.rate_hz,
                'overruns': self.pacer.overruns,
                'skipped': self.pacer.skipped}
