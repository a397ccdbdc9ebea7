"""The acquisition loop: a backend in its own thread, the sliding window, reconnects.

Acquisition runs outside the ROS executor so a slow or hung device never blocks callbacks
(issue: "acquisition in its own thread so the executor never blocks"). Each new spectrum
makes one triplet (window of three) handed to ``on_triplet``; a lost device is closed and
reopened with exponential back-off, and the window restarts so no triplet spans a gap.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.drivers.base import Backend, DeviceError, Sample
from edgefbg_ros.drivers.window import SlidingWindow
from edgefbg_ros.runtime.frames import SATURATION_COUNTS
from edgefbg_ros.runtime.stats import RateMeter

log = logging.getLogger(__name__)

TripletSink = Callable[[np.ndarray, int, 'np.ndarray | None'], None]
"""``sink(triplet float32 [3,125], stamp_ns, markers [21,3] | None)``."""


@dataclass(frozen=True)
class AcquisitionConfig:
    """Reconnect back-off (seconds, doubling from min to max) and the saturation threshold.

    ``saturation_counts``: a spectrum reaching it counts as saturated when the backend cannot
    tell from the raw reading (:data:`~edgefbg_ros.runtime.frames.SATURATION_COUNTS`).
    """

    reconnect_min_s: float = 0.5
    reconnect_max_s: float = 10.0
    saturation_counts: float = SATURATION_COUNTS


class Acquisition:
    """Runs ``backend`` on a thread; ``state`` is connecting / connected / disconnected / done.

    Any other exception (a bug, a backend raising what it should not) ends the thread in state
    ``failed`` with ``last_error`` set and logged, so diagnostics report it instead of a
    silent "connecting".
    """

    def __init__(self, backend: Backend, sink: TripletSink,
                 config: AcquisitionConfig = AcquisitionConfig(),
                 on_state: Callable[[str, str], None] | None = None) -> None:
        self.backend = backend
        self.sink = sink
        self.config = config
        self.on_state = on_state
        self.window = SlidingWindow()
        self.rate = RateMeter()
        self.state = 'idle'
        self.last_error = ''
        self.spectra = 0
        self.triplets = 0
        self.saturated = 0
        self.reconnects = 0
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> Acquisition:
        """Start the thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f'edgefbg-{self.backend.name}',
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 3.0) -> None:
        """Ask the loop to end and wait for it; closes the backend."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def running(self) -> bool:
        """Whether the thread is alive."""
        return self._thread is not None and self._thread.is_alive()

    def _set_state(self, state: str, detail: str = '') -> None:
        if state != self.state:
            self.state = state
            if detail:
                self.last_error = detail
            if self.on_state is not None:
                self.on_state(state, detail)

    def _connect(self) -> bool:
        delay = self.config.reconnect_min_s
        while not self._stop.is_set():
            self._set_state('connecting')
            try:
                self.backend.open()
                self.window.clear()
                self._set_state('connected')
                return True
            except (DeviceError, OSError) as exc:
                self._set_state('disconnected', f'{type(exc).__name__}: {exc}')
                log.warning('%s: cannot open (%s); retrying in %.1f s', self.backend.name, exc,
                            delay)
                if self._stop.wait(delay):
                    break
                delay = min(2.0 * delay, self.config.reconnect_max_s)
        return False

    def handle(self, sample: Sample) -> None:
        """Window one sample and hand the triplet, if any, to the sink."""
        x = np.asarray(sample.spectrum, np.float32)
        self.spectra += 1
        saturated = sample.saturated
        if saturated is None:
            saturated = bool((x >= self.config.saturation_counts).any())
        self.saturated += int(saturated)
        triplet = x if x.ndim == 2 else self.window.push(x)
        if triplet is None:
            return
        self.triplets += 1
        self.rate.tick()
        self.sink(triplet, int(sample.stamp_ns), sample.markers)

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                if self.state != 'connected' and not self._connect():
                    break
                try:
                    sample = self.backend.acquire()
                except StopIteration:
                    self._set_state('done')
                    break
                except (DeviceError, OSError) as exc:
                    self.reconnects += 1
                    self._set_state('disconnected', f'{type(exc).__name__}: {exc}')
                    log.warning('%s: device lost (%s); reconnecting', self.backend.name, exc)
                    self._safe_close()
                    continue
                self.handle(sample)
        except Exception as exc:
            self.last_error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
            log.error('%s: acquisition stopped: %s', self.backend.name, self.last_error)
            self._set_state('failed', self.last_error)
        finally:
            self._safe_close()

    def _safe_close(self) -> None:
        try:
            self.backend.close()
        except Exception as exc:  # closing a vanished device may raise anything
            log.debug('%s: close failed: %s', self.backend.name, exc)


def now_ns() -> int:
    """Wall-clock time in ns (ROS time without use_sim_time)."""
    return time.time_ns()
