"""Fakes for the driver backends: a twin and a spectrometer with seabreeze's API."""

from __future__ import annotations

import threading
import time

import numpy as np

from edgefbg_ros.contract import POINTS, wavelength_grid


class FakeTwin:
    """Stands in for ``edgefbg_ros.sim.live.LiveTwin``: spectrum k is filled with k + 1000."""

    def __init__(self, preset='paper', seed=0, rate_hz=100.0, sensor=0, setup=0):
        self.preset, self.seed, self.rate_hz = preset, seed, rate_hz
        self.sensor, self.setup = sensor, setup
        self.wavelengths = wavelength_grid()
        self.k = 0

    def step(self):
        self.k += 1
        spectrum = np.full(125, 1000.0 + self.k, np.float32)
        spectrum[60] = 20000.0
        markers = np.zeros((POINTS, 3), np.float32)
        markers[:, 0] = np.linspace(0, 0.3, POINTS)
        markers[-1, 1] = self.k * 1e-4
        return spectrum, markers


class FakeSpectrometer:
    """The API of ``seabreeze.spectrometers.Spectrometer`` over a simulated 2048-pixel device.

    Pixel i reads ``level + slope * wavelength``; ``unplugged`` (class-wide) makes every call
    fail as a vanished USB device does, and opening fail until it is cleared.
    """

    devices = {'FLMS12345': 'FLAME-S', 'USB4F0001': 'USB4000'}
    unplugged = threading.Event()
    opened: list = []

    def __init__(self, serial):
        self.serial_number = serial
        self.model = self.devices[serial]
        self.pixels = 2048
        self._wl = np.linspace(340.0, 1030.0, self.pixels)
        self.max_intensity = 65535.0
        self.integration_time_micros_limits = (1000, 65_000_000)
        self.integration_us = None
        self.level, self.slope = 500.0, 0.0
        self.closed = False
        self.reads = 0
        FakeSpectrometer.opened.append(self)

    @classmethod
    def from_serial_number(cls, serial=None):
        if cls.unplugged.is_set():
            raise RuntimeError('SeaBreezeError: No device attached')
        if serial is None:
            return cls.from_first_available()
        if serial not in cls.devices:
            raise RuntimeError(f'SeaBreezeError: No device attached with serial {serial}')
        return cls(serial)

    @classmethod
    def from_first_available(cls):
        if cls.unplugged.is_set():
            raise RuntimeError('SeaBreezeError: No device attached')
        return cls(next(iter(cls.devices)))

    def _alive(self):
        if self.closed or self.unplugged.is_set():
            raise RuntimeError('USBError: [Errno 19] No such device')

    def integration_time_micros(self, us):
        self._alive()
        self.integration_us = us

    def wavelengths(self):
        self._alive()
        return self._wl.copy()

    def intensities(self, correct_dark_counts=False, correct_nonlinearity=False):
        self._alive()
        time.sleep(0.001)
        self.reads += 1
        out = self.level + self.slope * self._wl + self.reads
        if correct_dark_counts:
            out = out - 100.0
        return np.minimum(out, self.max_intensity)

    def close(self):
        self.closed = True
