"""Markers node: the shape, the ground truth and the tip's uncertainty as one MarkerArray.

``ros2 run edgefbg_ros markers --ros-args --params-file config/markers.yaml`` (or
``markers``; the launch file starts it unless ``markers:=false``). It subscribes (best effort,
a display must never hold back a reliable publisher) to ``fbg/shape``, ``mocap/markers`` and,
where a model publishes one, ``fbg/tip`` (``geometry_msgs/PoseWithCovarianceStamped``), and
publishes ``fbg/markers`` (``visualization_msgs/MarkerArray``, reliable keep last 10 like every
publisher of docs/design.md §3), which ``config/edgefbg.rviz`` and
``config/foxglove_layout.json`` display: RViz2's PoseArray display refuses a whole message for
one NaN pose, and ``/mocap/markers`` has a NaN for every marker the cameras lost.

What is drawn, and every number in it, is decided by the ROS-free
:mod:`edgefbg_ros.viewer.marker_geometry` (finite points only; a layer with nothing finite is
a ``DELETE``, never a NaN); this node only turns its :class:`~edgefbg_ros.viewer.
marker_geometry.MarkerSpec` into messages, with the input's stamp and frame copied. Topics are
relative to the node's namespace (docs/design.md §3). Each layer publishes at most
``max_rate_hz`` arrays a second, and nothing while no one subscribes to ``fbg/markers``.
"""

from __future__ import annotations

import sys
import time

from geometry_msgs.msg import Point, PoseArray, PoseWithCovarianceStamped
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import ColorRGBA, Header
from visualization_msgs.msg import Marker, MarkerArray

from edgefbg_ros.contract import TOPIC_MARKERS, TOPIC_MOCAP, TOPIC_SHAPE, TOPIC_TIP, node_topic
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.nodes.common import SHAPE_QOS, declare_config, spin_node
from edgefbg_ros.viewer.marker_geometry import (
    MarkersConfig,
    MarkerSpec,
    shape_markers,
    tip_markers,
    truth_markers,
)


def _positions(poses) -> list[tuple[float, float, float]]:
    return [(p.position.x, p.position.y, p.position.z) for p in poses]


class MarkersNode(Node):
    """Subscribes to the layers asked for and publishes their markers; see the module doc."""

    def __init__(self, *, node_name: str = 'markers', config: MarkersConfig | None = None,
                 **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = cfg = config or declare_config(self, MarkersConfig,
                                                     apply=self.apply_config)
        self.pub = self.create_publisher(MarkerArray, node_topic(TOPIC_MARKERS), SHAPE_QOS)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        layers = {TOPIC_SHAPE: (cfg.shape, PoseArray, self._on_shape),
                  TOPIC_MOCAP: (cfg.truth, PoseArray, self._on_truth),
                  TOPIC_TIP: (cfg.tip_uncertainty, PoseWithCovarianceStamped, self._on_tip)}
        self.subs = {topic: self.create_subscription(cls, node_topic(topic),
                                                     callback, qos)
                     for topic, (wanted, cls, callback) in layers.items() if wanted}
        self._last: dict[str, float] = {}
        """Layer -> ``time.monotonic()`` of its last array, for ``max_rate_hz``."""

    def apply_config(self, cfg: MarkersConfig) -> None:
        """Take the live parameters (``ros2 param set``), already checked.

        The next array uses them: one reference swap, made on the executor's thread (the
        parameter services' callback), so no array mixes old and new values.
        """
        self.config = cfg

    def _due(self, layer: str) -> bool:
        """Whether ``layer`` may publish now: someone listens and ``max_rate_hz`` allows it."""
        if self.pub.get_subscription_count() == 0:
            return False
        now, rate = time.monotonic(), self.config.max_rate_hz
        if rate and now - self._last.get(layer, -1e300) < 1.0 / rate:
            return False
        self._last[layer] = now
        return True

    def _on_shape(self, msg: PoseArray) -> None:
        if self._due('shape'):
            self._publish(msg.header, shape_markers(_positions(msg.poses), self.config))

    def _on_truth(self, msg: PoseArray) -> None:
        if self._due('truth'):
            self._publish(msg.header, truth_markers(_positions(msg.poses), self.config))

    def _on_tip(self, msg: PoseWithCovarianceStamped) -> None:
        if self._due('tip'):
            pose = msg.pose.pose
            self._publish(msg.header, tip_markers(_positions([pose])[0], msg.pose.covariance,
                                                  self.config))

    def _publish(self, header: Header, specs: list[MarkerSpec]) -> None:
        cfg = self.config
        header = Header(stamp=header.stamp, frame_id=header.frame_id or cfg.frame_id)
        lifetime = divmod(round(cfg.lifetime_s * 1e9), 1_000_000_000)
        self.pub.publish(MarkerArray(markers=[_marker(s, header, lifetime) for s in specs]))


def _marker(spec: MarkerSpec, header: Header, lifetime: tuple[int, int]) -> Marker:
    """The message of ``spec``: a ``DELETE`` of its namespace and id, or an ``ADD``.

    ``lifetime``: (sec, nanosec).
    """
    m = Marker(header=header, ns=spec.ns, id=spec.id)
    if spec.delete:
        m.action = Marker.DELETE
        return m
    m.type, m.action = getattr(Marker, spec.kind), Marker.ADD
    m.lifetime.sec, m.lifetime.nanosec = lifetime
    m.pose.position.x, m.pose.position.y, m.pose.position.z = spec.position
    (m.pose.orientation.x, m.pose.orientation.y, m.pose.orientation.z,
     m.pose.orientation.w) = spec.orientation
    m.scale.x, m.scale.y, m.scale.z = spec.scale
    m.color = ColorRGBA(r=spec.color[0], g=spec.color[1], b=spec.color[2], a=spec.color[3])
    m.points = [Point(x=x, y=y, z=z) for x, y, z in spec.points.tolist()]
    return m


def main(args=None) -> int:
    """Console script ``markers``; exit 2 on a bad parameter."""
    return spin_node('markers', MarkersNode, (EdgefbgError,), args)


if __name__ == '__main__':
    sys.exit(main())
