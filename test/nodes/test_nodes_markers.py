"""The markers node: no NaN in any published marker, lost mocap markers left out (issue 37).

Shapes, mocap frames with lost (NaN) markers, a frame with every marker lost, and tip poses
with and without a covariance go in one at a time; every ``fbg/markers`` array that comes out
holds only finite numbers, the ground truth holds exactly the visible markers, and a frame
with none visible deletes the layer. Stamps are copied, and an empty ``frame_id`` becomes the
node's parameter.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest
from geometry_msgs.msg import Pose, PoseArray, PoseWithCovarianceStamped
from helpers_nodes import make_executor, ros_context, spin_until, stamp_ns
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from visualization_msgs.msg import Marker, MarkerArray

from edgefbg_ros.errors import ParameterError
from edgefbg_ros.nodes import markers
from edgefbg_ros.nodes.common import SHAPE_QOS
from edgefbg_ros.nodes.markers import MarkersNode
from edgefbg_ros.viewer.marker_geometry import NS_SHAPE, NS_TIP, NS_TRUTH, chi2_3_quantile

pytestmark = pytest.mark.ros
T0 = 1_700_000_000_000_000_000


def _fiber() -> np.ndarray:
    s = np.linspace(0.0, 0.3, 21)
    return np.stack([s, 0.02 * np.sin(8 * s), 0.01 * s], axis=1)


def _header(msg, stamp: int, frame: str = 'fbg_base'):
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
    msg.header.frame_id = frame
    return msg


def _pose_array(points, stamp: int, frame: str = 'fbg_base') -> PoseArray:
    msg = _header(PoseArray(), stamp, frame)
    for x, y, z in points:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = float(x), float(y), float(z)
        msg.poses.append(pose)
    return msg


def _tip(position, cov3, stamp: int) -> PoseWithCovarianceStamped:
    msg = _header(PoseWithCovarianceStamped(), stamp)
    p = msg.pose.pose.position
    p.x, p.y, p.z = position
    cov = np.zeros((6, 6))
    cov[:3, :3] = cov3
    msg.pose.covariance = cov.ravel()
    return msg


def _xyz(points) -> np.ndarray:
    return np.array([[p.x, p.y, p.z] for p in points])


def _numbers(marker: Marker) -> list[float]:
    p, q, s, c = marker.pose.position, marker.pose.orientation, marker.scale, marker.color
    return [p.x, p.y, p.z, q.x, q.y, q.z, q.w, s.x, s.y, s.z, c.r, c.g, c.b, c.a,
            *(v for pt in marker.points for v in (pt.x, pt.y, pt.z))]


class Probe(Node):
    """Publishes the node's inputs as infer, the driver and a model would; collects arrays."""

    def __init__(self, ctx) -> None:
        super().__init__('probe', context=ctx, use_global_arguments=False)
        self.pubs = {'shape': self.create_publisher(PoseArray, '/fbg/shape', SHAPE_QOS),
                     'mocap': self.create_publisher(PoseArray, '/mocap/markers', SHAPE_QOS),
                     'tip': self.create_publisher(PoseWithCovarianceStamped, '/fbg/tip',
                                                  SHAPE_QOS)}
        self.got: list[MarkerArray] = []
        self.sub = self.create_subscription(
            MarkerArray, '/fbg/markers', self.got.append,
            QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))


