"""Fit the twin's fiber to a user's recordings: the spectra given their mocap shapes.

A user's fiber is another inscription of the design: its Bragg wavelengths, grating strengths,
azimuths, bend sensitivities and plane positions are its own (`SensorConfig` draws such
fibers). `fit_twin` finds them from recordings with motion capture, so that the twin can
simulate as many new lab days of *that* fiber as training wants (``edgefbg train --data
sim:FIBER.yaml``; docs/design.md §5a, physics §5 "A twin of your fiber"). What the fit knows
of the sensor is the design (`FiberConfig`'s nominal comb, azimuths, plane positions) and the
twin's forward model; the instrument (source, pixel pattern) is the preset's.

The model of a recording (`Twin.expected_spectra` with ``polarization=False``): the curvature
field from the recording's markers (`baselines.centerline`, the classical method's targets),
the fiber's gratings, and the day's constants — a twist of the fiber in its tube at the base
and its rate along the fiber, a wavelength-calibration offset, the back-reflection level, and
one gain per line (the connector loss times the polarization chain's fraction at that line,
which the lab-day model redraws for every simulated day). The within-recording drifts are not
modelled; they stay in the residual.

The steps, each cheap where the next is expensive:

1. the Bragg comb's common offset from the mean spectrum's correlation with the design's, then
   each line's peak;
2. per plane and candidate position (the twin reads curvature per segment, so a plane's
   position is a discrete choice with no gradient), a linear regression of each line's log
   area on the plane's curvature, per recording; the position whose regression explains the
   three lines best wins, and its coefficients give each grating's bend response
   ``u = sensitivity (cos azimuth, sin azimuth)`` and each recording's twist;
3. a bounded, noise-weighted least squares (`scipy.optimize.least_squares`) of every count of
   every selected frame over all constants, with the Jacobian's sparsity (a grating's
   constants move only its own bins) so that finite differences cost tens of model runs,
   not hundreds.

The residual is reported against the noise estimated from the recordings' consecutive
spectra (`runtime.noise.bin_noise_variance`): ``chi2_per_n`` 1 means the fit explains the
spectra to their noise.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.optimize import least_squares

from edgefbg_ros.baselines.centerline import bishop_curvature, fit_centerlines, marker_arclength
from edgefbg_ros.data.dataset.arrays import Dataset
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.runtime.noise import bin_noise_variance

from .fitted_fiber import FittedFiber
from .optics import Gratings, _plane_segments, grating_response
from .presets import get_preset
from .sessions import Session
from .twin import Twin


@dataclass(frozen=True)
class TwinFitConfig:
    """What `fit_twin` uses of the data, and how hard it tries."""

    frames_per_recording: int = 150
    """Frames of each recording in the fit (each an average, below), spread evenly over it."""
    plane_search_m: float = 0.01
    """Plane positions searched around the design's, each way (m): 5 s.d. of
    `SensorConfig.plane_spread_m`."""
    knot_spacing_m: float = 0.03
    """Knot spacing of the centreline spline through the markers (`baselines.centerline`)."""
    max_evaluations: int = 40
    """Model evaluations of the least squares, Jacobians not counted (`least_squares`)."""
    line_half_bins: int = 3
    """Bins each side of a line summed into its area (step 2)."""
    average_frames: int = 5
    """Consecutive frames averaged into each fitted frame (`_select`): 50 ms at 100 Hz."""
    min_frames: int = 20
    """Fewest such frames, with every marker tracked, that a recording needs to take part."""


@dataclass
class _Data:
    y: np.ndarray
    """[N, bins] the selected frames' newest spectrum (counts)."""
    kappa: np.ndarray
    """[N, M, 2] Bishop curvature at the segment midpoints, from the markers (1/m)."""
    rec: np.ndarray
    """[N] recording index of each frame."""
    sigma: np.ndarray
    """[R, bins] each recording's noise s.d. per bin (counts)."""
    ids: list
    """[(sensor, setup, session)] of each recording."""


