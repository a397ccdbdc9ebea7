"""How unlike its training data a frame is: the input-distribution score (docs/design.md §4).

A learned model answers every input, and on a new lab day (another source level, connector,
lead-fiber polarization) it can answer confidently wrong. The score says when the input has
left what the model was trained on, so ``/diagnostics`` can warn before anyone trusts the
shapes (and ``edgefbg evaluate``/``calibrate`` report how far a recording is).

It is the spectroscopists' pair, Hotelling's T² in a principal-component model of the training
inputs plus the Q residual (the squared distance to that subspace), scaled as one
Mahalanobis distance: ``T² + Q / residual_variance`` (the probabilistic-PCA form, where the
discarded directions share one variance). Two choices make it tell a new day from a new
recording of a known one:

- **per day**: the training data's days (setups, docs/design.md §5) each keep their mean
  spectrum and share one within-day covariance; a frame's score is its distance to the
  nearest day. One Gaussian over all days would count anything between two known days as
  known, and a new day is often just that.
- **percentiles from held-out recordings**: the score's training percentiles (50/99/99.9) are
  those of recordings left out of the fit (:data:`FOLDS`-fold, whole recordings at a time),
  which is what a new recording of a known day scores; the same frames scored in-sample sit
  below them, so a threshold from them would warn on every new recording.

The input is the mean of a frame's three spectra in raw counts: the model's own input, with
the read-out noise of consecutive spectra averaged down (the model's input scaling lives in
its graph, not in the file's metadata). For a model that normalizes each frame
(``edgefbg.input_normalization: frame``, `normalization`) the score carries the same
``frame_reference`` and scores the normalized mean spectrum: what the model reads, so a day
that is only brighter is no longer unlike training.

:class:`InputScore` is the fitted model (``edgefbg.input_score``, written at export by
:func:`fit_input_score`); :class:`InputScoreMonitor` scores every frame the inference node
admits and keeps what ``/diagnostics`` reports.
"""

from __future__ import annotations

import json
import math

import numpy as np

from edgefbg_ros.errors import DatasetError, ModelContractError
from edgefbg_ros.runtime.normalization import frame_normalized
from edgefbg_ros.runtime.stats import ThresholdWindow

METADATA_KEY = 'input_score'
"""``edgefbg.`` metadata key (without the prefix): the fitted score, a JSON object."""
FORMAT = 1
"""``version`` of that JSON object."""
COMPONENTS = 30
"""Principal components of the within-day covariance kept for T²."""
FOLDS = 5
"""Held-out folds of recordings for the training percentiles."""
PERCENTILES = ('50', '99', '99.9')
"""Training percentiles stored; the last is the default warning threshold."""
WARN_PERCENTILE = '99.9'
DEFAULT_WARN_FRACTION = 0.5
"""The inference node warns while more than this fraction of the recent frames score above
the threshold (``input_score_warn_fraction``)."""
MIN_SAMPLES_PER_COMPONENT = 10
"""Fewest training samples per component and fold that :func:`fit_input_score` takes."""
CHUNK_VALUES = 1 << 22
"""Values of the per-day projections held at once when scoring many samples (32 MB)."""


def frame_features(spectra, frame_reference: float | None = None) -> np.ndarray:
    """The score's input: each sample's mean spectrum, float64 ``[N, bins]``.

    ``spectra``: ``[N, k, bins]`` samples (or one ``[k, bins]``) of raw counts;
    ``frame_reference``: normalize the mean spectrum per frame to it (`normalization`).
    """
    x = np.asarray(spectra, dtype=np.float64)
    if x.ndim == 2:
        x = x[None]
    if x.ndim != 3:
        raise ValueError(f'input score: spectra must be [N, k, bins], got {x.shape}')
    x = x.mean(axis=1)
    return x if frame_reference is None else frame_normalized(x, frame_reference)


