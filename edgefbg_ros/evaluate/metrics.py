"""Shape evaluation metrics of docs/design.md §8 (the paper's §3 "shape evaluation metrics").

The paper scores a predicted shape by the *tip error* (Euclidean distance between the true and
the predicted last marker) and by the *RMSE* (root-mean-square over the markers of the
per-marker Euclidean distance), and reports the median and the interquartile range of both over
the test set (Tables 1 and 2). docs/design.md §8 fixes the details that the paper leaves open:

- everything in millimeters (inputs are meters, as in every file and message);
- a marker that is NaN in the ground truth (mocap lost it) is left out of both metrics, so a
  sample whose tip marker was lost has no tip error and is left out of the tip statistics;
- the base marker (index 0) is left out of the RMSE: it is clamped, so it would only dilute it.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.contract import POINTS
from edgefbg_ros.errors import ModelContractError

MM_PER_M = 1000.0
STAT_KEYS = ('median', 'iqr', 'mean', 'p95')
"""Summary statistics of docs/design.md §8, in this order."""


def _check_pair(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    pred = np.asarray(pred, dtype=np.float64)
    truth = np.asarray(truth, dtype=np.float64)
    if pred.shape != truth.shape:
        raise ValueError(f'prediction shape {pred.shape} does not match truth shape {truth.shape}')
    if pred.ndim != 3 or pred.shape[1:] != (POINTS, 3):
        raise ValueError(f'shapes must be [N, {POINTS}, 3] positions in m, got {pred.shape}')
    if not np.isfinite(pred).all():
        bad = int((~np.isfinite(pred).all(axis=(1, 2))).sum())
        raise ModelContractError(f'{bad} predicted shape(s) contain NaN or inf; a predictor must '
                                 'return finite positions')
    return pred, truth


def marker_errors(pred: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-marker Euclidean distance in mm, ``[N, 21]``; NaN where the truth marker is lost.

    A truth marker counts as lost when any of its coordinates is NaN.
    """
    pred, truth = _check_pair(pred, truth)
    return np.linalg.norm(pred - truth, axis=-1) * MM_PER_M


def per_sample_errors(pred: np.ndarray, truth: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tip error and RMSE per sample in mm: ``(tip_mm [N], rmse_mm [N])``.

    ``tip_mm`` is NaN where the true tip marker is lost; ``rmse_mm`` is the root of the mean
    squared distance over the finite non-base markers (NaN if none is finite).
    """
    d = marker_errors(pred, truth)
    tip = d[:, -1]
    body = d[:, 1:]
    finite = np.isfinite(body)
    count = finite.sum(axis=1)
    sq = np.where(finite, body, 0.0) ** 2
    with np.errstate(invalid='ignore', divide='ignore'):
        rmse = np.sqrt(sq.sum(axis=1) / count)
    rmse[count == 0] = np.nan
    return tip, rmse


def summarize(values: np.ndarray) -> dict[str, float | None]:
    """Median, IQR (p75 − p25), mean and p95 of the finite values; ``None`` when there are none.

    ``None`` (JSON ``null``) rather than NaN, because NaN is not valid JSON.
    """
    v = np.asarray(values, dtype=np.float64)
    v = v[np.isfinite(v)]
    if v.size == 0:
        return dict.fromkeys(STAT_KEYS)
    p25, p50, p75, p95 = np.percentile(v, [25, 50, 75, 95])
    return {'median': float(p50), 'iqr': float(p75 - p25), 'mean': float(v.mean()),
            'p95': float(p95)}


def shape_metrics(pred: np.ndarray, truth: np.ndarray) -> dict:
    """The metrics.json dictionary of docs/design.md §8, exactly its keys.

    ``n`` is the number of samples scored; ``per_marker_median_mm`` has one entry per marker
    (base first; ``None`` for a marker lost in every sample).
    """
    d = marker_errors(pred, truth)
    tip, rmse = per_sample_errors(pred, truth)
    per_marker = []
    for col in d.T:
        col = col[np.isfinite(col)]
        per_marker.append(float(np.median(col)) if col.size else None)
    return {'n': int(d.shape[0]), 'tip_mm': summarize(tip), 'rmse_mm': summarize(rmse),
            'per_marker_median_mm': per_marker}
