"""``edgefbg bag info|repair``: what ``ros2 bag info`` shows, and recovery after a crash.

``info`` reads ``metadata.yaml`` (or a bare ``.mcap``'s summary), checks every file's MCAP
summary, so a torn file is reported instead of trusted, and then reads every message
(decompression and chunk CRCs) and counts them, so a damaged chunk is an error (exit 1), not a
bag reported fine; ``--quick`` skips that read and says the bag is unverified. ``repair``
rebuilds a bag whose recorder was killed (:mod:`edgefbg_ros.data.bag.repair`).
"""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.reader import (
    bag_files,
    bag_topics,
    open_mcap,
    read_messages,
    read_metadata,
)
from edgefbg_ros.data.bag.repair import repair_bag


def _file_summary(path: Path) -> dict:
    """Message count and time span from one file's MCAP summary; BagError if it is torn.

    The summary is read through :func:`edgefbg_ros.data.bag.reader.open_mcap`, which checks the
    footer's summary CRC and the statistics' consistency before they are reported.
    """
    try:
        with open(path, 'rb') as handle:
            size = os.fstat(handle.fileno()).st_size
            _, summary = open_mcap(handle, path)
    except OSError as exc:
        raise BagError(f'{path}: cannot read ({exc})') from None
    if summary is None or summary.statistics is None:
        raise BagError(f'{path}: MCAP without summary statistics')
    stats = summary.statistics
    return {'path': path.name, 'size_bytes': size, 'message_count': int(stats.message_count),
            'start_ns': int(stats.message_start_time), 'end_ns': int(stats.message_end_time),
            'chunks': int(stats.chunk_count)}


def bag_info(bag: str | Path, *, verify: bool = False) -> dict:
    """Files, sizes, storage, duration, start/end and per-topic type/count of a bag.

    ``verify`` reads every message (decompression and CRCs) and adds ``verified_messages``.
    """
    bag = Path(bag)
    meta = read_metadata(bag) if bag.is_dir() else None
    if meta is not None and meta['storage_identifier'] != 'mcap':
        counts = {f.get('path'): f.get('message_count', 0) for f in meta.get('files') or []}
        files = [{'path': p.name, 'size_bytes': p.stat().st_size,
                  'message_count': int(counts.get(p.name, 0))} for p in bag_files(bag)]
    else:
        files = [_file_summary(p) for p in bag_files(bag)]
    topics = bag_topics(bag)
    if meta is not None:
        try:
            start = int(meta['starting_time']['nanoseconds_since_epoch'])
            duration = int(meta['duration']['nanoseconds'])
            count = int(meta['message_count'])
        except (KeyError, TypeError, ValueError) as exc:
            raise BagError(f'{bag}/metadata.yaml: missing or bad field ({exc})') from None
        storage, distro = meta['storage_identifier'], str(meta.get('ros_distro') or '')
    else:
        start = min((f['start_ns'] for f in files if f['message_count']), default=0)
        end = max((f['end_ns'] for f in files if f['message_count']), default=0)
        duration, count = end - start, sum(f['message_count'] for f in files)
        storage, distro = 'mcap', ''
    in_files = sum(f['message_count'] for f in files)
    info = {
        'path': str(bag), 'files': files, 'size_bytes': sum(f['size_bytes'] for f in files),
        'storage_identifier': storage, 'ros_distro': distro, 'duration_ns': duration,
        'start_ns': start, 'end_ns': start + duration, 'message_count': count,
        'topics': [{'name': t.name, 'type': t.msgtype, 'count': t.message_count,
                    'serialization_format': 'cdr', 'offered_qos': t.offered_qos}
                   for t in sorted(topics.values(), key=lambda t: t.name)],
        'warnings': [] if in_files == count else [
            f'metadata.yaml counts {count} messages, the files hold {in_files}'],
    }
    if verify:
        info['verified_messages'] = sum(1 for _ in read_messages(bag))
        if info['verified_messages'] != count:
            info['warnings'].append(f'read {info["verified_messages"]} messages, metadata '
                                    f'says {count}')
    return info


