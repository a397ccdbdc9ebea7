"""Player node: publishes a bag's messages with their recorded timing.

``ros2 run edgefbg_ros player --ros-args -p bag:=BAG [-p rate:=2.0 -p loop:=true ...]``.
Messages go out as the CDR bytes stored in the bag (rclpy's ``Publisher.publish`` takes
``bytes`` and sends them with ``publish_raw``), so nothing is deserialized on the way.
Publishers offer the QoS :func:`edgefbg_ros.data.bag.qos.player_qos` derives from what the bag
recorded (transient local kept for ``/fbg/wavelengths``, so a subscriber that starts late
still gets the axis). The fiber's topics play in the player's namespace (docs/design.md §3:
with ``-r __ns:=/left`` a bag's ``/fbg/spectra`` goes out on ``/left/fbg/spectra``), any
other topic under its stored name, a ``remap`` entry's topic where it says. Timing follows the
log times divided by ``rate`` (:func:`edgefbg_ros.data.bag.play.schedule`); ``start_offset``
skips the first seconds but still sends the last message of each latched topic before the
offset. ``clock`` > 0 publishes ``/clock`` (rosgraph_msgs/Clock) at that rate with the bag's
time, for ``use_sim_time``. A damaged bag (truncated file, torn summary) plays its complete
chunks, with a warning.
``wait_for_subscribers`` / ``wait_for_topics`` count the readers the player's writers matched;
with ``wait_for_matched`` only those that also say, in ``/diagnostics``, that their reader
matched the player (DDS matches the two ends separately), so the first message is not lost
to a reader that matches late.

Exit 0 when played or on SIGINT/SIGTERM; 2 for a bad parameter or an unreadable bag; 1 when
the subscribers asked for never came or a corrupt chunk is met while playing. For
deterministic offline evaluation read the bag in code instead (``edgefbg evaluate``): ROS
transport does not promise delivery order or timing (ros2/rosbag2#1254).
"""

from __future__ import annotations

import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from rclpy.qos import QoSProfile
from rosgraph_msgs.msg import Clock

from edgefbg_ros.contract import TOPIC_DIAGNOSTICS, node_topic
from edgefbg_ros.data.bag.play import PlayerConfig, open_source, schedule
from edgefbg_ros.data.bag.qos import player_qos
from edgefbg_ros.errors import BagError, ConfigError, EdgefbgError
from edgefbg_ros.nodes.common import declare_config, run_node, take_pending
from edgefbg_ros.nodes.raw_topics import message_class, rclpy_qos


class SubscribersMissing(RuntimeError):
    """The subscribers the player was asked to wait for did not appear in time."""


