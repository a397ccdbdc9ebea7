"""Ridge regression from the full spectra to the 63 marker coordinates.

The simple learned method a user would try first (issue 2 §4): features are the three spectra
(375 values, log counts by default — intensity *ratios* are what carries the bend, physics
notes §1b — or raw counts), standardised per feature, then ``sklearn.linear_model.Ridge`` to
the flattened 21 x 3 positions. The penalty ``alpha`` is chosen by cross-validation on the
training set; folds are whole sessions when the training set holds at least three
(neighbouring samples of one recording are near-duplicates, so a shuffled or leave-one-out
fold would pick too small a penalty), otherwise contiguous blocks in time. The search is
:func:`grouped_cv_mse`, not ``GridSearchCV``: one eigendecomposition of each fold's Gram
matrix serves every ``alpha`` (``GridSearchCV`` refits per alpha, many times slower, f9113b8;
``RidgeCV``'s fast path is leave-one-out only). The final model is fitted by scikit-learn's
``Ridge`` with the chosen ``alpha``.

With ``reference='setup'`` each training setup's mean feature vector is its reference,
subtracted before the standardisation; at prediction the setup is recognised from the
spectrum (:mod:`.setups`). Unlike the mode-field method it does not help ridge on the twin
(sensor 0, 2 setups x 4 x 10 s: a worse tip median than pooled, measured in 7feedcc; the
setup's mean spectrum also holds its recordings' mean shape), so ``'pooled'`` is the default.

The fitted model is stored as plain arrays in JSON and applied with numpy, so the fitted and
the reloaded predictor compute exactly the same thing (no pickle).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
import scipy.linalg
from sklearn.linear_model import Ridge
from sklearn.model_selection import GroupKFold
from sklearn.preprocessing import StandardScaler

from edgefbg_ros.baselines.setups import SetupClassifier
from edgefbg_ros.contract import BINS, POINTS, SPECTRA_PER_SAMPLE
from edgefbg_ros.errors import ConfigError, DatasetError, ModelContractError

KIND = 'ridge'
MIN_COUNTS = 1.0
"""Counts floor before the logarithm (dark-subtracted spectra can touch zero)."""


@dataclass
class RidgeConfig:
    """Settings of :class:`RidgeBaseline`."""

    features: str = 'log'
    """``'log'`` (log of counts) or ``'scaled'`` (raw counts), standardised either way."""
    alphas: tuple[float, ...] = tuple(float(a) for a in np.logspace(-3, 6, 10))
    """Penalties searched by cross-validation."""
    folds: int = 5
    """Cross-validation folds (sessions or time blocks, see module doc)."""
    reference: str = 'pooled'
    """``'setup'``: subtract the recognised training setup's mean features; ``'pooled'``: not."""


def _features(spectra: np.ndarray, kind: str) -> np.ndarray:
    x = np.asarray(spectra, dtype=np.float64)
    if x.ndim != 3 or x.shape[1:] != (SPECTRA_PER_SAMPLE, BINS):
        raise ValueError(f'spectra must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], got '
                         f'{list(x.shape)}')
    if not np.isfinite(x).all():
        raise ValueError('spectra contain NaN or inf')
    x = x.reshape(len(x), -1)
    if kind == 'log':
        return np.log(np.maximum(x, MIN_COUNTS))
    if kind == 'scaled':
        return x
    raise ConfigError(f"features must be 'log' or 'scaled', got {kind!r}")


def cv_groups(session: np.ndarray, stamp_ns: np.ndarray, folds: int) -> np.ndarray:
    """Fold groups: session ids if there are at least three sessions, else time blocks."""
    session = np.asarray(session)
    if len(np.unique(session)) >= 3:
        return session
    order = np.argsort(np.asarray(stamp_ns), kind='stable')
    groups = np.empty(len(order), dtype=np.int64)
    groups[order] = np.arange(len(order)) * folds // max(len(order), 1)
    return groups


def grouped_cv_mse(x: np.ndarray, y: np.ndarray, groups: np.ndarray, alphas, folds: int
                   ) -> np.ndarray:
    """Mean squared validation error of ridge (with intercept) for every alpha, ``[A]``.

    ``GroupKFold(folds)`` over ``groups``; per fold the centred Gram matrix is diagonalised
    once, so each alpha costs only a matrix product: ``w(α) = V (Λ + α)^-1 Vᵀ Xᵀy``.
    """
    alphas = np.asarray(alphas, dtype=np.float64)
    sse = np.zeros(len(alphas))
    count = 0
    for train, val in GroupKFold(folds).split(x, y, groups):
        xm, ym = x[train].mean(axis=0), y[train].mean(axis=0)
        xt = x[train] - xm
        lam, vec = scipy.linalg.eigh(xt.T @ xt, driver='evd')
        proj = vec.T @ (xt.T @ (y[train] - ym))
        xv = (x[val] - xm) @ vec
        yv = y[val] - ym
        for i, a in enumerate(alphas):
            resid = xv @ (proj / (np.maximum(lam, 0.0) + a)[:, None]) - yv
            sse[i] += float(np.sum(resid ** 2))
        count += yv.size
    return sse / count


