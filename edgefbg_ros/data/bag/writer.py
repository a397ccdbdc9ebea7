"""Write rosbag2 bags in MCAP storage without ROS (docs/design.md §6).

:class:`BagWriter` writes what ``ros2 bag record`` (Jazzy, storage ``mcap``) writes: a bag
directory ``<name>/`` with ``<name>_0.mcap``, ``<name>_1.mcap``, … and ``metadata.yaml``
(version 9). Each ``.mcap`` has profile ``ros2``, one ``ros2msg`` schema per type (the full
concatenated definition) and one ``cdr`` channel per topic whose metadata carries
``offered_qos_profiles`` (YAML, as rosbag2 serialises it) and ``topic_type_hash`` (RIHS01).

It is built on the ``mcap`` library's writer rather than on ``rosbags.rosbag2.Writer`` because
the latter has no file splitting, no lz4 and no control of when chunks reach the disk. Chunks
are closed and flushed every ``chunk_bytes`` or ``chunk_duration_s`` of log time, so after a
``kill -9`` every chunk but the one being filled is complete on disk (``edgefbg bag repair``
recovers them; see :func:`edgefbg_ros.data.bag.repair.scan_mcap`).
"""

from __future__ import annotations

import io
import os
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import yaml
from mcap.writer import CompressionType, Writer

import edgefbg_ros.data.bag.messages as msgs
from edgefbg_ros.data.bag.format import METADATA_VERSION, BagError
from edgefbg_ros.data.bag.qos import QosError, parse_qos_yaml, qos_profile, qos_to_yaml

CHUNK_BYTES = 512 * 1024
"""Close a chunk once it holds this many (uncompressed) bytes."""
CHUNK_DURATION_S = 0.25
"""... or once it spans this much log time, so a crash loses at most this much data."""
COMPRESSIONS = ('zstd', 'lz4', 'none')
"""Chunk compressions of :class:`BagWriter` (and of the recorder, ``bag repair``)."""
_COMPRESSION = {'zstd': CompressionType.ZSTD, 'lz4': CompressionType.LZ4,
                'none': CompressionType.NONE, '': CompressionType.NONE}
_RECORD_OVERHEAD = 31
"""Bytes an MCAP Message record adds to its payload (opcode, length, header fields)."""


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
        try:
            qos = parse_qos_yaml(offered_qos) if offered_qos else qos_profile()
        except QosError as exc:
            raise BagError(f'{self.path}: topic {name}: {exc}') from None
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