class PlayerNode(Node):
    """rclpy node that publishes the bag; see the module docstring."""

    def __init__(self, *, node_name: str = 'player', **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = declare_config(self, PlayerConfig)
        self.stopping = threading.Event()
        self.source = open_source(self.config.bag)
        topics = self.source.topics
        if self.source.damage:
            n = sum(t.message_count for t in topics.values())
            self.get_logger().warning(f'{self.source.damage}; playing its complete chunks '
                                      f'({n} messages)')
        wanted = set(self.config.topics) or set(topics)
        missing = wanted - set(topics)
        if missing:
            raise ConfigError(f'topics {sorted(missing)} are not in {self.config.bag} '
                              f'(it has {sorted(topics)})')
        remaps = self.config.remaps()
        self.latched: set[str] = set()
        self.pubs = {}
        for topic in sorted(wanted):
            info = topics[topic]
            cls = message_class(info.msgtype)
            if cls is None and self.config.topics:
                raise BagError(f'cannot play {topic}: message type {info.msgtype} is not '
                               'installed')
            if cls is None:
                self.get_logger().warning(f'skipping {topic}: message type {info.msgtype} '
                                          'is not installed')
                continue
            qos = player_qos(topic, info.offered_qos, self.config.qos_depth)
            if qos.latched:
                self.latched.add(topic)
            self.pubs[topic] = self.create_publisher(cls, remaps.get(topic, node_topic(topic)),
                                                     rclpy_qos(qos))
        self.topics = sorted(self.pubs)
        if not self.topics:
            raise BagError(f'{self.config.bag} has no topic that can be played')
        unknown = set(self.config.waits()) - set(self.pubs)
        if unknown:
            raise ConfigError(f'wait_for_topics names {sorted(unknown)}, which are not '
                              f'played (playing {sorted(self.pubs)})')
        self.clock_pub = (self.create_publisher(Clock, '/clock', 10)
                          if self.config.clock > 0 else None)
        self.reports: dict[tuple[str, str, str], int] = {}
        """``(topic, status name, hardware id)``: publishers that reader says it matched."""
        self._reports_sub = (self.create_subscription(
            DiagnosticArray, TOPIC_DIAGNOSTICS, lambda _msg: None, QoSProfile(depth=100))
            if self.config.wait_for_matched else None)
        self.played = 0

    def ready(self, topic: str) -> int:
        """The subscribers of ``topic``'s publisher that count for the waits.

        Those its writer has matched; with ``wait_for_matched`` (volatile topics), no more
        than the readers whose latest ``TOPIC publishers`` report counts every publisher the
        graph has on the topic, the player's among them.
        """
        pub = self.pubs[topic]
        matched = pub.get_subscription_count()
        if self._reports_sub is None or topic in self.latched:
            return matched
        publishers = self.count_publishers(pub.topic_name)
        said = sum(1 for (name, _, _), n in self.reports.items()
                   if name == pub.topic_name and n >= publishers)
        return min(matched, said)

    def _take_reports(self) -> None:
        for msg in take_pending(self._reports_sub, 1000):
            for status in msg.status:
                for kv in status.values:
                    topic, sep, rest = kv.key.rpartition(' publishers')
                    if sep and not rest and kv.value.isdigit():
                        self.reports[(topic, status.name, status.hardware_id)] = int(kv.value)

    def wait_for_subscribers(self) -> None:
        """Block until every publisher has the subscribers asked for (see :meth:`ready`)."""
        need = {t: self.config.wait_for_subscribers for t in self.pubs}
        need.update(self.config.waits())
        deadline = time.monotonic() + self.config.wait_timeout
        while not self.stopping.is_set():
            if self._reports_sub is not None:
                self._take_reports()
            short = [self.pubs[t].topic_name for t, n in need.items() if self.ready(t) < n]
            if not short:
                return
            if time.monotonic() > deadline:
                what = ', readers that report having matched' if self._reports_sub else ''
                raise SubscribersMissing(
                    f'too few subscribers{what} on {short} after {self.config.wait_timeout} s '
                    '(wait_for_subscribers, wait_for_topics'
                    f'{", wait_for_matched" if what else ""})')
            self.stopping.wait(0.01)

    def publish_clock(self, bag_ns: int) -> None:
        """``/clock`` at bag time ``bag_ns``."""
        msg = Clock()
        msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 10**9)
        self.clock_pub.publish(msg)

    def play_once(self) -> None:
        """One pass over the bag with its recorded timing (ends early when stopping)."""
        cfg = self.config
        plan = schedule(self.source.messages(self.topics), rate=cfg.rate,
                        start_offset_s=cfg.start_offset, latched=frozenset(self.latched))
        wall0 = time.monotonic()
        clock_period = 1.0 / cfg.clock if cfg.clock > 0 else None
        next_clock = 0.0
        bag0 = None
        for item in plan:
            if bag0 is None:
                bag0 = item.clock_ns
            while True:
                if self.stopping.is_set():
                    return
                now = time.monotonic() - wall0
                if clock_period is not None and now >= next_clock:
                    self.publish_clock(bag0 + now * cfg.rate * 1e9)
                    next_clock += clock_period
                    continue
                if now >= item.due_s:
                    break
                wake = item.due_s if clock_period is None else min(item.due_s, next_clock)
                self.stopping.wait(min(wake - now, 0.1))
            self.pubs[item.topic].publish(item.data)
            self.played += 1

    def play(self) -> None:
        """Wait for subscribers, play (looping if asked), make sure the last is delivered."""
        self.wait_for_subscribers()
        if self.config.delay > 0:
            self.stopping.wait(self.config.delay)
        self.get_logger().info(f'playing {self.config.bag}: {", ".join(self.topics)}')
        while not self.stopping.is_set():
            self.play_once()
            if not self.config.loop:
                break
        if not self.stopping.is_set():
            for pub in self.pubs.values():
                pub.wait_for_all_acked(Duration(seconds=5.0))
        print(f'player: played {self.played} messages from {self.config.bag}',
              file=sys.stderr, flush=True)


def _play(node: PlayerNode, stop: threading.Event) -> int:
    node.stopping = stop
    try:
        node.play()
    except (SubscribersMissing, EdgefbgError) as exc:  # BagError: damage while playing
        print(f'player: error: {exc}', file=sys.stderr)
        return 1
    return 0


def main(args=None) -> int:
    """Console script ``player``: play the bag, then exit (or loop until SIGINT/SIGTERM).

    :func:`edgefbg_ros.nodes.common.run_node`: a signal sets the node's ``stopping`` event,
    the loop ends, the node is destroyed and only then rclpy is shut down; a bag that cannot
    be opened is refused with exit 2 (a ``BagError``, like every bad input an ``EdgefbgError``).
    """
    return run_node('player', PlayerNode, (EdgefbgError, OSError), _play, args)


if __name__ == '__main__':
    sys.exit(main())
