"""Where a model of the recent past starts again: recordings cut into runs (docs/design.md §4).

A model with a recurrent state starts from zeros at start-up and after a gap longer than its
``reset_after_ms``; a stamp that does not increase (a replayed bag looping, a restarted
driver) is a gap too. :func:`recording_runs` applies that rule to a data set's samples, so
that training (``edgefbg_ros.learn.sequences``), ``edgefbg evaluate`` and the node cut the
same recordings at the same frames; in a data set, a stamp repeated within one recording is
an error (two recordings under the same ids), not a gap.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.errors import DatasetError


def is_gap(step_ns, reset_after_ms: float):
    """Whether a stamp step (ns, scalar or array) starts the state again."""
    step = np.asarray(step_ns, np.int64)
    return (step <= 0) | (step > np.int64(round(reset_after_ms * 1e6)))


def recording_runs(keys: np.ndarray, stamp_ns: np.ndarray,
                   reset_after_ms: float) -> list[np.ndarray]:
    """Sample indices of each run, in stamp order: one recording, no gap (:func:`is_gap`).

    ``keys``: ``[N]`` or ``[N, k]`` integer recording ids (e.g. sensor, setup, session);
    ``stamp_ns``: ``[N]``. Runs are listed by recording, then time.

    DatasetError where two samples of one recording share a stamp: two recordings with the
    same ids (e.g. two files simulated with the same seed and setups under other presets)
    would otherwise cut each other into one-frame runs, and a model of the recent past would
    train, validate and be evaluated with no past.
    """
    keys = np.asarray(keys).reshape(len(stamp_ns), -1)
    stamps = np.asarray(stamp_ns, np.int64)
    if len(stamps) == 0:
        return []
    _, rec = np.unique(keys, axis=0, return_inverse=True)
    order = np.lexsort((stamps, rec.ravel()))
    r, s = rec.ravel()[order], stamps[order]
    same = (r[1:] == r[:-1]) & (s[1:] == s[:-1])
    if same.any():
        k = order[1:][same][0]
        raise DatasetError(f'{int(same.sum())} samples share a recording (ids '
                           f'{keys[k].tolist()}) and a stamp with another, e.g. at '
                           f'{s[1:][same][0]} ns: recordings from different files or presets '
                           'need their own session ids (simulate them with another seed)')
    new = np.ones(len(order), bool)
    new[1:] = (r[1:] != r[:-1]) | is_gap(np.diff(s), reset_after_ms)
    return np.split(order, np.flatnonzero(new)[1:])
