"""The classical mode-field-dislocation baseline (docs/physics.md §2; Waltermann et al. 2018).

Pipeline, every step learnt from the training recordings alone (spectra and mocap markers —
no simulator constants, no ``truth_*`` keys), so it fits any fiber of this design (5 planes
of 3 edge gratings) from its own recordings:

1. per-grating peak power → ``s_j = ln(P_j / P_j,ref)`` (:mod:`.spectral`; peaks found in the
   mean training spectrum);
2. calibration targets: Bishop curvature ``(κ1, κ2)`` along the fiber from a smooth
   centreline fitted through each training shape's markers (:mod:`.centerline`);
3. where the sensing planes are: ``planes_s_m`` if given, else the design's ``planes``
   spread evenly over the sensing length the markers span (centres of equal sections: for
   30 cm and 5 planes 3, 9, .., 27 cm, the layout of paper §2.1 / physics §1g). With
   ``plane_search=True`` each grating's arc position is instead where the curvature explains
   its signal best (R² of ``s_j ~ [κ(s), |κ(s)|², 1]`` on a 2 mm grid), planes and
   assignment then alternate (three gratings per plane) to the best total R². On four twin
   fibers (2 setups x 4 x 10 s each, measured when it landed in 7feedcc) the search beat the
   even layout on two and lost on the other two, once by much: near the free end the
   centreline's curvature is too noisy to place the last plane reliably, so it is off by
   default;
4. which grating belongs to which plane: the assignment (``scipy.optimize.linear_sum_assignment``,
   three gratings per plane) that maximises how well each grating's signal is explained by its
   plane's curvature, both centred within each recording (``session``) first: a recording's
   own offsets (connector, polarization state, source power) otherwise dominate the signals'
   variance in a set of few long recordings and mislead the assignment (on a 2-setup twin set
   of 24 × 10-s sessions the uncentred assignment mixed the planes, e39b74f);
5. a reference and a calibration per training setup (``reference='setup'``, the classical
   practice of a reference per lab day; :mod:`.setups` says why one pooled calibration fails
   across setups and recognises the setup of a spectrum at prediction time). Per plane, a
   least-squares calibration. ``'affine'`` (default): regress ``κ`` directly on
   ``(s_L, s_T, s_R, 1)``, a 2x3 matrix plus offset, which also learns to cancel the common
   mode that the training data shows; ``'forward'`` (docs/physics.md §2): fit
   ``s_j = a_j·κ + b_j |κ|² + c_j`` per grating, then invert the 3x3 system ``[A | 1]`` per
   sample for ``(κ1, κ2, common mode)``, iterating the small ``b|κ|²`` term. The forward fit
   regresses on curvature targets that carry the centreline fit's noise, which attenuates
   ``a_j`` (errors in variables), so the affine form, whose noise sits in the regressand, is
   the default; on the twin both are compared in the closing note of issue 2;
6. curvature interpolated along the fiber between the planes (cubic spline, held constant
   beyond the outer planes) and integrated in a Bishop frame from the clamped base
   (:func:`edgefbg_ros.geometry.integrate_bishop`), then sampled at the markers' arc positions.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.optimize import linear_sum_assignment

from edgefbg_ros.baselines import centerline, spectral
from edgefbg_ros.baselines.setups import SetupClassifier
from edgefbg_ros.contract import BINS, SPECTRA_PER_SAMPLE
from edgefbg_ros.errors import ConfigError, DatasetError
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
    planes: int = 5
    """Sensing planes of the design (paper §2.1)."""
    planes_s_m: tuple[float, ...] | None = None
    """Arc positions of the sensing planes from the base (m); None: spread evenly over the
    markers' span, or searched (``plane_search``); step 3 of the module doc."""
    plane_search: bool = False
    """Locate the planes in the data when ``planes_s_m`` is None (step 3)."""
    reference: str = 'setup'
    """``'setup'``: a reference and calibration per training setup, the setup recognised from
    the spectrum (:mod:`.setups`); ``'pooled'``: one for all."""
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
    plane_search_step_m: float = 0.002
    """Grid step of the plane search (step 3); positions are kept to the 1 mm grid of the
    curvature targets."""
    plane_search_samples: int = 4000
    """Training samples (evenly spaced) the plane search uses."""

    @property
    def n_gratings(self) -> int:
        """Gratings on the fiber."""
        return self.gratings_per_plane * self.planes


