"""What a driver backend is: open, acquire one sample at a time (blocking), close."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.errors import DeviceError  # noqa: F401 (re-exported)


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
    """Sleeps until evenly spaced deadlines (no drift); catches up after a short stall.

    A loop that fell behind by up to ``catch_up_s`` runs the missed deadlines back to back;
    :meth:`stamp` gives each sample the time it was due rather than the moment the late loop
    got to it, so stamps keep the exact period: a receiver counting stamp gaps
    (:mod:`edgefbg_ros.runtime.stamps`) counts only what was lost on the way, and a late
    sample's age includes its delay. Behind by more, the pacer resynchronises: ``skipped``
    counts the periods given up, which a receiver counts as lost (``lost_in_transport``)
    although they were never produced. ``overruns`` counts deadlines missed by more than one
    period.
    """

    def __init__(self, rate_hz: float, catch_up_s: float = 0.5) -> None:
        if rate_hz <= 0:
            raise ValueError(f'rate must be positive, got {rate_hz} Hz')
        self.period = 1.0 / rate_hz
        self.catch_up_s = float(catch_up_s)
        self._next: float | None = None
        self._start = 0.0
        self._origin_ns: int | None = None
        self.overruns = 0
        self.skipped = 0

    def wait(self, period: float | None = None) -> None:
        """Block until the next deadline; ``period`` overrides the spacing for this step."""
        now = time.monotonic()
        step = self.period if period is None else period
        if self._next is None:
            self._next = self._start = now
            return
        self._next += step
        delay = self._next - now
        if delay > 0:
            time.sleep(delay)
        elif -delay > step:
            self.overruns += 1
            if -delay > self.catch_up_s:
                self.skipped += int(-delay // step)
                self._next = now

    def stamp(self, clock: Callable[[], int]) -> int:
        """The due time of the sample just waited for, in ns of ``clock``.

        ``clock`` is read once per start (and after :meth:`reset`) and mapped back to the
        schedule's start; stamps add the schedule's elapsed time to that, so they keep the
        exact period however late the loop, and are never ahead of the deadline they stand for.
        """
        due = 0.0 if self._next is None else self._next - self._start
        if self._origin_ns is None:
            # anchor the schedule's start, not this call: a slow first sample (the twin
            # simulating its first block) must not push every later stamp into the future
            elapsed = time.monotonic() - self._start if self._next is not None else 0.0
            self._origin_ns = int(clock()) - int(round(elapsed * 1e9))
        return self._origin_ns + int(round(due * 1e9))

    def reset(self) -> None:
        """Start over (after a reconnect or a loop of a replay)."""
        self._next = None
        self._origin_ns = None
