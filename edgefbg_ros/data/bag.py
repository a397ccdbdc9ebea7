"""rosbag2 bags in MCAP storage, written and read without ROS (DESIGN §6).

:class:`BagWriter` writes what ``ros2 bag record`` (Jazzy, storage ``mcap``) writes: a bag
directory ``<name>/`` with ``<name>_0.mcap``, ``<name>_1.mcap``, … and ``metadata.yaml``
(version 9). Each ``.mcap`` has profile ``ros2``, one ``ros2msg`` schema per type (the full
concatenated definition) and one ``cdr`` channel per topic whose metadata carries
``offered_qos_profiles`` (YAML, as rosbag2 serialises it) and ``topic_type_hash`` (RIHS01).

It is built on the ``mcap`` library's writer rather than on ``rosbags.rosbag2.Writer`` because
the latter has no file splitting, no lz4 and no control of when chunks reach the disk. Chunks
are closed and flushed every ``chunk_bytes`` or ``chunk_duration_s`` of log time, so after a
``kill -9`` every chunk but the one being filled is complete on disk (``edgefbg bag repair``
recovers them; see :func:`edgefbg_ros.data.repair.scan_mcap`).

:func:`read_messages` reads bags written here, by ``ros2 bag record`` and by rosbags, and bare
``.mcap`` files (e.g. from ``mcap-ros2-support``); anything it cannot read raises
:class:`BagError` with the file and the reason.
"""

from __future__ import annotations

import heapq
import io
import json
import os
import struct
import zlib
from collections.abc import Iterable, Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np
import yaml
from mcap.reader import SeekingReader
from mcap.records import Channel
from mcap.summary import Summary
from mcap.writer import CompressionType, Writer
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
)
from edgefbg_ros.data import messages as msgs

METADATA_VERSION = 9
"""rosbag2 ``BagMetadata`` version of Jazzy."""
CHUNK_BYTES = 512 * 1024
"""Close a chunk once it holds this many (uncompressed) bytes."""
CHUNK_DURATION_S = 0.25
"""... or once it spans this much log time, so a crash loses at most this much data."""
_INFINITE = {'sec': 9223372036, 'nsec': 854775807}
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}
_RECORD_OVERHEAD = 31
"""Bytes an MCAP Message record adds to its payload (opcode, length, header fields)."""
_FOOTER = struct.Struct('<BQQQI')
"""MCAP Footer record: opcode, length, summary_start, summary_offset_start, summary_crc."""
_MAGIC_BYTES = 8


class BagError(ValueError):
    """A bag cannot be written or read; the message names the path and the reason."""


def qos_profile(reliability: str = 'reliable', durability: str = 'volatile',
                history: str = 'keep_last', depth: int = 10) -> list[dict]:
    """One offered QoS profile in the rosbag2 v9 form (names, infinite deadline/lifespan)."""
    return [{'history': history, 'depth': int(depth), 'reliability': reliability,
             'durability': durability, 'deadline': dict(_INFINITE),
             'lifespan': dict(_INFINITE), 'liveliness': 'automatic',
             'liveliness_lease_duration': dict(_INFINITE),
             'avoid_ros_namespace_conventions': False}]


def qos_to_yaml(profiles: list[dict]) -> str:
    """Profiles as the YAML string rosbag2 puts into the channel's ``offered_qos_profiles``."""
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).strip()


QOS_RELIABLE = qos_to_yaml(qos_profile())
"""Reliable, volatile, keep last 10: what every publisher of this project offers."""
QOS_TRANSIENT_LOCAL = qos_to_yaml(qos_profile(durability='transient_local', depth=1))
"""Reliable, transient local, depth 1: ``/fbg/wavelengths`` (latched)."""


def parse_qos_yaml(text: str | list) -> list[dict]:
    """Offered QoS profiles from rosbag2 YAML of any metadata version (v8 ints, v9 names)."""
    if isinstance(text, str) and not text.strip():
        return []
    try:
        return [dict(p) for p in dump_qos_v9(parse_qos(text))]
    except Exception as exc:  # rosbags raises ReaderError, KeyError, TypeError for bad QoS
        raise BagError(f'invalid offered_qos_profiles {text!r}: {exc}') from None


@dataclass
class _Topic:
    name: str
    msgtype: str
    qos: list[dict]
    msgdef: str
    type_hash: str
    count: int = 0


