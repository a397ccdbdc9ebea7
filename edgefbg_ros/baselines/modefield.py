"""The classical mode-field-dislocation baseline (physics notes §2; Waltermann et al. 2018).

Pipeline, every step learnt from the training recordings alone (spectra and mocap markers —
no simulator constants, no ``truth_*`` keys):

1. per-grating peak power → ``s_j = ln(P_j / P_j,ref)`` (:mod:`.spectral`; peaks found in the
   mean training spectrum);
2. calibration targets: Bishop curvature ``(κ1, κ2)`` at the sensing planes from a smooth
   centreline fitted through each training shape's markers (:mod:`.centerline`);
3. which grating belongs to which plane: the assignment (``scipy.optimize.linear_sum_assignment``,
   three gratings per plane) that maximises how well each grating's signal is explained by its
   plane's curvature, both centred within each recording (``session``) first: a recording's
   own offsets (connector, polarization state, source power) otherwise dominate the signals'
   variance in a set of few long recordings and mislead the assignment (on a 2-setup twin set
   of 24 × 10-s sessions the uncentred assignment mixed the planes: tip median 105 mm);
4. per plane, a least-squares calibration. ``'affine'`` (default): regress ``κ`` directly on
   ``(s_L, s_T, s_R, 1)``, a 2x3 matrix plus offset, which also learns to cancel the common
   mode that the training data shows; ``'forward'`` (physics notes §2): fit
   ``s_j = a_j·κ + b_j |κ|² + c_j`` per grating, then invert the 3x3 system ``[A | 1]`` per
   sample for ``(κ1, κ2, common mode)``, iterating the small ``b|κ|²`` term. The forward fit
   regresses on curvature targets that carry the centreline fit's noise, which attenuates
   ``a_j`` (errors in variables), so the affine form, whose noise sits in the regressand, is
   the default; on the twin both are compared in the closing note of issue 2;
5. curvature interpolated along the fiber between the planes (cubic spline, held constant
   beyond the outer planes) and integrated in a Bishop frame from the clamped base
   (:func:`edgefbg_ros.geometry.integrate_bishop`), then sampled at the markers' arc positions.

Plane positions are a property of the sensor design (5 planes), given as a parameter; the
default is the physics notes' §1g layout.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import linear_sum_assignment

from edgefbg_ros.baselines import centerline, spectral
from edgefbg_ros.contract import BINS, SPECTRA_PER_SAMPLE
from edgefbg_ros.geometry import integrate_bishop

KIND = 'modefield'
MAX_CONDITION = 1e8
"""A plane calibration matrix worse conditioned than this means the gratings do not resolve
the bend direction (e.g. a wrong plane assignment); the fit refuses it."""


@dataclass
class ModeFieldConfig:
    """Settings of :class:`ModeFieldBaseline`; defaults documented per field."""

    gratings_per_plane: int = 3
    """Left, top, right edge FBG of each plane (paper §2.1)."""
    planes_s_m: tuple[float, ...] = (0.03, 0.09, 0.15, 0.21, 0.27)
    """Arc positions of the sensing planes from the base (m); physics notes §1g layout."""
    calibration: str = 'affine'
    """``'affine'`` (direct regression) or ``'forward'`` (3x3 with κ² and common-mode terms)."""
    frames: str = 'mean'
    """Spectrum read from each triplet: ``'mean'`` of the three or the ``'last'`` one."""
    band_width_factor: float = 1.5
    """Band width around each peak, in FWHMs of the mean training spectrum's peak."""
    knot_spacing_m: float = 0.04
    """Interior knot spacing of the centreline fit through the markers (smooths mocap noise)."""
    interpolation: str = 'cubic'
    """Curvature between planes: ``'cubic'`` (natural spline) or ``'linear'``."""
    ds_m: float = 0.002
    """Segment length of the Bishop integration."""
    kappa2_iterations: int = 3
    """Fixed-point iterations for the ``b|κ|²`` term of the forward calibration; a sample whose
    iteration has not settled keeps the linear solution."""

    @property
    def n_gratings(self) -> int:
        """Gratings on the fiber."""
        return self.gratings_per_plane * len(self.planes_s_m)


