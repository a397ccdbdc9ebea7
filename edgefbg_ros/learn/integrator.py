"""Curvature target space (issue 15 item 2): the net predicts curvature, physics integrates it.

A fixed integrator turns the predicted curvature into the 21 markers, inside the training
graph and the exported ONNX graph.

``CurvatureDecoder`` maps the regression head's ``2 K`` outputs (the two Bishop-frame
curvature components at K stations equally spaced along the arc, in units of the training
curvature scale) to marker positions in mm:

1. natural cubic spline from the K stations to the midpoints of M integration segments (a
   fixed ``[M, K]`` matrix);
2. exact circular arcs per segment, composed from the clamped base (the torch twin of
   ``geometry.integrate_bishop_frames``: Rodrigues rotation and SO(3) left-Jacobian chord,
   closed form, with a Taylor series below 0.02 rad so fp32 keeps its precision; the
   composition is a log-depth scan, ``compose_from_base``);
3. each marker on the partial arc at its own arc position, then offset from the axis in its
   local normal plane (a real rig's markers sit on a tube, unevenly), relative to the base
   marker (the frame origin, docs/design.md §2), turned by a base rotation.

The markers' arc positions and the curvature scale are estimated from the training markers
(``CurvatureDecoder.fitted``: mean chord lengths, the markers' discrete curvature); the marker
offsets (21 x 2) and the base rotation (3) are parameters fitted with the network through the
position loss, starting from zero. Because physics sits after the head, the head need not
learn what "an inextensible fiber clamped at the base" means from examples: a prediction is
always a fiber of the right length, whatever the input.
"""

from __future__ import annotations

import warnings

import numpy as np
import torch
from scipy.interpolate import CubicSpline
from scipy.spatial.transform import Rotation
from torch import nn

from edgefbg_ros.contract import POINTS
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.geometry import discrete_curvature

from .train_config import PCA_PRIOR, CurvatureConfig

SERIES_BELOW_RAD = 0.02
"""Below this angle ``sin θ / θ`` uses its Taylor series."""
C_SERIES_BELOW_RAD = 0.5
"""Below this segment angle ``(θ - sin θ)/θ³`` uses its series (5 terms: error < 1e-12)."""
MM_PER_M = 1000.0


