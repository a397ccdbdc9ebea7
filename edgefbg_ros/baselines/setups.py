"""Which known setup a spectrum was recorded on, learnt from the training recordings.

A setup (a lab day: fiber re-routed, connectors re-mated, docs/design.md §5) multiplies every
grating's line by its own factor (the polarization state of the lead fiber and connector,
connector loss) and rotates the bend directions (the fiber's twist in its tube). On the twin
those factors move the log line powers by 0.1–0.3 between setups, as much as the bend itself,
so one classical calibration pooled over setups fails (on two setups of one fiber its tip
median was several times the per-setup one, measured in 7feedcc). The classical practice is
a reference per day;
the baselines keep one per training setup and recognise the setup from the spectrum alone:
linear discriminant analysis (``sklearn.discriminant_analysis.LinearDiscriminantAnalysis``,
shrinkage covariance) on the log spectrum, whose within-setup covariance holds the bend's
variation, so the discriminant looks along the directions the bend does not move.
The fitted discriminant is stored as plain arrays (JSON, no pickle) and applied with numpy.
A spectrum of a setup never seen in training gets the nearest known setup.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

from edgefbg_ros.errors import DatasetError

MIN_COUNTS = 1.0
"""Counts floor before the logarithm (dark-subtracted spectra can touch zero)."""


def log_spectrum(x: np.ndarray) -> np.ndarray:
    """``ln(max(x, 1))`` of ``[N, bins]`` spectra (counts)."""
    return np.log(np.maximum(np.asarray(x, np.float64), MIN_COUNTS))


@dataclass
class SetupClassifier:
    """Linear scores ``log_spectrum(x) @ coef.T + intercept``; the setup with the highest wins."""

    setups: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray

    @classmethod
    def fit(cls, spectra: np.ndarray, setup: np.ndarray) -> SetupClassifier:
        """Fit on ``[N, bins]`` spectra and their setup ids (at least two distinct)."""
        ids = np.unique(setup)
        if len(ids) < 2:
            raise DatasetError('a setup classifier needs recordings of at least two setups')
        lda = LinearDiscriminantAnalysis(solver='lsqr', shrinkage='auto')
        lda.fit(log_spectrum(spectra), setup)
        coef, intercept = lda.coef_, lda.intercept_
        if len(ids) == 2:
            # sklearn keeps one score (class 1 vs 0) for two classes
            coef, intercept = np.vstack([-coef, coef]) / 2, np.concatenate([-intercept,
                                                                            intercept]) / 2
        return cls(setups=lda.classes_.astype(np.int64), coef=coef, intercept=intercept)

    def predict_index(self, spectra: np.ndarray) -> np.ndarray:
        """Index into ``setups`` of the recognised setup of each ``[N, bins]`` spectrum."""
        scores = log_spectrum(spectra) @ self.coef.T + self.intercept
        return np.argmax(scores, axis=1)

    def to_dict(self) -> dict:
        """JSON-ready lists."""
        return {'setups': self.setups.tolist(), 'coef': self.coef.tolist(),
                'intercept': self.intercept.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> SetupClassifier:
        """Inverse of :meth:`to_dict`."""
        return cls(setups=np.asarray(d['setups'], np.int64), coef=np.asarray(d['coef']),
                   intercept=np.asarray(d['intercept']))