@dataclass
class _File:
    path: Path
    handle: io.BufferedWriter
    writer: Writer
    schema_ids: dict[str, int] = field(default_factory=dict)
    channel_ids: dict[str, int] = field(default_factory=dict)
    count: int = 0
    start: int | None = None
    end: int = 0


class BagWriter:
    """Write a rosbag2 MCAP bag from serialised (CDR) messages; a context manager.

    ``compression``: chunk compression ``zstd`` | ``lz4`` | ``none``. ``max_bag_bytes`` /
    ``max_bag_duration_s`` (0 = off) start a new ``<name>_<k>.mcap`` once the current file
    reaches that size or log-time span, as ``ros2 bag record --max-bag-size/--max-bag-duration``.
    ``custom_data`` (str → str) goes to ``metadata.yaml``. The directory must not exist yet
    (or be empty). :meth:`close` is idempotent and is called on leaving the ``with`` block,
    also on an exception, so what was written stays readable.
    """

    def __init__(self, path: str | Path, *, compression: str = 'zstd', max_bag_bytes: int = 0,
                 max_bag_duration_s: float = 0.0, chunk_bytes: int = CHUNK_BYTES,
                 chunk_duration_s: float = CHUNK_DURATION_S,
                 custom_data: Mapping[str, str] | None = None):
        if compression not in _COMPRESSION:
            raise BagError(f'unknown compression {compression!r}; use zstd, lz4 or none')
        self.path = Path(path)
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise BagError(f'{self.path} exists already and is not empty; not overwriting')
        try:
            self.path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise BagError(f'cannot create bag directory {self.path}: {exc}') from None
        self.compression = compression
        self.max_bag_bytes = int(max_bag_bytes)
        self.max_bag_duration_ns = int(max_bag_duration_s * 1e9)
        self.chunk_bytes = int(chunk_bytes)
        self.chunk_duration_ns = int(chunk_duration_s * 1e9)
        self.custom_data = {str(k): str(v) for k, v in (custom_data or {}).items()}
        self.topics: dict[str, _Topic] = {}
        self.files: list[dict] = []
        self._file: _File | None = None
        self._chunk_bytes = 0
        self._chunk_start: int | None = None
        self._closed = True
        self._open_file()
        self._closed = False

    # -- files ---------------------------------------------------------------------------
    @property
    def current_file(self) -> Path | None:
        """The ``.mcap`` being written (None once closed)."""
        return self._file.path if self._file else None

    @property
    def message_count(self) -> int:
        """Messages written so far, all topics."""
        return sum(t.count for t in self.topics.values())

    def _open_file(self) -> None:
        path = self.path / f'{self.path.name}_{len(self.files)}.mcap'
        try:
            handle = open(path, 'xb')  # noqa: SIM115 - closed in _close_file
        except OSError as exc:
            raise BagError(f'cannot create {path}: {exc}') from None
        # Chunks are closed here, not by the mcap writer (chunk_size effectively infinite).
        writer = Writer(handle, chunk_size=2**62, compression=_COMPRESSION[self.compression],
                        enable_crcs=True)
        writer.start(profile='ros2', library='edgefbg_ros')
        handle.flush()
        self._file = _File(path=path, handle=handle, writer=writer)
        self.files.append({'path': path.name, 'starting_time': {'nanoseconds_since_epoch': 0},
                           'duration': {'nanoseconds': 0}, 'message_count': 0})
        for topic in self.topics.values():
            self._register(topic)

    def _register(self, topic: _Topic) -> None:
        f = self._file
        if topic.msgtype not in f.schema_ids:
            f.schema_ids[topic.msgtype] = f.writer.register_schema(
                name=topic.msgtype, encoding='ros2msg', data=topic.msgdef.encode())
        f.channel_ids[topic.name] = f.writer.register_channel(
            topic=topic.name, message_encoding='cdr', schema_id=f.schema_ids[topic.msgtype],
            metadata={'offered_qos_profiles': qos_to_yaml(topic.qos),
                      'topic_type_hash': topic.type_hash})

    def _close_file(self) -> None:
        f, self._file = self._file, None
        if f is None:
            return
        try:
            f.writer.add_metadata('rosbag2', {'serialized_metadata': yaml.safe_dump(
                self._metadata()['rosbag2_bagfile_information'], sort_keys=False)})
            f.writer.finish()
            f.handle.flush()
            os.fsync(f.handle.fileno())
        finally:
            f.handle.close()
            self._chunk_bytes, self._chunk_start = 0, None

    # -- topics and messages ---------------------------------------------------------------
    def add_topic(self, name: str, msgtype: str, offered_qos: str | list = '', *,
                  msgdef: str | None = None, type_hash: str | None = None) -> None:
        """Declare a topic. ``offered_qos``: rosbag2 QoS YAML ('' = :data:`QOS_RELIABLE`).

        ``msgdef``/``type_hash`` are needed only for types outside ROS 2 Jazzy's typestore.
        Adding a known topic again with the same type does nothing; with another type it
        raises (rosbag2 refuses topics with more than one type, too).
        """
        self._check_open()
        if name in self.topics:
            if self.topics[name].msgtype != msgtype:
                raise BagError(f'topic {name} already has type {self.topics[name].msgtype}, '
                               f'cannot add it as {msgtype}')
            return
        if msgdef is None or type_hash is None:
            try:
                known_def, known_hash = msgs.message_definition(msgtype)
            except Exception:
                raise BagError(f'unknown message type {msgtype!r} for {name}; pass msgdef= '
                               f'and type_hash=') from None
            msgdef, type_hash = msgdef or known_def, type_hash or known_hash
        qos = parse_qos_yaml(offered_qos) if offered_qos else qos_profile()
        topic = _Topic(name=name, msgtype=msgtype, qos=qos, msgdef=msgdef, type_hash=type_hash)
        self.topics[name] = topic
        self._register(topic)

    def write(self, topic: str, rawdata: bytes, log_time_ns: int,
              publish_time_ns: int | None = None) -> None:
        """Append one serialised message; starts a new file or chunk when a limit is hit."""
        self._check_open()
        t = self.topics.get(topic)
        if t is None:
            raise BagError(f'topic {topic!r} was not added to {self.path}')
        log_time_ns = int(log_time_ns)
        f = self._file
        if f.count and (
                (self.max_bag_bytes and f.handle.tell() + self._chunk_bytes
                 >= self.max_bag_bytes)
                or (self.max_bag_duration_ns
                    and log_time_ns - f.start >= self.max_bag_duration_ns)):
            self._close_file()
            self._open_file()
            f = self._file
        try:
            f.writer.add_message(channel_id=f.channel_ids[topic], log_time=log_time_ns,
                                 data=rawdata, sequence=t.count,
                                 publish_time=log_time_ns if publish_time_ns is None
                                 else int(publish_time_ns))
        except OSError as exc:
            raise BagError(f'{f.path}: write failed ({exc})') from None
        t.count += 1
        f.count += 1
        f.start = log_time_ns if f.start is None else min(f.start, log_time_ns)
        f.end = max(f.end, log_time_ns)
        self._update_file_entry()
        self._chunk_bytes += len(rawdata) + _RECORD_OVERHEAD
        if self._chunk_start is None:
            self._chunk_start = log_time_ns
        if (self._chunk_bytes >= self.chunk_bytes
                or log_time_ns - self._chunk_start >= self.chunk_duration_ns):
            self.flush()

    def flush(self) -> None:
        """Close the chunk being filled and push it to the OS (no fsync)."""
        if self._file is not None and self._chunk_bytes:
            try:
                self._file.writer.flush()
            except OSError as exc:
                raise BagError(f'{self._file.path}: write failed ({exc})') from None
            self._chunk_bytes, self._chunk_start = 0, None

    def _update_file_entry(self) -> None:
        f = self._file
        entry = self.files[-1]
        entry['starting_time']['nanoseconds_since_epoch'] = f.start
        entry['duration']['nanoseconds'] = f.end - f.start
        entry['message_count'] = f.count

    def _check_open(self) -> None:
        if self._closed:
            raise BagError(f'bag {self.path} is closed')

    # -- metadata ------------------------------------------------------------------------
    def _metadata(self) -> dict:
        files = [f for f in self.files if f['message_count'] or len(self.files) == 1]
        starts = [f['starting_time']['nanoseconds_since_epoch'] for f in files
                  if f['message_count']]
        ends = [f['starting_time']['nanoseconds_since_epoch'] + f['duration']['nanoseconds']
                for f in files if f['message_count']]
        start = min(starts) if starts else 0
        return {'rosbag2_bagfile_information': {
            'version': METADATA_VERSION,
            'storage_identifier': 'mcap',
            'duration': {'nanoseconds': (max(ends) - start) if ends else 0},
            'starting_time': {'nanoseconds_since_epoch': start},
            'message_count': self.message_count,
            'topics_with_message_count': [
                {'topic_metadata': {'name': t.name, 'type': t.msgtype,
                                    'serialization_format': 'cdr',
                                    'offered_qos_profiles': t.qos,
                                    'type_description_hash': t.type_hash},
                 'message_count': t.count}
                for t in self.topics.values()],
            'compression_format': '',
            'compression_mode': '',
            'relative_file_paths': [f['path'] for f in files],
            'files': files,
            'custom_data': self.custom_data or None,
            'ros_distro': 'jazzy',
        }}

    def close(self) -> None:
        """Finish the current ``.mcap`` and write ``metadata.yaml``; safe to call twice."""
        if self._closed:
            return
        self._closed = True
        try:
            self._close_file()
        finally:
            for f in self.files[:-1] if len(self.files) > 1 else []:
                if not f['message_count']:
                    (self.path / f['path']).unlink(missing_ok=True)
            if len(self.files) > 1 and not self.files[-1]['message_count']:
                (self.path / self.files[-1]['path']).unlink(missing_ok=True)
            tmp = self.path / 'metadata.yaml.tmp'
            tmp.write_text(yaml.safe_dump(self._metadata(), sort_keys=False), 'utf8')
            tmp.replace(self.path / 'metadata.yaml')

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc) -> bool:
        self.close()
        return False

    def __del__(self):
        if not getattr(self, '_closed', True):
            try:
                self.close()
            except Exception:  # noqa: S110 - best effort at interpreter shutdown
                pass