@dataclass
class ModeFieldBaseline:
    """A fitted mode-field model; :meth:`predict` maps spectra to marker positions.

    ``setups`` are the training setups; ``ref_log_power [S, gratings]`` and ``calib`` (per
    setup, per plane) belong to them, ``classifier`` recognises them (None for one setup).
    """

    config: ModeFieldConfig
    bands: spectral.Bands
    planes_s_m: np.ndarray
    plane_of_grating: np.ndarray
    setups: np.ndarray
    ref_log_power: np.ndarray
    calib: list[list[dict]]
    classifier: SetupClassifier | None
    marker_s_m: np.ndarray
    base_position: np.ndarray
    base_rotation: np.ndarray
    fit_info: dict = field(default_factory=dict)

    # ----------------------------------------------------------------------- fitting
    @classmethod
    def fit(cls, ds, config: ModeFieldConfig | None = None) -> ModeFieldBaseline:
        """Fit on a :class:`edgefbg_ros.data.dataset.load.Dataset` (spectra and markers only)."""
        cfg = config or ModeFieldConfig()
        if cfg.reference not in ('setup', 'pooled'):
            raise ConfigError(f"reference must be 'setup' or 'pooled', got {cfg.reference!r}")
        _check_spectra(ds.spectra)
        x = spectral.triplet_signal(ds.spectra, cfg.frames)
        bands = spectral.find_bands(x.mean(axis=0), cfg.n_gratings, cfg.band_width_factor)
        logp = np.log(spectral.band_powers(x, bands))
        setup = (np.asarray(ds.setup) if cfg.reference == 'setup'
                 else np.zeros(len(ds), np.int64))
        setups, group = np.unique(setup, return_inverse=True)
        pts = np.asarray(ds.points, dtype=np.float64)
        ok = np.isfinite(pts).all(axis=(1, 2))
        for u, sid in enumerate(setups):
            n_ok = int((ok & (group == u)).sum())
            if n_ok < 10 * cfg.n_gratings:
                raise DatasetError(f'setup {sid}: only {n_ok} training samples with every marker '
                                   f'tracked; the calibration needs at least '
                                   f'{10 * cfg.n_gratings} per setup')
        ref = np.stack([np.median(logp[group == u], axis=0) for u in range(len(setups))])
        s = logp - ref[group]
        s_m = centerline.marker_arclength(pts[ok])
        curve = centerline.fit_centerlines(pts[ok], s_m, cfg.knot_spacing_m)
        sessions = np.asarray(ds.session)[ok]
        if cfg.planes_s_m is not None:
            planes = np.asarray(cfg.planes_s_m, dtype=np.float64)
        elif cfg.plane_search:
            planes = find_planes(s[ok], pts[ok], s_m, sessions, cfg)
        else:
            planes = (np.arange(cfg.planes) + 0.5) * s_m[-1] / cfg.planes
        if (len(planes) != cfg.planes or planes.min() <= 0 or planes.max() >= s_m[-1]
                or (np.diff(planes) <= 0).any()):
            raise ConfigError(f'plane positions {np.round(planes, 4).tolist()} m must be '
                              f'{cfg.planes}, increase and lie inside the fiber '
                              f'(0, {s_m[-1]:.3f}) m spanned by the markers')
        target = centerline.bishop_curvature(curve, planes)
        kappa = target['kappa']
        plane_of = _assign(s[ok], kappa, cfg.gratings_per_plane, sessions)
        g_ok = group[ok]
        calib = [[_fit_plane(s[ok][g_ok == u][:, plane_of == p], kappa[g_ok == u, p],
                             cfg.calibration) for p in range(len(planes))]
                 for u in range(len(setups))]
        classifier = SetupClassifier.fit(x, setup) if len(setups) > 1 else None
        rot = _nearest_rotation(target['base_frame'].mean(axis=0))
        model = cls(config=cfg, bands=bands, planes_s_m=planes, plane_of_grating=plane_of,
                    setups=setups.astype(np.int64), ref_log_power=ref, calib=calib,
                    classifier=classifier, marker_s_m=s_m,
                    base_position=np.nanmedian(pts[:, 0], axis=0), base_rotation=rot)
        fitted = model.plane_curvature(ds.spectra[ok])
        rms = np.sqrt(np.mean((fitted - kappa) ** 2, axis=(0, 2)))
        model.fit_info = {'samples': int(ok.sum()), 'setups': len(setups),
                          'planes_s_m': [round(float(v), 4) for v in planes],
                          'kappa_rms_target_per_plane':
                          [float(v) for v in np.sqrt(np.mean(kappa ** 2, axis=(0, 2)))],
                          'kappa_rms_residual_per_plane': [float(v) for v in rms]}
        if classifier is not None:
            hit = classifier.predict_index(x) == group
            model.fit_info['setup_recognised_train'] = float(hit.mean())
        return model

    # ----------------------------------------------------------------------- prediction
    def setup_index(self, spectra: np.ndarray) -> np.ndarray:
        """Index into ``setups`` of the training setup each sample is recognised as."""
        _check_spectra(spectra)
        if self.classifier is None:
            return np.zeros(len(spectra), np.int64)
        return self.classifier.predict_index(spectral.triplet_signal(spectra,
                                                                     self.config.frames))

    def signals(self, spectra: np.ndarray) -> np.ndarray:
        """``s_j = ln(P_j / P_j,ref)`` per grating, ``[N, n_gratings]``, own setup's reference."""
        _check_spectra(spectra)
        x = spectral.triplet_signal(spectra, self.config.frames)
        ref = self.ref_log_power[self.setup_index(spectra)]
        return np.log(spectral.band_powers(x, self.bands)) - ref

    def plane_curvature(self, spectra: np.ndarray) -> np.ndarray:
        """Bishop curvature at the planes, ``[N, planes, 2]`` (1/m)."""
        s = self.signals(spectra)
        which = self.setup_index(spectra)
        out = np.zeros((len(s), len(self.planes_s_m), 2))
        for u, per_plane in enumerate(self.calib):
            rows = which == u
            if not rows.any():
                continue
            for p, c in enumerate(per_plane):
                out[rows, p] = _apply_plane(s[rows][:, self.plane_of_grating == p], c,
                                            self.config)
        return out

    def shape_from_curvature(self, kappa_planes: np.ndarray) -> np.ndarray:
        """Marker positions ``[N, 21, 3]`` (m) from plane curvature ``[N, planes, 2]``."""
        cfg = self.config
        length = float(self.marker_s_m[-1])
        m = max(int(round(length / cfg.ds_m)), 1)
        ds = length / m
        mid = (np.arange(m) + 0.5) * ds
        planes = self.planes_s_m
        inside = np.clip(mid, planes[0], planes[-1])
        if cfg.interpolation == 'cubic':
            seg = CubicSpline(planes, kappa_planes, axis=1, bc_type='natural')(inside)
        elif cfg.interpolation == 'linear':
            idx = np.clip(np.searchsorted(planes, inside) - 1, 0, len(planes) - 2)
            w = ((inside - planes[idx]) / (planes[idx + 1] - planes[idx]))[None, :, None]
            seg = kappa_planes[:, idx] * (1 - w) + kappa_planes[:, idx + 1] * w
        else:
            raise ConfigError(f"interpolation must be 'cubic' or 'linear', got "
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
                'planes_s_m': self.planes_s_m.tolist(),
                'plane_of_grating': [int(v) for v in self.plane_of_grating],
                'setups': self.setups.tolist(), 'ref_log_power': self.ref_log_power.tolist(),
                'calib': [[{k: np.asarray(v).tolist() for k, v in c.items()} for c in per]
                          for per in self.calib],
                'classifier': None if self.classifier is None else self.classifier.to_dict(),
                'marker_s_m': self.marker_s_m.tolist(),
                'base_position': self.base_position.tolist(),
                'base_rotation': self.base_rotation.tolist(), 'fit_info': self.fit_info}

    @classmethod
    def from_dict(cls, d: dict) -> ModeFieldBaseline:
        """Inverse of :meth:`to_dict`."""
        cfg = dict(d['config'])
        if cfg.get('planes_s_m') is not None:
            cfg['planes_s_m'] = tuple(cfg['planes_s_m'])
        clf = d['classifier']
        return cls(config=ModeFieldConfig(**cfg), bands=spectral.Bands.from_dict(d['bands']),
                   planes_s_m=np.asarray(d['planes_s_m'], dtype=np.float64),
                   plane_of_grating=np.asarray(d['plane_of_grating'], dtype=np.int64),
                   setups=np.asarray(d['setups'], dtype=np.int64),
                   ref_log_power=np.atleast_2d(np.asarray(d['ref_log_power'])),
                   calib=[[{k: np.asarray(v) for k, v in c.items()} for c in per]
                          for per in d['calib']],
                   classifier=None if clf is None else SetupClassifier.from_dict(clf),
                   marker_s_m=np.asarray(d['marker_s_m']),
                   base_position=np.asarray(d['base_position']),
                   base_rotation=np.asarray(d['base_rotation']),
                   fit_info=dict(d.get('fit_info', {})))