def curvature_from_markers(points: np.ndarray, fiber, knot_spacing_m: float) -> np.ndarray:
    """Bishop curvature ``[N, M, 2]`` (1/m) at the twin's segment midpoints from markers."""
    ds = fiber.length / fiber.n_segments
    s_markers = marker_arclength(points)
    spline = fit_centerlines(points, s_markers, knot_spacing_m)
    s_mid = np.minimum((np.arange(fiber.n_segments) + 0.5) * ds, s_markers[-1])
    return bishop_curvature(spline, s_mid)['kappa']


def _windows(stamps: np.ndarray, tracked: np.ndarray, width: int) -> np.ndarray:
    """Start indices of the runs of ``width`` consecutive, fully tracked samples (no gap)."""
    if len(stamps) < width:
        return np.zeros(0, int)
    step = np.median(np.diff(stamps)) if len(stamps) > 1 else 0
    broken = np.r_[False, np.diff(stamps) > 1.5 * step]      # a gap before sample i
    bad = np.cumsum(np.r_[0, ~tracked])
    gap = np.cumsum(np.r_[0, broken])
    first = np.arange(len(stamps) - width + 1)
    clean = bad[first + width] - bad[first] == 0
    whole = gap[first + width] - gap[first + 1] == 0
    return first[clean & whole]


def _select(ds: Dataset, fiber, config: TwinFitConfig) -> _Data:
    """The fit's frames: per recording, windows of consecutive frames spread over it, averaged.

    Averaging ``average_frames`` consecutive frames (markers and spectra alike) divides the
    mocap noise that the curvature amplifies, and the spectra's noise, by its square root,
    while the shape moves little within it; a fit whose curvature is noisy underestimates the
    bend sensitivities (errors in the regressor attenuate the slope).
    """
    keys = ds.recording_keys()
    ids, which = np.unique(keys, axis=0, return_inverse=True)
    which = which.reshape(-1)
    tracked = np.isfinite(ds.points).all(axis=(1, 2))
    width = max(int(config.average_frames), 1)
    points, spectra, recs, sigma, kept = [], [], [], [], []
    for r in range(len(ids)):
        mine = np.flatnonzero(which == r)
        mine = mine[np.argsort(ds.stamp_ns[mine], kind='stable')]
        starts = _windows(ds.stamp_ns[mine], tracked[mine], width)
        if len(starts) < config.min_frames:
            continue
        starts = starts[np.unique(np.linspace(0, len(starts) - 1, config.frames_per_recording)
                                  .round().astype(int))]
        window = mine[starts[:, None] + np.arange(width)[None, :]]
        points.append(ds.points[window].astype(float).mean(axis=1))
        spectra.append(ds.spectra[window, -1].astype(float).mean(axis=1))
        recs.append(np.full(len(starts), len(kept)))
        var = bin_noise_variance(ds.spectra[mine])
        sigma.append(np.sqrt(np.maximum(var, 1.0) / width))
        kept.append(tuple(int(v) for v in ids[r]))
    if not kept:
        raise DatasetError(f'twin fit: no recording has {config.min_frames} runs of '
                           f'{width} consecutive frames with every mocap marker tracked')
    kappa = curvature_from_markers(np.concatenate(points), fiber, config.knot_spacing_m)
    return _Data(np.concatenate(spectra), kappa, np.concatenate(recs), np.stack(sigma), kept)


def design_gratings(fiber) -> Gratings:
    """The design's gratings: nominal comb, azimuths, strength, unit sensitivity, planes."""
    planes, per = len(fiber.plane_s), len(fiber.grating_azimuth_deg)
    n = planes * per
    plane_s = np.asarray(fiber.plane_s, float)
    return Gratings(np.repeat(np.arange(planes), per),
                    np.deg2rad(np.tile(fiber.grating_azimuth_deg, planes)),
                    np.linspace(fiber.bragg_first_nm, fiber.bragg_last_nm, n),
                    np.full(n, fiber.reflectivity), np.ones(n),
                    _plane_segments(fiber, plane_s), plane_s)


