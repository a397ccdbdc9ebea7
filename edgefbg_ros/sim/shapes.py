"""Fiber shapes: hand-moved curvature fields and shapes fitted to real mocap recordings.

A shape is a Bishop-frame curvature field ``kappa [T, M, 2]`` (1/m) on the M segments of the
fiber (physics §1g); positions follow by `geometry.integrate_bishop`, so every shape is
inextensible with the clamped base at the origin, tangent +x (docs/design.md §2).
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
from scipy import signal
from scipy.interpolate import BSpline, CubicSpline

from edgefbg_ros.errors import ConfigError, DatasetError

from ..geometry import integrate_bishop_frames, tip_motion
from .real_shapes import RECORDINGS, recording_path
from .twin_config import FiberConfig, MocapConfig, ShapeConfig


class _LowPass:
    """Cascade of three one-pole low-pass filters on many channels, streamable.

    Driven by white noise it gives a smooth (twice differentiable-looking) Gaussian process
    with unit stationary variance and correlation time ~``tau``.
    """

    def __init__(self, tau: float, dt: float, channels: int):
        a = float(np.exp(-dt / tau))
        self.b = np.array([(1.0 - a) ** 3])
        self.a = np.poly([a, a, a])
        impulse = signal.lfilter(self.b, self.a, np.r_[1.0, np.zeros(int(40 * tau / dt) + 10)])
        self.gain = 1.0 / np.sqrt(np.sum(impulse**2))
        self.zi = np.zeros((3, channels))

    def __call__(self, white: np.ndarray) -> np.ndarray:
        out, self.zi = signal.lfilter(self.b, self.a, white * self.gain, axis=0, zi=self.zi)
        return out


REAL_LIKE = ShapeConfig()
"""The realistic shape prior, the twin's default since 2026-12-24 (issue 35 item 1).