def find_planes(s: np.ndarray, points: np.ndarray, s_m: np.ndarray, sessions: np.ndarray,
                cfg: ModeFieldConfig) -> np.ndarray:
    """Arc positions (m) of the sensing planes from the signals ``s [N, gratings]`` (step 3).

    ``points`` are the same samples' markers (all tracked) at arc positions ``s_m``,
    ``sessions`` their recording ids (signals and curvature are centred within each
    recording, as in :func:`_assign`).
    """
    take = np.unique(np.linspace(0, len(s) - 1, min(len(s), cfg.plane_search_samples))
                     .astype(np.int64))
    curve = centerline.fit_centerlines(points[take], s_m, cfg.knot_spacing_m)
    # positions on the exact floats of bishop_curvature's own dense grid: a position a few
    # ulp from a grid point would put a near-zero step in its frame transport
    dense = np.arange(0.0, float(curve.t[-1]), centerline.DENSE_STEP_M)
    every = max(int(round(cfg.plane_search_step_m / centerline.DENSE_STEP_M)), 1)
    grid = dense[every::every]
    kappa = centerline.bishop_curvature(curve, grid)['kappa']
    s_c = _centre_within(s[take], sessions[take])
    k_c = _centre_within(kappa, sessions[take])
    var = np.maximum(s_c.var(axis=0), 1e-30)
    r2 = np.empty((len(grid), s.shape[1]))
    for i in range(len(grid)):
        a = _design(k_c[:, i])
        coef = np.linalg.lstsq(a, s_c, rcond=None)[0]
        r2[i] = 1.0 - (s_c - a @ coef).var(axis=0) / var
    best = _refine_peak(r2, np.argmax(r2, axis=0))
    start = np.median(np.sort(best).reshape(cfg.planes, cfg.gratings_per_plane), axis=1)
    spread = (np.arange(cfg.planes) + 0.5) * (len(grid) - 1) / cfg.planes
    found = [_alternate(r2, init, cfg.gratings_per_plane) for init in (start, spread)]
    planes = max(found, key=lambda f: f[1])[0]
    return dense[(planes + 1) * every]


