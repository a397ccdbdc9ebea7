"""What the ``markers`` node draws, without messages: layers, finite points, ellipsoids, colours.

RViz2's PoseArray display refuses a whole message for one NaN pose, and ``/mocap/markers``
holds NaN for every marker the cameras lost (docs/design.md §3), so a PoseArray display of the
ground truth flickers. The ``markers`` node (:mod:`edgefbg_ros.nodes.markers`) publishes
``/fbg/markers`` (``visualization_msgs/MarkerArray``) instead, and this module decides every
number in it: each input message becomes a few :class:`MarkerSpec` of fixed namespace and id,
built from its finite points only; a layer with nothing finite to draw becomes a delete, never
a NaN. The shape is a line strip through its points plus a sphere per point; the ground truth a
sphere per visible marker; a tip pose with a position covariance (``/fbg/tip``, a model that
estimates its uncertainty) the ellipsoid holding ``confidence`` of its probability mass.

Nothing here imports rclpy, so the unit tests need no ROS; :class:`MarkersConfig` is the
node's parameters (``config/markers.yaml`` holds the same defaults).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field

import numpy as np

from edgefbg_ros.contract import FRAME_ID
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.params import check_fields, doc

NS_SHAPE = 'shape'
"""Namespace of the shape: id 0 the line strip, id 1 the spheres at its points."""
NS_TRUTH = 'truth'
"""Namespace of the ground truth (``/mocap/markers``): id 0, the visible markers."""
NS_TIP = 'tip_uncertainty'
"""Namespace of the tip's uncertainty ellipsoid: id 0."""

MIN_DIAMETER = 1e-4
"""m. An ellipsoid axis of zero variance is drawn this thin: RViz warns about a zero scale."""

_RGBA = 'red, green, blue, alpha in [0, 1]'


@dataclass(frozen=True)
class MarkerSpec:
    """One ``visualization_msgs/Marker`` as numbers: every one of them finite.

    ``kind`` names the Marker type constant (``LINE_STRIP``, ``SPHERE_LIST``, ``SPHERE``);
    ``delete`` makes the marker a ``DELETE`` of ``ns``/``id`` (the other fields unused).
    ``points`` ``[N, 3]`` m for the list types; ``position``, ``orientation`` (x, y, z, w) and
    ``scale`` the marker's pose and size (diameters for spheres, the width for a line strip).
    """

    ns: str
    id: int
    kind: str = 'SPHERE'
    delete: bool = False
    points: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    position: tuple[float, float, float] = (0.0, 0.0, 0.0)
    orientation: tuple[float, float, float, float] = (0.0, 0.0, 0.0, 1.0)
    scale: tuple[float, float, float] = (0.0, 0.0, 0.0)
    color: tuple[float, float, float, float] = (1.0, 1.0, 1.0, 1.0)


def _color(default: tuple[float, ...], text: str):
    return field(default_factory=lambda: list(default), metadata=doc(
        f'{text} ({_RGBA})', live=True))