@dataclass
class ModeFieldBaseline:
    """A fitted mode-field model; :meth:`predict` maps spectra to marker positions."""

    config: ModeFieldConfig
    bands: spectral.Bands
    ref_log_power: np.ndarray
    plane_of_grating: np.ndarray
    calib: list[dict]
    marker_s_m: np.ndarray
    base_position: np.ndarray
    base_rotation: np.ndarray
    fit_info: dict = field(default_factory=dict)

    # ----------------------------------------------------------------------- fitting
    @classmethod
    def fit(cls, ds, config: ModeFieldConfig | None = None) -> ModeFieldBaseline:
        """Fit on a :class:`edgefbg_ros.data.dataset.Dataset` (spectra and markers only)."""
        cfg = config or ModeFieldConfig()
        _check_spectra(ds.spectra)
        x = spectral.triplet_signal(ds.spectra, cfg.frames)
        bands = spectral.find_bands(x.mean(axis=0), cfg.n_gratings, cfg.band_width_factor)
        logp = np.log(spectral.band_powers(x, bands))
        ref = np.median(logp, axis=0)
        s = logp - ref
        pts = np.asarray(ds.points, dtype=np.float64)
        ok = np.isfinite(pts).all(axis=(1, 2))
        if ok.sum() < 10 * cfg.n_gratings:
            raise ValueError(f'only {int(ok.sum())} training samples with every marker tracked; '
                             f'the calibration needs at least {10 * cfg.n_gratings}')
        s_m = centerline.marker_arclength(pts[ok])
        planes = np.asarray(cfg.planes_s_m, dtype=np.float64)
        if planes.min() <= 0 or planes.max() >= s_m[-1] or (np.diff(planes) <= 0).any():
            raise ValueError(f'plane positions {cfg.planes_s_m} m must increase and lie inside '
                             f'the fiber (0, {s_m[-1]:.3f}) m spanned by the markers')
        curve = centerline.fit_centerlines(pts[ok], s_m, cfg.knot_spacing_m)
        target = centerline.bishop_curvature(curve, planes)
        kappa = target['kappa']
        plane_of = _assign(s[ok], kappa, cfg.gratings_per_plane, np.asarray(ds.session)[ok])
        calib = [_fit_plane(s[ok][:, plane_of == p], kappa[:, p], cfg.calibration)
                 for p in range(len(planes))]
        rot = _nearest_rotation(target['base_frame'].mean(axis=0))
        model = cls(config=cfg, bands=bands, ref_log_power=ref, plane_of_grating=plane_of,
                    calib=calib, marker_s_m=s_m, base_position=np.nanmedian(pts[:, 0], axis=0),
                    base_rotation=rot)
        fitted = model.plane_curvature(ds.spectra[ok])
        rms = np.sqrt(np.mean((fitted - kappa) ** 2, axis=(0, 2)))
        model.fit_info = {'samples': int(ok.sum()), 'kappa_rms_target_per_plane':
                          [float(v) for v in np.sqrt(np.mean(kappa ** 2, axis=(0, 2)))],
                          'kappa_rms_residual_per_plane': [float(v) for v in rms]}
        return model

    # ----------------------------------------------------------------------- prediction
    def signals(self, spectra: np.ndarray) -> np.ndarray:
        """``s_j = ln(P_j / P_j,ref)`` per grating, ``[N, n_gratings]``."""
        _check_spectra(spectra)
        x = spectral.triplet_signal(spectra, self.config.frames)
        return np.log(spectral.band_powers(x, self.bands)) - self.ref_log_power

    def plane_curvature(self, spectra: np.ndarray) -> np.ndarray:
        """Bishop curvature at the planes, ``[N, planes, 2]`` (1/m)."""
        s = self.signals(spectra)
        out = [_apply_plane(s[:, self.plane_of_grating == p], c, self.config)
               for p, c in enumerate(self.calib)]
        return np.stack(out, axis=1)

    def shape_from_curvature(self, kappa_planes: np.ndarray) -> np.ndarray:
        """Marker positions ``[N, 21, 3]`` (m) from plane curvature ``[N, planes, 2]``."""
        cfg = self.config
        length = float(self.marker_s_m[-1])
        m = max(int(round(length / cfg.ds_m)), 1)
        ds = length / m
        mid = (np.arange(m) + 0.5) * ds
        planes = np.asarray(cfg.planes_s_m)
        inside = np.clip(mid, planes[0], planes[-1])
        if cfg.interpolation == 'cubic':
            seg = CubicSpline(planes, kappa_planes, axis=1, bc_type='natural')(inside)
        elif cfg.interpolation == 'linear':
            idx = np.clip(np.searchsorted(planes, inside) - 1, 0, len(planes) - 2)
            w = ((inside - planes[idx]) / (planes[idx + 1] - planes[idx]))[None, :, None]
            seg = kappa_planes[:, idx] * (1 - w) + kappa_planes[:, idx + 1] * w
        else:
            raise ValueError(f"interpolation must be 'cubic' or 'linear', got "
                             f'{cfg.interpolation!r}')
        dense = integrate_bishop(seg, ds)
        s_dense = np.arange(m + 1) * ds
        j = np.clip(np.searchsorted(s_dense, self.marker_s_m) - 1, 0, m - 1)
        w = ((self.marker_s_m - s_dense[j]) / ds)[None, :, None]
        local = dense[:, j] * (1 - w) + dense[:, j + 1] * w
        return local @ self.base_rotation.T + self.base_position

    def predict(self, spectra: np.ndarray) -> np.ndarray:
        """Raw spectra ``[N, 3, 125]`` counts → marker positions ``[N, 21, 3]`` float32 m."""
        return self.shape_from_curvature(self.plane_curvature(spectra)).astype(np.float32)

    # ----------------------------------------------------------------------- JSON
    def to_dict(self) -> dict:
        """JSON-ready dictionary (all arrays as nested lists)."""
        return {'kind': KIND, 'config': asdict(self.config), 'bands': self.bands.to_dict(),
                'ref_log_power': self.ref_log_power.tolist(),
                'plane_of_grating': [int(v) for v in self.plane_of_grating],
                'calib': [{k: np.asarray(v).tolist() for k, v in c.items()} for c in self.calib],
                'marker_s_m': self.marker_s_m.tolist(),
                'base_position': self.base_position.tolist(),
                'base_rotation': self.base_rotation.tolist(), 'fit_info': self.fit_info}

    @classmethod
    def from_dict(cls, d: dict) -> ModeFieldBaseline:
        """Inverse of :meth:`to_dict`."""
        cfg = dict(d['config'])
        cfg['planes_s_m'] = tuple(cfg['planes_s_m'])
        return cls(config=ModeFieldConfig(**cfg), bands=spectral.Bands.from_dict(d['bands']),
                   ref_log_power=np.asarray(d['ref_log_power']),
                   plane_of_grating=np.asarray(d['plane_of_grating'], dtype=np.int64),
                   calib=[{k: np.asarray(v) for k, v in c.items()} for c in d['calib']],
                   marker_s_m=np.asarray(d['marker_s_m']),
                   base_position=np.asarray(d['base_position']),
                   base_rotation=np.asarray(d['base_rotation']),
                   fit_info=dict(d.get('fit_info', {})))