def _refine_peak(r2: np.ndarray, i: np.ndarray) -> np.ndarray:
    """Sub-grid position (grid units) of each column's maximum at rows ``i`` (parabola)."""
    i = np.clip(i, 1, len(r2) - 2)
    cols = np.arange(r2.shape[1])
    lo, mid, hi = r2[i - 1, cols], r2[i, cols], r2[i + 1, cols]
    curv = lo - 2 * mid + hi
    shift = np.where(curv < 0, 0.5 * (lo - hi) / np.where(curv < 0, curv, -1.0), 0.0)
    return i + np.clip(shift, -1.0, 1.0)


def _alternate(r2: np.ndarray, init: np.ndarray, per_plane: int, rounds: int = 20):
    """Plane rows and total R² from ``init`` (grid units): assign, then move, until stable.

    Each round assigns ``per_plane`` gratings to every plane (linear_sum_assignment on R² at
    the planes) and moves every plane to the row that maximises its gratings' summed R².
    """
    rows = np.clip(np.rint(init).astype(np.int64), 0, len(r2) - 1)
    for _ in range(rounds):
        a, b = linear_sum_assignment(-np.repeat(r2[rows], per_plane, axis=0))
        plane_of = np.empty(r2.shape[1], np.int64)
        plane_of[b] = a // per_plane
        new = np.array([np.argmax(r2[:, plane_of == p].sum(axis=1)) for p in range(len(rows))])
        new = np.sort(new)
        if np.array_equal(new, rows):
            break
        rows = new
    total = float(sum(r2[rows[p], plane_of == p].sum() for p in range(len(rows))))
    return rows, total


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
            raise DatasetError(f'plane calibration matrix is singular (condition {cond:.3g}): '
                               'its gratings do not resolve the bend direction')
        return {'inverse': np.linalg.inv(matrix), 'b': b, 'c': c}
    if kind == 'affine':
        x = np.column_stack([s, np.ones(len(s))])
        return {'weights': np.linalg.lstsq(x, kappa, rcond=None)[0]}
    raise ConfigError(f"calibration must be 'forward' or 'affine', got {kind!r}")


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

