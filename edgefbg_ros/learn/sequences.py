"""Recordings as runs of consecutive frames, for a model of the recent past.

The training chunks and the sequential predictions of ``temporal.TemporalRegressor``
(docs/design.md §4).

A run is the samples of one recording (sensor, setup, session) in stamp order, cut where the
stamp steps by more than the model's ``reset_after_ms`` or does not increase: where the node
would reset the model's state (``edgefbg_ros.runtime.runs``). Training draws chunks of
``length`` consecutive frames of a run (its first frames see no past, as after a reset);
:func:`predict_runs` gives every sample the prediction the node would publish, computing each
frame once: segments of a run with the ``past`` frames before them as context.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch

from edgefbg_ros.contract import POINTS
from edgefbg_ros.runtime.runs import recording_runs

from .network import predict_points


def dataset_runs(ds, reset_after_ms: float) -> list[np.ndarray]:
    """The runs of a data set (``sensor``, ``setup``, ``session``, ``stamp_ns``)."""
    return recording_runs(ds.recording_keys(), np.asarray(ds.stamp_ns), reset_after_ms)


def chunk_index(runs: list[np.ndarray], length: int,
                rng: np.random.Generator | None = None) -> np.ndarray:
    """``[C, length]`` sample indices of consecutive frames, -1 after the end of a short run.

    Each run is cut into its fewest chunks of at most ``length`` frames, the cuts shifted by a
    random amount (``rng``; none: from its start) within what keeps them fewest, so every
    sample is in one chunk, few slots are padding, and where chunks start changes from epoch
    to epoch.
    """
    rows = []
    for run in runs:
        n = len(run)
        count = -(-n // length)
        slack = count * length - n
        shift = int(rng.integers(0, min(slack, length - 1) + 1)) if rng is not None else 0
        cuts = [0] + [k * length - shift for k in range(1, count)] + [n]
        for s, end in zip(cuts[:-1], cuts[1:]):
            row = np.full(length, -1, np.int64)
            row[:end - s] = run[s:end]
            rows.append(row)
    return np.stack(rows) if rows else np.zeros((0, length), np.int64)


def predict_runs(fn: Callable[[torch.Tensor], torch.Tensor], x: torch.Tensor,
                 runs: list[np.ndarray], past: int, segment: int = 256,
                 batch: int = 8) -> torch.Tensor:
    """``fn([B, L, ...] chunks) -> [B, L, ...]`` for every sample of ``runs`` at once.

    ``x``: per-sample inputs ``[N, ...]``. A segment of ``segment`` frames runs with the
    ``past`` frames of its run before it, so each output equals the run processed whole by a
    causal model that reads ``past`` frames back. Returns ``[N, ...]`` in ``x``'s order (samples
    in no run stay zero).
    """
    windows, keep = [], []
    for run in runs:
        for s in range(0, len(run), segment):
            lo = max(0, s - past)
            windows.append(run[lo:s + segment])
            keep.append(s - lo)
    out = None
    width = max(len(w) for w in windows) if windows else 0
    for k in range(0, len(windows), batch):
        part = windows[k:k + batch]
        idx = np.zeros((len(part), width), np.int64)
        for r, w in enumerate(part):
            idx[r, :len(w)] = w
            idx[r, len(w):] = w[-1]                  # after the end: causal, never read back
        y = fn(x[torch.as_tensor(idx, device=x.device)])
        if out is None:
            out = y.new_zeros((len(x), *y.shape[2:]))
        for r, w in enumerate(part):
            c = keep[k + r]
            out[torch.as_tensor(w[c:], device=x.device)] = y[r, c:len(w)]
    if out is None:
        raise ValueError('no runs to predict')
    return out


def is_temporal(model) -> bool:
    """Whether a ``ShapeNet`` (or regressor) reads the recent past."""
    return hasattr(getattr(model, 'regressor', model), 'temporal')


def predict_recordings(model, spectra: np.ndarray, recording: np.ndarray,
                       stamp_ns: np.ndarray) -> np.ndarray:
    """A ``ShapeNet`` (eval mode, CPU) over recordings: float32 ``[N, 21, 3]`` m.

    A model of the recent past runs each recording as the node would (:func:`predict_runs`,
    its state reset where ``recording_runs`` cuts); a 3-spectra model each sample alone.
    """
    if not is_temporal(model):
        return predict_points(model, spectra)
    reg = model.regressor
    runs = recording_runs(recording, stamp_ns, reg.reset_after_ms)
    model.eval()
    x = torch.as_tensor(np.asarray(spectra, np.float32))
    with torch.inference_mode():
        def chunks(c: torch.Tensor) -> torch.Tensor:
            return model(c).view(c.shape[0], c.shape[1], POINTS, 3)
        return predict_runs(chunks, x, runs, reg.temporal.past).numpy()


def predict_dataset(model, ds) -> np.ndarray:
    """:func:`predict_recordings` over a data set's recordings (sensor, setup, session)."""
    return predict_recordings(model, ds.spectra, ds.recording_keys(), ds.stamp_ns)