31 bumps 10 mm apart (a near-stationary field, no aliasing with the 60-mm plane grid), 16 mm
wide: given the true curvature at the 5 planes, a natural spline (`plane_oracle`) misses the
tip by what it misses on the two vendored real recordings, and the curvature percentiles and
the tip speed are the real ones (``test_sim_shapes.py``; ``benchmarks/bench_oracle.py``)."""

SMOOTH = ShapeConfig(n_control=6, control_width=0.035, curvature_rms=5.6, time_constant=1.2)
"""The smooth prior, the twin's default until 2026-12-24 (preset ``smooth``): 6 bumps 35 mm
wide, with the real curvature percentiles but far smoother between the planes than a real
fiber, so a plane oracle reads it several times better than it reads a real fiber. Every
shipped model through 2026-12-24 was trained on it; it stays for comparison with those
figures (``benchmarks/bench_headline.py``'s smooth columns)."""


def segment_midpoints(fiber: FiberConfig) -> np.ndarray:
    """Arc positions (m) of the centreline segments' midpoints."""
    ds = fiber.length / fiber.n_segments
    return (np.arange(fiber.n_segments) + 0.5) * ds


class ShapeGenerator:
    """Smooth random curvature fields evolving in time like a hand moving the fiber.

    Curvature per component is a sum of ``n_control`` Gaussian bumps along the fiber whose
    weights are independent smooth processes (``_LowPass``) scaled by a slow log-normal
    envelope, which gives the heavy tail of the real curvature distribution (physics §0).
    The magnitude is bounded softly by ``max_curvature`` (real fibers: R >= ~2.2 cm).
    Streamable: successive `next` calls continue the same smooth trajectory.
    """

    def __init__(self, shape: ShapeConfig, fiber: FiberConfig, rate_hz: float,
                 rng: np.random.Generator):
        self.cfg = shape
        self.rng_weights, self.rng_envelope = rng.spawn(2)
        self.scale = shape.curvature_rms
        if shape.session_scale_sd:
            sd = shape.session_scale_sd
            self.scale *= np.exp(sd * rng.spawn(1)[0].standard_normal() - 0.5 * sd**2)
        dt = 1.0 / rate_hz
        n = shape.n_control
        centres = np.linspace(0.0, fiber.length, n)
        s = segment_midpoints(fiber)
        basis = np.exp(-0.5 * ((s[None, :] - centres[:, None]) / shape.control_width) ** 2)
        rms = np.sqrt(np.mean(np.sum(basis, axis=0) ** 2) / n * 1.0)
        self.basis = basis / rms
        self.weights = _LowPass(shape.time_constant, dt, 2 * n)
        self.envelope = _LowPass(shape.envelope_time_constant, dt, n)
        self.next(int(shape.burn_in * rate_hz))

    def next(self, n_frames: int) -> np.ndarray:
        """Curvature ``[n_frames, M, 2]`` (1/m) of the next frames."""
        c = self.cfg
        n = c.n_control
        w = self.weights(self.rng_weights.standard_normal((n_frames, 2 * n)))
        w = w.reshape(n_frames, n, 2)
        h = self.envelope(self.rng_envelope.standard_normal((n_frames, n)))
        env = np.exp(c.envelope_sigma * h - c.envelope_sigma**2)
        coeff = w * env[..., None] * self.scale
        kappa = np.einsum('tcd,cm->tmd', coeff, self.basis)
        mag = np.linalg.norm(kappa, axis=-1, keepdims=True)
        bounded = c.max_curvature * np.tanh(mag / c.max_curvature)
        return kappa * (bounded / np.maximum(mag, 1e-12))


def marker_indices(fiber: FiberConfig, mocap: MocapConfig) -> np.ndarray:
    """Segment-boundary indices of the markers, equally spaced along the arc, base first."""
    if fiber.n_segments % (mocap.markers - 1):
        raise ConfigError(f'n_segments={fiber.n_segments} must be a multiple of markers-1')
    return np.arange(mocap.markers) * (fiber.n_segments // (mocap.markers - 1))


def markers_from_kappa(kappa: np.ndarray, fiber: FiberConfig, mocap: MocapConfig):
    """Noise-free marker centres ``[..., markers, 3]`` (m) and the frames at the markers.

    Markers sit on the protective tube at ``marker_offset`` from the axis along the Bishop
    normal N2 (the tube does not twist with the fiber inside it); the frame origin is marker 0
    (docs/design.md §2), so the base marker is exactly at the origin.
    """
    ds = fiber.length / fiber.n_segments
    idx = marker_indices(fiber, mocap)
    points, frames = integrate_bishop_frames(kappa, ds, keep=idx)
    n2 = frames[..., :, 2]
    return points + mocap.marker_offset * (n2 - n2[..., :1, :]), frames


def mocap_observe(markers: np.ndarray, mocap: MocapConfig, rng_noise: np.random.Generator,
                  rng_dropout: np.random.Generator):
    """Markers as the cameras report them: Gaussian noise and random dropouts (NaN)."""
    noisy = markers + rng_noise.normal(0.0, mocap.noise, size=markers.shape)
    lost = rng_dropout.random(markers.shape[:-1]) < mocap.dropout
    lost[..., 0] = False
    noisy[lost] = np.nan
    return noisy


def load_real_labels(path) -> list[np.ndarray]:
    """Real marker recordings ``[T, K, 3]`` (m) from a ``label.txt(.gz)`` file or a directory.

    ``path`` may also name a recording shipped with the package (`real_shapes.RECORDINGS`,
    e.g. ``1606_3min_first``). A directory is searched recursively; each file is one recording.
    Rows must be in time order: a file whose median consecutive tip motion exceeds 20 mm (e.g. a
    shuffled test set) is refused when named, and skipped with a warning inside a directory.
    """
    path = Path(path)
    if not path.exists() and str(path) in RECORDINGS:
        path = recording_path(str(path))
    files = [path] if path.is_file() else sorted(
        list(path.rglob('label.txt.gz')) + list(path.rglob('label.txt')))
    if not files:
        raise FileNotFoundError(f'no label.txt(.gz) under {path}')
    out = []
    for f in files:
        try:
            rows = np.loadtxt(f)
        except (ValueError, EOFError, OSError) as exc:  # not numbers, a truncated .gz
            raise DatasetError(f'{f}: not a table of marker coordinates ({exc})') from None
        if rows.ndim != 2 or rows.shape[1] % 3:
            raise DatasetError(f'{f}: expected rows of K x 3 marker coordinates in mm')
        labels = rows.reshape(len(rows), -1, 3) / 1000.0
        if np.nanmedian(tip_motion(labels)) > 0.02:
            msg = f'{f}: rows are not a time-ordered recording (tip jumps > 20 mm)'
            if path.is_file():
                raise DatasetError(msg)
            warnings.warn(msg + '; skipped', stacklevel=2)
            continue
        out.append(labels)
    if not out:
        raise DatasetError(f'no time-ordered recording under {path}')
    return out


def kappa_from_markers(labels: np.ndarray, fiber: FiberConfig, n_knots: int = 12,
                       smoothing: float = 1e-7) -> np.ndarray:
    """Bishop curvature ``[T, M, 2]`` of a smooth curve fitted through measured markers.

    A penalised cubic B-spline (fixed knots, second-difference penalty) is fitted to every row
    at once: the markers' arc positions are fixed on the fiber, so the fit is one linear map.
    The base frame is fixed per recording (clamped base): x along the mean base tangent.
    The curvature vector is projected on normals transported along the fitted curve.
    """
    labels = labels - labels[:, :1]
    chord = np.linalg.norm(np.diff(labels, axis=1), axis=-1)
    s_mark = np.r_[0.0, np.cumsum(np.nanmean(chord, axis=0))]
    s_mark *= fiber.length / s_mark[-1]
    k = 3
    inner = np.linspace(0.0, fiber.length, n_knots)
    knots = np.r_[[0.0] * k, inner, [fiber.length] * k]
    nb = len(knots) - k - 1
    spl = BSpline(knots, np.eye(nb), k)
    design = spl(s_mark)
    d2 = np.diff(np.eye(nb), 2, axis=0)
    hat = np.linalg.solve(design.T @ design + smoothing * fiber.length**-3 * 1e3 * d2.T @ d2,
                          design.T)
    filled = np.where(np.isfinite(labels), labels, 0.0)
    coeff = np.einsum('bk,tkd->tbd', hat, filled)
    s = segment_midpoints(fiber)
    d1 = np.einsum('mb,tbd->tmd', spl.derivative(1)(s), coeff)
    dd = np.einsum('mb,tbd->tmd', spl.derivative(2)(s), coeff)
    speed = np.linalg.norm(d1, axis=-1, keepdims=True)
    tangent = d1 / speed
    curv = (dd - np.sum(dd * tangent, -1, keepdims=True) * tangent) / speed**2
    t0 = np.einsum('b,tbd->td', spl.derivative(1)(0.0), coeff)
    x_axis = np.mean(t0 / np.linalg.norm(t0, axis=-1, keepdims=True), axis=0)
    x_axis /= np.linalg.norm(x_axis)
    ref = np.eye(3)[np.argmin(np.abs(x_axis))]
    n1 = ref - np.sum(ref * tangent[:, 0], -1, keepdims=True) * tangent[:, 0]
    kappa = np.empty(labels.shape[:1] + (fiber.n_segments, 2))
    for m in range(fiber.n_segments):
        t = tangent[:, m]
        n1 = n1 - np.sum(n1 * t, -1, keepdims=True) * t
        n1 /= np.linalg.norm(n1, axis=-1, keepdims=True)
        n2 = np.cross(t, n1)
        kappa[:, m, 0] = np.sum(curv[:, m] * n1, -1)
        kappa[:, m, 1] = np.sum(curv[:, m] * n2, -1)
    return kappa


def resample_in_time(kappa: np.ndarray, src_hz: float, dst_hz: float) -> np.ndarray:
    """Linear interpolation of a curvature sequence from ``src_hz`` rows to ``dst_hz`` frames."""
    t_src = np.arange(len(kappa)) / src_hz
    t_dst = np.arange(int(np.floor(t_src[-1] * dst_hz)) + 1) / dst_hz
    pos = t_dst * src_hz
    i0 = np.clip(np.floor(pos).astype(int), 0, len(kappa) - 2)
    f = (pos - i0)[:, None, None]
    return kappa[i0] * (1 - f) + kappa[i0 + 1] * f


def curvature_at(kappa: np.ndarray, fiber: FiberConfig, s) -> np.ndarray:
    """Curvature ``[..., len(s), 2]`` at arc positions ``s`` as the twin reports it at a plane.

    The mean of the two segments that meet at the segment boundary nearest below ``s``
    (what ``truth_kappa`` holds at the sensing planes).
    """
    ds = fiber.length / fiber.n_segments
    seg = np.minimum((np.asarray(s, float) / ds).astype(int), fiber.n_segments - 1)
    return 0.5 * (kappa[..., seg, :] + kappa[..., np.maximum(seg - 1, 0), :])


def spline_curvature(kappa_planes: np.ndarray, plane_s, fiber: FiberConfig) -> np.ndarray:
    """Natural cubic spline of plane curvatures ``[..., P, 2]`` at the segment midpoints.

    Beyond the end planes the spline continues linearly (a natural spline's second derivative
    is zero there), so the base and the tip carry the end planes' trend, not a cubic's swing.
    """
    s = segment_midpoints(fiber)
    plane_s = np.asarray(plane_s, float)
    spline = CubicSpline(plane_s, kappa_planes, axis=-2, bc_type='natural')
    lo, hi = plane_s[0], plane_s[-1]
    inside = np.clip(s, lo, hi)
    out = spline(inside)
    slope = spline(inside, 1)
    return out + slope * (s - inside)[:, None]


def plane_oracle(kappa_planes: np.ndarray, plane_s, fiber: FiberConfig,
                 mocap: MocapConfig) -> np.ndarray:
    """Markers ``[..., markers, 3]`` (m) from the true curvature at the planes alone.

    The "plane-curvature oracle" of issue 15: natural cubic spline through the planes
    (`spline_curvature`), exact-arc Bishop integration, markers placed as the twin places them
    (`markers_from_kappa`). Its error against the twin's markers is what a model that reads the
    planes perfectly, and knows nothing between them, would make; on real-shape-driven motion
    it measures how much shape lies between the planes.
    """
    return markers_from_kappa(spline_curvature(kappa_planes, plane_s, fiber), fiber, mocap)[0]