class InputScore:
    """The fitted score (module docstring): per-day means, shared components and variances.

    ``means`` ``[D, bins]``, ``components`` ``[K, bins]`` (orthonormalised here),
    ``variances`` ``[K]``, ``residual_variance``, ``percentiles`` {'50', '99', '99.9'} of the
    held-out training scores; ``frame_reference``: the features are per-frame normalized to
    it (a model with ``edgefbg.input_normalization: frame``), None: raw counts.
    """

    def __init__(self, means, components, variances, residual_variance: float,
                 percentiles: dict[str, float], provenance: dict | None = None,
                 frame_reference: float | None = None) -> None:
        self.frame_reference = None if frame_reference is None else float(frame_reference)
        if self.frame_reference is not None and not self.frame_reference > 0:
            raise ValueError(f'input score: frame_reference must be > 0, got {frame_reference}')
        self.means = np.atleast_2d(np.asarray(means, dtype=np.float64))
        comp = np.atleast_2d(np.asarray(components, dtype=np.float64))
        self.variances = np.asarray(variances, dtype=np.float64).reshape(-1)
        self.residual_variance = float(residual_variance)
        self.percentiles = {k: float(percentiles[k]) for k in PERCENTILES}
        self.provenance = dict(provenance or {})
        bins = self.means.shape[1]
        if comp.shape[1] != bins or len(comp) != len(self.variances) or len(comp) >= bins:
            raise ValueError(f'input score: components {comp.shape} do not fit means '
                             f'{self.means.shape} and {len(self.variances)} variances')
        if not (np.all(self.variances > 0) and self.residual_variance > 0
                and all(math.isfinite(v) for v in self.percentiles.values())
                and np.isfinite(self.means).all() and np.isfinite(comp).all()):
            raise ValueError('input score: variances must be positive and every value finite')
        q, r = np.linalg.qr(comp.T)
        self.components = (q * np.sign(np.diag(r))).T
        # score_d = |x - m_d|^2 / res + sum_k (1/var_k - 1/res) z_dk^2, z_d = C (x - m_d):
        # T^2 + Q / res with Q = |x - m_d|^2 - |z_d|^2, from one product with [means; C].
        self._stack = np.concatenate([self.means, self.components])
        self._proj_means = self.means @ self.components.T
        self._mean_sq = np.einsum('db,db->d', self.means, self.means)
        self._inv_res = 1.0 / self.residual_variance
        self._weights = 1.0 / self.variances - self._inv_res
        # The same as one quadratic form (x - m_d)' A (x - m_d), A = I / res + C' diag(w) C,
        # for the per-frame path: [A; -2 m A] x and the constants m' A m.
        quad = np.eye(self.bins) * self._inv_res + (self.components.T * self._weights) @ \
            self.components
        self._frame_stack = np.concatenate([quad, -2.0 * self.means @ quad])
        self._frame_const = np.einsum('db,db->d', self.means @ quad, self.means)

    @property
    def threshold(self) -> float:
        """The default warning threshold: the held-out training 99.9th percentile."""
        return self.percentiles[WARN_PERCENTILE]

    @property
    def bins(self) -> int:
        return self.means.shape[1]

    def score_features(self, x: np.ndarray) -> np.ndarray:
        """Scores ``[N]`` of mean spectra ``x`` ``[N, bins]`` (:func:`frame_features`)."""
        x = np.asarray(x, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.bins:
            raise ValueError(f'input score: features must be [N, {self.bins}], got {x.shape}')
        days = len(self.means)
        out = np.empty(len(x))
        step = max(1, CHUNK_VALUES // (days * len(self.variances)))
        for k in range(0, len(x), step):
            part = x[k:k + step]
            y = part @ self._stack.T
            z = y[:, None, days:] - self._proj_means[None]
            dist = (np.einsum('nb,nb->n', part, part)[:, None] - 2.0 * y[:, :days]
                    + self._mean_sq[None])
            out[k:k + step] = (dist * self._inv_res
                               + np.einsum('ndk,k->nd', z * z, self._weights)).min(axis=1)
        return out

    def score(self, spectra) -> np.ndarray:
        """Scores ``[N]`` of samples ``[N, k, bins]`` of raw counts."""
        return self.score_features(frame_features(spectra, self.frame_reference))

    def frame(self, spectra: np.ndarray) -> float:
        """The score of one sample ``[k, bins]`` (the per-frame path of the inference node)."""
        x = np.add.reduce(spectra, axis=0, dtype=np.float64) * (1.0 / len(spectra))
        if self.frame_reference is not None:
            x = frame_normalized(x, self.frame_reference)
        y = self._frame_stack @ x
        bins = self.bins
        return float((x @ y[:bins] + self._frame_const + y[bins:]).min())

    def summary(self, spectra, threshold: float | None = None) -> dict:
        """What ``evaluate`` and ``calibrate`` report of samples ``spectra`` ``[N, k, bins]``.

        The median and 99th percentile of the score, the threshold (default: the model's) and
        the fraction of samples above it.
        """
        s = self.score(spectra)
        thr = self.threshold if threshold is None else float(threshold)
        return {'median': float(np.median(s)), 'p99': float(np.percentile(s, 99)),
                'threshold': thr, 'above_threshold': float(np.mean(s > thr)), 'n': int(len(s)),
                'training_percentiles': dict(self.percentiles)}

    def with_day(self, spectra) -> InputScore:
        """The score with one more known day, the mean of ``spectra`` ``[N, k, bins]``.

        ``edgefbg calibrate`` adds the day it adapted the model to; the shared covariance and
        the percentiles stay the training's.
        """
        day = frame_features(spectra, self.frame_reference).mean(axis=0, keepdims=True)
        return InputScore(np.concatenate([self.means, day]), self.components, self.variances,
                          self.residual_variance, self.percentiles,
                          {**self.provenance, 'days_added': self.provenance.get('days_added', 0)
                           + 1}, self.frame_reference)

    def to_json(self) -> str:
        """The ``edgefbg.input_score`` value."""
        def rows(a):
            return [[float(f'{v:.8g}') for v in row] for row in np.atleast_2d(a)]
        normalized = {} if self.frame_reference is None else {
            'frame_reference': float(f'{self.frame_reference:.8g}')}
        return json.dumps({
            'version': FORMAT, 'input': 'mean of the spectra, raw counts' + (
                ', normalized per frame to frame_reference' if normalized else ''),
            **normalized,
            'means': rows(self.means), 'components': rows(self.components),
            'variances': rows(self.variances)[0],
            'residual_variance': float(f'{self.residual_variance:.8g}'),
            'percentiles': {k: float(f'{v:.6g}') for k, v in self.percentiles.items()},
            'fitted_on': self.provenance}, separators=(',', ':'))

    @classmethod
    def from_json(cls, text: str) -> InputScore:
        """Read an ``edgefbg.input_score`` value; ModelContractError naming what is wrong."""
        def fail(what: str) -> ModelContractError:
            return ModelContractError(f'edgefbg.{METADATA_KEY} {what} (docs/design.md §4)')
        try:
            v = json.loads(text)
        except json.JSONDecodeError as exc:
            raise fail(f'is not JSON: {exc}') from None
        if not isinstance(v, dict) or v.get('version') != FORMAT:
            raise fail(f'must be a JSON object with version {FORMAT}')
        missing = [k for k in ('means', 'components', 'variances', 'residual_variance',
                               'percentiles') if k not in v]
        if missing:
            raise fail(f'lacks {", ".join(missing)}')
        if not isinstance(v['percentiles'], dict) or any(k not in v['percentiles']
                                                         for k in PERCENTILES):
            raise fail(f'percentiles must give {", ".join(PERCENTILES)}')
        try:
            return cls(v['means'], v['components'], v['variances'], v['residual_variance'],
                       v['percentiles'], v.get('fitted_on'), v.get('frame_reference'))
        except (TypeError, ValueError) as exc:
            raise fail(f'is unusable: {exc}') from None

    @classmethod
    def from_metadata(cls, metadata: dict[str, str]) -> InputScore | None:
        """The score a model file carries (metadata without the key prefix); None if none."""
        text = metadata.get(METADATA_KEY)
        return None if text is None else cls.from_json(text)


def _recordings(day: np.ndarray, recording: np.ndarray, folds: int) -> np.ndarray:
    """Fold of each sample: a day's recordings dealt round-robin over the folds.

    A day with fewer recordings than folds is cut into ``folds`` consecutive blocks instead,
    so that no fold takes a whole day away from the fit.
    """
    fold = np.zeros(len(day), np.int64)
    for d in np.unique(day):
        idx = np.flatnonzero(day == d)
        recs, first = np.unique(recording[idx], return_index=True)
        if len(recs) >= folds:
            order = recs[np.argsort(first)]
            deal = {r: k % folds for k, r in enumerate(order)}
            fold[idx] = [deal[r] for r in recording[idx]]
        else:
            fold[idx] = np.arange(len(idx)) * folds // len(idx)
    return fold


def _fit(x: np.ndarray, day: np.ndarray, components: int):
    """``(means, components, variances, residual_variance)`` of features ``x`` by ``day``."""
    days, which = np.unique(day, return_inverse=True)
    means = np.stack([x[which == k].mean(axis=0) for k in range(len(days))])
    within = x - means[which]
    _, s, vt = np.linalg.svd(within, full_matrices=False)
    ev = s * s / max(len(x) - len(days), 1)
    floor = max(float(ev[0]) * 1e-12, 1e-12)
    return (means, vt[:components], np.maximum(ev[:components], floor),
            max(float(ev[components:].mean()), floor))


def fit_input_score(spectra, day, recording, components: int = COMPONENTS,
                    folds: int = FOLDS, frame_reference: float | None = None) -> InputScore:
    """The score of training samples ``spectra`` ``[N, k, bins]`` (module docstring).

    ``day``: each sample's day (e.g. its sensor and setup, docs/design.md §5); ``recording``:
    its recording (session) within the day, for the held-out percentiles. ``components``: at
    most this many, fewer where the data hold fewer than
    :data:`MIN_SAMPLES_PER_COMPONENT` samples per component and fold. ``frame_reference``:
    the model's (`normalization`), None for a model of raw counts.
    """
    x = frame_features(spectra, frame_reference)
    day = np.unique(np.asarray(day).reshape(len(x), -1), axis=0, return_inverse=True)[1].ravel()
    recording = np.unique(np.asarray(recording).reshape(len(x), -1), axis=0,
                          return_inverse=True)[1].ravel()
    components = min(int(components), x.shape[1] - 1,
                     len(x) // (MIN_SAMPLES_PER_COMPONENT * folds))
    if components < 1:
        raise DatasetError(f'input score: {len(x)} samples are too few for {folds} folds (need '
                           f'{MIN_SAMPLES_PER_COMPONENT * folds})')
    fold = _recordings(day, recording, folds)
    held = np.empty(len(x))
    for f in range(folds):
        test = fold == f
        part = InputScore(*_fit(x[~test], day[~test], components),
                          dict.fromkeys(PERCENTILES, 0))
        held[test] = part.score_features(x[test])
    percentiles = {k: float(np.percentile(held, float(k))) for k in PERCENTILES}
    return InputScore(*_fit(x, day, components), percentiles,
                      {'samples': int(len(x)), 'days': int(day.max() + 1),
                       'recordings': int(recording.max() + 1), 'folds': folds},
                      frame_reference)


class InputScoreMonitor:
    """Scores every admitted frame against the model's :class:`InputScore` (module docstring).

    ``score``: the model's (None: the file carries none, and the monitor counts nothing).
    ``threshold``: a frame above it counts as high (None: the model's 99.9th percentile).
    Keeps the running totals ``scored`` and ``high`` (``/diagnostics`` judges their growth
    over its window) and the last ``frames`` scores for the recent percentiles.
    """

    def __init__(self, score: InputScore | None, threshold: float | None = None,
                 frames: int = 200) -> None:
        self.score = score
        self._window = ThresholdWindow(size=frames)
        self.set_threshold(threshold)

    @property
    def enabled(self) -> bool:
        return self.score is not None

    @property
    def threshold(self) -> float:
        """The score above which a frame counts as high (NaN without a score)."""
        return self._window.threshold

    @property
    def scored(self) -> int:
        """Frames scored since start or the last reset."""
        return self._window.count

    @property
    def high(self) -> int:
        """Of those, the frames above the threshold."""
        return self._window.high

    def reset(self) -> None:
        """No frame scored (the node's ``~/reset``); the score and threshold hold."""
        self._window.reset()

    def set_threshold(self, threshold: float | None) -> None:
        """Count frames above ``threshold`` from now on (None or 0: the model's own)."""
        if self.score is None:
            self._window.threshold = math.nan
        else:
            self._window.threshold = float(threshold) if threshold else self.score.threshold

    def add(self, frame: np.ndarray) -> float:
        """Score one admitted frame ``[k, bins]``; its score (nan when there is no score)."""
        if self.score is None:
            return math.nan
        s = self.score.frame(frame)
        self._window.add(s)
        return s

    def recent(self) -> dict[str, float]:
        """Median, 99th percentile and fraction above the threshold of the recent scores."""
        return self._window.recent()