# ---------------------------------------------------------------------------------------
# reading


class BagMessage(NamedTuple):
    """One message as stored: topic, type, log time (ns) and CDR bytes."""

    topic: str
    msgtype: str
    log_time_ns: int
    rawdata: bytes


@dataclass(frozen=True)
class TopicInfo:
    """A topic of a bag as ``metadata.yaml`` (or the MCAP summary) describes it."""

    name: str
    msgtype: str
    message_count: int
    offered_qos: list[dict]
    type_hash: str = ''


def read_metadata(bag: str | Path) -> dict:
    """The ``rosbag2_bagfile_information`` of a bag directory, checked for what readers need."""
    bag = Path(bag)
    if not bag.exists():
        raise BagError(f'{bag}: no such bag directory')
    if not bag.is_dir():
        raise BagError(f'{bag}: a bag is a directory with metadata.yaml (or pass a .mcap file)')
    meta_path = bag / 'metadata.yaml'
    if not meta_path.exists():
        hint = (' (the recording was interrupted? `edgefbg bag repair` rebuilds it)'
                if any(bag.glob('*.mcap')) else '')
        raise BagError(f'{bag}: no metadata.yaml{hint}')
    try:
        doc = yaml.safe_load(meta_path.read_text('utf8'))
        info = doc['rosbag2_bagfile_information']
        version = int(info['version'])
        files = [str(p) for p in info['relative_file_paths']]
        storage = str(info.get('storage_identifier', ''))
    except (yaml.YAMLError, UnicodeDecodeError, TypeError, KeyError, ValueError) as exc:
        raise BagError(f'{meta_path}: corrupt metadata.yaml ({type(exc).__name__}: {exc})') \
            from None
    if version > METADATA_VERSION:
        raise BagError(f'{meta_path}: metadata version {version} is newer than {METADATA_VERSION}')
    missing = [p for p in files if not (bag / p).exists()]
    if missing:
        raise BagError(f'{bag}: files listed in metadata.yaml are missing: {missing}')
    info['storage_identifier'] = storage
    return info


