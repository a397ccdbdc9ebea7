"""The recorder's ROS-free core: its configuration, the bag it opens, the writer thread.

The recorder node (:mod:`edgefbg_ros.nodes.recorder`) only subscribes and hands
``(topic, CDR bytes, receive time)`` to a :class:`BagSink`; everything that touches the disk
is here. Why it never drops what it received: ``put`` appends to an unbounded queue and a
thread of its own owns the :class:`~edgefbg_ros.data.bag.writer.BagWriter` (compression,
splitting, disk I/O), so a slow disk or a zstd chunk never stalls the executor. The thread
flushes a complete MCAP chunk every ``flush_period`` seconds and counts what it flushed
(``flushed``: messages that a ``kill -9`` cannot take away; ``edgefbg bag repair`` recovers
them). Before each flush it checks the free space: below ``min_free_mb`` it stops and closes
the bag while there is still room for its index, so a full disk leaves a readable bag.
"""

from __future__ import annotations

import dataclasses
import datetime
import queue
import re
import shutil
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

from edgefbg_ros.contract import TOPIC_TIP, TOPIC_TYPES, node_topic
from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.writer import COMPRESSIONS, BagWriter
from edgefbg_ros.data.dataset.session_bags import custom_data
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.params import check_fields, doc

DEFAULT_TOPICS = (*TOPIC_TYPES, TOPIC_TIP)
"""docs/design.md §3: spectra, wavelengths, shape, path, mocap markers, diagnostics, and the
tip with its covariance where the model has a sigma (the names bags store;
:meth:`RecorderConfig.bag_names` says what is subscribed to)."""
UNKNOWN_ID = -1
"""``session``/``setup``/``sensor`` value that leaves the id out of the bag's metadata."""


