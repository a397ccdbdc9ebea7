"""Recover a bag whose recorder died: ``edgefbg bag repair DIR``.

After ``kill -9`` (or a power cut) a recorder leaves ``.mcap`` files without summary, footer
and closing magic, and the bag directory without ``metadata.yaml``; ``ros2 bag``, ``rosbags``
and the project's readers refuse it. Every MCAP record is length-prefixed, so the data
section can be walked from the start: each *complete* record is parsed with ``mcap``'s record
classes and each complete chunk is decompressed and CRC-checked with ``mcap``'s
``breakup_chunk``. Channels and schemas give topics, types and offered QoS; the recovered
messages are rewritten with :class:`edgefbg_ros.data.bag.writer.BagWriter` into a valid bag with
metadata. The framing loop is written here because ``mcap``'s ``StreamReader`` accepts a
short read at a truncated tail as if it were a whole record.

A chunk whose CRC or compression fails is skipped and counted (the framing around it is
intact); a record whose length runs past the end of the file ends the scan of that file.
"""

from __future__ import annotations

import io
import os
import shutil
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Message, Schema
from mcap.stream_reader import breakup_chunk

from edgefbg_ros.data.bag.format import MAGIC
from edgefbg_ros.data.bag.format import RECORD_HEADER as _HEADER
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.errors import RepairError  # noqa: F401 (re-exported)


@dataclass
class FileScan:
    """What one ``.mcap`` file gave up."""

    path: Path
    size: int = 0
    chunks: int = 0
    bad_chunks: int = 0
    messages: int = 0
    complete: bool = False
    """The file ended with a footer (it was closed properly)."""
    lost_bytes: int = 0
    """Bytes after the last complete record (an unfinished chunk)."""
    note: str = ''


@dataclass
class RepairReport:
    """Result of :func:`repair_bag`."""

    output: Path
    files: list[FileScan] = field(default_factory=list)
    topics: dict[str, int] = field(default_factory=dict)

    @property
    def messages(self) -> int:
        """Messages written to the repaired bag."""
        return sum(self.topics.values())

    def summary(self) -> str:
        """Lines for the command line."""
        lines = []
        for f in self.files:
            state = 'closed' if f.complete else f'unfinished, {f.lost_bytes} bytes lost at tail'
            lines.append(f'{f.path.name}: {f.messages} messages in {f.chunks} chunks '
                         f'({f.bad_chunks} corrupt, {state}){" " + f.note if f.note else ""}')
        for topic, n in sorted(self.topics.items()):
            lines.append(f'  {topic}: {n}')
        lines.append(f'recovered {self.messages} messages into {self.output}')
        return '\n'.join(lines)


@dataclass(frozen=True)
class RecoveredMessage:
    """One message with the channel facts needed to rewrite it."""

    topic: str
    msgtype: str
    offered_qos: str
    log_time_ns: int
    data: bytes
    msgdef: str = ''
    type_hash: str = ''


def _records(f, size: int, scan: FileScan) -> Iterator[tuple[int, bytes]]:
    """Complete ``(opcode, body)`` records of the data section, stopping at a torn tail."""
    if f.read(len(MAGIC)) != MAGIC:
        scan.note = 'not an MCAP file (bad magic)'
        scan.lost_bytes = size
        return
    pos = len(MAGIC)
    while True:
        head = f.read(_HEADER.size)
        if len(head) < _HEADER.size:
            scan.lost_bytes = size - pos
            return
        opcode, length = _HEADER.unpack(head)
        if length > size - pos - _HEADER.size:
            scan.lost_bytes = size - pos
            return
        body = f.read(length)
        pos += _HEADER.size + length
        yield opcode, body
        if opcode == Opcode.FOOTER:
            scan.complete = True
            return


