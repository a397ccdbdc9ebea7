"""numpy ↔ CDR bytes for the project's topics, without ROS (docs/design.md §3).

Messages are built and (de)serialised with the ``rosbags`` typestore for ROS 2 Jazzy, whose
definitions and RIHS01 type hashes equal those of the Jazzy ``common_interfaces`` packages, so
the bytes are what an rclpy publisher sends and what ``ros2 bag record`` stores.

Layouts: ``/fbg/spectra`` is a ``sensor_msgs/msg/Image`` (``32FC1``, height 3 = spectra oldest
first, width 125 bins, step 500, little endian, frame ``fbg_base``, stamp = newest spectrum);
``/fbg/wavelengths`` a ``std_msgs/msg/Float32MultiArray`` of the 125 bin centres in nm;
markers and shapes ``geometry_msgs/msg/PoseArray`` (positions in m, base first; orientation
identity for markers), and ``nav_msgs/msg/Path`` the same poses as ``PoseStamped``.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from rosbags.typesys import Stores, get_typestore

from edgefbg_ros.contract import (
    BINS,
    FRAME_ID,
    SPECTRA_ENCODING,
    SPECTRA_PER_SAMPLE,
    SPECTRA_STEP,
    TYPE_PATH,
    TYPE_SHAPE,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
)
from edgefbg_ros.errors import MessageError  # noqa: F401 (re-exported)
from edgefbg_ros.runtime.frames import decode_frame
from edgefbg_ros.runtime.stamps import time_to_ns  # noqa: F401 (re-exported)

TYPESTORE = get_typestore(Stores.ROS2_JAZZY)
"""The ROS 2 Jazzy message definitions used for every (de)serialisation here."""

_T = TYPESTORE.types
_IDENTITY = (0.0, 0.0, 0.0, 1.0)


def serialize(msg, msgtype: str) -> bytes:
    """CDR (little endian) bytes of a typestore message object."""
    return bytes(TYPESTORE.serialize_cdr(msg, msgtype))


def deserialize(raw: bytes | memoryview, msgtype: str):
    """Typestore message object from CDR bytes; :class:`MessageError` if they do not parse."""
    try:
        return TYPESTORE.deserialize_cdr(raw, msgtype)
    except Exception as exc:  # rosbags raises struct, index and assertion errors alike
        raise MessageError(f'bytes are not a valid {msgtype} ({type(exc).__name__}: {exc})') \
            from None


@cache
def message_definition(msgtype: str) -> tuple[str, str]:
    """``(ros2msg text, RIHS01 hash)`` of a type, as rosbag2 stores them in MCAP and metadata.

    The text is the type's ``.msg`` followed by every dependency, each after a line of 80
    ``=`` and ``MSG: pkg/Type`` (the ``ros2msg`` schema encoding of the MCAP ROS 2 profile).
    """
    text, _ = TYPESTORE.generate_msgdef(msgtype, ros_version=2)
    return text, TYPESTORE.hash_rihs01(msgtype)


def stamp_to_time(stamp_ns: int):
    """``builtin_interfaces/msg/Time`` for nanoseconds since the epoch."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    return _T['builtin_interfaces/msg/Time'](sec=sec, nanosec=nanosec)


def header(stamp_ns: int, frame_id: str = FRAME_ID):
    """``std_msgs/msg/Header`` with the given stamp and frame."""
    return _T['std_msgs/msg/Header'](stamp=stamp_to_time(stamp_ns), frame_id=frame_id)


def spectra_to_cdr(triplet: np.ndarray, stamp_ns: int, frame_id: str = FRAME_ID) -> bytes:
    """One ``/fbg/spectra`` Image: ``triplet`` [3,125] counts, oldest spectrum first."""
    arr = np.asarray(triplet)
    if arr.shape != (SPECTRA_PER_SAMPLE, BINS):
        raise MessageError(f'spectra triplet must be [{SPECTRA_PER_SAMPLE},{BINS}], '
                           f'got {list(arr.shape)}')
    data = np.frombuffer(arr.astype('<f4', copy=False).tobytes(), np.uint8)
    msg = _T[TYPE_SPECTRA](header=header(stamp_ns, frame_id), height=SPECTRA_PER_SAMPLE,
                           width=BINS, encoding=SPECTRA_ENCODING, is_bigendian=0,
                           step=SPECTRA_STEP, data=data)
    return serialize(msg, TYPE_SPECTRA)


