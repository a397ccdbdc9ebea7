"""Causal exponential smoothing of published shapes (the inference node's ``smoothing_ms``).

A learned model's per-frame errors are partly independent from frame to frame (for the shipped
model on a 60-s recording of the twin, the tip error's autocorrelation is 0.77 at one frame
and 0.46 at 20): averaging a few consecutive shapes removes that part, at the cost of lag.
``ShapeSmoother`` is a first-order low-pass filter on the 21 marker positions with a time
constant ``tau`` (not a per-frame weight, so the lag is the same at any frame rate): each new
shape at time ``t`` moves the estimate by ``a = 1 - exp(-(t - t_prev) / tau)`` toward it, so
a shape ``tau`` old still weighs ``1/e``; a step of the fiber is followed with a mean lag of
``tau``. The filter restarts from the new shape after a gap longer than ``reset`` (lost frames,
a paused replay) or a stamp that does not increase (a replay started again): it never blends
shapes across a break in the data.

The same code smooths a recording offline (``smooth_recording``), so the benchmarks measure
what the node publishes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.errors import ConfigError


@dataclass(frozen=True)
class SmoothingConfig:
    """``tau_ms`` 0 = off (every shape as the model gave it)."""

    tau_ms: float = 0.0
    """Time constant of the low-pass filter [ms]."""
    reset_ms: float = 100.0
    """A gap between stamps longer than this restarts the filter from the new shape [ms]."""

    def __post_init__(self) -> None:
        if not (self.tau_ms >= 0.0 and self.reset_ms > 0.0):
            raise ConfigError(f'smoothing: need tau_ms >= 0 and reset_ms > 0, got '
                              f'{self.tau_ms}, {self.reset_ms}')

    @property
    def enabled(self) -> bool:
        """Whether shapes are smoothed at all."""
        return self.tau_ms > 0.0


class ShapeSmoother:
    """The filter's state: the last smoothed shape and its stamp."""

    def __init__(self, config: SmoothingConfig):
        self.config = config
        self.state: np.ndarray | None = None
        self.stamp_ns: int | None = None
        self.restarts = 0

    def reset(self) -> None:
        """Forget the past: the next shape is taken as it is."""
        self.state, self.stamp_ns = None, None

    def configure(self, config: SmoothingConfig) -> None:
        """Filter with ``config`` from the next shape on; safe from another thread.

        Only the reference to the (frozen) configuration changes here; the state belongs to
        the thread that smooths (:meth:`apply` reads the configuration once per batch, and
        drops the state while the filter is off).
        """
        self.config = config

    def update(self, points: np.ndarray, stamp_ns: int) -> np.ndarray:
        """The smoothed shape for ``points`` ``[21, 3]`` m at ``stamp_ns`` (a new array)."""
        points = np.asarray(points, np.float64)
        cfg = self.config
        stamp_ns = int(stamp_ns)
        gap_ms = None if self.stamp_ns is None else (stamp_ns - self.stamp_ns) * 1e-6
        if not cfg.enabled or gap_ms is None or not 0.0 < gap_ms <= cfg.reset_ms:
            if gap_ms is not None and cfg.enabled:
                self.restarts += 1
            self.state = points.copy()
        else:
            a = 1.0 - math.exp(-gap_ms / cfg.tau_ms)
            self.state = self.state + a * (points - self.state)
        self.stamp_ns = stamp_ns
        return self.state.astype(np.float32)

    def apply(self, points: np.ndarray, stamps_ns: np.ndarray) -> np.ndarray:
        """Smooth a batch ``[N, 21, 3]`` of consecutive shapes (stamp order) in place of it.

        While the filter is off the shapes pass as they are and the state is dropped, so a
        filter switched on again (:meth:`configure`) starts from the next shape.
        """
        if not self.config.enabled:
            self.reset()
            return points
        return np.stack([self.update(p, s) for p, s in zip(points, stamps_ns)])


def smooth_recording(points: np.ndarray, stamps_ns: np.ndarray, recordings: np.ndarray,
                     config: SmoothingConfig) -> np.ndarray:
    """What the node would publish for a data set's predictions: each recording on its own.

    ``recordings`` ``[N]`` or ``[N, k]`` names each sample's recording (a row of several ids,
    e.g. setup and session, names one together).
    """
    out = np.array(points, np.float32, copy=True)
    if not config.enabled:
        return out
    keys = np.asarray(recordings)
    _, which = np.unique(keys.reshape(len(keys), -1), axis=0, return_inverse=True)
    which = which.reshape(-1)
    order = np.lexsort((stamps_ns, which))             # by recording, then stamp (stable)
    for idx in np.split(order, np.flatnonzero(np.diff(which[order])) + 1):
        out[idx] = ShapeSmoother(config).apply(out[idx], stamps_ns[idx])
    return out
