"""Player node: publishes a bag's messages with their recorded timing.

``ros2 run edgefbg_ros player --ros-args -p bag:=BAG [-p rate:=2.0 -p loop:=true ...]``.
Messages go out as the CDR bytes stored in the bag (rclpy's ``Publisher.publish`` takes
``bytes`` and sends them with ``publish_raw``), so nothing is deserialized on the way.
Publishers offer the QoS the bag's metadata recorded for each topic (transient local kept for
``/fbg/wavelengths``, so a subscriber that starts late still gets the axis); a bare ``.mcap``
without QoS falls back to DESIGN §3. Timing follows the log times divided by ``rate``;
``start_offset`` skips the first seconds but still sends the last message of each latched
topic before the offset, as a latched topic would have held it. ``clock`` > 0 publishes
``/clock`` (rosgraph_msgs/Clock) at that rate with the bag's time, for ``use_sim_time``.

For deterministic offline evaluation read the bag in code instead (``edgefbg evaluate``):
ROS transport does not promise delivery order or timing (ros2/rosbag2#1254).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field

from edgefbg_ros.contract import TOPIC_WAVELENGTHS
from edgefbg_ros.nodes.common import param_doc as _doc


@dataclass
class PlayerConfig:
    """Parameters of the player node (``config/player.yaml`` holds the same defaults)."""

    bag: str = field(default='', metadata=_doc(
        'Bag directory (rosbag2 layout) or a bare ``.mcap`` file.'))
    rate: float = field(default=1.0, metadata=_doc(
        'Playback speed factor: 2.0 plays twice as fast.'))
    loop: bool = field(default=False, metadata=_doc(
        'Start over at the end, until stopped.'))
    start_offset: float = field(default=0.0, metadata=_doc(
        'Seconds of the bag to skip at the start.'))
    topics: list[str] = field(default_factory=list, metadata=_doc(
        'Topics to play; empty = all.'))
    remap: list[str] = field(default_factory=list, metadata=_doc(
        '``FROM:=TO`` topic renamings, e.g. ``/fbg/spectra:=/replay/spectra``.'))
    clock: float = field(default=0.0, metadata=_doc(
        'Publish ``/clock`` at this rate in Hz (0 = off).'))
    wait_for_subscribers: int = field(default=0, metadata=_doc(
        'Before playing, wait until every publisher has this many subscribers.'))
    wait_for_topics: list[str] = field(default_factory=list, metadata=_doc(
        '``TOPIC:=N`` subscriber counts to wait for per (bag) topic, e.g. ``/fbg/spectra:=2`` '
        'for an inference node and a recorder.'))
    wait_timeout: float = field(default=30.0, metadata=_doc(
        'Seconds to wait for subscribers before giving up with an error.'))
    qos_depth: int = field(default=100, metadata=_doc(
        'History depth of volatile publishers (reliable readers that lag get this much slack).'))

    def __post_init__(self) -> None:
        """Reject settings that cannot work, naming the parameter."""
        self.topics = [str(t) for t in self.topics or [] if t]
        self.remap = [str(t) for t in self.remap or [] if t]
        self.wait_for_topics = [str(t) for t in self.wait_for_topics or [] if t]
        if not self.bag:
            raise ValueError('parameter bag is required (a bag directory or .mcap file)')
        if not self.rate > 0:
            raise ValueError(f'rate must be > 0, got {self.rate}')
        for name in ('start_offset', 'clock', 'wait_for_subscribers', 'wait_timeout'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        if self.qos_depth < 1:
            raise ValueError(f'qos_depth must be >= 1, got {self.qos_depth}')
        self.remaps()
        self.waits()

    def remaps(self) -> dict[str, str]:
        """``remap`` as a dict; a malformed entry is an error."""
        return dict(_pairs(self.remap, 'remap', 'FROM:=TO'))

    def waits(self) -> dict[str, int]:
        """Subscribers to wait for per bag topic: ``wait_for_topics`` over the common count."""
        out = {}
        for topic, count in _pairs(self.wait_for_topics, 'wait_for_topics', 'TOPIC:=N'):
            if not count.isdigit():
                raise ValueError(f'wait_for_topics entry {topic}:={count}: N must be an '
                                 'integer >= 0')
            out[topic] = int(count)
        return out


def _pairs(items: list[str], name: str, form: str) -> list[tuple[str, str]]:
    out = []
    for item in items:
        left, sep, right = item.partition(':=')
        if not sep or not left or not right:
            raise ValueError(f'{name} entry {item!r} is not {form}')
        out.append((left, right))
    return out


@dataclass(frozen=True)
class Timed:
    """A message and when to publish it, in seconds after playback started."""

    due_s: float
    topic: str
    log_time_ns: int
    data: bytes
    clock_ns: int
    """Bag time at which it is due (the offset start for latched messages held before it)."""


def schedule(messages: Iterable[tuple[str, str, int, bytes]], *, rate: float = 1.0,
             start_offset_s: float = 0.0, latched: frozenset[str] = frozenset()
             ) -> Iterator[Timed]:
    """Publication times for log-time-ordered ``(topic, msgtype, log_time_ns, data)``.

    The first message (after ``start_offset_s``) is due at 0; later ones at their log-time
    distance divided by ``rate``. The last message of each ``latched`` topic before the
    offset is due at 0 as well.
    """
    start = None
    held: dict[str, tuple[int, bytes]] = {}
    offset_ns = int(round(start_offset_s * 1e9))
    first = None
    for topic, _, log_time, data in messages:
        if first is None:
            first = log_time
        if start is None:
            if log_time < first + offset_ns:
                if topic in latched:
                    held[topic] = (log_time, data)
                continue
            start = log_time
            for t, (lt, d) in held.items():
                yield Timed(0.0, t, lt, d, start)
        yield Timed(max(0.0, (log_time - start) / 1e9 / rate), topic, log_time, data,
                    max(log_time, start))


def main(args=None) -> int:
    """Entry point of ``ros2 run edgefbg_ros player``: play the bag, then exit (or loop)."""
    import rclpy
    from rclpy.executors import ExternalShutdownException

    rclpy.init(args=args)
    node = None
    try:
        node = _make_node_class()()
        return node.play()
    except (KeyboardInterrupt, ExternalShutdownException):
        return 0
    except (OSError, ValueError) as exc:
        print(f'player: error: {exc}', file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()


def _make_node_class():
    import rclpy
    from rclpy.node import Node
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from edgefbg_ros.data.bag_reader import bag_topics, read_messages
    from edgefbg_ros.nodes.common import declare_config
    from edgefbg_ros.nodes.recorder import message_class

    def publisher_qos(topic: str, offered: list[dict], depth: int) -> QoSProfile:
        """Reliable unless every recorded publisher was best effort; latched if any was."""
        if not offered:
            latched = topic == TOPIC_WAVELENGTHS
            best_effort = False
        else:
            latched = any(q.get('durability') == 'transient_local' for q in offered)
            best_effort = all(q.get('reliability') == 'best_effort' for q in offered)
        return QoSProfile(
            history=HistoryPolicy.KEEP_LAST, depth=1 if latched else depth,
            reliability=ReliabilityPolicy.BEST_EFFORT if best_effort
            else ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
            else DurabilityPolicy.VOLATILE)

    class PlayerNode(Node):
        """rclpy node that publishes the bag; see the module docstring."""

        def __init__(self) -> None:
            super().__init__('player')
            self.config = declare_config(self, PlayerConfig)
            remaps = self.config.remaps()
            topics = bag_topics(self.config.bag)
            wanted = set(self.config.topics) or set(topics)
            missing = wanted - set(topics)
            if missing:
                raise ValueError(f'topics {sorted(missing)} are not in {self.config.bag} '
                                 f'(it has {sorted(topics)})')
            self.latched: set[str] = set()
            self.pubs = {}
            for topic in sorted(wanted):
                info = topics[topic]
                cls = message_class(info.msgtype)
                if cls is None and self.config.topics:
                    raise ValueError(f'cannot play {topic}: message type {info.msgtype} is not '
                                     'installed')
                if cls is None:
                    self.get_logger().warning(f'skipping {topic}: message type {info.msgtype} '
                                              'is not installed')
                    continue
                qos = publisher_qos(topic, info.offered_qos, self.config.qos_depth)
                if qos.durability == DurabilityPolicy.TRANSIENT_LOCAL:
                    self.latched.add(topic)
                self.pubs[topic] = self.create_publisher(cls, remaps.get(topic, topic), qos)
            self.topics = sorted(self.pubs)
            if not self.topics:
                raise ValueError(f'{self.config.bag} has no topic that can be played')
            self.clock_pub = self.create_publisher(Clock, '/clock', 10) \
                if self.config.clock > 0 else None
            self.played = 0

        def wait_for_subscribers(self) -> None:
            """Block until every publisher has the subscribers asked for."""
            need = {t: self.config.wait_for_subscribers for t in self.pubs}
            need.update(self.config.waits())
            unknown = set(need) - set(self.pubs)
            if unknown:
                raise ValueError(f'wait_for_topics names {sorted(unknown)}, which are not '
                                 f'played (playing {sorted(self.pubs)})')
            deadline = time.monotonic() + self.config.wait_timeout
            while True:
                short = [self.pubs[t].topic_name for t, n in need.items()
                         if self.pubs[t].get_subscription_count() < n]
                if not short:
                    return
                if time.monotonic() > deadline:
                    raise ValueError(f'too few subscribers on {short} after '
                                     f'{self.config.wait_timeout} s (wait_for_subscribers, '
                                     'wait_for_topics)')
                time.sleep(0.01)

        def publish_clock(self, bag_ns: int) -> None:
            msg = Clock()
            msg.clock.sec, msg.clock.nanosec = divmod(int(bag_ns), 10**9)
            self.clock_pub.publish(msg)

        def play_once(self) -> None:
            """One pass over the bag with its recorded timing."""
            cfg = self.config
            plan = schedule(read_messages(cfg.bag, topics=self.topics), rate=cfg.rate,
                            start_offset_s=cfg.start_offset, latched=frozenset(self.latched))
            wall0 = time.monotonic()
            clock_period = 1.0 / cfg.clock if cfg.clock > 0 else None
            next_clock = 0.0
            bag0 = None
            for item in plan:
                if bag0 is None:
                    bag0 = item.clock_ns
                while True:
                    if not rclpy.ok():
                        raise KeyboardInterrupt
                    now = time.monotonic() - wall0
                    if clock_period is not None and now >= next_clock:
                        self.publish_clock(bag0 + now * cfg.rate * 1e9)
                        next_clock += clock_period
                        continue
                    if now >= item.due_s:
                        break
                    wake = item.due_s if clock_period is None else min(item.due_s, next_clock)
                    time.sleep(min(wake - now, 0.1))
                self.pubs[item.topic].publish(item.data)
                self.played += 1

        def play(self) -> int:
            """Wait for subscribers, play (looping if asked), make sure the last is delivered."""
            self.wait_for_subscribers()
            self.get_logger().info(f'playing {self.config.bag}: {", ".join(self.topics)}')
            while True:
                self.play_once()
                if not self.config.loop or not rclpy.ok():
                    break
            for pub in self.pubs.values():
                pub.wait_for_all_acked(rclpy.duration.Duration(seconds=5.0))
            print(f'player: played {self.played} messages from {self.config.bag}',
                  file=sys.stderr, flush=True)
            return 0

    return PlayerNode


if __name__ == '__main__':
    sys.exit(main())
