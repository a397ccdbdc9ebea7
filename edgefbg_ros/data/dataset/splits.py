"""Train/validation/test splits that do or do not leak neighbouring samples.

``random`` is the paper's split: all samples shuffled and cut 80/10/10, so a test sample's
neighbours 10 ms away are in the training set. ``sessions`` holds out whole recordings for
validation and test (a never-seen session of a known setup), ``setups`` holds out whole setups
(a never-seen lab day). The peer data show why this matters: a random split scored about an
order of magnitude better than never-seen recordings of the same day (issue 2 §2;
benchmarks/bench_memorization.py measures the ratio on the twin).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum

import numpy as np

from edgefbg_ros.data.dataset.arrays import Dataset, DatasetError


class SplitKind(str, Enum):
    """How samples are assigned to train/val/test."""

    RANDOM = 'random'
    SESSIONS = 'sessions'
    SETUPS = 'setups'


SPLIT_CHOICES = tuple(k.value for k in SplitKind)
"""The split names a command line offers (``--split``)."""


@dataclass(frozen=True)
class Split:
    """Sorted, disjoint index arrays into the data set the split was made from."""

    train: np.ndarray
    val: np.ndarray
    test: np.ndarray

    def parts(self) -> dict[str, np.ndarray]:
        """``{'train': ..., 'val': ..., 'test': ...}``."""
        return {'train': self.train, 'val': self.val, 'test': self.test}


def _ids(ds_or_arrays) -> tuple[int, np.ndarray, np.ndarray]:
    if isinstance(ds_or_arrays, Dataset):
        session, setup = ds_or_arrays.session, ds_or_arrays.setup
    elif isinstance(ds_or_arrays, Mapping):
        if 'session' not in ds_or_arrays:
            raise DatasetError("cannot split: no 'session' ids")
        session = np.asarray(ds_or_arrays['session'])
        setup = np.asarray(ds_or_arrays.get('setup', np.zeros_like(session)))
    else:
        raise DatasetError(f'cannot split a {type(ds_or_arrays).__name__}; '
                           'pass a Dataset or a dict of arrays')
    if session.shape != setup.shape or session.ndim != 1:
        raise DatasetError('session and setup ids must be 1-D arrays of equal length')
    return len(session), np.asarray(session), np.asarray(setup)


def _check_fractions(fractions) -> tuple[float, float, float]:
    f = tuple(float(x) for x in fractions)
    if len(f) != 3 or min(f) < 0 or f[0] <= 0 or abs(sum(f) - 1.0) > 1e-6:
        raise DatasetError(f'fractions must be three non-negative numbers summing to 1 with '
                           f'a positive training share, got {fractions}')
    return f  # type: ignore[return-value]


def _random(n: int, rng: np.random.Generator, f) -> list[np.ndarray]:
    order = rng.permutation(n)
    n_val, n_test = int(round(f[1] * n)), int(round(f[2] * n))
    if n - n_val - n_test < 1:
        raise DatasetError(f'{n} samples are too few for fractions {f}')
    return [order[n_val + n_test:], order[:n_val], order[n_val:n_val + n_test]]


def _grouped(groups: np.ndarray, rng: np.random.Generator, f, what: str) -> list[np.ndarray]:
    """Whole groups to val and test, greedily in shuffled order, until each holds its share."""
    uniq, inverse, counts = np.unique(groups, axis=0, return_inverse=True, return_counts=True)
    inverse = inverse.reshape(-1)
    needed = 1 + int(f[1] > 0) + int(f[2] > 0)
    if len(uniq) < needed:
        raise DatasetError(f"a '{what}' split needs at least {needed} {what}, "
                           f'the data set has {len(uniq)}')
    n = len(groups)
    order = list(rng.permutation(len(uniq)))
    assign = np.zeros(len(uniq), np.int8)
    for part, frac, keep in ((2, f[2], 1 + int(f[1] > 0)), (1, f[1], 1)):
        if frac <= 0:
            continue
        taken = 0
        while len(order) > keep and (taken == 0 or taken < frac * n):
            g = order.pop()
            assign[g] = part
            taken += counts[g]
    sample_part = assign[inverse]
    return [np.flatnonzero(sample_part == k) for k in range(3)]


def split_indices(ds_or_arrays, kind: SplitKind | str = SplitKind.RANDOM, seed: int = 0,
                  fractions=(0.8, 0.1, 0.1)) -> Split:
    """Split a data set (or a dict with ``session``/``setup``) into train/val/test indices.

    ``random``: shuffled and cut by ``fractions`` (the paper's 80/10/10). ``sessions``: whole
    (setup, session) recordings are moved to test, then to validation, in a seeded random order
    until each part holds at least its fraction of the samples; ``setups`` does the same with
    whole setups. Grouped splits therefore hit the fractions only approximately, and never put
    one recording (or setup) into two parts. Deterministic given ``seed``.
    """
    try:
        kind = SplitKind(kind)
    except ValueError:
        raise DatasetError(f"unknown split kind {kind!r}; use one of "
                           f"{[k.value for k in SplitKind]}") from None
    f = _check_fractions(fractions)
    n, session, setup = _ids(ds_or_arrays)
    rng = np.random.default_rng(seed)
    if kind is SplitKind.RANDOM:
        parts = _random(n, rng, f)
    elif kind is SplitKind.SESSIONS:
        parts = _grouped(np.stack([setup, session], axis=1), rng, f, 'sessions')
    else:
        parts = _grouped(setup[:, None], rng, f, 'setups')
    train, val, test = (np.sort(p).astype(np.int64) for p in parts)
    return Split(train=train, val=val, test=test)
