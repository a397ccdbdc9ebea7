"""Serialized shape messages (PoseArray, Path, the tip's pose), filled from numpy.

Without per-pose Python; the tip's ``PoseWithCovarianceStamped`` (`TipCdr`) likewise.

Why not fill reused Python messages and ``publish(msg)``: rclpy converts every nested Python
message to C on publish, pose by pose, which costs a sizeable part of a model call even when
the messages are reused (``benchmarks/bench_shape_msgs.py`` measures each way).
``Publisher.publish`` also accepts serialized bytes (rclpy ``publish_raw``). So the node keeps
one CDR buffer per message type, made by rclpy's own ``serialize_message`` from a message with
sentinel values (so rclpy, not this module, decides the layout), finds where each stamp and
pose lives, and overwrites those bytes through numpy indexing, with no Python per pose.
The tests deserialize the result with rclpy and compare field by field.
"""

from __future__ import annotations

import struct

import numpy as np
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Path
from rclpy.serialization import serialize_message

from edgefbg_ros.contract import FRAME_ID, POINTS

_SEC0, _NSEC0 = 0x3A000000, 0x1B000000


def _sentinel(i: int, j: int) -> float:
    """Sentinel ``j`` of pose ``i``, with all 8 bytes significant.

    ``1e6 + 16 i + j`` alone has a zero low word, which CDR padding (left uninitialised by
    rclpy) followed by a neighbour's high word imitated in ~2 of 3 templates built.
    """
    return 1.0e6 + 16.0 * i + j + 1.0 / 3.0


def _sentinel_pose(i: int) -> Pose:
    p = Pose()
    vals = [_sentinel(i, j) for j in range(7)]
    p.position.x, p.position.y, p.position.z = vals[:3]
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = vals[3:]
    return p


def _find_all(buf: bytes, needles: list[bytes]) -> np.ndarray:
    offs = []
    for needle in needles:
        at = buf.find(needle)
        if at < 0 or buf.find(needle, at + 1) >= 0:
            raise RuntimeError('sentinel not found exactly once in the serialized template')
        offs.append(at)
    return np.asarray(offs)


def _byte_index(offsets: np.ndarray, nbytes: int) -> np.ndarray:
    """Byte indices ``[len(offsets) * nbytes]`` of fields of ``nbytes`` starting at ``offsets``.

    Fields are not evenly spaced in general (CDR pads each PoseStamped to its own alignment),
    so they are written by fancy indexing instead of a strided view.
    """
    return (offsets[:, None] + np.arange(nbytes)[None, :]).ravel()


class ShapeCdr:
    """Reusable CDR buffers of ``/fbg/shape`` (PoseArray) and ``/fbg/path`` (Path).

    ``fill(points [K,3] m, quats [K,4] xyzw, stamp_ns)`` returns ``(posearray_bytes,
    path_bytes)`` ready for ``Publisher.publish``; every pose of the Path carries the same
    stamp and ``frame_id`` as the Path itself (Foxglove refuses mixed frames, research §0.2).
    """

    def __init__(self, frame_id: str = FRAME_ID, points: int = POINTS) -> None:
        self.frame_id = frame_id
        self.points = points
        pa, path = PoseArray(), Path()
        pa.header.frame_id = path.header.frame_id = frame_id
        pa.header.stamp.sec = path.header.stamp.sec = _SEC0
        pa.header.stamp.nanosec = path.header.stamp.nanosec = _NSEC0
        for i in range(points):
            pa.poses.append(_sentinel_pose(i))
            ps = PoseStamped()
            ps.header.frame_id = frame_id
            ps.header.stamp.sec, ps.header.stamp.nanosec = _SEC0 + 1 + i, _NSEC0 + 1 + i
            ps.pose = _sentinel_pose(i)
            path.poses.append(ps)
        pose_needles = [struct.pack('<d', _sentinel(i, 0)) for i in range(points)]
        head = [struct.pack('<iI', _SEC0, _NSEC0)]
        stamps = [struct.pack('<iI', _SEC0 + 1 + i, _NSEC0 + 1 + i) for i in range(points)]
        self._pa = np.frombuffer(bytearray(serialize_message(pa)), np.uint8)
        self._path = np.frombuffer(bytearray(serialize_message(path)), np.uint8)
        pa_b, path_b = self._pa.tobytes(), self._path.tobytes()
        self._pa_stamp = _byte_index(_find_all(pa_b, head), 8)
        self._pa_poses = _byte_index(_find_all(pa_b, pose_needles), 56)
        self._path_stamp = _byte_index(_find_all(path_b, head + stamps), 8)
        self._path_poses = _byte_index(_find_all(path_b, pose_needles), 56)
        self._pose7 = np.zeros((points, 7), '<f8')
        self._stamps = np.zeros((points + 1, 2), '<i4')

    def fill_posearray(self, points: np.ndarray, quats: np.ndarray, stamp_ns: int) -> bytes:
        """Only the PoseArray (``/mocap/markers``: identity orientations, NaN where lost)."""
        self._stamps[0] = divmod(int(stamp_ns), 1_000_000_000)
        self._pose7[:, :3] = points
        self._pose7[:, 3:] = quats
        self._pa[self._pa_stamp] = self._stamps[0].view(np.uint8)
        self._pa[self._pa_poses] = self._pose7.view(np.uint8).ravel()
        return self._pa.tobytes()

    def fill(self, points: np.ndarray, quats: np.ndarray, stamp_ns: int) -> tuple[bytes, bytes]:
        """Write one shape into both buffers; return immutable copies for publishing."""
        self._stamps[:] = divmod(int(stamp_ns), 1_000_000_000)
        self._pose7[:, :3] = points
        self._pose7[:, 3:] = quats
        pose_bytes = self._pose7.view(np.uint8).ravel()
        stamp_bytes = self._stamps.view(np.uint8).ravel()
        self._pa[self._pa_stamp] = stamp_bytes[:8]
        self._pa[self._pa_poses] = pose_bytes
        self._path[self._path_stamp] = stamp_bytes
        self._path[self._path_poses] = pose_bytes
        return self._pa.tobytes(), self._path.tobytes()