@dataclass
class RecorderConfig:
    """Parameters of the recorder node (``config/recorder.yaml`` holds the same defaults)."""

    output: str = field(default='', metadata=doc(
        "Bag directory to create (its parent must exist); '' = ``edgefbg_YYYY_MM_DD-HH_MM_SS`` "
        'in the working directory.'))
    topics: list[str] = field(default_factory=lambda: list(DEFAULT_TOPICS), metadata=doc(
        'Topics recorded, by the name the bag stores: the fiber\'s topics (``/fbg/spectra``, '
        '``/mocap/markers``, ...) and relative names are taken in the recorder\'s namespace '
        '(``/left/fbg/spectra`` is stored as ``/fbg/spectra``); other absolute names as they '
        'are.'))
    regex: str = field(default='', metadata=doc(
        'Also record every topic whose full name matches this regular expression (stored '
        'under that name).'))
    compression: str = field(default='zstd', metadata=doc(
        'MCAP chunk compression.', choices=COMPRESSIONS))
    max_bag_size: int = field(default=0, metadata=doc(
        'Split to a new ``.mcap`` file after this many bytes (0 = never).', ge=0))
    max_bag_duration: float = field(default=0.0, metadata=doc(
        'Split to a new ``.mcap`` file after this many seconds of log time (0 = never).', ge=0))
    rescan_period: float = field(default=0.5, metadata=doc(
        'Seconds between graph scans for new topics and their types.', gt=0))
    flush_period: float = field(default=0.25, metadata=doc(
        'Seconds between chunk flushes: about the most a ``kill -9`` can lose.', gt=0))
    diagnostics_period: float = field(default=1.0, metadata=doc(
        'Seconds between ``/diagnostics`` messages.', gt=0))
    min_free_mb: float = field(default=64.0, metadata=doc(
        'Stop cleanly (bag closed and readable) when free disk space falls below this many '
        'MiB; checked at start and before every flush.', ge=0))
    qos_depth: int = field(default=1000, metadata=doc(
        'Reader history depth per subscription: room for bursts while the executor is busy.',
        ge=1))
    session: int = field(default=UNKNOWN_ID, metadata=doc(
        'Recording id written to the bag (custom_data edgefbg.session); -1 = leave it to '
        '``dataset build`` (numbered after the known ones).', ge=UNKNOWN_ID))
    setup: int = field(default=UNKNOWN_ID, metadata=doc(
        'Setup id (a lab day: routing, connectors) written to the bag; -1 = unknown (0).',
        ge=UNKNOWN_ID))
    sensor: int = field(default=UNKNOWN_ID, metadata=doc(
        'Sensor id (the physical fiber) written to the bag; -1 = unknown (0).', ge=UNKNOWN_ID))

    def __post_init__(self) -> None:
        """Reject settings that cannot work, naming the parameter (the regex must compile)."""
        self.topics = [str(t) for t in self.topics or [] if t]
        check_fields(self)
        if self.regex:
            try:
                re.compile(self.regex)
            except re.error as exc:
                raise ParameterError(f"parameter 'regex' {self.regex!r} is not a regular "
                                     f'expression: {exc}') from None

    def bag_names(self, resolve: Callable[[str], str]) -> dict[str, str]:
        """``{name subscribed to: name in the bag}`` of the ``topics`` list.

        ``resolve`` is the node's ``resolve_topic_name`` (namespace and remappings). A topic of
        the fiber (:func:`~edgefbg_ros.contract.node_topic`) or a relative name is the
        namespace's and is stored under its root-namespace name, so a fiber recorded in
        ``/left`` makes the same bag as one recorded in the root (docs/design.md §6); another
        absolute name is stored as given, a private ``~/`` one as it resolves.
        """
        out = {}
        for entry in self.topics:
            name = node_topic(entry)
            try:
                full = resolve(name)
            except Exception as exc:  # rclpy's InvalidTopicNameException, RCLError
                raise ParameterError(f"parameter 'topics' entry {entry!r} is not a topic "
                                     f'name: {exc}') from None
            out[full] = full if name.startswith('~') else '/' + name.lstrip('/')
        return out

    def stored_name(self, topic: str, names: dict[str, str]) -> str | None:
        """The bag's name for the live ``topic`` (None: not selected by the list or regex).

        ``names``: :meth:`bag_names`.
        """
        if topic in names:
            return names[topic]
        return topic if self.regex and re.fullmatch(self.regex, topic) else None

    def ids(self) -> dict[str, str]:
        """The bag's ``custom_data``: the ids that were given."""
        return custom_data(**{k: v if v != UNKNOWN_ID else None for k, v in
                              (('session', self.session), ('setup', self.setup),
                               ('sensor', self.sensor))})


def default_output(now: datetime.datetime | None = None) -> Path:
    """A fresh bag directory named after the local time, as ``ros2 bag record`` does."""
    now = now or datetime.datetime.now()
    return Path.cwd() / now.strftime('edgefbg_%Y_%m_%d-%H_%M_%S')


def free_mb(path: Path) -> float:
    """Free space in MiB on the file system holding ``path``."""
    return shutil.disk_usage(path).free / 2**20


