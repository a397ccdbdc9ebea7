"""A lab's mocap → the contract's markers: world frame to ``fbg_base``, unlabeled → ordered.

docs/design.md §5: a data set's ``points`` are the 21 markers in ``fbg_base``, base first, NaN
where lost. The twin (and a lab bridge that does the work) records ``/mocap/markers`` that way.
A real mocap system publishes markers in its own (world) frame, often unlabeled; these
functions turn such a frame into the contract's form, offline, for ``edgefbg dataset build``
(docs/design.md §8: ``--base-xyz/--base-rpy``, ``--base-pose-topic``, ``--unlabeled``):

- :func:`rpy_to_quaternion` / :func:`to_base`: the pose of ``fbg_base`` in the markers' frame
  (fixed, or one per frame from a base rigid body) and the markers moved into ``fbg_base``.
- :func:`order_unlabeled`: unlabeled markers ordered along the fiber from the base, with
  lost markers NaN at their index; a frame whose order is not certain is refused.
- :func:`check_spacing`: labeled markers checked for swaps and for a wrong base pose.
- :func:`prepare_frames`: the three on a recording, with a refusal count by reason.

Numpy and scipy only: no ROS, no bags. scipy is imported where a rotation is made, not with
the module: the replay driver loads bags through :mod:`~edgefbg_ros.data.dataset.pairing`, and
the runtime side does not depend on scipy (docs/design.md §7).
"""

from __future__ import annotations

from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from edgefbg_ros.contract import POINTS
from edgefbg_ros.errors import ConfigError

MARKER_SPACING_M = 0.015
"""Arc length between neighbouring markers: 21 markers on the 30 cm fiber (docs/design.md §1)."""

SPACING_TOLERANCE = 0.3
"""A step between markers ``j - i`` apart may differ from ``(j - i)`` spacings by this many
spacings (4.5 mm: mocap noise is well under 1 mm, a chord over a few spacings is shorter than
the arc by far less; a marker off the fiber or a swap is off by a spacing or more)."""

AMBIGUITY_MARGIN = 0.5
"""The second-nearest candidate for the next marker must be this many spacings farther than the
nearest, or the order is ambiguous (the fiber folds back within 1.5 spacings of itself)."""

REFUSALS = {
    'markers_extra': f'unlabeled mocap frame with more than {POINTS} markers (ghosts)',
    'markers_ambiguous': 'unlabeled markers: two candidates for the next marker along the '
                         'fiber (the fiber folds onto itself)',
    'marker_spacing': 'markers off the 15 mm spacing along the fiber (swapped or mislabeled '
                      'markers, a marker off the fiber, or a wrong base pose)',
    'no_base_pose': 'no base pose within the tolerance of the mocap frame',
}
"""Why a mocap frame is refused by :func:`prepare_frames` (counted per mocap frame)."""


@dataclass(frozen=True)
class MocapOptions:
    """How ``/mocap/markers`` relate to the contract (docs/design.md §5, §8).

    ``base_xyz`` (m) and ``base_rpy`` (rad: roll, pitch, yaw about the fixed x, y, z axes, as
    tf2 and ``static_transform_publisher``) are the fixed pose of ``fbg_base`` in the markers'
    frame; ``base_pose_topic`` a ``geometry_msgs/msg/PoseStamped`` topic with that pose per
    frame instead (a base rigid body); ``unlabeled`` orders the markers along the fiber. The
    default (all unset) is the contract: 21 ordered markers already in ``fbg_base``.
    """

    base_xyz: tuple[float, float, float] | None = None
    base_rpy: tuple[float, float, float] | None = None
    base_pose_topic: str | None = None
    unlabeled: bool = False
    spacing_m: float = MARKER_SPACING_M

    def __post_init__(self):
        for name in ('base_xyz', 'base_rpy'):
            value = getattr(self, name)
            if value is not None:
                arr = np.asarray(value, float)
                if arr.shape != (3,) or not np.isfinite(arr).all():
                    raise ConfigError(f'--{name.replace("_", "-")} needs three finite numbers, '
                                      f'got {value!r}')
                object.__setattr__(self, name, tuple(float(v) for v in arr))
        if self.base_pose_topic is not None and self.fixed_pose:
            raise ConfigError('give the base pose either as --base-xyz/--base-rpy or as '
                              '--base-pose-topic, not both')
        if not self.spacing_m > 0:
            raise ConfigError(f'marker spacing must be > 0 m, got {self.spacing_m}')

    @property
    def fixed_pose(self) -> bool:
        """A fixed base pose is given (``base_xyz`` and/or ``base_rpy``; the other is zero)."""
        return self.base_xyz is not None or self.base_rpy is not None

    @property
    def is_contract(self) -> bool:
        """Nothing to do: the markers are the contract's (ordered, in ``fbg_base``)."""
        return not (self.fixed_pose or self.base_pose_topic or self.unlabeled)

    def to_dict(self) -> dict:
        """JSON-ready form (goes into the data set's ``meta``)."""
        return asdict(self)