def _check_spectra(spectra) -> None:
    shape = np.shape(spectra)
    if len(shape) != 3 or shape[1:] != (SPECTRA_PER_SAMPLE, BINS):
        raise ValueError(f'spectra must be [N, {SPECTRA_PER_SAMPLE}, {BINS}], got {list(shape)}')
    if not np.isfinite(spectra).all():
        raise ValueError('spectra contain NaN or inf')


def _design(kappa: np.ndarray) -> np.ndarray:
    """Forward-model regressors ``[κ1, κ2, |κ|², 1]`` for ``kappa [N, 2]``."""
    return np.column_stack([kappa, np.sum(kappa ** 2, axis=1), np.ones(len(kappa))])


def _assign(s: np.ndarray, kappa: np.ndarray, per_plane: int,
            groups: np.ndarray | None = None) -> np.ndarray:
    """Plane index of every grating: maximise the total R² of ``s_j ~ [κ_p, |κ_p|², 1]``.

    ``groups`` (recording ids): ``s`` and ``κ`` are centred within each group first.
    """
    if groups is not None:
        s, kappa = _centre_within(s, groups), _centre_within(kappa, groups)
    n_planes = kappa.shape[1]
    var = np.maximum(s.var(axis=0), 1e-30)
    r2 = np.empty((s.shape[1], n_planes))
    for p in range(n_planes):
        a = _design(kappa[:, p])
        coef = np.linalg.lstsq(a, s, rcond=None)[0]
        r2[:, p] = 1.0 - (s - a @ coef).var(axis=0) / var
    rows, cols = linear_sum_assignment(-np.repeat(r2, per_plane, axis=1))
    plane_of = np.empty(s.shape[1], dtype=np.int64)
    plane_of[rows] = cols // per_plane
    return plane_of


