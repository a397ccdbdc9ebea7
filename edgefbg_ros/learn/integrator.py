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
from torch import nn

from edgefbg_ros.contract import POINTS
from edgefbg_ros.errors import DatasetError
from edgefbg_ros.geometry import discrete_curvature

from .train_config import CurvatureConfig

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