def _size(n: float) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{int(n)} B'
        n /= 1024
    return f'{n:.1f} GiB'


def _time(ns: int) -> str:
    when = datetime.datetime.fromtimestamp(ns / 1e9, datetime.timezone.utc)
    return f'{when:%b %d %Y %H:%M:%S.%f} UTC ({ns // 10**9}.{ns % 10**9:09d})'


def format_info(info: dict) -> str:
    """The ``ros2 bag info`` layout."""
    pad = ' ' * 19
    files = f'\n{pad}'.join(f'{f["path"]} ({_size(f["size_bytes"])})' for f in info['files'])
    topics = f'\n{pad}'.join(
        f'Topic: {t["name"]} | Type: {t["type"]} | Count: {t["count"]} | '
        f'Serialization Format: {t["serialization_format"]}' for t in info['topics'])
    lines = [f'Files:             {files}',
             f'Bag size:          {_size(info["size_bytes"])}',
             f'Storage id:        {info["storage_identifier"]}',
             f'ROS Distro:        {info["ros_distro"] or "unknown"}',
             f'Duration:          {info["duration_ns"] / 1e9:.9f}s',
             f'Start:             {_time(info["start_ns"])}',
             f'End:               {_time(info["end_ns"])}',
             f'Messages:          {info["message_count"]}',
             f'Topic information: {topics}']
    if 'verified_messages' in info:
        lines.append(f'Verified:          {info["verified_messages"]} messages read')
    else:
        lines.append('Verified:          no (--quick: summaries only, chunk CRCs not checked)')
    lines += [f'Warning:           {w}' for w in info['warnings']]
    return '\n'.join(lines)


def _info(args) -> int:
    info = bag_info(args.bag, verify=not args.quick)
    print(json.dumps(info, indent=1) if args.json else format_info(info))
    return 1 if info['warnings'] else 0


def _intact(bag: Path) -> bool:
    try:
        bag_info(bag, verify=True)
    except BagError:
        return False
    return True


def _repair(args) -> int:
    bag = Path(args.bag)
    if args.output is None and not args.force and _intact(bag):
        print(f'{bag} is intact (metadata.yaml and every file readable); nothing to repair '
              '(--force rewrites it anyway)')
        return 0
    report = repair_bag(bag, args.output, compression=args.compression)
    print(report.summary())
    return 0


def add_parser(subparsers) -> None:
    """Register ``edgefbg bag info`` and ``edgefbg bag repair``."""
    parser = subparsers.add_parser('bag', help='bag tools: info, repair',
                                   description=__doc__.splitlines()[0])
    verbs = parser.add_subparsers(dest='bag_verb', metavar='{info,repair}', required=True)
    info = verbs.add_parser('info', help='files, topics, types, counts, duration, sizes')
    info.add_argument('bag', help='bag directory or .mcap file')
    info.add_argument('--json', action='store_true', help='print JSON instead of text')
    info.add_argument('--quick', action='store_true',
                      help='only read the summaries; skip reading every message (CRCs)')
    info.add_argument('--verify', action='store_true',
                      help='read every message (decompression, CRCs): the default')
    info.set_defaults(func=_info)
    repair = verbs.add_parser('repair', help='recover the complete chunks of a bag whose '
                              'recorder died and rewrite it with metadata.yaml')
    repair.add_argument('bag', help='bag directory')
    repair.add_argument('-o', '--output', help='write the repaired bag here instead of in '
                        'place (in place keeps the damaged files under BAG/damaged/)')
    repair.add_argument('--compression', default='zstd', choices=('zstd', 'lz4', 'none'))
    repair.add_argument('--force', action='store_true', help='rewrite even an intact bag')
    repair.set_defaults(func=_repair)