@dataclass
class MarkersConfig:
    """Parameters of the markers node: which layers, their look, how long they last.

    The look (colours, sizes, ``confidence``, ``lifetime_s``, ``max_rate_hz``) is ``live``: the
    next array published uses a value set on the running node. The layers, ``frame_id`` and
    ``qos_depth`` shape the subscriptions: read-only.
    """

    frame_id: str = field(default=FRAME_ID, metadata=doc(
        "frame of the markers of an input whose header.frame_id is empty (otherwise the "
        "input's frame and stamp are copied)"))
    shape: bool = field(default=True, metadata=doc(
        'draw /fbg/shape: a line strip and a sphere per point (namespace shape)'))
    truth: bool = field(default=True, metadata=doc(
        'draw /mocap/markers: a sphere per visible marker, lost (NaN) ones left out; a frame '
        'with none visible deletes the layer (namespace truth)'))
    tip_uncertainty: bool = field(default=True, metadata=doc(
        'draw the position covariance of /fbg/tip as an ellipsoid, where a model publishes '
        'that topic (namespace tip_uncertainty)'))
    shape_color: list[float] = _color((0.82, 0.29, 0.36, 1.0), 'colour of the shape')
    truth_color: list[float] = _color((0.63, 0.63, 0.64, 1.0), 'colour of the ground truth')
    uncertainty_color: list[float] = _color((0.14, 0.56, 1.0, 0.35),
                                            'colour of the tip uncertainty ellipsoid')
    line_width: float = field(default=0.004, metadata=doc(
        'width of the shape line, m', gt=0.0, live=True))
    sphere_size: float = field(default=0.006, metadata=doc(
        'diameter of the spheres at the shape points, m', gt=0.0, live=True))
    truth_size: float = field(default=0.008, metadata=doc(
        'diameter of the ground-truth spheres, m', gt=0.0, live=True))
    confidence: float = field(default=0.9, metadata=doc(
        'probability mass inside the uncertainty ellipsoid (0.9: the 90 % ellipsoid)',
        gt=0.0, lt=1.0, live=True))
    lifetime_s: float = field(default=1.0, metadata=doc(
        'seconds a marker stays after its last update, so a stopped topic leaves nothing '
        'stale behind; 0 = until replaced', ge=0.0, live=True))
    max_rate_hz: float = field(default=30.0, metadata=doc(
        'most arrays published per second and layer (a display redraws at about 30 Hz; the '
        'inputs come at the spectrometer rate); 0 = one per input message', ge=0.0, live=True))
    qos_depth: int = field(default=10, metadata=doc(
        'history depth of the best-effort subscriptions', ge=1))

    def __post_init__(self) -> None:
        """Refuse a colour that is not four numbers in [0, 1], and a node with no layer."""
        check_fields(self)
        for name in ('shape_color', 'truth_color', 'uncertainty_color'):
            value = getattr(self, name)
            if len(value) != 4 or not all(0.0 <= v <= 1.0 for v in value):
                raise ParameterError(f"parameter '{name}' must be four numbers ({_RGBA}), "
                                     f'got {list(value)!r}')
        if not (self.shape or self.truth or self.tip_uncertainty):
            raise ParameterError("parameters 'shape', 'truth' and 'tip_uncertainty' are all "
                                 'false: the node would draw nothing')


