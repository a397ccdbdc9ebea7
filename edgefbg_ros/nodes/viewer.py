"""Viewer node: the live shape in a browser (shape, mocap, spectra, diagnostics topics).

``ros2 run edgefbg_ros viewer --ros-args --params-file config/viewer.yaml`` (or ``viewer``),
then open the printed URL (``http://127.0.0.1:8765/`` by default; docs/viewer.md). Every
subscription is best effort (a viewer must never hold back a reliable publisher) and raw: the
bytes go to :class:`~edgefbg_ros.viewer.state.LiveState` with their arrival time, and the
pending backlog is drained in one go (:func:`~edgefbg_ros.nodes.common.take_pending`). The web
server (:class:`~edgefbg_ros.viewer.server.ViewerServer`) runs on its own thread; the viewer
is its own process, so a page costs the pipeline only this process's share of the CPU, and it
runs at a lower CPU priority (``nice``, default 10: :mod:`~edgefbg_ros.viewer.priority`). With
``foxglove_port`` > 0 it also forwards every message's bytes to the Foxglove app
(:class:`~edgefbg_ros.viewer.foxglove_bridge.FoxgloveBridge`, adding ``/fbg/path`` and the
``markers`` node's ``/fbg/markers``). Topics
are relative to the node's namespace (``-r __ns:=/left`` views ``/left/fbg/shape``); the page
and the Foxglove channels name them as in the root namespace, so one layout fits every fiber.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray
from visualization_msgs.msg import MarkerArray

from edgefbg_ros.contract import (
    TOPIC_DIAGNOSTICS,
    TOPIC_MARKERS,
    TOPIC_MOCAP,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_TYPES,
    TOPIC_WAVELENGTHS,
    TYPE_MARKERS,
    node_topic,
)
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.nodes.common import WAVELENGTHS_QOS, declare_config, spin_node, take_pending
from edgefbg_ros.viewer.foxglove_bridge import FoxgloveBridge
from edgefbg_ros.viewer.priority import lower_priority
from edgefbg_ros.viewer.server import ViewerServer
from edgefbg_ros.viewer.state import LiveState
from edgefbg_ros.viewer.viewer_config import ViewerConfig


class ViewerNode(Node):
    """Subscribes, keeps the view model and serves the page; ``config`` overrides parameters."""

    def __init__(self, *, node_name: str = 'viewer', config: ViewerConfig | None = None,
                 **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = cfg = config or declare_config(self, ViewerConfig,
                                                     apply=self.apply_config)
        lower_priority(cfg.nice)
        self.state = LiveState(cfg)
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=cfg.qos_depth,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
        handlers = {TOPIC_SHAPE: (PoseArray, self.state.on_shape),
                    TOPIC_MOCAP: (PoseArray, self.state.on_mocap),
                    TOPIC_SPECTRA: (Image, self.state.on_spectra),
                    TOPIC_DIAGNOSTICS: (DiagnosticArray, self.state.on_diagnostics)}
        self.bridge = None
        if cfg.foxglove_port:
            handlers[TOPIC_PATH] = (Path, None)
            handlers[TOPIC_MARKERS] = (MarkerArray, None)    # the layout's 3-D panel draws it
            types = {**TOPIC_TYPES, TOPIC_MARKERS: TYPE_MARKERS}
            self.bridge = FoxgloveBridge(cfg.host, cfg.foxglove_port, {
                t: types[t] for t in (*handlers, TOPIC_WAVELENGTHS)})
        self.subs = {}
        for topic, (cls, handler) in handlers.items():
            self.subs[topic] = self.create_subscription(
                cls, node_topic(topic), lambda raw, t=topic, h=handler: self._on(t, h, raw), qos,
                raw=True)
        self.create_subscription(Float32MultiArray, node_topic(TOPIC_WAVELENGTHS),
                                 self._on_wavelengths, WAVELENGTHS_QOS, raw=True)
        self.server = ViewerServer(self.state, cfg)
        self.url = self.server.start()
        self.get_logger().info(f'live view on {self.url}')
        print(f'viewer: open {self.url}', flush=True)
        if self.bridge is not None:
            print(f'viewer: Foxglove WebSocket on {self.bridge.url}', flush=True)

    def apply_config(self, cfg: ViewerConfig) -> None:
        """Take the live parameters of ``cfg`` (``ros2 param set``), already checked.

        The view model reads them at each snapshot (the server's thread): one reference swap.
        """
        self.state.config = self.server.config = self.config = cfg

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _take(self, topic: str, handler, raw: bytes) -> None:
        now = self._now_ns()
        if handler is not None:
            handler(raw, now)
        if self.bridge is not None:
            self.bridge.log(topic, raw, now)

    def _on(self, topic: str, handler, raw: bytes) -> None:
        self._take(topic, handler, raw)
        for pending in take_pending(self.subs[topic], self.config.qos_depth):
            self._take(topic, handler, pending)

    def _on_wavelengths(self, raw: bytes) -> None:
        self.state.on_wavelengths(raw)
        if self.bridge is not None:
            self.bridge.log(TOPIC_WAVELENGTHS, raw, self._now_ns())

    def destroy_node(self) -> None:
        """Close the pages and the port before the subscriptions go away."""
        for server in (getattr(self, 'server', None), getattr(self, 'bridge', None)):
            if server is not None:
                server.stop()
        super().destroy_node()


def main(args=None) -> int:
    """Console script ``viewer``; exit 2 on a bad parameter or a port it cannot bind."""
    return spin_node('viewer', ViewerNode, (EdgefbgError, OSError), args)


if __name__ == '__main__':
    sys.exit(main())