ORIENTATION_VARIANCE_UNKNOWN = 1.0e6
"""rad², the orientation block's diagonal of ``/fbg/tip``: the model estimates the position's
uncertainty only (docs/design.md §3), and a variance this large says the orientation carries
no information to a filter that fuses the pose."""


class TipCdr:
    """A reusable CDR buffer of ``/fbg/tip`` (``geometry_msgs/PoseWithCovarianceStamped``).

    ``fill(position [3] m, quat [4] xyzw, position_variance [3] m², stamp_ns)`` returns the
    bytes for ``Publisher.publish``: the position block of the covariance is diagonal with
    ``position_variance``, the orientation block :data:`ORIENTATION_VARIANCE_UNKNOWN`, the rest
    zero (layout found as :class:`ShapeCdr` finds it).
    """

    def __init__(self, frame_id: str = FRAME_ID) -> None:
        msg = PoseWithCovarianceStamped()
        msg.header.frame_id = frame_id
        msg.header.stamp.sec, msg.header.stamp.nanosec = _SEC0, _NSEC0
        msg.pose.pose = _sentinel_pose(0)
        msg.pose.covariance = [_sentinel(1, j) for j in range(36)]
        self._buf = np.frombuffer(bytearray(serialize_message(msg)), np.uint8)
        b = self._buf.tobytes()
        self._stamp = _byte_index(_find_all(b, [struct.pack('<iI', _SEC0, _NSEC0)]), 8)
        self._pose = _byte_index(_find_all(b, [struct.pack('<d', _sentinel(0, 0))]), 56)
        self._cov = _byte_index(_find_all(b, [struct.pack('<d', _sentinel(1, 0))]), 288)
        self._pose7 = np.zeros(7, '<f8')
        self._cov36 = np.zeros((6, 6), '<f8')
        self._cov36[[3, 4, 5], [3, 4, 5]] = ORIENTATION_VARIANCE_UNKNOWN
        self._stamp2 = np.zeros(2, '<i4')

    def fill(self, position: np.ndarray, quat: np.ndarray, position_variance: np.ndarray,
             stamp_ns: int) -> bytes:
        """Write one tip pose; return an immutable copy for publishing."""
        self._stamp2[:] = divmod(int(stamp_ns), 1_000_000_000)
        self._pose7[:3] = position
        self._pose7[3:] = quat
        self._cov36[[0, 1, 2], [0, 1, 2]] = position_variance
        self._buf[self._stamp] = self._stamp2.view(np.uint8)
        self._buf[self._pose] = self._pose7.view(np.uint8)
        self._buf[self._cov] = self._cov36.view(np.uint8).ravel()
        return self._buf.tobytes()