def test_markers_are_finite_leave_lost_markers_out_and_delete_an_empty_layer():
    with ros_context() as ctx:
        node = MarkersNode(context=ctx, parameter_overrides=[
            Parameter('max_rate_hz', value=0.0), Parameter('frame_id', value='test_base')])
        probe = Probe(ctx)
        ex = make_executor(ctx, node, probe)
        try:
            assert spin_until(ex, lambda: node.pub.get_subscription_count() > 0
                              and probe.sub.get_publisher_count() > 0
                              and all(p.get_subscription_count() > 0 for p in probe.pubs.values())
                              and all(s.get_publisher_count() > 0 for s in node.subs.values()))

            def send(topic: str, msg) -> MarkerArray:
                """One input, lockstep: its array (the subscription is best effort: resent
                after a second without one)."""
                before = len(probe.got)
                for _ in range(5):
                    probe.pubs[topic].publish(msg)
                    if spin_until(ex, lambda: len(probe.got) > before, 1.0):
                        break
                assert len(probe.got) == before + 1, topic
                out = probe.got[-1]
                for m in out.markers:
                    assert all(math.isfinite(v) for v in _numbers(m)), (m.ns, m.id)
                    assert stamp_ns(m.header) == stamp_ns(msg.header)
                return out

            shape = send('shape', _pose_array(_fiber(), T0 + 1))
            line, spheres = shape.markers
            assert [(m.ns, m.id, m.type, m.action) for m in shape.markers] == [
                (NS_SHAPE, 0, Marker.LINE_STRIP, Marker.ADD),
                (NS_SHAPE, 1, Marker.SPHERE_LIST, Marker.ADD)]
            np.testing.assert_allclose(_xyz(line.points), _fiber())
            assert line.header.frame_id == 'fbg_base'
            assert line.lifetime.sec == 1 and line.lifetime.nanosec == 0

            lost = _fiber()
            lost[[2, 9]] = np.nan
            lost[15, 1] = np.nan
            truth, = send('mocap', _pose_array(lost, T0 + 2, frame='')).markers
            assert (truth.ns, truth.id, truth.type, truth.action) == \
                (NS_TRUTH, 0, Marker.SPHERE_LIST, Marker.ADD)
            np.testing.assert_allclose(_xyz(truth.points),
                                       np.delete(_fiber(), [2, 9, 15], axis=0))
            assert truth.header.frame_id == 'test_base'         # empty in the input

            gone, = send('mocap', _pose_array(np.full((21, 3), np.nan), T0 + 3)).markers
            assert (gone.ns, gone.id, gone.action, len(gone.points)) == \
                (NS_TRUTH, 0, Marker.DELETE, 0)

            variances = np.array([4e-6, 1e-6, 2.5e-7])
            ellipsoid, = send('tip', _tip((0.29, 0.01, 0.0), np.diag(variances), T0 + 4)).markers
            assert (ellipsoid.ns, ellipsoid.type, ellipsoid.action) == \
                (NS_TIP, Marker.SPHERE, Marker.ADD)
            scale = sorted([ellipsoid.scale.x, ellipsoid.scale.y, ellipsoid.scale.z])
            np.testing.assert_allclose(scale, np.sort(2 * np.sqrt(chi2_3_quantile(0.9)
                                                                  * variances)))
            assert ellipsoid.pose.position.x == 0.29
            unknown, = send('tip', _tip((0.29, 0.01, 0.0), np.zeros((3, 3)), T0 + 5)).markers
            assert (unknown.ns, unknown.action) == (NS_TIP, Marker.DELETE)

            assert node.set_parameters([Parameter('line_width', value=0.01)])[0].successful
            refused = node.set_parameters([Parameter('truth_color', value=[1.0, 0.0, 0.0])])
            assert not refused[0].successful and "'truth_color'" in refused[0].reason
            line, _ = send('shape', _pose_array(_fiber(), T0 + 6)).markers
            assert line.scale.x == 0.01
        finally:
            ex.shutdown()
            node.destroy_node()
            probe.destroy_node()


def test_a_layer_publishes_only_while_listened_to_and_at_most_max_rate_hz(monkeypatch):
    with ros_context() as ctx:
        node = MarkersNode(context=ctx)         # max_rate_hz 30
        try:
            assert not node._due('shape')       # no subscriber to fbg/markers
            monkeypatch.setattr(node.pub, 'get_subscription_count', lambda: 1)
            clock = iter([100.0, 100.02, 100.02, 100.04])
            monkeypatch.setattr(markers, 'time', SimpleNamespace(monotonic=lambda: next(clock)))
            assert [node._due('shape'), node._due('shape'), node._due('truth'),
                    node._due('shape')] == [True, False, True, True]
        finally:
            node.destroy_node()


def test_a_bad_parameter_stops_the_node_at_start():
    with ros_context() as ctx, pytest.raises(ParameterError, match="'sphere_size'"):
        MarkersNode(context=ctx, parameter_overrides=[Parameter('sphere_size', value=-1.0)])