def _centre_within(x: np.ndarray, groups: np.ndarray) -> np.ndarray:
    """``x`` minus the mean of its group, per group (first axis)."""
    _, inv, counts = np.unique(groups, return_inverse=True, return_counts=True)
    sums = np.zeros((len(counts),) + x.shape[1:])
    np.add.at(sums, inv, x)
    return x - (sums / counts.reshape((-1,) + (1,) * (x.ndim - 1)))[inv]


def _fit_plane(s: np.ndarray, kappa: np.ndarray, kind: str) -> dict:
    """Least-squares calibration of one plane (see module doc, step 4)."""
    if kind == 'forward':
        coef = np.linalg.lstsq(_design(kappa), s, rcond=None)[0]
        a, b, c = coef[:2].T, coef[2], coef[3]
        matrix = np.column_stack([a, np.ones(len(b))])
        cond = np.linalg.cond(matrix)
        if not cond < MAX_CONDITION:
            raise ValueError(f'plane calibration matrix is singular (condition {cond:.3g}): '
                             'its gratings do not resolve the bend direction')
        return {'inverse': np.linalg.inv(matrix), 'b': b, 'c': c}
    if kind == 'affine':
        x = np.column_stack([s, np.ones(len(s))])
        return {'weights': np.linalg.lstsq(x, kappa, rcond=None)[0]}
    raise ValueError(f"calibration must be 'forward' or 'affine', got {kind!r}")


def _apply_plane(s: np.ndarray, calib: dict, cfg: ModeFieldConfig) -> np.ndarray:
    """Curvature ``[N, 2]`` of one plane from its gratings' signals ``[N, 3]``."""
    if 'weights' in calib:
        return np.column_stack([s, np.ones(len(s))]) @ calib['weights']
    linear = ((s - calib['c']) @ calib['inverse'].T)[:, :2]
    kappa = prev = linear
    for _ in range(cfg.kappa2_iterations):
        prev = kappa
        rhs = s - calib['c'] - np.sum(kappa ** 2, axis=1, keepdims=True) * calib['b']
        kappa = (rhs @ calib['inverse'].T)[:, :2]
    step = np.linalg.norm(kappa - prev, axis=1)
    diverged = ~(step <= 0.1 * np.linalg.norm(kappa, axis=1) + 0.1)
    kappa[diverged] = linear[diverged]
    return kappa


def _nearest_rotation(m: np.ndarray) -> np.ndarray:
    """The rotation matrix closest to ``m`` (polar decomposition by SVD)."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    if np.linalg.det(r) < 0:
        u[:, -1] *= -1
        r = u @ vt
    return r