def rpy_to_quaternion(rpy) -> np.ndarray:
    """Quaternion ``[x, y, z, w]`` of roll, pitch, yaw (rad) about the fixed x, y, z axes.

    ``R = Rz(yaw) Ry(pitch) Rx(roll)``, the convention of tf2's ``setRPY`` and of
    ``static_transform_publisher`` (REP 103), so ``--base-rpy`` reads like a launch file's
    static transform (docs/design.md §8).
    """
    from scipy.spatial.transform import Rotation

    return Rotation.from_euler('xyz', np.asarray(rpy, float)).as_quat()


def to_base(points: np.ndarray, translation: np.ndarray, quaternion: np.ndarray) -> np.ndarray:
    """Markers ``[..., K, 3]`` (m, markers' frame) in ``fbg_base`` (docs/design.md §2, §5).

    ``translation [..., 3]`` and ``quaternion [..., 4]`` (x, y, z, w) are the pose of
    ``fbg_base`` in the markers' frame (one for all frames, or one per frame):
    ``p_base = R^T (p - t)``. NaN markers stay NaN. Computed in float64.
    """
    from scipy.spatial.transform import Rotation

    pts = np.asarray(points, np.float64)
    t = np.asarray(translation, np.float64)
    q = np.asarray(quaternion, np.float64)
    rot = Rotation.from_quat(q.reshape(-1, 4)).as_matrix().reshape(q.shape[:-1] + (3, 3))
    return np.einsum('...ji,...kj->...ki', rot, pts - t[..., None, :])