def open_mcap(handle, path: Path) -> tuple[SeekingReader, Summary | None]:
    """A CRC-validating reader of an open ``.mcap`` and its summary, checked before it is trusted.

    ``mcap``'s reader takes the summary section at its word, so one flipped byte in the
    Statistics record would be reported as, say, 2**40 more messages. The Footer's
    ``summary_crc`` (MCAP spec, Footer: CRC-32 of the summary section and the footer fields
    before it; 0 = not computed) is checked, and the statistics must agree with their own
    per-channel counts and time span. Raises :class:`BagError` naming the damage.
    """
    size = os.fstat(handle.fileno()).st_size
    repair = f'`edgefbg bag repair {path.parent}` recovers its complete chunks'
    try:
        reader = SeekingReader(handle, validate_crcs=True, record_size_limit=size + 1)
        summary = reader.get_summary()
        footer_at = size - _MAGIC_BYTES - _FOOTER.size
        handle.seek(footer_at)
        _, _, summary_start, _, crc = _FOOTER.unpack(handle.read(_FOOTER.size))
        if crc:
            begin = summary_start or footer_at
            handle.seek(begin)
            covered = handle.read(footer_at + _FOOTER.size - 4 - begin)
    except Exception as exc:  # mcap raises McapError, struct.error, EOF errors alike
        raise BagError(f'{path}: truncated or corrupt MCAP, no valid footer/summary '
                       f'({type(exc).__name__}: {exc}); {repair}') from None
    if crc and zlib.crc32(covered) != crc:
        raise BagError(f'{path}: corrupt MCAP summary (summary CRC {zlib.crc32(covered):#010x} '
                       f'!= footer {crc:#010x}); {repair}')
    stats = summary.statistics if summary is not None else None
    if stats is not None:
        per_channel = sum(stats.channel_message_counts.values())
        if stats.channel_message_counts and per_channel != stats.message_count:
            raise BagError(f'{path}: corrupt MCAP statistics ({stats.message_count} messages, '
                           f'the channels count {per_channel}); {repair}')
        if stats.message_count and stats.message_start_time > stats.message_end_time:
            raise BagError(f'{path}: corrupt MCAP statistics (start after end); {repair}')
    return reader, summary


