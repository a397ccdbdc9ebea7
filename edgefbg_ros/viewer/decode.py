"""Fast readers of the CDR bytes the viewer takes at the pipeline's rate.

The viewer sees every ``/fbg/shape`` and ``/mocap/markers`` message (100–1000 Hz) and shares
the CPU with the driver and the inference node. Deserialising a 21-pose PoseArray through the
``rosbags`` typestore (:func:`edgefbg_ros.data.bag.messages.posearray_cdr_to_points`) costs
tens of times more than reading the stamp and the positions in place with numpy, rclpy's
Python message objects about as much as the typestore (measured in 4507690). The layout is
plain CDR (little endian, the encapsulation header first, every field aligned to its size
counted from the end of that header); the tests compare these readers with the typestore's
on the same bytes.
"""

from __future__ import annotations

import struct

import numpy as np

from edgefbg_ros.data.bag.messages import MessageError

_ENCAPSULATION = 4
_POSE_DOUBLES = 7
"""geometry_msgs/Pose = Point (x, y, z) + Quaternion (x, y, z, w), all float64."""


def _align(offset: int, size: int) -> int:
    return (offset + size - 1) // size * size


def _check_little_endian(raw) -> None:
    if len(raw) < _ENCAPSULATION + 12:
        raise MessageError(f'CDR message too short ({len(raw)} bytes)')
    if raw[1] != 1:
        raise MessageError('CDR message is not little endian (encapsulation '
                           f'{bytes(raw[:2]).hex()}); the viewer reads CDR_LE only')


def header_stamp_ns(raw) -> int:
    """``header.stamp`` in ns of any message that starts with a ``std_msgs/Header``."""
    _check_little_endian(raw)
    sec, nanosec = struct.unpack_from('<iI', raw, _ENCAPSULATION)
    return sec * 1_000_000_000 + nanosec


def _after_header(raw) -> int:
    """Offset (from the end of the encapsulation header) of the field after the Header."""
    (length,) = struct.unpack_from('<I', raw, _ENCAPSULATION + 8)
    return 12 + length


def posearray_positions(raw) -> tuple[np.ndarray, int]:
    """``(positions float64 [K,3] m, stamp_ns)`` of a serialised ``geometry_msgs/PoseArray``."""
    stamp = header_stamp_ns(raw)
    at = _align(_after_header(raw), 4)
    if _ENCAPSULATION + at + 4 > len(raw):
        raise MessageError('PoseArray truncated before its pose count')
    (count,) = struct.unpack_from('<I', raw, _ENCAPSULATION + at)
    start = _ENCAPSULATION + _align(at + 4, 8)
    if count and start + 8 * _POSE_DOUBLES * count > len(raw):
        raise MessageError(f'PoseArray says {count} poses but holds {len(raw)} bytes')
    poses = np.frombuffer(raw, '<f8', count=_POSE_DOUBLES * count, offset=start if count else 0)
    return poses.reshape(count, _POSE_DOUBLES)[:, :3].astype(np.float64), stamp