def _bragg_init(twin: Twin, mean_spectrum: np.ndarray) -> np.ndarray:
    """Step 1: the comb's common offset by correlation, then each line's parabolic peak."""
    wl = twin.spectrometer.wl
    template = twin.static_spectrum(np.zeros((1, twin.cfg.fiber.n_segments, 2)))[0]
    obs = mean_spectrum - np.median(mean_spectrum)
    offsets = np.arange(-3.0, 3.0001, 0.01)
    score = [np.dot(obs, np.interp(wl - d, wl, template - np.median(template)))
             for d in offsets]
    bragg = twin.gratings.bragg_nm + offsets[int(np.argmax(score))]
    step = wl[1] - wl[0]
    out = bragg.copy()
    for j, lam in enumerate(bragg):
        near = np.flatnonzero(np.abs(wl - lam) <= 1.2)
        i = near[np.argmax(mean_spectrum[near])]
        if 0 < i < len(wl) - 1:
            a, b, c = mean_spectrum[i - 1:i + 2]
            den = a - 2 * b + c
            out[j] = wl[i] + (0.5 * (a - c) / den * step if den < 0 else 0.0)
    return out


def _line_log_areas(twin: Twin, y: np.ndarray, half: int) -> np.ndarray:
    """``[N, 15]`` log of each line's counts above the local background (step 2's feature).

    `Twin.line_areas` less the median of the three bins beyond each side, per summed bin.
    """
    wl = twin.spectrometer.wl
    centre = np.argmin(np.abs(wl[None, :] - twin.gratings.bragg_nm[:, None]), axis=1)
    off = np.abs(np.arange(len(wl))[None, :] - centre[:, None])
    side = (off > half) & (off <= half + 3)
    bg = np.nanmedian(np.where(side[None], y[:, None, :], np.nan), axis=-1)
    areas = twin.line_areas(y, half) - bg * (off <= half).sum(axis=1)
    return np.log(np.maximum(areas, 1.0))


def _response_factor(twin: Twin) -> np.ndarray:
    """The slope d ln(line power) / d kappa of each grating, ``u = (1, 0)``, straight fiber."""
    gr = dataclasses.replace(twin.gratings, azimuth=np.zeros(len(twin.gratings.plane)),
                             sensitivity=np.ones(len(twin.gratings.plane)))
    k = np.zeros((2, len(twin.cfg.fiber.plane_s), 2))
    k[0, :, 0], k[1, :, 0] = 0.5, -0.5
    power, _ = grating_response(twin.cfg, gr, k, np.zeros(2))
    return np.log(power[0] / power[1])    # over a curvature step of 1 1/m


def _regress(z: np.ndarray, k: np.ndarray, rec: np.ndarray, n_rec: int):
    """Per-recording ``z ~ c_r + b_r . k`` plus a shared ``g |k|²``: (c [R], b [R, 2], sse)."""
    onehot = np.eye(n_rec)[rec]
    design = np.concatenate([onehot, onehot * k[:, :1], onehot * k[:, 1:],
                             np.sum(k * k, axis=1, keepdims=True)], axis=1)
    coef, *_ = np.linalg.lstsq(design, z, rcond=None)
    sse = float(np.sum((design @ coef - z) ** 2))
    return coef[:n_rec], np.stack([coef[n_rec:2 * n_rec], coef[2 * n_rec:3 * n_rec]], -1), sse