def _mcap_file_messages(path: Path, topics: set[str] | None) -> Iterator[BagMessage]:
    try:
        handle = open(path, 'rb')  # noqa: SIM115 - closed below
    except OSError as exc:
        raise BagError(f'{path}: cannot open ({exc})') from None
    try:
        reader, _ = open_mcap(handle, path)
        for schema, channel, message in reader.iter_messages(
                topics=None if topics is None else list(topics), log_time_order=True):
            if channel.message_encoding != 'cdr':
                raise BagError(f'{path}: topic {channel.topic} is {channel.message_encoding}, '
                               'not cdr')
            yield BagMessage(channel.topic, schema.name if schema else '', message.log_time,
                             message.data)
    except BagError:
        raise
    except Exception as exc:  # mcap raises McapError, struct.error, zstd/lz4 errors, ...
        raise BagError(f'{path}: corrupt MCAP ({type(exc).__name__}: {exc})') from None
    finally:
        handle.close()


def _anyreader_messages(bag: Path, topics: set[str] | None) -> Iterator[BagMessage]:
    """Fallback for what the MCAP path does not cover (sqlite3 storage, file compression)."""
    from rosbags.highlevel import AnyReader

    try:
        with AnyReader([bag]) as reader:
            cons = [c for c in reader.connections if topics is None or c.topic in topics]
            for con, stamp, raw in reader.messages(connections=cons):
                yield BagMessage(con.topic, con.msgtype, int(stamp), bytes(raw))
    except BagError:
        raise
    except Exception as exc:
        raise BagError(f'{bag}: cannot read bag ({type(exc).__name__}: {exc})') from None


def bag_files(bag: str | Path) -> list[Path]:
    """The ``.mcap`` files of a bag directory in order, or ``[bag]`` for a bare ``.mcap``."""
    bag = Path(bag)
    if bag.is_file() and bag.suffix == '.mcap':
        return [bag]
    info = read_metadata(bag)
    return [bag / p for p in info['relative_file_paths']]


def read_messages(bag: str | Path, topics: Iterable[str] | None = None) -> Iterator[BagMessage]:
    """Messages of a bag directory or bare ``.mcap`` in log-time order, as stored (CDR).

    ``topics`` selects topics (None = all). Raises :class:`BagError` for a missing directory,
    missing or corrupt ``metadata.yaml``, or a truncated/corrupt ``.mcap``; messages before
    the damage may already have been yielded.
    """
    bag = Path(bag)
    wanted = None if topics is None else set(topics)
    if bag.is_file():
        if bag.suffix != '.mcap':
            raise BagError(f'{bag}: not a bag directory or .mcap file')
        yield from _mcap_file_messages(bag, wanted)
        return
    info = read_metadata(bag)
    if info['storage_identifier'] != 'mcap' or info.get('compression_mode'):
        yield from _anyreader_messages(bag, wanted)
        return
    streams = [_mcap_file_messages(bag / p, wanted) for p in info['relative_file_paths']]
    yield from heapq.merge(*streams, key=lambda m: m.log_time_ns)


def _qos_from_channel(channel: Channel) -> list[dict]:
    text = channel.metadata.get('offered_qos_profiles', '')
    try:
        return parse_qos_yaml(text)
    except BagError:
        return []


