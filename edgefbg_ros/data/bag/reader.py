"""Read rosbag2 bags in MCAP storage without ROS (docs/design.md §6).

:func:`read_messages` reads bags written by :class:`~edgefbg_ros.data.bag.writer.BagWriter`,
by ``ros2 bag record`` and by rosbags, and bare ``.mcap`` files (e.g. from
``mcap-ros2-support``); anything it cannot read raises :class:`BagError` with the file and
the reason. Every chunk's CRC is checked as it is read, and a summary is only trusted after
its own CRC and consistency checks (:func:`open_mcap`).
"""

from __future__ import annotations

import heapq
import os
import zlib
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import NamedTuple

import yaml
from mcap.reader import SeekingReader
from mcap.records import Channel
from mcap.summary import Summary
from rosbags.highlevel import AnyReader

from edgefbg_ros.data.bag.format import FOOTER, MAGIC, METADATA_VERSION, BagError
from edgefbg_ros.data.bag.qos import QosError, parse_qos_yaml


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
        footer_at = size - len(MAGIC) - FOOTER.size
        handle.seek(footer_at)
        _, _, summary_start, _, crc = FOOTER.unpack(handle.read(FOOTER.size))
        if crc:
            begin = summary_start or footer_at
            handle.seek(begin)
            covered = handle.read(footer_at + FOOTER.size - 4 - begin)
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
    except QosError:
        return []


def bag_topics(bag: str | Path) -> dict[str, TopicInfo]:
    """Topics of a bag (from ``metadata.yaml``) or of a bare ``.mcap`` (from its summary)."""
    bag = Path(bag)
    if bag.is_dir():
        out = {}
        for entry in read_metadata(bag).get('topics_with_message_count') or []:
            tm = entry['topic_metadata']
            try:
                qos = parse_qos_yaml(tm.get('offered_qos_profiles') or '')
            except QosError as exc:
                raise BagError(f'{bag}/metadata.yaml: topic {tm["name"]}: {exc}') from None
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