def scan_mcap(path: Path, scan: FileScan | None = None) -> Iterator[RecoveredMessage]:
    """Every message in complete, valid chunks (and unchunked messages) of one file."""
    path = Path(path)
    scan = scan if scan is not None else FileScan(path)
    scan.size = path.stat().st_size
    schemas: dict[int, Schema] = {}
    channels: dict[int, Channel] = {}

    def learn(record) -> None:
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record

    def message(record: Message) -> RecoveredMessage | None:
        channel = channels.get(record.channel_id)
        schema = schemas.get(channel.schema_id) if channel else None
        if schema is None:
            return None
        scan.messages += 1
        return RecoveredMessage(
            channel.topic, schema.name, channel.metadata.get('offered_qos_profiles', ''),
            record.log_time, bytes(record.data),
            schema.data.decode('utf8', 'replace') if schema.encoding == 'ros2msg' else '',
            channel.metadata.get('topic_type_hash', ''))

    with open(path, 'rb') as f:
        for opcode, body in _records(f, scan.size, scan):
            stream = ReadDataStream(io.BytesIO(body))
            try:
                if opcode == Opcode.CHUNK:
                    inner = breakup_chunk(Chunk.read(stream), validate_crc=True)
                elif opcode == Opcode.SCHEMA:
                    inner = [Schema.read(stream)]
                elif opcode == Opcode.CHANNEL:
                    inner = [Channel.read(stream)]
                elif opcode == Opcode.MESSAGE:
                    inner = [Message.read(stream, len(body))]
                else:
                    continue
            except Exception:  # corrupt compression, CRC or field lengths: skip the record
                scan.bad_chunks += opcode == Opcode.CHUNK
                continue
            scan.chunks += opcode == Opcode.CHUNK
            for record in inner:
                learn(record)
                if isinstance(record, Message) and (out := message(record)) is not None:
                    yield out


def mcap_files(bag: Path) -> list[Path]:
    """The bag's ``.mcap`` files in split order (``name_0.mcap``, ``name_1.mcap``, ...)."""
    def key(p: Path):
        stem = p.stem.rsplit('_', 1)
        return (int(stem[1]) if len(stem) == 2 and stem[1].isdigit() else -1, p.name)

    return sorted(bag.glob('*.mcap'), key=key)


def repair_bag(bag_dir, output=None, *, compression: str = 'zstd') -> RepairReport:
    """Rewrite every recoverable message of ``bag_dir`` as a valid bag.

    ``output`` None repairs in place: the damaged files move to ``bag_dir/damaged/`` and the
    repaired bag (with ``metadata.yaml``) takes their place. Otherwise ``output`` is a new
    bag directory and ``bag_dir`` is left untouched.
    """
    bag_dir = Path(bag_dir)
    if not bag_dir.is_dir():
        raise RepairError(f'{bag_dir} is not a bag directory')
    files = mcap_files(bag_dir)
    if not files:
        raise RepairError(f'{bag_dir} holds no .mcap file to repair')
    in_place = output is None
    # In place, the bag is first written beside the damaged one under the same name, so that
    # its files are ``<name>_<k>.mcap`` as the recorder would have named them.
    scratch = bag_dir.parent / f'.{bag_dir.name}.repairing'
    target = scratch / bag_dir.name if in_place else Path(output)
    if in_place:
        shutil.rmtree(scratch, ignore_errors=True)
    elif target.exists():
        raise RepairError(f'output {target} exists already')
    report = RepairReport(output=bag_dir if in_place else target)
    known: set[str] = set()
    with BagWriter(target, compression=compression) as writer:
        for path in files:
            scan = FileScan(path)
            report.files.append(scan)
            for m in scan_mcap(path, scan):
                if m.topic not in known:
                    writer.add_topic(m.topic, m.msgtype, offered_qos=m.offered_qos,
                                     msgdef=m.msgdef or None, type_hash=m.type_hash or None)
                    known.add(m.topic)
                writer.write(m.topic, m.data, m.log_time_ns)
                report.topics[m.topic] = report.topics.get(m.topic, 0) + 1
    if not report.topics:
        shutil.rmtree(scratch if in_place else target, ignore_errors=True)
        raise RepairError(f'no complete message found in {", ".join(p.name for p in files)}')
    if in_place:
        _swap_in(bag_dir, target, files)
        scratch.rmdir()
    return report


def _swap_in(bag_dir: Path, repaired: Path, damaged: list[Path]) -> None:
    """Move the damaged files aside and the repaired bag's files into ``bag_dir``."""
    aside = bag_dir / 'damaged'
    aside.mkdir(exist_ok=True)
    for p in damaged + [bag_dir / 'metadata.yaml']:
        if p.exists():
            os.replace(p, aside / p.name)
    for p in repaired.iterdir():
        os.replace(p, bag_dir / p.name)
    repaired.rmdir()
