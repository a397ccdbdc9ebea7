"""Latency percentiles and message rates over a sliding window, for diagnostics and benchmarks.

Fixed-size numpy ring buffers: recording is O(1) in the message path, percentiles are computed
only when diagnostics are published (once a second).
"""

from __future__ import annotations

import threading
import time

import numpy as np


class LatencyStats:
    """The last ``size`` latencies (seconds); p50/p99/max over them."""

    def __init__(self, size: int = 2000) -> None:
        self._buf = np.zeros(int(size), dtype=np.float64)
        self._n = 0
        self._lock = threading.Lock()

    def add(self, seconds: float) -> None:
        """Record one latency."""
        with self._lock:
            self._buf[self._n % self._buf.size] = seconds
            self._n += 1

    def add_many(self, seconds: np.ndarray) -> None:
        """Record several latencies at once (a batch)."""
        for s in np.asarray(seconds, dtype=np.float64).ravel():
            self.add(float(s))

    def reset(self) -> None:
        """Forget every latency recorded (the node's ``~/reset``, docs/design.md §3)."""
        with self._lock:
            self._n = 0

    @property
    def count(self) -> int:
        """Latencies recorded since start (not only those in the window)."""
        return self._n

    def values(self) -> np.ndarray:
        """The latencies in the window (order not kept)."""
        with self._lock:
            return self._buf[:min(self._n, self._buf.size)].copy()

    def percentiles(self, qs=(50.0, 99.0)) -> list[float]:
        """Percentiles (seconds) of the window; NaN while it is empty."""
        v = self.values()
        if v.size == 0:
            return [float('nan')] * len(qs)
        return [float(x) for x in np.percentile(v, qs)]

    def summary_ms(self) -> dict[str, float]:
        """``{'p50': ms, 'p99': ms, 'max': ms}`` of the window."""
        v = self.values()
        if v.size == 0:
            return {'p50': float('nan'), 'p99': float('nan'), 'max': float('nan')}
        p50, p99 = np.percentile(v, (50.0, 99.0))
        return {'p50': 1e3 * float(p50), 'p99': 1e3 * float(p99), 'max': 1e3 * float(v.max())}


class RateMeter:
    """Events per second over the last ``window_s`` seconds (monotonic clock)."""

    def __init__(self, window_s: float = 2.0, size: int = 8192) -> None:
        self.window_s = float(window_s)
        self._t = np.full(int(size), -np.inf)
        self._n = 0
        self._first: float | None = None
        self._lock = threading.Lock()

    def tick(self, count: int = 1, now: float | None = None) -> None:
        """Record ``count`` events at ``now`` (default: the monotonic clock)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._first is None:
                self._first = now
            idx = (self._n + np.arange(count)) % self._t.size
            self._t[idx] = now
            self._n += count

    def reset(self) -> None:
        """Forget every event recorded: the rate and ``total`` start again from zero."""
        with self._lock:
            self._t[:] = -np.inf
            self._n = 0
            self._first = None

    @property
    def total(self) -> int:
        """Events since start."""
        return self._n

    def rate(self, now: float | None = None) -> float:
        """Events per second in the window ending ``now`` (shorter while the meter is young).

        The window is capped by the buffer: at more than ``size / window_s`` events per second
        the rate is computed over the span the buffer holds.
        """
        now = time.monotonic() if now is None else now
        with self._lock:
            if self._first is None:
                return 0.0
            recent = self._t[self._t > now - self.window_s]
            span = min(self.window_s, now - self._first)
            if recent.size == self._t.size:
                span = now - float(recent.min())
        return recent.size / span if span > 1e-3 else 0.0



class ThresholdWindow:
    """Values against a threshold: running totals and the recent values' percentiles.

    ``count`` and ``high`` (values above ``threshold``) run since start or the last reset, so
    ``/diagnostics`` judges their growth over its window (``health.RecentCounts``); the last
    ``size`` values give the recent median, 99th percentile and fraction above. A NaN
    threshold counts nothing as high. Used for the input score per frame
    (``input_score.InputScoreMonitor``) and the tip's sigma per shape (``sink.ShapeSink``).
    """

    def __init__(self, threshold: float = float('nan'), size: int = 200) -> None:
        self.threshold = float(threshold)
        self._recent = np.full(int(size), np.nan)
        self.count = 0
        self.high = 0

    def reset(self) -> None:
        """No value recorded; the threshold holds."""
        self._recent[:] = np.nan
        self.count = self.high = 0

    def add(self, value: float) -> None:
        """Record one value."""
        self._recent[self.count % len(self._recent)] = value
        self.count += 1
        self.high += value > self.threshold

    def recent(self) -> dict[str, float]:
        """Median, 99th percentile and fraction above the threshold of the recent values."""
        v = self._recent[:min(self.count, len(self._recent))]
        if not len(v):
            return {'p50': float('nan'), 'p99': float('nan'), 'high_fraction': float('nan')}
        return {'p50': float(np.median(v)), 'p99': float(np.percentile(v, 99)),
                'high_fraction': float(np.mean(v > self.threshold))}