def _sinc(t2: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(sin θ / θ, θ) from θ² (series below ``SERIES_BELOW_RAD``)."""
    small = t2 < SERIES_BELOW_RAD ** 2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    th = torch.sqrt(t2s)
    return torch.where(small, 1.0 - t2 / 6.0 + t2 * t2 / 120.0, torch.sin(th) / th), th


def arc_transforms(kappa: torch.Tensor, ds) -> tuple[torch.Tensor, torch.Tensor]:
    """Rotation ``[..., 3, 3]`` and body-frame chord ``[..., 3]`` of constant-curvature arcs.

    ``kappa [..., 2]`` (1/m) along N1, N2; ``ds`` the arc length (m, scalar or broadcastable
    tensor). Same closed forms as ``geometry._segment_transforms``, written without
    cancellation so fp32 torch and onnxruntime agree to far below 1 µm at the tip:
    ``(1 - cos θ)/θ² = sinc²(θ/2)/2`` and ``(θ - sin θ)/θ³`` by its series below
    ``C_SERIES_BELOW_RAD`` (every segment angle of a real fiber).
    """
    w2 = -kappa[..., 1] * ds
    w3 = kappa[..., 0] * ds
    t2 = w2 * w2 + w3 * w3
    a, th = _sinc(t2)
    half, _ = _sinc(t2 / 4.0)
    b = 0.5 * half * half
    small = t2 < C_SERIES_BELOW_RAD ** 2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    series = 1.0 / 6.0 + t2 * (-1.0 / 120.0 + t2 * (1.0 / 5040.0 + t2 * (
        -1.0 / 362880.0 + t2 / 39916800.0)))
    c = torch.where(small, series, (th - th * a) / (t2s * th))
    rot = torch.stack([
        torch.stack([1.0 - b * t2, -a * w3, a * w2], -1),
        torch.stack([a * w3, 1.0 - b * w3 * w3, b * w2 * w3], -1),
        torch.stack([-a * w2, b * w2 * w3, 1.0 - b * w2 * w2], -1)], -2)
    chord = torch.stack([1.0 - c * t2, b * w3, -b * w2], -1)
    return rot, chord * torch.as_tensor(ds, dtype=kappa.dtype).unsqueeze(-1)


def _mv3(a: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """``a @ v`` for stacks of 3 x 3 matrices and 3-vectors."""
    return (a @ v.unsqueeze(-1)).squeeze(-1)


def compose_from_base(rot: torch.Tensor, chord: torch.Tensor):
    """Frames ``[N, M+1, 3, 3]`` and positions ``[N, M+1, 3]`` at the nodes of M arcs.

    Node 0 is the clamped base (identity, origin); node k composes arcs 0..k-1, each arc
    ``(R, c)`` acting as ``(F, p) -> (F R, p + F c)``. The prefix compositions are an
    inclusive scan in log2(M) doubling steps (Hillis-Steele), not M sequential products:
    the graph stays small and the batched matrix products large.
    """
    r, p = rot, chord
    d = 1
    while d < r.shape[1]:
        ra, pa = r[:, :-d], p[:, :-d]
        r_new = ra @ r[:, d:]
        p_new = pa + _mv3(ra, p[:, d:])
        r = torch.cat([r[:, :d], r_new], 1)
        p = torch.cat([p[:, :d], p_new], 1)
        d *= 2
    n = rot.shape[0]
    eye = torch.eye(3, dtype=rot.dtype, device=rot.device).expand(n, 1, 3, 3)
    zero = torch.zeros(n, 1, 3, dtype=rot.dtype, device=rot.device)
    return torch.cat([eye, r], 1), torch.cat([zero, p], 1)


def _rotation(rotvec: torch.Tensor) -> torch.Tensor:
    """Rodrigues: axis-angle ``[3]`` -> ``[3, 3]`` (series near zero, ONNX-friendly)."""
    t2 = (rotvec * rotvec).sum()
    small = t2 < SERIES_BELOW_RAD ** 2
    t2s = torch.where(small, torch.ones_like(t2), t2)
    th = torch.sqrt(t2s)
    a = torch.where(small, 1.0 - t2 / 6.0, torch.sin(th) / th)
    b = torch.where(small, 0.5 - t2 / 24.0, (1.0 - torch.cos(th)) / t2s)
    x, y, z = rotvec[0], rotvec[1], rotvec[2]
    zero = torch.zeros_like(x)
    k = torch.stack([torch.stack([zero, -z, y]), torch.stack([z, zero, -x]),
                     torch.stack([-y, x, zero])])
    return torch.eye(3, dtype=rotvec.dtype, device=rotvec.device) + a * k + b * (k @ k)


def spline_matrix(stations: np.ndarray, s: np.ndarray) -> np.ndarray:
    """``[len(s), K]``: natural cubic spline through values at ``stations``, evaluated at s."""
    k = len(stations)
    return CubicSpline(stations, np.eye(k), axis=0, bc_type='natural')(s)


class CurvatureDecoder(nn.Module):
    """``[N, 2 K]`` head outputs -> ``[N, 63]`` marker positions in mm (see module docstring).

    Built with placeholder geometry (so a saved ``state_dict`` can be loaded into it); use
    ``fitted`` to estimate the geometry from training markers.
    """

    def __init__(self, cfg: CurvatureConfig, markers: int = POINTS):
        super().__init__()
        cfg.validate()
        self.stations, self.segments, self.markers = cfg.stations, cfg.segments, markers
        self.register_buffer('interp', torch.zeros(cfg.segments, cfg.stations))
        self.register_buffer('ds', torch.tensor(0.0))
        self.register_buffer('kappa_scale', torch.tensor(1.0))
        self.register_buffer('node', torch.zeros(markers, dtype=torch.long))
        self.register_buffer('remainder', torch.zeros(markers))
        self.offset = nn.Parameter(torch.zeros(markers, 2))
        """Marker offsets from the axis (m) along the local (N1, N2)."""
        self.base_rotvec = nn.Parameter(torch.zeros(3))
        """Rotation of the clamped base (axis-angle, rad) from the +x tangent of design §2."""

    @property
    def inputs(self) -> int:
        """Head outputs the decoder takes: two curvature components per station."""
        return 2 * self.stations

    def set_geometry(self, marker_s: np.ndarray, kappa_scale: float) -> CurvatureDecoder:
        """Marker arc positions ``[markers]`` (m, base 0) and the curvature unit (1/m)."""
        marker_s = np.asarray(marker_s, float)
        if marker_s.shape != (self.markers,) or not np.all(np.diff(marker_s) > 0):
            raise ValueError(f'marker arc positions must be {self.markers} increasing values')
        length = marker_s[-1]
        ds = length / self.segments
        node = np.minimum(np.floor(marker_s / ds + 1e-9).astype(int), self.segments - 1)
        mid = (np.arange(self.segments) + 0.5) * ds
        stations = np.linspace(0.0, length, self.stations)
        dev = self.interp.device
        with torch.no_grad():
            self.interp.copy_(torch.as_tensor(spline_matrix(stations, mid), device=dev))
            self.ds.fill_(ds)
            self.kappa_scale.fill_(float(kappa_scale))
            self.node.copy_(torch.as_tensor(node, device=dev))
            self.remainder.copy_(torch.as_tensor(marker_s - node * ds, device=dev))
        return self

    @classmethod
    def fitted(cls, points: np.ndarray, cfg: CurvatureConfig) -> CurvatureDecoder:
        """A decoder whose geometry is estimated from training markers ``[N, 21, 3]`` (m)."""
        p = np.asarray(points, float)
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', RuntimeWarning)
            chord = np.nanmean(np.linalg.norm(np.diff(p, axis=1), axis=-1), axis=0)
        if not np.all(np.isfinite(chord)) or not np.all(chord > 0):
            raise DatasetError('curvature target: cannot estimate marker arc positions '
                               '(a marker gap is NaN in every sample or zero)')
        k = discrete_curvature(p)
        scale = np.sqrt(np.nanmean(k * k) / 2.0)
        scale = float(scale) if np.isfinite(scale) and scale > 1.0 else 1.0
        return cls(cfg, p.shape[1]).set_geometry(np.r_[0.0, np.cumsum(chord)], scale)

    def curvature(self, y: torch.Tensor) -> torch.Tensor:
        """Head outputs ``[N, 2K]`` -> segment curvature ``[N, M, 2]`` (1/m)."""
        k = y.reshape(-1, self.stations, 2) * self.kappa_scale
        return torch.einsum('mk,nkc->nmc', self.interp, k)

    def forward(self, y: torch.Tensor) -> torch.Tensor:
        """Head outputs ``[N, 2K]`` -> marker positions ``[N, 63]`` in mm.

        Runs in the decoder's own dtype even under bf16 autocast: 60 composed rotations in
        bf16 would lose the tip.
        """
        with torch.autocast(y.device.type, enabled=False):
            return self._integrate(y.to(self.interp.dtype))

    def _integrate(self, y: torch.Tensor) -> torch.Tensor:
        kappa = self.curvature(y)
        rot, chord = arc_transforms(kappa, self.ds)
        n = kappa.shape[0]
        frames, points = compose_from_base(rot[:, :-1], chord[:, :-1])
        frames, points = frames[:, self.node], points[:, self.node]
        rot_m, chord_m = arc_transforms(kappa[:, self.node], self.remainder)
        axis = points + _mv3(frames, chord_m)
        normals = (frames @ rot_m)[..., 1:]
        markers = axis + _mv3(normals, self.offset)
        markers = (markers - markers[:, :1]) @ _rotation(self.base_rotvec).T
        return MM_PER_M * markers.reshape(n, -1)


FIELD_FIT_SAMPLES = 1024
"""Training shapes whose station fields the shape prior is fitted on (evenly drawn)."""
FIELD_FIT_ITERATIONS = 60
"""L-BFGS iterations refining the direct estimate (`fit_station_fields`)."""
PRIOR_SD_FLOOR = 1e-3
"""A component's scale is at least this share of the first's, so a direction the training
shapes hardly took keeps a usable unit (and the projection a well-posed system)."""
FIELD_FIT_RIDGE = 1e-4
"""Ridge on the fitted station values (curvature units squared against mm squared): keeps a
station that a marker gap leaves unseen at zero instead of at whatever the optimizer found."""


def _fill_lost(points: np.ndarray) -> np.ndarray:
    """Markers ``[N, 21, 3]`` with each lost (NaN) one interpolated from its neighbours."""
    p = points.copy()
    index = np.arange(p.shape[1])
    for n in np.flatnonzero(~np.isfinite(p).all(axis=(1, 2))):
        seen = np.isfinite(p[n]).all(-1)
        if not seen.any():
            p[n] = 0.0
            continue
        for c in range(3):
            p[n, :, c] = np.interp(index, index[seen], p[n, seen, c])
    return p


def station_fields_from_markers(decoder: CurvatureDecoder, points: np.ndarray) -> np.ndarray:
    """A direct estimate of the station values ``[N, 2 K]`` of markers ``[N, 21, 3]`` (m).

    The turn between consecutive marker chords (axis ``t_a x t_b``, angle between them) over
    their mean length is the curvature vector at their junction; a frame transported from the
    clamped base (tangent +x, normals +y, +z: docs/design.md §2) by the same turns gives its
    two Bishop components in `arc_transforms`' convention. A least-squares fit of the spline
    through the stations to the junctions gives the stations. Markers off the axis bias it a
    little: `fit_station_fields` refines it through the integrator.
    """
    p = _fill_lost(np.asarray(points, float))
    p = p - p[:, :1]
    chord = np.diff(p, axis=1)
    length = np.linalg.norm(chord, axis=-1, keepdims=True)
    tangent = chord / np.maximum(length, 1e-9)
    n = len(p)
    prev = np.broadcast_to(np.array([1.0, 0.0, 0.0]), (n, 3))
    frame = np.broadcast_to(np.eye(3)[1:], (n, 2, 3)).copy()       # N1, N2 rows
    s = np.r_[0.0, np.cumsum(np.nanmean(length[..., 0], axis=0))]
    junction = np.r_[s[1] / 2.0, s[1:-1]]                           # base half-chord, then joints
    span = np.r_[s[1] / 2.0, (s[2:] - s[:-2]) / 2.0]
    kappa = np.zeros((n, len(junction), 2))
    for j in range(len(junction)):
        axis = np.cross(prev, tangent[:, j])
        sin, cos = np.linalg.norm(axis, axis=-1), np.einsum('nc,nc->n', prev, tangent[:, j])
        omega = axis / np.maximum(sin, 1e-12)[:, None] * np.arctan2(sin, cos)[:, None]
        kappa[:, j, 0] = np.einsum('nc,nc->n', omega, frame[:, 1]) / span[j]
        kappa[:, j, 1] = -np.einsum('nc,nc->n', omega, frame[:, 0]) / span[j]
        turn = Rotation.from_rotvec(omega)                          # carries N1, N2 along
        frame = np.stack([turn.apply(frame[:, 0]), turn.apply(frame[:, 1])], axis=1)
        prev = tangent[:, j]
    stations = np.linspace(0.0, float(decoder.ds) * decoder.segments, decoder.stations)
    lsq = np.linalg.pinv(spline_matrix(stations, junction))         # [K, J]
    out = np.einsum('kj,njc->nkc', lsq, kappa) / float(decoder.kappa_scale)
    return out.reshape(n, -1)


def fit_station_fields(decoder: CurvatureDecoder, points: np.ndarray,
                       samples: int = FIELD_FIT_SAMPLES) -> tuple[np.ndarray, float]:
    """The station values ``[n, 2 K]`` whose integration best reproduces training shapes.

    ``points [N, 21, 3]`` (m) are the training markers; up to ``samples`` of them (evenly
    drawn) start from `station_fields_from_markers` and are refined through ``decoder``'s own
    spline and integrator (markers on the axis, no base rotation) by L-BFGS on the squared
    marker error in mm, in float64; a lost (NaN) marker is interpolated for the start and left
    out of the error. Fitting through the decoder puts the fields in exactly the coordinates
    the head predicts (frame, signs, units of ``kappa_scale``). Returns the fields and the
    RMS marker residual (mm).
    """
    p = np.asarray(points, float)
    idx = np.linspace(0, len(p) - 1, min(samples, len(p))).astype(int)
    want = torch.as_tensor(MM_PER_M * (p[idx] - p[idx, :1]).reshape(len(idx), -1))
    seen = torch.isfinite(want)
    want = torch.where(seen, want, torch.zeros_like(want))
    plain = _plain_copy(decoder)
    start = station_fields_from_markers(plain, p[idx])
    y = torch.tensor(start, dtype=torch.float64, requires_grad=True)
    opt = torch.optim.LBFGS([y], lr=1.0, max_iter=FIELD_FIT_ITERATIONS, history_size=20,
                            tolerance_grad=1e-7, tolerance_change=1e-7,
                            line_search_fn='strong_wolfe')

    def residual():
        return torch.where(seen, plain._integrate(y) - want, torch.zeros_like(want))

    def closure():
        opt.zero_grad()
        loss = ((residual() ** 2).sum() + FIELD_FIT_RIDGE * (y ** 2).sum()) / len(idx)
        loss.backward()
        return loss

    opt.step(closure)
    with torch.no_grad():
        rms = float(torch.sqrt((residual() ** 2).sum() / seen.sum().clamp(min=1)))
    return y.detach().numpy(), rms


def marker_jacobian(decoder: CurvatureDecoder, field: np.ndarray) -> np.ndarray:
    """``[3 x markers, 2 K]``: how the markers (mm) move with the station values at ``field``.

    Through ``decoder``'s spline and integrator (markers on the axis, float64).
    """
    plain = _plain_copy(decoder)
    y = torch.as_tensor(np.asarray(field, float))
    return torch.autograd.functional.jacobian(lambda v: plain._integrate(v[None])[0],
                                              y).numpy()


def _plain_copy(decoder: CurvatureDecoder) -> CurvatureDecoder:
    """A float64 spline decoder with ``decoder``'s geometry, markers on the axis."""
    plain = CurvatureDecoder(CurvatureConfig(stations=decoder.stations,
                                             segments=decoder.segments), decoder.markers)
    plain.load_state_dict({k: v for k, v in decoder.state_dict().items()
                           if k in plain.state_dict()})
    with torch.no_grad():
        plain.offset.zero_()
        plain.base_rotvec.zero_()
    return plain.double().requires_grad_(False)


class PriorCurvatureDecoder(CurvatureDecoder):
    """A learned shape prior (issue 36 item 2): the head's code ``[N, C]`` -> the markers.

    The code is the coordinates of the station field in its ``C`` leading principal
    components over the training shapes (``fit_station_fields`` then an SVD), each scaled to
    unit variance: ``stations = prior_mean + code @ prior_basis.T``, then the spline and the
    integrator of `CurvatureDecoder`. A prediction is then the mean training field plus a
    combination of the ways the training shapes varied, never a field they did not span. The
    exported graph keeps the spline step's einsum (`calibrate`'s frame correction rotates its
    station input).
    """

    def __init__(self, cfg: CurvatureConfig, markers: int = POINTS):
        super().__init__(cfg, markers)
        self.register_buffer('prior_mean', torch.zeros(2 * cfg.stations))
        self.register_buffer('prior_basis', torch.zeros(2 * cfg.stations, cfg.components))
        self.register_buffer('prior_project', torch.zeros(cfg.components, 2 * cfg.stations))
        self.prior_info: dict | None = None
        """What `fitted` kept of the training shapes (the run's ``shape_prior``); None until
        fitted."""

    @property
    def inputs(self) -> int:
        """Head outputs the decoder takes: the code's length."""
        return self.prior_basis.shape[1]

    def stations_of(self, code: torch.Tensor) -> torch.Tensor:
        """Code ``[N, C]`` -> station values ``[N, 2 K]`` (units of ``kappa_scale``)."""
        return self.prior_mean + code @ self.prior_basis.T

    def curvature(self, y: torch.Tensor) -> torch.Tensor:
        return super().curvature(self.stations_of(y))

    def set_prior(self, fields: np.ndarray, metric: np.ndarray | None = None) -> dict:
        """Fit mean and basis to station fields ``[n, 2 K]``; returns what the prior keeps.

        ``metric [2 K, 2 K]`` (default: the identity) measures a field change; `fitted` passes
        ``J^T J`` of the markers' Jacobian at the mean field, so the components are the ways
        the training *shapes* varied most, not the station values: a station near the tip
        varies much and moves little, one near the base the other way round. The basis holds
        the ``C`` leading principal directions times their standard deviation (a unit code is
        one standard deviation of the training shapes); ``prior_project`` is the projection
        on them in the same metric. ``explained``: the share of the (metric) variance kept.
        """
        f = np.asarray(fields, float)
        k = f.shape[1]
        w = np.eye(k) if metric is None else np.asarray(metric, float)
        w = w + 1e-9 * max(np.trace(w) / k, 1e-12) * np.eye(k)
        root = np.linalg.cholesky(w)                                # w = root @ root.T
        mean = f.mean(0)
        _, sv, vt = np.linalg.svd((f - mean) @ root, full_matrices=False)
        c = self.inputs
        if len(sv) < c:
            raise DatasetError(f'shape prior: {c} components need at least {c} training '
                               f'shapes, got {len(f)}')
        sd = sv[:c] / np.sqrt(max(len(f) - 1, 1))
        sd = np.maximum(sd, PRIOR_SD_FLOOR * max(sd[0], 1e-12))   # shapes that vary in fewer ways
        basis = (vt[:c] * sd[:, None]) @ np.linalg.inv(root)       # [C, 2 K] in field units
        project = np.linalg.solve(basis @ w @ basis.T, basis @ w)  # [C, 2 K]
        with torch.no_grad():
            self.prior_mean.copy_(torch.as_tensor(mean))
            self.prior_basis.copy_(torch.as_tensor(basis.T))
            self.prior_project.copy_(torch.as_tensor(project))
        total = float((sv ** 2).sum())
        return {'components': c,
                'explained': float((sv[:c] ** 2).sum() / total) if total > 0 else 1.0}

    @classmethod
    def fitted(cls, points: np.ndarray, cfg: CurvatureConfig) -> PriorCurvatureDecoder:
        """Geometry as `CurvatureDecoder.fitted`, then the prior fitted on the same markers."""
        decoder = super().fitted(points, cfg)
        fields, rms = fit_station_fields(decoder, points)
        jac = marker_jacobian(decoder, fields.mean(0))
        decoder.prior_info = {**decoder.set_prior(fields, jac.T @ jac),
                              'field_fit_rms_mm': rms, 'shapes': len(fields)}
        return decoder

    def code_head(self, weight: torch.Tensor, bias: torch.Tensor,
                  source_scale: float) -> tuple[torch.Tensor, torch.Tensor]:
        """A station head's last layer as the code head that projects its output on the prior.

        ``weight [2 K_s, W]``, ``bias [2 K_s]``: the source's ``K_s`` stations (equally spaced
        over the same fiber, in units of ``source_scale``) are carried to this decoder's by
        the natural spline, then projected on the basis (``prior_project``): the continued
        model starts as the source restricted to the prior.
        """
        k_src = weight.shape[0] // 2
        length = float(self.ds) * self.segments
        resample = spline_matrix(np.linspace(0.0, length, k_src),
                                 np.linspace(0.0, length, self.stations))
        carry = np.kron(resample, np.eye(2)) * (source_scale / float(self.kappa_scale))
        proj = self.prior_project.double().numpy()
        w = proj @ carry @ weight.double().numpy()
        b = proj @ (carry @ bias.double().numpy() - self.prior_mean.double().numpy())
        return (torch.as_tensor(w, dtype=weight.dtype), torch.as_tensor(b, dtype=bias.dtype))


def curvature_decoder(cfg: CurvatureConfig, points: np.ndarray | None = None):
    """The decoder ``cfg`` names (``prior``), fitted to training markers ``points``.

    Without ``points``: placeholder geometry, to load a saved state into.
    """
    kind = PriorCurvatureDecoder if cfg.prior == PCA_PRIOR else CurvatureDecoder
    return kind(cfg) if points is None else kind.fitted(points, cfg)
