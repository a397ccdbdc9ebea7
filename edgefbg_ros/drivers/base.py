"""What a driver backend is: open, acquire one sample at a time (blocking), close."""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np


class DeviceError(RuntimeError):
    """The device is gone or failed; the acquisition loop reconnects with back-off."""


@dataclass
class Sample:
    """One acquisition.

    ``spectrum``: float32 ``[125]`` counts on the contract grid (pushed into the sliding window)
    or ``[3, 125]`` when the source already holds triplets (replay). ``stamp_ns``: acquisition
    time (the newest spectrum's). ``markers``: ground truth ``[21, 3]`` m, or None.
    ``saturated``: whether the raw device reading clipped; None = judge from the counts.
    """

    spectrum: np.ndarray
    stamp_ns: int
    markers: np.ndarray | None = None
    saturated: bool | None = None


class Backend:
    """Base class: ``open()``, ``acquire() -> Sample`` (blocks until the next one), ``close()``.

    ``wavelengths`` (float32 [125] nm) is valid after ``open()``; ``hardware_id`` names the
    device for diagnostics; ``info()`` adds backend facts (integration time, preset...).
    ``acquire`` raises :class:`DeviceError` when the device is lost and ``StopIteration`` when
    a finite source is exhausted.
    """

    name = 'backend'
    hardware_id = ''
    wavelengths: np.ndarray

    def open(self) -> None:
        """Connect (or reconnect) to the source."""

    def acquire(self) -> Sample:
        """The next sample; blocks until it is due."""
        raise NotImplementedError

    def close(self) -> None:
        """Release the source; ``open()`` may be called again afterwards."""

    def info(self) -> dict:
        """Backend-specific facts for diagnostics."""
        return {}


class Pacer:
    """Sleeps until evenly spaced deadlines (no drift); resynchronises after a long stall.

    ``overruns`` counts deadlines missed by more than one period (the loop fell behind), and
    ``skipped`` the periods given up by resynchronising: samples the source never produced,
    which a receiver sees as a gap (the inference node's ``lost_in_transport`` counts them too).
    """

    def __init__(self, rate_hz: float) -> None:
        if rate_hz <= 0:
            raise ValueError(f'rate must be positive, got {rate_hz} Hz')
        self.period = 1.0 / rate_hz
        self._next: float | None = None
        self.overruns = 0
        self.skipped = 0

    def wait(self, period: float | None = None) -> None:
        """Block until the next deadline; ``period`` overrides the spacing for this step."""
        now = time.monotonic()
        step = self.period if period is None else period
        if self._next is None:
            self._next = now
            return
        self._next += step
        delay = self._next - now
        if delay > 0:
            time.sleep(delay)
        elif -delay > step:
            self.overruns += 1
            self.skipped += int(-delay // step)
            self._next = now

    def reset(self) -> None:
        """Start over (after a reconnect or a loop of a replay)."""
        self._next = None
