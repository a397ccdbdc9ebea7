"""Recorder node: subscribes raw to the sensor's topics and writes a rosbag2 MCAP bag.

``ros2 run edgefbg_ros recorder --ros-args -p output:=BAG`` (or the ``recorder`` console
script). Messages are taken from DDS as CDR bytes (``raw=True``) and written unchanged, with
the reception time as MCAP log time and the header stamp inside the message (docs/design.md
§6). The disk side (configuration, the writer thread, free-space checks) is the ROS-free
:mod:`edgefbg_ros.data.bag.record`; the subscription QoS follows
:func:`edgefbg_ros.data.bag.qos.recorder_qos` (reliable with a deep reader history, transient
local when every publisher offers it, so the latched ``/fbg/wavelengths`` is not missed when
the recorder starts second). The topics are its namespace's and keep their root-namespace names
in the bag (:meth:`~edgefbg_ros.data.bag.record.RecorderConfig.bag_names`: ``-r __ns:=/left``
records ``/left/fbg/spectra`` as ``/fbg/spectra``, docs/design.md §6). ``/diagnostics`` says,
per topic subscribed to, how many publishers its subscription has matched (``TOPIC
publishers``; messages and bytes per name in the bag): DDS matches the two ends separately, and a
volatile reader drops what a writer sent before the reader matched it, so a publisher that
starts a burst as soon as it sees the recorder can lose it; waiting for this count cannot.

SIGINT and SIGTERM drain the queue and close the bag (``metadata.yaml``): exit 0. A write
error or a disk below ``min_free_mb`` stops the recorder with the bag closed: one line, exit 1.
A missing parent directory of ``output``, an existing non-empty ``output`` or a bad
parameter is refused at start: exit 2.
"""

from __future__ import annotations

import sys

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.event_handler import SubscriptionEventCallbacks
from rclpy.node import Node

from edgefbg_ros.contract import TOPIC_DIAGNOSTICS
from edgefbg_ros.data.bag.qos import qos_to_yaml, recorder_qos
from edgefbg_ros.data.bag.record import BagSink, RecorderConfig, free_mb, open_bag
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.nodes.common import DIAGNOSTICS_QOS, declare_config, spin_node
from edgefbg_ros.nodes.diagnostics import diagnostic_array
from edgefbg_ros.nodes.raw_topics import message_class, profile_dict, rclpy_qos


class RecorderStopped(RuntimeError):
    """The bag could not take more (write error, disk almost full); it has been closed."""


class RecorderNode(Node):
    """rclpy node around a :class:`~edgefbg_ros.data.bag.record.BagSink`; see the module doc."""

    def __init__(self, *, node_name: str = 'recorder', **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, RecorderConfig)
        self._sim_time = bool(self.get_parameter('use_sim_time').value)
        self._names = self.config.bag_names(self.resolve_topic_name)
        writer = open_bag(self.config)
        self.output = writer.path
        self._stopped = self.create_guard_condition(self._raise_stop)
        self.sink = BagSink(writer, flush_period=self.config.flush_period,
                            min_free_mb=self.config.min_free_mb,
                            on_error=lambda _error: self._stopped.trigger())
        self._subs: dict[str, object] = {}
        self._stored: dict[str, str] = {}
        """Bag name -> the topic recorded under it."""
        self._skipped: set[str] = set()
        self._matched: dict[str, int] = {}
        self._diag_pub = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS,
                                               DIAGNOSTICS_QOS)
        self.create_timer(self.config.rescan_period, self.scan)
        self.create_timer(self.config.diagnostics_period, self.publish_diagnostics)
        self.get_logger().info(f'recording to {self.output}')
        self.scan()

    def _raise_stop(self) -> None:
        """Close the bag first, so the error also says whether closing it worked."""
        self.sink.close()
        raise RecorderStopped(self.sink.error)

    def scan(self) -> None:
        """Subscribe to selected topics that appeared, once their type is known."""
        for topic, msgtypes in self.get_topic_names_and_types():
            stored = self.config.stored_name(topic, self._names)
            if topic in self._subs or topic in self._skipped or stored is None:
                continue
            if stored in self._stored:
                self.get_logger().warning(f'not recording {topic}: {self._stored[stored]} is '
                                          f'recorded as {stored} already')
                self._skipped.add(topic)
                continue
            if len(msgtypes) != 1:
                self.get_logger().warning(f'not recording {topic}: it has more than one '
                                          f'type {msgtypes}')
                self._skipped.add(topic)
                continue
            cls = message_class(msgtypes[0])
            if cls is None:
                self.get_logger().warning(f'not recording {topic}: message type '
                                          f'{msgtypes[0]} is not installed')
                self._skipped.add(topic)
                continue
            offered = [profile_dict(i.qos_profile)
                       for i in self.get_publishers_info_by_topic(topic)]
            if not offered:
                continue
            self.sink.add_topic(stored, msgtypes[0], qos_to_yaml(offered))
            qos = recorder_qos(offered, self.config.qos_depth)
            self._matched[topic] = 0
            self._stored[stored] = topic
            self._subs[topic] = self.create_subscription(
                cls, topic, lambda raw, info, b=stored: self._on_message(b, raw, info),
                rclpy_qos(qos), raw=True, event_callbacks=SubscriptionEventCallbacks(
                    matched=lambda status, t=topic: self._on_matched(t, status)))
            alias = f' as {stored}' if stored != topic else ''
            self.get_logger().info(f'recording {topic}{alias} [{msgtypes[0]}] {qos.reliability} '
                                   f'{qos.durability}')

    def _on_matched(self, topic: str, status) -> None:
        self._matched[topic] = int(status.current_count)

    def _on_message(self, topic: str, raw: bytes, info) -> None:
        if self._sim_time or not info or not info.get('received_timestamp'):
            stamp = self.get_clock().now().nanoseconds
        else:
            stamp = int(info['received_timestamp'])
        self.sink.put(topic, raw, stamp)

    def publish_diagnostics(self) -> None:
        """Per-topic counts, the current file and the free disk space."""
        snap = self.sink.snapshot()
        values = {'output': str(self.output), 'current_file': self.sink.current_file(),
                  'free_mb': free_mb(self.output), 'received': snap['received'],
                  'written': snap['written'], 'flushed': snap['flushed'],
                  'queued': snap['received'] - snap['written']}
        for name, counts in snap['topics'].items():
            values[f'{name} messages'] = counts.messages
            values[f'{name} bytes'] = counts.bytes
        for name, matched in self._matched.items():
            values[f'{name} publishers'] = matched
        error = snap['error']
        self._diag_pub.publish(diagnostic_array(
            self.get_clock().now().to_msg(), 'recorder', 'error' if error else 'ok',
            error or f'recording {len(snap["topics"])} topics', str(self.output), values))

    def stop(self) -> None:
        """Write what is queued, close the bag and say what it holds (called by spin_node)."""
        self.sink.close()
        print(f'recorder: closed {self.sink.summary()}', file=sys.stderr, flush=True)


def main(args=None) -> int:
    """Console script ``recorder``: record until SIGINT / SIGTERM (exit 0)."""
    return spin_node('recorder', RecorderNode, (EdgefbgError, OSError), args)


if __name__ == '__main__':
    sys.exit(main())
