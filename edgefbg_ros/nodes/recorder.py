"""Recorder node: subscribes raw to the sensor's topics and writes a rosbag2 MCAP bag.

``ros2 run edgefbg_ros recorder --ros-args -p output:=BAG`` (or the ``recorder`` console
script). Messages are taken from DDS as CDR bytes (``raw=True``) and written unchanged, with
the reception time as MCAP log time and the header stamp inside the message (DESIGN §6).

Why it never drops what it received: the subscription callback only appends
``(topic, bytes, t)`` to an unbounded queue; a writer thread owns the :class:`BagWriter`
(compression, splitting, disk I/O), so a slow disk or a zstd chunk never stalls the executor.
Subscriptions are reliable with a deep reader history, with the durability the publishers
offer (transient local for ``/fbg/wavelengths``, so the latched axis is not missed when the
recorder starts second). The writer thread flushes a complete MCAP chunk every
``flush_period`` seconds and counts what it flushed; after ``kill -9``, ``edgefbg bag repair``
recovers at least that many messages (the count is in the diagnostics and the log).
SIGINT and SIGTERM drain the queue and close the bag (``metadata.yaml``).
"""

from __future__ import annotations

import dataclasses
import datetime
import queue
import re
import shutil
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

from edgefbg_ros.contract import TOPIC_TYPES
from edgefbg_ros.nodes.common import param_doc as _doc

DEFAULT_TOPICS = tuple(TOPIC_TYPES)
"""DESIGN §3: spectra, wavelengths, shape, path, mocap markers, diagnostics."""
COMPRESSIONS = ('zstd', 'lz4', 'none')


@dataclass
class RecorderConfig:
    """Parameters of the recorder node (``config/recorder.yaml`` holds the same defaults)."""

    output: str = field(default='', metadata=_doc(
        "Bag directory to create; '' = ``edgefbg_YYYY_MM_DD-HH_MM_SS`` in the working directory."))
    topics: list[str] = field(default_factory=lambda: list(DEFAULT_TOPICS), metadata=_doc(
        'Topics recorded by exact name.'))
    regex: str = field(default='', metadata=_doc(
        'Also record every topic whose full name matches this regular expression.'))
    compression: str = field(default='zstd', metadata=_doc(
        'MCAP chunk compression: zstd, lz4 or none.'))
    max_bag_size: int = field(default=0, metadata=_doc(
        'Split to a new ``.mcap`` file after this many bytes (0 = never).'))
    max_bag_duration: float = field(default=0.0, metadata=_doc(
        'Split to a new ``.mcap`` file after this many seconds of log time (0 = never).'))
    rescan_period: float = field(default=0.5, metadata=_doc(
        'Seconds between graph scans for new topics and their types.'))
    flush_period: float = field(default=0.25, metadata=_doc(
        'Seconds between chunk flushes: about the most a ``kill -9`` can lose.'))
    diagnostics_period: float = field(default=1.0, metadata=_doc(
        'Seconds between ``/diagnostics`` messages.'))
    min_free_mb: float = field(default=64.0, metadata=_doc(
        'Stop cleanly (bag closed) when free disk space falls below this many MiB.'))
    qos_depth: int = field(default=1000, metadata=_doc(
        'Reader history depth per subscription: room for bursts while the executor is busy.'))

    def __post_init__(self) -> None:
        """Reject settings that cannot work, naming the parameter."""
        self.topics = [str(t) for t in self.topics or [] if t]
        if self.compression not in COMPRESSIONS:
            raise ValueError(f'compression must be one of {COMPRESSIONS}, got '
                             f'{self.compression!r}')
        if self.regex:
            try:
                re.compile(self.regex)
            except re.error as exc:
                raise ValueError(f'regex {self.regex!r} is not a regular expression: '
                                 f'{exc}') from None
        for name in ('max_bag_size', 'max_bag_duration', 'min_free_mb'):
            if getattr(self, name) < 0:
                raise ValueError(f'{name} must be >= 0, got {getattr(self, name)}')
        for name in ('rescan_period', 'flush_period', 'diagnostics_period'):
            if getattr(self, name) <= 0:
                raise ValueError(f'{name} must be > 0, got {getattr(self, name)}')
        if self.qos_depth < 1:
            raise ValueError(f'qos_depth must be >= 1, got {self.qos_depth}')

    def wants(self, topic: str) -> bool:
        """Whether ``topic`` is selected by the list or the regex."""
        return topic in self.topics or bool(self.regex and re.fullmatch(self.regex, topic))