def image_to_spectra(msg) -> np.ndarray:
    """The float32 [3,125] triplet of a deserialised spectra Image; checks the layout.

    The layout rule is :func:`edgefbg_ros.runtime.frames.decode_frame`, shared with the
    inference node; a mismatch is a :class:`MessageError` naming the field.
    """
    frame = decode_frame(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                         is_bigendian=msg.is_bigendian)
    if not frame.ok:
        raise MessageError(f'spectra Image: {frame.detail}')
    return frame.spectra


def cdr_to_spectra(raw: bytes | memoryview) -> tuple[np.ndarray, int]:
    """``(triplet float32 [3,125], stamp_ns)`` of a serialised ``/fbg/spectra`` Image."""
    msg = deserialize(raw, TYPE_SPECTRA)
    return image_to_spectra(msg), time_to_ns(msg.header.stamp)


def wavelengths_to_cdr(wavelengths: np.ndarray) -> bytes:
    """``/fbg/wavelengths``: Float32MultiArray with one dimension ``wavelength_nm``."""
    wl = np.asarray(wavelengths, np.float32).reshape(-1)
    dim = _T['std_msgs/msg/MultiArrayDimension'](label='wavelength_nm', size=len(wl),
                                                 stride=len(wl))
    layout = _T['std_msgs/msg/MultiArrayLayout'](dim=[dim], data_offset=0)
    return serialize(_T[TYPE_WAVELENGTHS](layout=layout, data=wl), TYPE_WAVELENGTHS)


def cdr_to_wavelengths(raw: bytes | memoryview) -> np.ndarray:
    """The float32 bin centres (nm) of a serialised ``/fbg/wavelengths`` message."""
    msg = deserialize(raw, TYPE_WAVELENGTHS)
    return np.asarray(msg.data, np.float32)[msg.layout.data_offset:]


def _poses(points: np.ndarray, orientations: np.ndarray | None) -> list:
    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise MessageError(f'points must be [K,3], got {list(pts.shape)}')
    if orientations is None:
        quats = np.broadcast_to(np.asarray(_IDENTITY), (len(pts), 4))
    else:
        quats = np.asarray(orientations, np.float64)
        if quats.shape != (len(pts), 4):
            raise MessageError(f'orientations must be [{len(pts)},4] (x, y, z, w), '
                               f'got {list(quats.shape)}')
    point, quat, pose = (_T['geometry_msgs/msg/Point'], _T['geometry_msgs/msg/Quaternion'],
                         _T['geometry_msgs/msg/Pose'])
    return [pose(position=point(x=p[0], y=p[1], z=p[2]),
                 orientation=quat(x=q[0], y=q[1], z=q[2], w=q[3]))
            for p, q in zip(pts.tolist(), quats.tolist())]


def _positions(poses) -> np.ndarray:
    return np.array([(p.position.x, p.position.y, p.position.z) for p in poses],
                    np.float64).reshape(-1, 3).astype(np.float32)


def points_to_posearray_cdr(points: np.ndarray, stamp_ns: int,
                            orientations: np.ndarray | None = None,
                            frame_id: str = FRAME_ID) -> bytes:
    """PoseArray of ``points`` [K,3] m (NaN kept), orientations [K,4] xyzw or identity."""
    msg = _T[TYPE_SHAPE](header=header(stamp_ns, frame_id), poses=_poses(points, orientations))
    return serialize(msg, TYPE_SHAPE)


def posearray_cdr_to_points(raw: bytes | memoryview) -> tuple[np.ndarray, int]:
    """``(points float32 [K,3] m, stamp_ns)`` of a serialised PoseArray."""
    msg = deserialize(raw, TYPE_SHAPE)
    return _positions(msg.poses), time_to_ns(msg.header.stamp)


def points_to_path_cdr(points: np.ndarray, stamp_ns: int,
                       orientations: np.ndarray | None = None,
                       frame_id: str = FRAME_ID) -> bytes:
    """``nav_msgs/msg/Path`` of the same poses, every PoseStamped with the path's header.

    Foxglove rejects a Path whose poses carry differing frame ids, so all share one.
    """
    stamped = _T['geometry_msgs/msg/PoseStamped']
    hdr = header(stamp_ns, frame_id)
    poses = [stamped(header=hdr, pose=p) for p in _poses(points, orientations)]
    return serialize(_T[TYPE_PATH](header=hdr, poses=poses), TYPE_PATH)


def path_cdr_to_points(raw: bytes | memoryview) -> tuple[np.ndarray, int]:
    """``(points float32 [K,3] m, stamp_ns)`` of a serialised Path."""
    msg = deserialize(raw, TYPE_PATH)
    return _positions([p.pose for p in msg.poses]), time_to_ns(msg.header.stamp)
