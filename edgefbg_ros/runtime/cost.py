"""What a model call over ``n`` frames costs, measured, so batches can be sized to a budget.

A call's time is close to ``a + b * n`` (a fixed overhead per call, a cost per sample). The
:class:`CallCost` fits ``a`` and ``b`` by least squares over the warm-up timings (every batch
size the node will use, kept for good) and the last ``window`` real calls, then scales the fit
by the ``quantile`` of the measured/fitted ratios of the last ``recent`` calls, so that most
calls finish within their prediction on a machine whose speed varies, and a machine (or
model) that slows down is followed within a few dozen calls. The scheduler
(:mod:`edgefbg_ros.runtime.batching`) asks :meth:`CallCost.predict` how large a batch may be
so that its oldest frame still meets its deadline; calls that overrun anyway are counted as
budget misses, and the estimate follows them.
"""

from __future__ import annotations

import threading

import numpy as np


class CallCost:
    """Seconds per call as a function of batch size, from measured calls."""

    def __init__(self, window: int = 256, quantile: float = 0.9, refit_every: int = 8,
                 recent: int = 32) -> None:
        self.quantile = float(quantile)
        self.recent = int(recent)
        self.refit_every = int(refit_every)
        self._seed_n: list[float] = []
        self._seed_t: list[float] = []
        self._n = np.zeros(int(window))
        self._t = np.zeros(int(window))
        self._count = 0
        self._lock = threading.Lock()
        self.a = 0.0
        self.b = 0.0
        self.margin = 1.0

    @property
    def known(self) -> bool:
        """Whether any call has been measured (before that every batch is predicted free)."""
        return bool(self._seed_n) or self._count > 0

    def seed(self, costs: dict[int, float]) -> None:
        """Warm-up timings ``{batch size: seconds}``; they stay in every fit."""
        with self._lock:
            for n, t in costs.items():
                self._seed_n.append(float(n))
                self._seed_t.append(float(t))
            self._fit()

    def add(self, n: int, seconds: float) -> None:
        """One measured call over ``n`` frames."""
        with self._lock:
            k = self._count % self._n.size
            self._n[k], self._t[k] = n, seconds
            self._count += 1
            if self._count <= self.refit_every or self._count % self.refit_every == 0:
                self._fit()

    def predict(self, n: int) -> float:
        """Seconds a call over ``n`` frames is expected to take (the quantile, not the mean)."""
        return (self.a + self.b * n) * self.margin

    def _fit(self) -> None:
        m = min(self._count, self._n.size)
        n = np.concatenate([self._seed_n, self._n[:m]])
        t = np.concatenate([self._seed_t, self._t[:m]])
        if n.size == 0:
            return
        if np.unique(n).size >= 2:
            (b, a), *_ = np.linalg.lstsq(np.stack([n, np.ones_like(n)], 1), t, rcond=None)
            a, b = max(float(a), 0.0), max(float(b), 0.0)
            if b == 0.0:
                b = float(np.median(t / n))
                a = 0.0
        else:
            a, b = 0.0, float(np.median(t / n))
        self.a, self.b = a, b
        if m:
            order = (self._count - 1 - np.arange(min(m, self.recent))) % self._n.size
            n, t = self._n[order], self._t[order]
        ratio = t / np.maximum(a + b * n, 1e-9)
        self.margin = max(1.0, float(np.quantile(ratio, self.quantile)))