def default_output(now: datetime.datetime | None = None) -> Path:
    """A fresh bag directory named after the local time, as ``ros2 bag record`` does."""
    now = now or datetime.datetime.now()
    return Path.cwd() / now.strftime('edgefbg_%Y_%m_%d-%H_%M_%S')


@dataclass
class TopicCounts:
    """What the writer thread has written for one topic."""

    msgtype: str
    messages: int = 0
    bytes: int = 0


class BagSink:
    """Writes ``(topic, raw, log_time_ns)`` items to a bag on a thread of its own.

    ``put`` never blocks and never drops (unbounded queue). ``received`` counts what was put,
    ``written`` what the writer accepted, ``flushed`` what is on disk in complete chunks.
    A write error (disk full, I/O error) stops the sink: ``error`` says what happened and
    ``on_error`` is called once, from the writer thread.
    """

    _STOP = object()

    def __init__(self, writer, *, flush_period: float = 0.25, on_error=None) -> None:
        self._writer = writer
        self._flush_period = flush_period
        self._on_error = on_error
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self.topics: dict[str, TopicCounts] = {}
        self.received = 0
        self.written = 0
        self.flushed = 0
        self.error: str | None = None
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    def add_topic(self, name: str, msgtype: str, offered_qos: str) -> None:
        """Declare a topic; its messages may be put right after this call."""
        self._queue.put(('topic', name, msgtype, offered_qos))

    def put(self, topic: str, raw: bytes, log_time_ns: int) -> None:
        """Queue one message for writing (called from subscription callbacks)."""
        self.received += 1
        self._queue.put((topic, raw, log_time_ns))

    @property
    def queued(self) -> int:
        """Messages received but not yet handed to the writer."""
        return self.received - self.written

    def snapshot(self) -> dict:
        """Counters for diagnostics, consistent with each other."""
        with self._lock:
            return {'received': self.received, 'written': self.written,
                    'flushed': self.flushed, 'error': self.error,
                    'topics': {k: dataclasses.replace(v) for k, v in self.topics.items()}}

    def close(self, timeout: float | None = None) -> None:
        """Write everything queued, close the bag (``metadata.yaml``) and join the thread."""
        self._queue.put(self._STOP)
        self._thread.join(timeout)

    def _fail(self, what: str, exc: BaseException, hint: str = '') -> None:
        """Keep the first error; a later one (closing after it) is appended.

        A :class:`BagError` already names the file, an ``OSError`` gets ``what`` in front.
        """
        with self._lock:
            text = (str(exc) if isinstance(exc, ValueError) else f'{what}: {exc}') + hint
            self.error = text if self.error is None else f'{self.error}; then {text}'
        if self._on_error is not None:
            self._on_error(self.error)

    def _run(self) -> None:
        next_flush = time.monotonic() + self._flush_period
        try:
            while True:
                timeout = max(0.0, next_flush - time.monotonic())
                try:
                    item = self._queue.get(timeout=timeout)
                except queue.Empty:
                    item = None
                if item is self._STOP:
                    break
                if item is not None and self.error is None:
                    self._handle(item)
                if time.monotonic() >= next_flush:
                    next_flush = time.monotonic() + self._flush_period
                    if self.error is None:
                        self._flush()
        finally:
            self._finish()

    def _handle(self, item: tuple) -> None:
        try:
            if item[0] == 'topic':
                _, name, msgtype, qos = item
                self._writer.add_topic(name, msgtype, offered_qos=qos)
                with self._lock:
                    self.topics[name] = TopicCounts(msgtype)
                return
            topic, raw, log_time_ns = item
            self._writer.write(topic, raw, log_time_ns)
        except (OSError, ValueError) as exc:  # BagError is a ValueError
            self._fail(f'writing {self.current_file()}', exc)
            return
        with self._lock:
            counts = self.topics[topic]
            counts.messages += 1
            counts.bytes += len(raw)
            self.written += 1

    def _flush(self) -> None:
        written = self.written
        try:
            self._writer.flush()
        except (OSError, ValueError) as exc:
            self._fail(f'flushing {self.current_file()}', exc)
            return
        with self._lock:
            self.flushed = written

    def _finish(self) -> None:
        path = self.current_file()
        try:
            self._writer.close()
        except (OSError, ValueError) as exc:
            bag = getattr(self._writer, 'path', '')
            self._fail(f'closing {path}', exc, f'; the bag has no valid index: `edgefbg bag '
                       f'repair {bag}` recovers its complete chunks')
            return
        with self._lock:
            if self.error is None:
                self.flushed = self.written

    def current_file(self) -> str:
        """The ``.mcap`` file being written ('' before the first one)."""
        return str(getattr(self._writer, 'current_file', '') or '')