def _planes_and_response(twin: Twin, data: _Data, config: TwinFitConfig):
    """Step 2: plane segments, each grating's ``u``, each recording's intercepts and twists."""
    fiber, gr = twin.cfg.fiber, twin.gratings
    ds = fiber.length / fiber.n_segments
    n_rec = len(data.ids)
    z = _line_log_areas(twin, data.y, config.line_half_bins)
    reach = int(np.ceil(config.plane_search_m / ds))
    segments = gr.plane_segment.copy()
    intercept = np.zeros((n_rec, len(gr.plane)))
    slope = np.zeros((n_rec, len(gr.plane), 2))
    for p, design in enumerate(gr.plane_segment):
        best = None
        for seg in range(max(design - reach, 1), min(design + reach, fiber.n_segments - 1) + 1):
            k = 0.5 * (data.kappa[:, seg] + data.kappa[:, seg - 1])
            fits = [_regress(z[:, j], k, data.rec, n_rec) for j in np.flatnonzero(gr.plane == p)]
            sse = sum(f[2] for f in fits)
            if best is None or sse < best[0]:
                best = (sse, seg, fits)
        _, segments[p], fits = best
        for j, (c, b, _) in zip(np.flatnonzero(gr.plane == p), fits):
            intercept[:, j], slope[:, j] = c, b
    u = slope[0] / _response_factor(twin)[:, None]
    # each recording's twist relative to the first, per plane, then offset + rate along s
    plane_s = (segments + 0.5) * ds
    b0 = slope[0, :, 0] + 1j * slope[0, :, 1]
    twist, rate = np.zeros(n_rec), np.zeros(n_rec)
    for r in range(1, n_rec):
        br = slope[r, :, 0] + 1j * slope[r, :, 1]
        ang = np.array([np.angle(np.sum(np.conj(b0[gr.plane == p]) * br[gr.plane == p]))
                        for p in range(len(segments))])
        rate[r], twist[r] = np.polyfit(plane_s, np.unwrap(ang), 1)
    return segments, u, intercept, twist, rate