def open_bag(config: RecorderConfig) -> BagWriter:
    """The bag the recorder writes; :class:`BagError` naming the problem when it cannot.

    A missing parent directory is refused rather than created: a mistyped path or an
    unmounted disk should not silently become a new directory tree elsewhere.
    """
    output = Path(config.output) if config.output else default_output()
    output = output.expanduser().absolute()
    if not output.parent.is_dir():
        raise BagError(f'output {output}: parent directory {output.parent} does not exist '
                       '(create it first)')
    free = free_mb(output.parent)
    if free < config.min_free_mb:
        raise BagError(f'output {output}: only {free:.1f} MiB free, below min_free_mb='
                       f'{config.min_free_mb:g}')
    return BagWriter(output, compression=config.compression, max_bag_bytes=config.max_bag_size,
                     max_bag_duration_s=config.max_bag_duration, custom_data=config.ids())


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
    A write error (disk full, I/O error) or free space below ``min_free_mb`` stops the sink:
    ``error`` says what happened and ``on_error`` is called once, from the writer thread.
    """

    _STOP = object()

    def __init__(self, writer: BagWriter, *, flush_period: float = 0.25,
                 min_free_mb: float = 0.0, on_error: Callable[[str], None] | None = None):
        self._writer = writer
        self._flush_period = flush_period
        self._min_free_mb = min_free_mb
        self._on_error = on_error
        self._queue: queue.SimpleQueue = queue.SimpleQueue()
        self._lock = threading.Lock()
        self.topics: dict[str, TopicCounts] = {}
        self.received = 0
        self.written = 0
        self.flushed = 0
        self.error: str | None = None
        self._write_failed = False
        self._thread = threading.Thread(target=self._run, name='bag-writer', daemon=True)
        self._thread.start()

    @property
    def path(self) -> Path:
        """The bag directory."""
        return self._writer.path

    def add_topic(self, name: str, msgtype: str, offered_qos: str) -> None:
        """Declare a topic; its messages may be put right after this call."""
        self._queue.put(('topic', name, msgtype, offered_qos))

    def put(self, topic: str, raw: bytes, log_time_ns: int) -> None:
        """Queue one message for writing (called from subscription callbacks)."""
        self.received += 1
        self._queue.put((topic, raw, log_time_ns))

    def snapshot(self) -> dict:
        """Counters for diagnostics, consistent with each other."""
        with self._lock:
            return {'received': self.received, 'written': self.written,
                    'flushed': self.flushed, 'error': self.error,
                    'topics': {k: dataclasses.replace(v) for k, v in self.topics.items()}}

    def summary(self) -> str:
        """One line: what the bag holds, and what of it is safely on disk."""
        snap = self.snapshot()
        per_topic = ', '.join(f'{k}: {v.messages}' for k, v in snap['topics'].items())
        return (f'{self.path}: {snap["written"]} of {snap["received"]} received messages '
                f'written, {snap["flushed"]} in complete chunks ({per_topic})')

    def close(self, timeout: float | None = None) -> None:
        """Write everything queued, close the bag (``metadata.yaml``) and join the thread.

        Safe to call again: a closed sink just returns.
        """
        self._queue.put(self._STOP)
        self._thread.join(timeout)

    def _fail(self, what: str, exc: BaseException | str, hint: str = '') -> None:
        """Keep the first error; a later one (closing after it) is appended.

        A :class:`BagError` already names the file, an ``OSError`` gets ``what`` in front.
        """
        with self._lock:
            text = (str(exc) if isinstance(exc, (ValueError, str)) else f'{what}: {exc}') + hint
            first = self.error is None
            self.error = text if first else f'{self.error}; then {text}'
        if first and self._on_error is not None:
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
            self._write_failed = True
            self._fail(f'writing {self.current_file()}', exc)
            return
        with self._lock:
            counts = self.topics[topic]
            counts.messages += 1
            counts.bytes += len(raw)
            self.written += 1

    def _flush(self) -> None:
        if self._min_free_mb:
            free = free_mb(self.path)
            if free < self._min_free_mb:
                self._fail('', f'disk almost full: {free:.2f} MiB free on {self.path}, below '
                               f'min_free_mb={self._min_free_mb:g}; stopped and closed the bag')
                return
        written = self.written
        try:
            self._writer.flush()
        except (OSError, ValueError) as exc:
            self._write_failed = True
            self._fail(f'flushing {self.current_file()}', exc)
            return
        with self._lock:
            self.flushed = written

    def _finish(self) -> None:
        path = self.current_file()
        try:
            self._writer.close()
        except (OSError, ValueError) as exc:
            self._fail(f'closing {path}', exc, f'; the bag has no valid index: `edgefbg bag '
                       f'repair {self.path}` recovers its complete chunks')
            return
        with self._lock:
            if not self._write_failed:
                self.flushed = self.written

    def current_file(self) -> str:
        """The ``.mcap`` file being written ('' once closed)."""
        return str(self._writer.current_file or '')