def free_mb(path: Path) -> float:
    """Free space in MiB on the file system holding ``path``."""
    return shutil.disk_usage(path).free / 2**20



def offered_qos_yaml(profiles) -> str:
    """rosbag2's ``offered_qos_profiles`` (metadata version 9 spelling) for rclpy profiles."""
    import yaml

    def duration(d) -> dict:
        ns = int(d.nanoseconds)
        return {'sec': ns // 10**9, 'nsec': ns % 10**9}

    items = [{
        'history': p.history.name.lower(),
        'depth': int(p.depth),
        'reliability': p.reliability.name.lower(),
        'durability': p.durability.name.lower(),
        'deadline': duration(p.deadline),
        'lifespan': duration(p.lifespan),
        'liveliness': p.liveliness.name.lower(),
        'liveliness_lease_duration': duration(p.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(p.avoid_ros_namespace_conventions),
    } for p in profiles]
    return yaml.safe_dump(items, sort_keys=False).strip() if items else ''


def subscription_qos(profiles, depth: int):
    """The QoS that receives everything the offered ``profiles`` send (rosbag2's adaptation).

    Reliable unless some publisher is best effort (a reliable reader cannot match it);
    transient local only when every publisher offers it, so late joining still gets the
    latched ``/fbg/wavelengths`` while volatile publishers stay compatible.
    """
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    reliable = all(p.reliability != ReliabilityPolicy.BEST_EFFORT for p in profiles)
    latched = bool(profiles) and all(p.durability == DurabilityPolicy.TRANSIENT_LOCAL
                                     for p in profiles)
    return QoSProfile(
        history=HistoryPolicy.KEEP_LAST, depth=depth,
        reliability=ReliabilityPolicy.RELIABLE if reliable else ReliabilityPolicy.BEST_EFFORT,
        durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name``, or None when it is not installed."""
    import importlib

    pkg, kind, name = (msgtype.split('/') + ['', ''])[:3]
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError, ValueError):
        return None


def _make_node_class():
    from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
    from rclpy.node import Node

    from edgefbg_ros.data.bag_writer import BagWriter
    from edgefbg_ros.nodes.common import declare_config

    class RecorderNode(Node):
        """rclpy node around a :class:`BagSink`; see the module docstring."""

        def __init__(self) -> None:
            super().__init__('recorder')
            self.config = declare_config(self, RecorderConfig)
            self.output = Path(self.config.output) if self.config.output else default_output()
            self.output = self.output.expanduser().absolute()
            self.stop_reason: str | None = None
            self._sim_time = bool(self.get_parameter('use_sim_time').value)
            writer = BagWriter(self.output, compression=self.config.compression,
                               max_bag_bytes=self.config.max_bag_size,
                               max_bag_duration_s=self.config.max_bag_duration)
            self._wake = self.create_guard_condition(lambda: None)
            self.sink = BagSink(writer, flush_period=self.config.flush_period,
                                on_error=self._on_sink_error)
            self._subs: dict[str, object] = {}
            self._skipped: set[str] = set()
            self._diag_pub = self.create_publisher(DiagnosticArray, '/diagnostics', 10)
            self._diag_types = (DiagnosticArray, DiagnosticStatus, KeyValue)
            self.create_timer(self.config.rescan_period, self.scan)
            self.create_timer(self.config.diagnostics_period, self.publish_diagnostics)
            self.get_logger().info(f'recording to {self.output}')
            self.scan()

        def _on_sink_error(self, error: str) -> None:
            self.stop_reason = error
            self._wake.trigger()

        def scan(self) -> None:
            """Subscribe to selected topics that appeared, once their type is known."""
            for topic, msgtypes in self.get_topic_names_and_types():
                if topic in self._subs or topic in self._skipped or not self.config.wants(topic):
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
                offered = [i.qos_profile for i in self.get_publishers_info_by_topic(topic)]
                if not offered:
                    continue
                self.sink.add_topic(topic, msgtypes[0], offered_qos_yaml(offered))
                qos = subscription_qos(offered, self.config.qos_depth)
                self._subs[topic] = self.create_subscription(
                    cls, topic, lambda raw, info, t=topic: self._on_message(t, raw, info),
                    qos, raw=True)
                self.get_logger().info(f'recording {topic} [{msgtypes[0]}] '
                                       f'{qos.reliability.name.lower()} '
                                       f'{qos.durability.name.lower()}')

        def _on_message(self, topic: str, raw: bytes, info) -> None:
            if self._sim_time or not info or not info.get('received_timestamp'):
                stamp = self.get_clock().now().nanoseconds
            else:
                stamp = int(info['received_timestamp'])
            self.sink.put(topic, raw, stamp)

        def publish_diagnostics(self) -> None:
            """Publish per-topic counts, file and free disk; stop before the disk is full."""
            array_t, status_t, kv_t = self._diag_types
            snap = self.sink.snapshot()
            free = free_mb(self.output if self.output.exists() else self.output.parent)
            if free < self.config.min_free_mb and self.stop_reason is None:
                self.stop_reason = (f'disk almost full: {free:.0f} MiB free on '
                                    f'{self.output}, below min_free_mb='
                                    f'{self.config.min_free_mb:g}')
            values = {'output': str(self.output), 'current_file': self.sink.current_file(),
                      'free_mb': f'{free:.1f}', 'received': snap['received'],
                      'written': snap['written'], 'flushed': snap['flushed'],
                      'queued': snap['received'] - snap['written']}
            for name, counts in snap['topics'].items():
                values[f'{name} messages'] = counts.messages
                values[f'{name} bytes'] = counts.bytes
            error = snap['error'] or self.stop_reason
            status = status_t(
                level=status_t.ERROR if error else status_t.OK, name='recorder',
                hardware_id=str(self.output),
                message=error or f'recording {len(snap["topics"])} topics',
                values=[kv_t(key=k, value=str(v)) for k, v in values.items()])
            msg = array_t(status=[status])
            msg.header.stamp = self.get_clock().now().to_msg()
            self._diag_pub.publish(msg)

        def close(self) -> None:
            """Write what is queued, close the bag and log what it holds."""
            self.sink.close()
            snap = self.sink.snapshot()
            per_topic = ', '.join(f'{k}: {v.messages}' for k, v in snap['topics'].items())
            text = (f'closed {self.output}: {snap["written"]} of {snap["received"]} received '
                    f'messages written ({per_topic})')
            print(f'recorder: {text}', file=sys.stderr, flush=True)

    return RecorderNode


def main(args=None) -> int:
    """Entry point of ``ros2 run edgefbg_ros recorder``: record until SIGINT / SIGTERM."""
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor

    rclpy.init(args=args)
    node = None
    try:
        node = _make_node_class()()
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        while rclpy.ok() and node.stop_reason is None:
            executor.spin_once(timeout_sec=0.5)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    except (OSError, ValueError) as exc:
        print(f'recorder: error: {exc}', file=sys.stderr, flush=True)
        return 1
    finally:
        if node is not None:
            node.close()
            node.destroy_node()
        rclpy.try_shutdown()
    reason = node.stop_reason or node.sink.error
    if reason:
        print(f'recorder: error: {reason}', file=sys.stderr, flush=True)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