class _Layout:
    """Where each constant sits in the least-squares vector (recording 0 sets the gauges)."""

    def __init__(self, n_gratings: int, n_rec: int):
        self.n, self.r = n_gratings, n_rec
        sizes = [('bragg', n_gratings), ('log_refl', n_gratings), ('u', 2 * n_gratings),
                 ('log_gain', n_gratings * (n_rec - 1)), ('twist', n_rec - 1),
                 ('rate', n_rec - 1), ('wl_offset', n_rec - 1), ('log_bg', n_rec)]
        self.slices, start = {}, 0
        for name, size in sizes:
            self.slices[name] = slice(start, start + size)
            start += size
        self.size = start

    def unpack(self, p: np.ndarray) -> dict:
        s = self.slices
        gain = np.concatenate([np.zeros((1, self.n)), p[s['log_gain']].reshape(-1, self.n)])
        return {'bragg': p[s['bragg']], 'log_refl': p[s['log_refl']],
                'u': p[s['u']].reshape(self.n, 2), 'log_gain': gain,
                'twist': np.r_[0.0, p[s['twist']]], 'rate': np.r_[0.0, p[s['rate']]],
                'wl_offset': np.r_[0.0, p[s['wl_offset']]], 'log_bg': p[s['log_bg']]}

    def pack(self, v: dict) -> np.ndarray:
        s, p = self.slices, np.zeros(self.size)
        p[s['bragg']], p[s['log_refl']] = v['bragg'], v['log_refl']
        p[s['u']] = np.asarray(v['u']).ravel()
        p[s['log_gain']] = np.asarray(v['log_gain'])[1:].ravel()
        p[s['twist']], p[s['rate']] = v['twist'][1:], v['rate'][1:]
        p[s['wl_offset']], p[s['log_bg']] = v['wl_offset'][1:], v['log_bg']
        return p

    def bounds(self, bragg0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        limits = {'log_refl': (np.log(1e-3), np.log(0.6)), 'u': (-5.0, 5.0),
                  'log_gain': (-3.0, 3.0), 'twist': (-np.pi, np.pi), 'rate': (-10.0, 10.0),
                  'wl_offset': (-0.5, 0.5), 'log_bg': (-5.0, 3.0)}
        shapes = {'log_refl': self.n, 'u': (self.n, 2), 'log_gain': (self.r, self.n),
                  'twist': self.r, 'rate': self.r, 'wl_offset': self.r, 'log_bg': self.r}
        lo, hi = ({'bragg': bragg0 + d, **{k: np.full(shapes[k], v[i])
                                            for k, v in limits.items()}}
                  for i, d in ((0, -1.0), (1, 1.0)))
        return self.pack(lo), self.pack(hi)


def _gratings_of(base: Gratings, v: dict, segments: np.ndarray, ds: float) -> Gratings:
    u = v['u']
    return dataclasses.replace(base, azimuth=np.arctan2(u[:, 1], u[:, 0]),
                               bragg_nm=np.asarray(v['bragg'], float),
                               reflectivity=np.clip(np.exp(v['log_refl']), 1e-3, 0.6),
                               sensitivity=np.hypot(u[:, 0], u[:, 1]),
                               plane_segment=segments, plane_s=(segments + 0.5) * ds)


def _session(neutral: Session, v: dict, r: int) -> Session:
    """Recording ``r``'s day constants of ``v`` on the neutral session (`Twin.neutral_session`)."""
    setup = dataclasses.replace(neutral.setup, twist_rate=float(v['rate'][r]),
                                back_reflection=float(np.exp(v['log_bg'][r])))
    return dataclasses.replace(neutral, setup=setup, twist_offset=float(v['twist'][r]),
                               wavelength_offset=float(v['wl_offset'][r]))


def _sparsity(twin: Twin, layout: _Layout, data: _Data):
    """Which residuals each constant can move: a grating's own bins; a day's, all its bins.

    Returns the pattern and each grating's bins.
    """
    bins = twin.spectrometer.wl.size
    n_frames = len(data.y)
    f0 = twin.spectrometer.basis[:layout.n]
    support = [np.flatnonzero(np.convolve(f0[j] > 1e-4 * f0[j].max(), np.ones(5), 'same') > 0)
               for j in range(layout.n)]
    frame_rows = np.arange(n_frames)[:, None] * bins
    rows_of_rec = [np.flatnonzero(data.rec == r) for r in range(layout.r)]
    entries_r, entries_c = [], []

    def add(col: int, rows: np.ndarray) -> None:
        entries_r.append(rows)
        entries_c.append(np.full(len(rows), col))

    s = layout.slices
    for j in range(layout.n):
        rows = (frame_rows + support[j][None, :]).ravel()
        for col in (s['bragg'].start + j, s['log_refl'].start + j, s['u'].start + 2 * j,
                    s['u'].start + 2 * j + 1):
            add(col, rows)
        for r in range(1, layout.r):
            add(s['log_gain'].start + (r - 1) * layout.n + j,
                (frame_rows[rows_of_rec[r]] + support[j][None, :]).ravel())
    for r in range(layout.r):
        rows = (frame_rows[rows_of_rec[r]] + np.arange(bins)[None, :]).ravel()
        add(s['log_bg'].start + r, rows)
        if r:
            add(s['rate'].start + r - 1, rows)
            add(s['twist'].start + r - 1, rows)
            add(s['wl_offset'].start + r - 1, rows)
    rr, cc = np.concatenate(entries_r), np.concatenate(entries_c)
    return sparse.csr_matrix((np.ones(len(rr), np.int8), (rr, cc)),
                             shape=(n_frames * bins, layout.size)), support


def _plane_cost(p: np.ndarray, cols: np.ndarray, bins: np.ndarray, segments: np.ndarray,
                residual_of, bounds, evaluations: int) -> tuple[float, np.ndarray]:
    """The residual of a plane's bins with its gratings' constants ``cols`` refitted."""
    lo, hi = bounds

    def local(q):
        full = p.copy()
        full[cols] = q
        return residual_of(full, segments)[:, bins].ravel()

    out = least_squares(local, p[cols], bounds=(lo[cols], hi[cols]), x_scale='jac',
                        max_nfev=evaluations, method='trf')
    return float(np.sum(out.fun ** 2)), out.x


def _refine_planes(layout: _Layout, p: np.ndarray, segments: np.ndarray, residual_of, support,
                   bounds, n_segments: int, evaluations: int,
                   say) -> tuple[np.ndarray, np.ndarray]:
    """Step 3b: move each plane a segment at a time while its lines' residual falls.

    Step 2's regression reads a plane's curvature from a spline through markers 15 mm apart,
    which blurs where along the fiber a plane sits by about a segment; the spectra decide. For
    a candidate position only the plane's own gratings' constants are refitted, on their bins.
    """
    s = layout.slices
    segments = segments.copy()
    planes = np.repeat(np.arange(len(segments)), layout.n // len(segments))
    for plane in range(len(segments)):
        mine = np.flatnonzero(planes == plane)
        cols = np.concatenate([s['bragg'].start + mine, s['log_refl'].start + mine,
                               s['u'].start + 2 * mine, s['u'].start + 2 * mine + 1])
        bins = np.unique(np.concatenate([support[j] for j in mine]))
        best = float(np.sum(residual_of(p, segments)[:, bins] ** 2))
        best_q = p[cols]
        for step in (-1, 1):
            while 1 <= segments[plane] + step < n_segments - 1:
                trial = segments.copy()
                trial[plane] += step
                cost, q = _plane_cost(p, cols, bins, trial, residual_of, bounds, evaluations)
                if cost >= best:
                    break
                best, best_q, segments = cost, q, trial
        p = p.copy()
        p[cols] = best_q
    say(f'plane segments after the spectra decided: {segments.tolist()}')
    return segments, p


def fit_twin(ds: Dataset, preset: str = 'paper', config: TwinFitConfig | None = None,
             progress=None) -> FittedFiber:
    """The fiber of ``ds``'s recordings (one sensor) on ``preset``'s instrument.

    ``progress(text)``, where given, hears each step. Raises `DatasetError` for a data set of
    several sensors or without tracked markers.
    """
    config = config or TwinFitConfig()
    cfg = get_preset(preset)
    fiber = cfg.fiber
    sensors = np.unique(ds.sensor)
    if len(sensors) != 1:
        raise DatasetError(f'twin fit: the data hold sensors {sensors.tolist()}: fit one fiber '
                           'at a time')
    say = progress or (lambda text: None)
    t0 = time.perf_counter()
    data = _select(ds, fiber, config)
    n_rec = len(data.ids)
    design = design_gratings(fiber)
    twin = Twin(cfg, int(sensors[0]), gratings=design)
    bragg0 = _bragg_init(twin, data.y.mean(axis=0))
    twin = twin.with_gratings(dataclasses.replace(design, bragg_nm=bragg0))
    say(f'{n_rec} recording(s), {len(data.y)} frames; Bragg comb found '
        f'({np.mean(bragg0 - design.bragg_nm):+.3f} nm from the design)')
    segments, u, intercept, twist, rate = _planes_and_response(twin, data, config)
    ds_m = fiber.length / fiber.n_segments
    say(f'plane positions {np.round((segments + 0.5) * ds_m * 1e3, 1).tolist()} mm')
    layout = _Layout(len(bragg0), n_rec)
    straight = _line_log_areas(twin, twin.static_spectrum(
        np.zeros((1, fiber.n_segments, 2))), config.line_half_bins)[0]
    start = {'bragg': bragg0,
             'log_refl': np.clip(np.log(fiber.reflectivity) + intercept[0] - straight,
                                 np.log(2e-3), np.log(0.5)),
             'u': np.clip(u, -4.9, 4.9), 'log_gain': np.clip(intercept - intercept[0], -2.9, 2.9),
             'twist': twist, 'rate': np.clip(rate, -9.9, 9.9), 'wl_offset': np.zeros(n_rec),
             'log_bg': np.zeros(n_rec)}
    weights = 1.0 / data.sigma[data.rec]
    drift = np.zeros((len(data.y), 5))
    neutral = twin.neutral_session()
    rows = [np.flatnonzero(data.rec == r) for r in range(n_rec)]

    def model(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
        v = layout.unpack(p)
        trial = twin.with_gratings(_gratings_of(twin.gratings, v, segs, ds_m))
        out = np.empty_like(data.y)
        for r, idx in enumerate(rows):
            out[idx] = trial.expected_spectra(data.kappa[idx], _session(neutral, v, r), drift[idx],
                                              polarization=False,
                                              line_gain=np.exp(v['log_gain'][r]))
        return out

    def residual_of(p: np.ndarray, segs: np.ndarray) -> np.ndarray:
        return (model(p, segs) - data.y) * weights

    def residual(p: np.ndarray) -> np.ndarray:
        return residual_of(p, segments).ravel()

    lo, hi = layout.bounds(bragg0)
    p0 = np.clip(layout.pack(start), lo + 1e-9, hi - 1e-9)
    chi2_start = float(np.mean(residual(p0) ** 2))
    say(f'least squares over {layout.size} constants (chi2/n {chi2_start:.2f} at the start)')
    pattern, support = _sparsity(twin, layout, data)
    half = max(config.max_evaluations // 2, 1)
    res = least_squares(residual, p0, bounds=(lo, hi), jac_sparsity=pattern, x_scale='jac',
                        max_nfev=half, method='trf')
    segments, p1 = _refine_planes(layout, res.x, segments, residual_of, support, (lo, hi),
                                  fiber.n_segments, 6, say)
    res = least_squares(residual, p1, bounds=(lo, hi), jac_sparsity=pattern, x_scale='jac',
                        max_nfev=half, method='trf')
    v = layout.unpack(res.x)
    r2 = (res.fun.reshape(data.y.shape) ** 2)
    per_rec = [float(r2[idx].mean()) for idx in rows]
    # gauges: the recordings' mean twist, twist rate and line gains belong to the fiber
    # and the mean wavelength offset (the lab's temperature, the calibration) belongs to the
    # comb: the recordings cannot tell them apart
    mean_twist, mean_rate = float(np.mean(v['twist'])), float(np.mean(v['rate']))
    mean_gain, mean_wl = v['log_gain'].mean(axis=0), float(np.mean(v['wl_offset']))
    fitted = dict(v, twist=v['twist'] - mean_twist, rate=v['rate'] - mean_rate,
                  log_gain=v['log_gain'] - mean_gain, log_refl=v['log_refl'] + mean_gain,
                  wl_offset=v['wl_offset'] - mean_wl, bragg=v['bragg'] + mean_wl)
    gr = _gratings_of(twin.gratings, fitted, segments, ds_m)
    turn = gr.azimuth + mean_twist + mean_rate * gr.plane_s[gr.plane]
    gr = dataclasses.replace(gr, azimuth=np.mod(turn + np.pi, 2 * np.pi) - np.pi)
    report = {
        'chi2_per_n': round(float(r2.mean()), 4), 'chi2_per_n_start': round(chi2_start, 4),
        'frames': int(len(data.y)), 'residuals': int(r2.size),
        'constants': int(layout.size), 'evaluations': int(res.nfev),
        'seconds': round(time.perf_counter() - t0, 1), 'preset': preset,
        'noise': 'each recording\'s bin-wise half variance of consecutive spectra\'s '
                 'differences (runtime.noise.bin_noise_variance)',
        'not_modelled': 'within-recording drifts (temperature, source power and centre, '
                        'twist, wavelength calibration); the polarization chain beyond one '
                        'gain per line and day',
        'recordings': [{'sensor': s, 'setup': su, 'session': se, 'frames': int(len(idx)),
                        'chi2_per_n': round(c, 4),
                        'twist_deg': round(float(np.rad2deg(fitted['twist'][r])), 2),
                        'twist_rate_deg_per_m': round(float(np.rad2deg(fitted['rate'][r])), 2),
                        'wavelength_offset_nm': round(float(fitted['wl_offset'][r]), 4),
                        'back_reflection': round(float(np.exp(v['log_bg'][r])), 4),
                        'line_gain_db': [round(float(10 / np.log(10) * g), 3)
                                         for g in fitted['log_gain'][r]]}
                       for r, ((s, su, se), idx, c) in enumerate(zip(data.ids, rows, per_rec))]}
    say(f'chi2/n {report["chi2_per_n"]:.2f} against the recordings\' noise '
        f'({res.nfev} evaluations, {report["seconds"]:.0f} s)')
    return FittedFiber(preset, int(sensors[0]), gr, report)