def bag_topics(bag: str | Path) -> dict[str, TopicInfo]:
    """Topics of a bag (from ``metadata.yaml``) or of a bare ``.mcap`` (from its summary)."""
    bag = Path(bag)
    if bag.is_dir():
        out = {}
        for entry in read_metadata(bag).get('topics_with_message_count') or []:
            tm = entry['topic_metadata']
            qos = parse_qos_yaml(tm.get('offered_qos_profiles') or '')
            out[tm['name']] = TopicInfo(tm['name'], tm['type'], int(entry['message_count']),
                                        qos, tm.get('type_description_hash', ''))
        return out
    try:
        with open(bag, 'rb') as handle:
            _, summary = open_mcap(handle, bag)
    except OSError as exc:
        raise BagError(f'{bag}: cannot read ({exc})') from None
    if summary is None:
        raise BagError(f'{bag}: MCAP without a summary section')
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return {c.topic: TopicInfo(c.topic, summary.schemas[c.schema_id].name if c.schema_id
                               else '', int(counts.get(c.id, 0)), _qos_from_channel(c),
                               c.metadata.get('topic_type_hash', ''))
            for c in summary.channels.values()}


# ---------------------------------------------------------------------------------------
# calibration sessions


def write_calibration_bag(path: str | Path, arrays: Mapping, *, compression: str = 'zstd',
                          **writer_options) -> Path:
    """Write one recording (a data set of one session, DESIGN §5) as a calibration bag.

    ``/fbg/wavelengths`` once (transient local), then per sample ``/fbg/spectra`` and
    ``/mocap/markers`` with the same ``header.stamp`` = ``stamp_ns`` (NaN markers stay NaN);
    log time = stamp. Session, setup and ``meta`` go to ``custom_data`` so that
    :func:`edgefbg_ros.data.pairing.dataset_from_bags` restores them.
    """
    from edgefbg_ros.data.dataset import Dataset, validate_arrays

    clean = validate_arrays(arrays.arrays() if isinstance(arrays, Dataset) else arrays)
    ids = np.unique(np.stack([clean['setup'], clean['session']], 1), axis=0)
    if len(ids) != 1:
        raise BagError(f'a calibration bag holds one session, got {len(ids)} '
                       '(use write_calibration_bags)')
    custom = {'edgefbg.setup': str(int(ids[0, 0])), 'edgefbg.session': str(int(ids[0, 1])),
              'edgefbg.meta': clean['meta']}
    stamps = clean['stamp_ns']
    with BagWriter(path, compression=compression, custom_data=custom,
                   **writer_options) as writer:
        writer.add_topic(TOPIC_WAVELENGTHS, TYPE_WAVELENGTHS, QOS_TRANSIENT_LOCAL)
        writer.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA, QOS_RELIABLE)
        writer.add_topic(TOPIC_MOCAP, TYPE_MOCAP, QOS_RELIABLE)
        writer.write(TOPIC_WAVELENGTHS, msgs.wavelengths_to_cdr(clean['wavelengths']),
                     int(stamps.min()))
        for triplet, points, stamp in zip(clean['spectra'], clean['points'], stamps.tolist()):
            writer.write(TOPIC_SPECTRA, msgs.spectra_to_cdr(triplet, stamp), stamp)
            writer.write(TOPIC_MOCAP, msgs.points_to_posearray_cdr(points, stamp), stamp)
    return Path(path)


def write_calibration_bags(out_dir: str | Path, arrays: Mapping, **options) -> list[Path]:
    """One calibration bag per (setup, session) under ``out_dir``: ``setup<k>_session<m>``."""
    from edgefbg_ros.data.dataset import Dataset, validate_arrays

    clean = validate_arrays(arrays.arrays() if isinstance(arrays, Dataset) else arrays)
    out_dir = Path(out_dir)
    paths = []
    pairs = np.stack([clean['setup'], clean['session']], 1)
    meta = json.loads(clean['meta'])
    for setup, session in np.unique(pairs, axis=0):
        sel = (pairs[:, 0] == setup) & (pairs[:, 1] == session)
        part = {k: (v[sel] if isinstance(v, np.ndarray) and v.ndim and len(v) == len(pairs)
                    and k != 'wavelengths' else v) for k, v in clean.items()}
        part['meta'] = json.dumps({**meta, 'setup': int(setup), 'session': int(session)})
        paths.append(write_calibration_bag(out_dir / f'setup{setup}_session{session}', part,
                                           **options))
    return paths