def order_unlabeled(points: np.ndarray, spacing_m: float = MARKER_SPACING_M
                    ) -> tuple[np.ndarray, str | None]:
    """Unlabeled markers ``[K, 3]`` (``fbg_base``) → ``(ordered [21, 3], refusal or None)``.

    docs/design.md §5 markers: base first, NaN where lost. The chain starts at the marker
    nearest the base origin (marker 0 sits there, docs/design.md §2) and goes on to the nearest
    marker not yet taken; each step's length in spacings, rounded, is how far along the fiber
    the next marker is, so a lost marker leaves a NaN at its index (a step of two spacings
    skips one). Non-finite rows are lost markers and ignored. Refused (points all NaN, and the
    reason, a key of :data:`REFUSALS`):

    - ``markers_extra``: more than 21 markers;
    - ``markers_ambiguous``: the second-nearest candidate (for the start or the next marker)
      is less than :data:`AMBIGUITY_MARGIN` spacings farther than the nearest;
    - ``marker_spacing``: a step (or the start's distance from the origin) is not within
      :data:`SPACING_TOLERANCE` of a whole number of spacings (0 for the start, >= 1 for a
      step), or the chain is longer than the fiber.

    A nearest-neighbour chain, not a sort by projection on the base tangent: the fiber may bend
    past 90 degrees, where a projection stops being monotone; the chain needs only that parts of
    the fiber more than 1.5 spacings apart along it stay more than 1.5 spacings apart in space,
    and refuses the frame when they do not.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    pts = pts[np.isfinite(pts).all(axis=1)]
    out = np.full((POINTS, 3), np.nan)
    if len(pts) > POINTS:
        return out, 'markers_extra'
    if not len(pts):
        return out, None
    # distances in spacings: row 0 from the origin, row 1 + j from marker j; taken columns inf
    dist = np.linalg.norm(pts[None] - np.vstack([np.zeros(3), pts])[:, None], axis=2) / spacing_m
    row, index = 0, 0
    for n in range(len(pts)):
        order = np.argsort(dist[row])            # taken markers sort last (inf)
        j, near = order[0], dist[row, order[0]]
        if len(order) > 1 and dist[row, order[1]] - near < AMBIGUITY_MARGIN:
            return np.full((POINTS, 3), np.nan), 'markers_ambiguous'
        step = int(np.rint(near))
        if abs(near - step) > SPACING_TOLERANCE or (step < 1 and n) or index + step >= POINTS:
            return np.full((POINTS, 3), np.nan), 'marker_spacing'
        index += step
        out[index] = pts[j]
        dist[:, j] = np.inf
        row = 1 + j
    return out, None


def check_spacing(points: np.ndarray, spacing_m: float = MARKER_SPACING_M) -> str | None:
    """``None`` if labeled markers ``[21, 3]`` (``fbg_base``) are plausible, else the refusal.

    docs/design.md §5: marker ``i`` lies ``i`` spacings along the fiber from the base origin.
    Between consecutive tracked markers ``i < j`` (NaN markers skipped) the distance must be
    within :data:`SPACING_TOLERANCE` spacings of ``j - i`` spacings, and a tracked marker 0
    within it of the origin; a swap of two markers, a marker off the fiber or a wrong base pose
    breaks that (``'marker_spacing'``).
    """
    pts = np.asarray(points, np.float64).reshape(POINTS, 3)
    idx = np.flatnonzero(np.isfinite(pts).all(axis=1))
    if not len(idx):
        return None
    anchors = np.vstack([np.zeros(3), pts[idx]])
    along = np.concatenate([[0], idx])
    steps = np.linalg.norm(np.diff(anchors, axis=0), axis=1) / spacing_m
    if idx[0] != 0:                      # the base marker is lost: nothing to say about it
        steps, along = steps[1:], along[1:]
    if np.any(np.abs(steps - np.diff(along)) > SPACING_TOLERANCE):
        return 'marker_spacing'
    return None


def prepare_frames(frames: list[np.ndarray], options: MocapOptions,
                   poses: tuple[np.ndarray, np.ndarray] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, Counter]:
    """Mocap frames as recorded → ``(points float32 [M, 21, 3], kept bool [M], refused)``.

    ``frames``: per frame the recorded markers ``[K, 3]`` (``K = 21`` unless unlabeled).
    ``poses``: ``(translation [M, 3], quaternion [M, 4])`` of ``fbg_base`` per frame (NaN, or
    a zero quaternion, where there is no base pose: refused ``no_base_pose``), or None for the
    fixed pose of ``options`` (identity where none is given). Each frame is moved to ``fbg_base``
    (:func:`to_base`), ordered (:func:`order_unlabeled`) or checked (:func:`check_spacing`);
    ``refused`` counts the frames not kept by reason (:data:`REFUSALS`). docs/design.md §5.
    """
    m = len(frames)
    if poses is None:
        t = np.asarray(options.base_xyz or (0.0, 0.0, 0.0), float)
        q = rpy_to_quaternion(options.base_rpy or (0.0, 0.0, 0.0))
        trans, quats = np.broadcast_to(t, (m, 3)), np.broadcast_to(q, (m, 4))
    else:
        trans, quats = (np.asarray(a, float) for a in poses)
    width = max([len(f) for f in frames], default=POINTS)
    padded = np.full((m, width, 3), np.nan)
    for k, pts in enumerate(frames):
        padded[k, :len(pts)] = pts
    has_pose = (np.isfinite(quats).all(axis=1) & np.isfinite(trans).all(axis=1)
                & (np.linalg.norm(np.nan_to_num(quats), axis=1) > 1e-6))
    base = np.full_like(padded, np.nan)
    if has_pose.any():
        base[has_pose] = to_base(padded[has_pose], trans[has_pose], quats[has_pose])
    out = np.full((m, POINTS, 3), np.nan, np.float32)
    kept = np.zeros(m, bool)
    refused: Counter = Counter()
    if not has_pose.all():
        refused['no_base_pose'] = int((~has_pose).sum())
    for k in np.flatnonzero(has_pose):
        if options.unlabeled:
            pts, reason = order_unlabeled(base[k], options.spacing_m)
        else:
            pts, reason = base[k, :POINTS], check_spacing(base[k, :POINTS], options.spacing_m)
        if reason:
            refused[reason] += 1
        else:
            out[k], kept[k] = pts, True
    return out, kept, refused
