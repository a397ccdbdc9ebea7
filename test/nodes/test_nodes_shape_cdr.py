import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, PoseStamped
from nav_msgs.msg import Path
from rclpy.serialization import deserialize_message, serialize_message

from edgefbg_ros.nodes.shape_cdr import ShapeCdr
from edgefbg_ros.runtime.poses import tangent_quaternions


def reference(points, quats, stamp_ns, frame_id):
    sec, nsec = divmod(stamp_ns, 10**9)
    pa, path = PoseArray(), Path()
    for h in (pa.header, path.header):
        h.frame_id, h.stamp.sec, h.stamp.nanosec = frame_id, sec, nsec
    for p, q in zip(points.tolist(), quats.tolist()):
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = p
        pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w = q
        pa.poses.append(pose)
        ps = PoseStamped()
        ps.header.frame_id, ps.header.stamp.sec, ps.header.stamp.nanosec = frame_id, sec, nsec
        ps.pose = pose
        path.poses.append(ps)
    return serialize_message(pa), serialize_message(path)


@pytest.mark.parametrize('frame_id', ['fbg_base', 'a', 'fiber_root', 'world/tool0/fbg'])
def test_fields_equal_rclpy_serialization(frame_id):
    # CDR padding bytes are unspecified (rclpy leaves them uninitialised), so the buffers are
    # compared as messages: every field, and the byte length.
    rng = np.random.default_rng(0)
    cdr = ShapeCdr(frame_id)
    for k in range(3):
        pts = rng.normal(0, 0.1, (21, 3))
        q = tangent_quaternions(pts)
        stamp = 1_700_000_000_000_000_000 + k * 999_999_937
        got = cdr.fill(pts, q, stamp)
        want = reference(pts, q, stamp, frame_id)
        assert [len(b) for b in got] == [len(b) for b in want]
        assert deserialize_message(got[0], PoseArray) == deserialize_message(want[0], PoseArray)
        assert deserialize_message(got[1], Path) == deserialize_message(want[1], Path)
