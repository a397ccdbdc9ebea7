"""Input and target scaling of the paper's §2.2–§2.3 (numpy), fitted on the training set only.

Every scaler is an affine map, so its torch twin (``InputScaler`` / ``TargetInverse`` in
``model.py``) is a handful of tensors that the ONNX export puts inside the graph.

Input (spectra ``[N, 3, 125]`` raw counts):

- ``zscore1d``: one mean and one standard deviation over all values, so the intensity ratios
  between bins that carry the strain survive (§2.2).
- ``zscore_multi``: Eq. 1, ``Z = U D^-1/2 U^T (X - μ)`` with μ the mean at each wavelength
  element and U, D the eigenvectors/eigenvalues of the 125 x 125 covariance. The paper speaks of
  wavelength elements, so each of a sample's three spectra is one 125-d observation and the
  same whitening is applied to all three rows. Eigenvalues below ``eig_floor`` x the largest are
  raised to that floor so dark, constant bins are not amplified without bound.
  ``noise_floor`` c > 0 regularizes it (ZCA with an epsilon, Krizhevsky 2009 App. A;
  Coates & Ng 2011): ``Z = U (D + c σ²)^-1/2 U^T (X - μ)`` with σ² the spectra's noise
  variance per bin estimated from the data alone, half the variance of the difference of a
  sample's consecutive spectra (10 ms apart the shape hardly moves), median over bins. Why: of
  the 125 directions of the twin's spectra most carry noise only (their variance equals
  that noise estimate, 4e00b6e), and the plain whitening brings each to unit variance like
  the signal's; with c σ² added a direction of noise alone keeps a variance 1 / (1 + c).

Before either, ``normalization='frame'`` (the project's, not the paper's) divides each
spectrum by its own mean count and multiplies by the training spectra's mean count ``r``
(``runtime.normalization``: why, and what it gives away); the whitening is then fitted on the
normalized spectra. Older files have no normalization (``'none'``).

Targets (points ``[N, 21, 3]`` m) — appendix "Point Cloud Rescaling":

- M1: subtract each marker's mean; divide by one factor, the mean radial distance of all
  markers' points from their cloud centres.
- M2: subtract each marker's mean; divide each marker by its own mean radial distance.
- M3: 3-D standard scaling per marker (Eq. 1 in 3-D: the marker's cloud becomes uncorrelated
  with unit variance).
- M4: relative coordinates, marker 0 absolute, then consecutive differences, in millimetres.
  The authors' motion capture and public code work in mm, and the Siamese loss' δ = 2.2 (Eq. 2)
  only means something on that scale.

- ``curvature_bishop`` (the project's, not the paper's): absolute positions in millimetres.
  The network's head predicts curvature and ``integrator.CurvatureDecoder``, the last layer
  of the regressor, integrates it into these positions, so the loss is on the positions.

Each target scaler is ``y_i = A_i^-1 (x_i - b_i)`` per marker i (after differencing for M4),
with the exact inverse ``x_i = A_i y_i + b_i`` (then a cumulative sum over markers for M4).
Spreads below 1 µm (the clamped base marker) are floored at 1 µm so A_i stays invertible.
NaN markers (lost by the mocap) stay NaN and are ignored when fitting.
"""

from __future__ import annotations

import numpy as np

from edgefbg_ros.contract import BINS, INPUT_NORMALIZATIONS, POINTS
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.runtime.noise import frame_noise_variance
from edgefbg_ros.runtime.normalization import frame_normalized

from .train_config import CURVATURE_TARGET, TARGET_SPACES


def _sym_power(cov: np.ndarray, power: float, eig_floor: float) -> np.ndarray:
    """``U D^power U^T`` of symmetric ``cov`` ([..., d, d]) with eigenvalues floored."""
    d, u = np.linalg.eigh(cov)
    top = np.maximum(d.max(axis=-1, keepdims=True), np.finfo(np.float64).tiny)
    d = np.maximum(d, eig_floor * top)
    return (u * d[..., None, :] ** power) @ np.swapaxes(u, -1, -2)