def finite_rows(points) -> np.ndarray:
    """The rows of ``points [N, 3]`` whose three coordinates are all finite, in order."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return p[np.isfinite(p).all(axis=1)]


def _spheres(ns: str, id_: int, points: np.ndarray, size: float, color) -> MarkerSpec:
    if not len(points):
        return MarkerSpec(ns, id_, delete=True)
    return MarkerSpec(ns, id_, 'SPHERE_LIST', points=points, scale=(size, size, size),
                      color=tuple(color))


def shape_markers(points, cfg: MarkersConfig) -> list[MarkerSpec]:
    """The shape: a line strip through its finite points (id 0) and a sphere at each (id 1)."""
    p = finite_rows(points)
    line = MarkerSpec(NS_SHAPE, 0, delete=True) if len(p) < 2 else MarkerSpec(
        NS_SHAPE, 0, 'LINE_STRIP', points=p, scale=(cfg.line_width, 0.0, 0.0),
        color=tuple(cfg.shape_color))
    return [line, _spheres(NS_SHAPE, 1, p, cfg.sphere_size, cfg.shape_color)]


def truth_markers(points, cfg: MarkersConfig) -> list[MarkerSpec]:
    """The ground truth: a sphere per visible marker; a delete when every marker is lost."""
    return [_spheres(NS_TRUTH, 0, finite_rows(points), cfg.truth_size, cfg.truth_color)]


def tip_markers(position, covariance, cfg: MarkersConfig) -> list[MarkerSpec]:
    """The tip's ``confidence`` ellipsoid at ``position`` (m), from a pose's 6x6 covariance.

    ``covariance``: the 36 row-major values of ``geometry_msgs/PoseWithCovariance`` (x, y, z,
    then the rotations; only the position block is used) or a 3x3 position covariance. A
    delete when there is no usable covariance (:func:`ellipsoid`) or the position is not
    finite.
    """
    c = np.asarray(covariance, dtype=np.float64)
    c = c.reshape(6, 6)[:3, :3] if c.size == 36 else c.reshape(3, 3)
    p = np.asarray(position, dtype=np.float64).reshape(3)
    found = ellipsoid(c, cfg.confidence) if np.isfinite(p).all() else None
    if found is None:
        return [MarkerSpec(NS_TIP, 0, delete=True)]
    diameters, quaternion = found
    return [MarkerSpec(NS_TIP, 0, 'SPHERE', position=tuple(p.tolist()),
                       orientation=tuple(quaternion.tolist()),
                       scale=tuple(diameters.tolist()), color=tuple(cfg.uncertainty_color))]


def ellipsoid(covariance, confidence: float) -> tuple[np.ndarray, np.ndarray] | None:
    """``(diameters [3] m, quaternion [4] xyzw)`` of the ``confidence`` ellipsoid, or None.

    A Gaussian of covariance ``C = R diag(l) R^T`` holds ``confidence`` of its mass inside
    ``x^T C^-1 x <= q``, ``q`` the chi-square quantile with 3 degrees of freedom
    (:func:`chi2_3_quantile`): an ellipsoid of semi-axes ``sqrt(q l_i)`` along the columns of
    ``R``. The columns (eigenvectors) are made a right-handed rotation and returned as the
    quaternion of a ``SPHERE`` marker, whose scale is the full diameters. None, so nothing is
    drawn, for a covariance that says nothing (all zero, ``C[0,0] = -1``: the "unknown" of
    ROS's covariance fields), one with a non-finite entry, or one that is not positive
    semi-definite. Zero variances are drawn :data:`MIN_DIAMETER` thin.
    """
    c = np.asarray(covariance, dtype=np.float64).reshape(3, 3)
    if not np.isfinite(c).all() or not c.any() or c[0, 0] == -1.0:
        return None
    c = 0.5 * (c + c.T)
    values, vectors = np.linalg.eigh(c)
    if values[0] < -1e-9 * max(abs(values[-1]), 1e-300):
        return None
    diameters = 2.0 * np.sqrt(chi2_3_quantile(confidence) * np.clip(values, 0.0, None))
    if np.linalg.det(vectors) < 0:
        vectors[:, 0] = -vectors[:, 0]
    return np.maximum(diameters, MIN_DIAMETER), matrix_quaternion(vectors)


def matrix_quaternion(rotation) -> np.ndarray:
    """The unit quaternion (x, y, z, w), ``w >= 0``, of a 3x3 rotation matrix.

    Bar-Itzhack's method: the quaternion is the eigenvector of the largest eigenvalue of a
    symmetric 4x4 matrix built from the rotation's entries, so no branch divides by a small
    component, and a matrix a little off orthogonal still gets the nearest rotation's
    quaternion. numpy only: the node's runtime has no scipy
    (test/package/test_runtime_dependencies.py).
    """
    m = np.asarray(rotation, dtype=np.float64).reshape(3, 3)
    k = np.array([
        [m[0, 0] - m[1, 1] - m[2, 2], m[1, 0] + m[0, 1], m[2, 0] + m[0, 2], m[2, 1] - m[1, 2]],
        [m[1, 0] + m[0, 1], m[1, 1] - m[0, 0] - m[2, 2], m[2, 1] + m[1, 2], m[0, 2] - m[2, 0]],
        [m[2, 0] + m[0, 2], m[2, 1] + m[1, 2], m[2, 2] - m[0, 0] - m[1, 1], m[1, 0] - m[0, 1]],
        [m[2, 1] - m[1, 2], m[0, 2] - m[2, 0], m[1, 0] - m[0, 1], m[0, 0] + m[1, 1] + m[2, 2]],
    ]) / 3.0
    q = np.linalg.eigh(k)[1][:, -1]
    q = q / np.linalg.norm(q)
    return -q if q[3] < 0 else q


@functools.lru_cache(maxsize=16)
def chi2_3_quantile(p: float) -> float:
    """The ``p`` quantile of the chi-square distribution with 3 degrees of freedom.

    Its CDF is ``erf(sqrt(x/2)) - sqrt(2x/pi) exp(-x/2)``, increasing: bisection to double
    precision (no scipy at run time, :func:`matrix_quaternion`).
    """
    if not 0.0 < p < 1.0:
        raise ValueError(f'chi2_3_quantile: p must be in (0, 1), got {p!r}')

    def cdf(x: float) -> float:
        return math.erf(math.sqrt(x / 2)) - math.sqrt(2 * x / math.pi) * math.exp(-x / 2)

    low, high = 0.0, 1.0
    while cdf(high) < p:
        high *= 2.0
    for _ in range(200):
        mid = 0.5 * (low + high)
        if cdf(mid) < p:
            low = mid
        else:
            high = mid
        if high - low <= 1e-15 * high:
            break
    return 0.5 * (low + high)