@dataclass
class RidgeBaseline:
    """Fitted ridge model: ``points = ((f(spectra) − mean) / scale) @ coef.T + intercept``."""

    config: RidgeConfig
    mean: np.ndarray
    scale: np.ndarray
    coef: np.ndarray
    intercept: np.ndarray
    alpha: float
    setup_mean: np.ndarray | None = None
    """``[S, features]`` reference of each training setup, or None (one setup)."""
    classifier: SetupClassifier | None = None
    fit_info: dict = field(default_factory=dict)

    @classmethod
    def fit(cls, ds, config: RidgeConfig | None = None) -> RidgeBaseline:
        """Fit on a data set; samples with a lost marker are left out (63 targets each)."""
        cfg = config or RidgeConfig()
        y = np.asarray(ds.points, dtype=np.float64).reshape(len(ds), -1)
        ok = np.isfinite(y).all(axis=1)
        if ok.sum() < 2 * cfg.folds:
            raise DatasetError(f'only {int(ok.sum())} samples with every marker tracked; ridge '
                               f'needs at least {2 * cfg.folds}')
        if cfg.reference not in ('setup', 'pooled'):
            raise ConfigError(f"reference must be 'setup' or 'pooled', got {cfg.reference!r}")
        x = _features(ds.spectra, cfg.features)
        setups, group = np.unique(np.asarray(ds.setup), return_inverse=True)
        setup_mean, classifier = None, None
        if cfg.reference == 'setup' and len(setups) > 1:
            setup_mean = np.stack([x[group == u].mean(axis=0) for u in range(len(setups))])
            x = x - setup_mean[group]
            classifier = SetupClassifier.fit(np.asarray(ds.spectra).mean(axis=1), ds.setup)
        x = x[ok]
        y = y[ok]
        scaler = StandardScaler().fit(x)
        xs = scaler.transform(x)
        groups = cv_groups(np.asarray(ds.session)[ok], np.asarray(ds.stamp_ns)[ok], cfg.folds)
        folds = min(cfg.folds, len(np.unique(groups)))
        mse = grouped_cv_mse(xs, y, groups, cfg.alphas, folds)
        alpha = float(cfg.alphas[int(np.argmin(mse))])
        best = Ridge(alpha=alpha).fit(xs, y)
        scale = np.where(scaler.scale_ > 0, scaler.scale_, 1.0)
        info = {'samples': int(ok.sum()), 'cv_folds': int(folds),
                'cv_rmse_mm_per_coordinate': float(np.sqrt(mse.min()) * 1000.0)}
        info['setups'] = len(setups) if setup_mean is not None else 1
        return cls(config=cfg, mean=scaler.mean_, scale=scale, coef=best.coef_,
                   intercept=best.intercept_, alpha=alpha, setup_mean=setup_mean,
                   classifier=classifier, fit_info=info)

    def predict(self, spectra: np.ndarray) -> np.ndarray:
        """Raw spectra ``[N, 3, 125]`` counts → marker positions ``[N, 21, 3]`` float32 m."""
        x = _features(spectra, self.config.features)
        if self.setup_mean is not None:
            which = self.classifier.predict_index(np.asarray(spectra).mean(axis=1))
            x = x - self.setup_mean[which]
        x = (x - self.mean) / self.scale
        y = x @ self.coef.T + self.intercept
        return y.reshape(len(y), POINTS, 3).astype(np.float32)

    def to_dict(self) -> dict:
        """JSON-ready dictionary."""
        return {'kind': KIND, 'config': asdict(self.config), 'mean': self.mean.tolist(),
                'scale': self.scale.tolist(), 'coef': self.coef.tolist(),
                'intercept': self.intercept.tolist(), 'alpha': self.alpha,
                'setup_mean': None if self.setup_mean is None else self.setup_mean.tolist(),
                'classifier': None if self.classifier is None else self.classifier.to_dict(),
                'fit_info': self.fit_info}

    @classmethod
    def from_dict(cls, d: dict) -> RidgeBaseline:
        """Inverse of :meth:`to_dict`."""
        cfg = dict(d['config'])
        cfg['alphas'] = tuple(cfg['alphas'])
        coef = np.asarray(d['coef'], dtype=np.float64)
        if coef.shape != (POINTS * 3, SPECTRA_PER_SAMPLE * BINS):
            raise ModelContractError(f'ridge coefficients have shape {list(coef.shape)}, expected '
                                     f'[{POINTS * 3}, {SPECTRA_PER_SAMPLE * BINS}]')
        return cls(config=RidgeConfig(**cfg), mean=np.asarray(d['mean']),
                   scale=np.asarray(d['scale']), coef=coef,
                   intercept=np.asarray(d['intercept']), alpha=float(d['alpha']),
                   setup_mean=None if d['setup_mean'] is None else np.asarray(d['setup_mean']),
                   classifier=(None if d['classifier'] is None
                               else SetupClassifier.from_dict(d['classifier'])),
                   fit_info=dict(d.get('fit_info', {})))