class InputScaling:
    """Input scaling ``z = W (n(x) - μ)`` of each 125-bin spectrum, ``n`` the normalization."""

    def __init__(self, kind: str, eig_floor: float = 1e-6, noise_floor: float = 0.0,
                 normalization: str = 'none'):
        if kind not in ('zscore1d', 'zscore_multi'):
            raise ValueError(f'unknown input scaling {kind!r} (zscore1d | zscore_multi)')
        if not noise_floor >= 0.0:
            raise ValueError(f'input scaling: noise_floor must be >= 0, got {noise_floor}')
        if normalization not in INPUT_NORMALIZATIONS:
            raise ValueError(f'unknown input normalization {normalization!r} '
                             f'({" | ".join(INPUT_NORMALIZATIONS)})')
        self.kind = kind
        self.normalization = normalization
        self.frame_reference: float | None = None
        """``normalization='frame'``: the training spectra's mean count ``r``."""
        self.eig_floor = eig_floor
        self.noise_floor = noise_floor
        self.noise_variance: float | None = None
        """The noise estimate σ² (counts²) a regularized whitening was fitted with."""
        self.mean: np.ndarray | None = None
        self.matrix: np.ndarray | None = None

    def fit(self, spectra: np.ndarray) -> InputScaling:
        """Fit on training spectra ``[N, 3, 125]`` (float64 statistics)."""
        x = np.asarray(spectra, np.float64).reshape(-1, BINS)
        if not np.isfinite(x).all():
            raise ValueError('input scaling: spectra contain NaN or inf')
        if self.normalization == 'frame':
            self.frame_reference = float(x.mean())
            if not self.frame_reference > 0:
                raise DatasetError('input scaling: the spectra\'s mean count is not positive '
                                   f'({self.frame_reference:g}); nothing to normalize by')
            spectra = frame_normalized(spectra, self.frame_reference)
            x = spectra.reshape(-1, BINS)
        if self.kind == 'zscore1d':
            mean, std = x.mean(), x.std()
            if not std > 0:
                raise DatasetError('input scaling: spectra are constant (std 0)')
            self.mean = np.full(BINS, mean)
            self.matrix = np.eye(BINS) / std
        else:
            if len(x) < 2:
                raise DatasetError('input scaling: need at least two spectra for a covariance')
            self.mean = x.mean(axis=0)
            cov = np.cov(x, rowvar=False)
            if self.noise_floor > 0:
                self.noise_variance = frame_noise_variance(spectra)
                cov = cov + self.noise_floor * self.noise_variance * np.eye(BINS)
            self.matrix = _sym_power(cov, -0.5, self.eig_floor)
        return self

    def transform(self, spectra: np.ndarray) -> np.ndarray:
        """Scale ``[..., 125]`` spectra; returns float32."""
        if self.mean is None:
            raise RuntimeError('input scaling used before fit()')
        return ((self.normalized(spectra) - self.mean) @ self.matrix.T).astype(np.float32)

    def normalized(self, spectra: np.ndarray) -> np.ndarray:
        """The normalization ``n(x)`` alone, float64 counts (the identity for ``'none'``)."""
        if self.normalization == 'frame':
            return frame_normalized(spectra, self.frame_reference)
        return np.asarray(spectra, np.float64)

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that define the fitted scaler (saved in a run directory)."""
        out = {'input_mean': self.mean, 'input_matrix': self.matrix}
        if self.normalization == 'frame':
            out['input_frame_reference'] = np.asarray(self.frame_reference, np.float64)
        return out

    @classmethod
    def from_state(cls, kind: str, state: dict[str, np.ndarray]) -> InputScaling:
        """Rebuild a fitted scaler from ``state()`` (with a frame reference: ``'frame'``)."""
        frame = state.get('input_frame_reference')
        obj = cls(kind, normalization='none' if frame is None else 'frame')
        obj.mean = np.asarray(state['input_mean'], np.float64)
        obj.matrix = np.asarray(state['input_matrix'], np.float64)
        if frame is not None:
            obj.frame_reference = float(np.asarray(frame).reshape(-1)[0])
        return obj


class TargetScaling:
    """Target scaling M1–M4 as a per-marker affine map (plus differencing for M4)."""

    MM_PER_M = 1000.0

    def __init__(self, kind: str, radius_floor: float = 1e-6):
        if kind not in TARGET_SPACES:
            raise ValueError(f'unknown target scaling {kind!r} ({" | ".join(TARGET_SPACES)})')
        self.kind = kind
        self.radius_floor = radius_floor
        self.offset: np.ndarray | None = None
        self.matrix: np.ndarray | None = None

    @property
    def cumulative(self) -> bool:
        """True when the inverse ends with a cumulative sum over markers (M4)."""
        return self.kind == 'M4'

    def fit(self, points: np.ndarray) -> TargetScaling:
        """Fit on training points ``[N, 21, 3]`` m (NaN markers ignored)."""
        p = np.asarray(points, np.float64)
        if p.ndim != 3 or p.shape[1:] != (POINTS, 3):
            raise ValueError(f'target scaling: points must be [N, {POINTS}, 3], got {p.shape}')
        eye = np.broadcast_to(np.eye(3), (POINTS, 3, 3))
        if self.kind in ('M4', CURVATURE_TARGET):
            self.offset = np.zeros((POINTS, 3))
            self.matrix = eye / self.MM_PER_M
            return self
        ok = np.isfinite(p).all(axis=2)
        if not ok.any(axis=0).all():
            raise DatasetError('target scaling: a marker is NaN in every training sample')
        mean = np.nanmean(p, axis=0)
        radius = np.linalg.norm(p - mean, axis=2)
        if self.kind == 'M1':
            matrix = eye * max(np.nanmean(radius), self.radius_floor)
        elif self.kind == 'M2':
            r = np.maximum(np.nanmean(radius, axis=0), self.radius_floor)
            matrix = eye * r[:, None, None]
        else:
            cov = np.stack([np.cov(p[ok[:, i], i], rowvar=False) if ok[:, i].sum() > 1
                            else np.zeros((3, 3)) for i in range(POINTS)])
            d, u = np.linalg.eigh(cov)
            d = np.maximum(d, self.radius_floor ** 2)
            matrix = (u * np.sqrt(d)[:, None, :]) @ np.swapaxes(u, -1, -2)
        self.offset, self.matrix = mean, np.ascontiguousarray(matrix)
        return self

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Points ``[N, 21, 3]`` m -> scaled targets ``[N, 21, 3]`` (float64)."""
        if self.offset is None:
            raise RuntimeError('target scaling used before fit()')
        p = np.asarray(points, np.float64)
        if self.cumulative:
            p = np.concatenate([p[:, :1], np.diff(p, axis=1)], axis=1)
        return np.einsum('mij,nmj->nmi', np.linalg.inv(self.matrix), p - self.offset)

    def inverse(self, scaled: np.ndarray) -> np.ndarray:
        """Scaled targets ``[N, 21, 3]`` (or ``[N, 63]``) -> points ``[N, 21, 3]`` m."""
        if self.offset is None:
            raise RuntimeError('target scaling used before fit()')
        y = np.asarray(scaled, np.float64).reshape(-1, POINTS, 3)
        p = np.einsum('mij,nmj->nmi', self.matrix, y) + self.offset
        return np.cumsum(p, axis=1) if self.cumulative else p

    def state(self) -> dict[str, np.ndarray]:
        """Arrays that define the fitted scaler (saved in a run directory)."""
        return {'target_offset': self.offset, 'target_matrix': self.matrix}

    @classmethod
    def from_state(cls, kind: str, state: dict[str, np.ndarray]) -> TargetScaling:
        """Rebuild a fitted scaler from ``state()``."""
        obj = cls(kind)
        obj.offset = np.asarray(state['target_offset'], np.float64)
        obj.matrix = np.asarray(state['target_matrix'], np.float64)
        return obj
