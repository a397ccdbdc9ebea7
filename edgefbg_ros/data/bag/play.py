"""The player's ROS-free core: its configuration, what it reads from a bag, and when to send.

The player node (:mod:`edgefbg_ros.nodes.player`) only creates publishers and sends the
stored CDR bytes at the times :func:`schedule` gives. A bag whose files cannot be opened
whole (a truncated file, a torn summary) is not refused: :func:`open_source` falls back to
the complete chunks that :func:`edgefbg_ros.data.bag.repair.scan_mcap` finds, and says so, so
the readable part of a damaged recording still plays.
"""

from __future__ import annotations

import heapq
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.qos import QosError, parse_qos_yaml
from edgefbg_ros.data.bag.reader import (
    BagMessage,
    TopicInfo,
    bag_files,
    bag_topics,
    open_mcap,
    read_messages,
)
from edgefbg_ros.data.bag.repair import mcap_files, scan_mcap
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.params import check_fields, doc


@dataclass
class PlayerConfig:
    """Parameters of the player node (``config/player.yaml`` holds the same defaults)."""

    bag: str = field(default='', metadata=doc(
        'Bag directory (rosbag2 layout) or a bare ``.mcap`` file.'))
    rate: float = field(default=1.0, metadata=doc(
        'Playback speed factor: 2.0 plays twice as fast.', gt=0))
    loop: bool = field(default=False, metadata=doc(
        'Start over at the end, until stopped.'))
    start_offset: float = field(default=0.0, metadata=doc(
        'Seconds of the bag to skip at the start.', ge=0))
    topics: list[str] = field(default_factory=list, metadata=doc(
        'Topics to play; empty = all.'))
    remap: list[str] = field(default_factory=list, metadata=doc(
        '``FROM:=TO``: play the bag\'s topic FROM on TO (a relative TO is in the player\'s '
        'namespace), e.g. ``/fbg/spectra:=/replay/spectra``. Without one, the fiber\'s topics '
        '(``/fbg/...``, ``/mocap/markers``) play in the player\'s namespace and any other '
        'under its stored name; ``--ros-args -r`` rules apply to those names.'))
    clock: float = field(default=0.0, metadata=doc(
        'Publish ``/clock`` at this rate in Hz (0 = off).', ge=0))
    wait_for_subscribers: int = field(default=0, metadata=doc(
        'Before playing, wait until every publisher has this many subscribers.', ge=0))
    wait_for_topics: list[str] = field(default_factory=list, metadata=doc(
        '``TOPIC:=N`` subscriber counts to wait for per (bag) topic, e.g. ``/fbg/spectra:=2`` '
        'for an inference node and a recorder.'))
    wait_for_matched: bool = field(default=False, metadata=doc(
        'Count (for wait_for_subscribers and wait_for_topics) only the subscribers that say '
        'in ``/diagnostics`` that their reader has matched the player (``TOPIC publishers``, '
        'as infer and the recorder report it): DDS matches the two ends separately, and a '
        'volatile reader that has not matched the player yet loses what it sends. Latched '
        'topics count without it (a late reader still gets their last message).'))
    wait_timeout: float = field(default=30.0, metadata=doc(
        'Seconds to wait for subscribers before giving up with an error.', ge=0))
    delay: float = field(default=0.0, metadata=doc(
        'Seconds to wait after the subscribers are there, before playing (``ros2 bag play '
        '--delay``); ``wait_for_matched`` waits for the readers\' own match instead of a time.',
        ge=0))
    qos_depth: int = field(default=100, metadata=doc(
        'History depth of volatile publishers (reliable readers that lag get this much slack).',
        ge=1))

    def __post_init__(self) -> None:
        """Reject settings that cannot work, naming the parameter (``bag`` is required)."""
        self.topics = [str(t) for t in self.topics or [] if t]
        self.remap = [str(t) for t in self.remap or [] if t]
        self.wait_for_topics = [str(t) for t in self.wait_for_topics or [] if t]
        if not self.bag:
            raise ParameterError("parameter 'bag' is required (a bag directory or .mcap file)")
        check_fields(self)
        self.remaps()
        self.waits()

    def remaps(self) -> dict[str, str]:
        """``remap`` as a dict; a malformed entry is an error."""
        return dict(_pairs(self.remap, 'remap', 'FROM:=TO'))

    def waits(self) -> dict[str, int]:
        """Subscribers to wait for per bag topic (``wait_for_topics``)."""
        out = {}
        for topic, count in _pairs(self.wait_for_topics, 'wait_for_topics', 'TOPIC:=N'):
            if not count.isdigit():
                raise ParameterError(f"parameter 'wait_for_topics' entry {topic}:={count}: N "
                                     'must be an integer >= 0')
            out[topic] = int(count)
        return out


def _pairs(items: list[str], name: str, form: str) -> list[tuple[str, str]]:
    out = []
    for item in items:
        left, sep, right = item.partition(':=')
        if not sep or not left or not right:
            raise ParameterError(f'parameter {name!r} entry {item!r} is not {form}')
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


@dataclass
class PlaySource:
    """What a bag offers to play: its topics, and its messages in log-time order.

    ``damage`` is None for an intact bag; otherwise the reason the files could not be read
    whole, and :meth:`messages` yields the complete chunks only.
    """

    bag: Path
    topics: dict[str, TopicInfo]
    damage: str | None = None
    files: list[Path] = field(default_factory=list)

    def messages(self, topics: Iterable[str]) -> Iterator[BagMessage]:
        """The stored messages of ``topics``."""
        wanted = set(topics)
        if self.damage is None:
            yield from read_messages(self.bag, wanted)
            return
        yield from heapq.merge(*(_salvaged(f, wanted) for f in self.files),
                               key=lambda m: m.log_time_ns)


def _salvaged(path: Path, topics: set[str] | None) -> Iterator[BagMessage]:
    for m in scan_mcap(path):
        if topics is None or m.topic in topics:
            yield BagMessage(m.topic, m.msgtype, m.log_time_ns, m.data)


def _intact(bag: Path) -> None:
    """Raise :class:`BagError` unless every file of the bag opens with a valid summary."""
    for path in bag_files(bag):
        try:
            with open(path, 'rb') as handle:
                open_mcap(handle, path)
        except OSError as exc:
            raise BagError(f'{path}: cannot read ({exc})') from None


def open_source(bag: str | Path) -> PlaySource:
    """The bag as a :class:`PlaySource`; damaged files are salvaged, never trusted.

    Raises :class:`BagError` when the path is no bag at all or nothing in it is readable.
    """
    bag = Path(bag)
    if not bag.exists():
        raise BagError(f'{bag}: no such bag directory or .mcap file')
    try:
        _intact(bag)
        return PlaySource(bag, bag_topics(bag))
    except BagError as exc:
        damage = str(exc)
    files = [bag] if bag.is_file() else mcap_files(bag)
    topics: dict[str, TopicInfo] = {}
    for m in (m for f in files for m in scan_mcap(f)):
        info = topics.get(m.topic)
        if info is None:
            try:
                qos = parse_qos_yaml(m.offered_qos)
            except QosError:
                qos = []
            info = TopicInfo(m.topic, m.msgtype, 0, qos, m.type_hash)
        topics[m.topic] = TopicInfo(info.name, info.msgtype, info.message_count + 1,
                                    info.offered_qos, info.type_hash)
    if not topics:
        raise BagError(f'{damage}; and no complete chunk could be recovered')
    return PlaySource(bag, topics, damage, files)
