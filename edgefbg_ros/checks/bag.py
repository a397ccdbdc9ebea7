"""Rules of a recorded bag (docs/design.md §6), as a list of violations.

A bag is a rosbag2 directory in MCAP storage: ``metadata.yaml`` plus ``*.mcap``, CDR messages,
``ros2msg`` schemas. A calibration session carries at least ``/fbg/spectra``,
``/fbg/wavelengths`` and ``/mocap/markers``; every message of those topics (and of
``/fbg/shape`` where recorded) must have the layout of §3, and the message counts of
``metadata.yaml`` must be what the files hold (what ``ros2 bag info`` would show). Reading
goes through the package's bag reader (`data.bag`), so CRCs are verified as a player would.
"""

from __future__ import annotations

from collections import Counter
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import (
    BINS,
    FRAME_ID,
    POINTS,
    SPECTRA_ENCODING,
    SPECTRA_PER_SAMPLE,
    SPECTRA_STEP,
    TOPIC_MOCAP,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_TYPES,
    TOPIC_WAVELENGTHS,
    wavelength_grid,
)
from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.messages import MessageError, deserialize
from edgefbg_ros.data.bag.reader import bag_topics, read_messages, read_metadata

REQUIRED_TOPICS = (TOPIC_SPECTRA, TOPIC_WAVELENGTHS, TOPIC_MOCAP)
"""Topics every calibration session records (§6)."""
WAVELENGTH_ATOL_NM = 1e-3
MAX_REPORTED = 3
"""Violations of one kind reported per topic before the rest are only counted."""


def _spectra(m) -> str | None:
    layout = (m.encoding, m.height, m.width, m.step, m.is_bigendian)
    want = (SPECTRA_ENCODING, SPECTRA_PER_SAMPLE, BINS, SPECTRA_STEP, 0)
    if layout != want:
        return f'Image layout (encoding, height, width, step, is_bigendian) {layout} != {want}'
    if len(m.data) != SPECTRA_PER_SAMPLE * SPECTRA_STEP:
        return f'Image data has {len(m.data)} bytes, not {SPECTRA_PER_SAMPLE * SPECTRA_STEP}'
    if m.header.frame_id != FRAME_ID:
        return f"frame_id '{m.header.frame_id}' != '{FRAME_ID}'"
    return None


def _wavelengths(m) -> str | None:
    w = np.asarray(m.data, np.float64)
    if w.shape != (BINS,) or not np.allclose(w, wavelength_grid(), atol=WAVELENGTH_ATOL_NM):
        return f'wavelength axis is not linspace(812, 871, {BINS}) nm ({w.size} values)'
    return None


def _poses(m) -> str | None:
    if len(m.poses) != POINTS:
        return f'{len(m.poses)} poses, not {POINTS}'
    if m.header.frame_id != FRAME_ID:
        return f"frame_id '{m.header.frame_id}' != '{FRAME_ID}'"
    return None


_LAYOUT = {TOPIC_SPECTRA: _spectra, TOPIC_WAVELENGTHS: _wavelengths, TOPIC_MOCAP: _poses,
           TOPIC_SHAPE: _poses}


def _topics(path: Path, out: list[str]) -> dict:
    topics = bag_topics(path)
    for name in REQUIRED_TOPICS:
        if name not in topics:
            out.append(f'{name} is not recorded (a calibration session has '
                       f'{", ".join(REQUIRED_TOPICS)})')
    for name, info in topics.items():
        want = TOPIC_TYPES.get(name)
        if want and info.msgtype != want:
            out.append(f'{name} is {info.msgtype}, the contract says {want}')
    return topics


def _messages(path: Path, topics: dict, out: list[str]) -> Counter:
    counts: Counter = Counter()
    bad: Counter = Counter()
    checked = [t for t in _LAYOUT if t in topics and topics[t].msgtype == TOPIC_TYPES[t]]
    for msg in read_messages(path):
        counts[msg.topic] += 1
        if msg.topic not in checked:
            continue
        try:
            why = _LAYOUT[msg.topic](deserialize(msg.rawdata, TOPIC_TYPES[msg.topic]))
        except MessageError as exc:
            why = str(exc)
        if why:
            bad[msg.topic] += 1
            if bad[msg.topic] <= MAX_REPORTED:
                out.append(f'{msg.topic} message {counts[msg.topic]}: {why}')
    for topic, k in bad.items():
        if k > MAX_REPORTED:
            out.append(f'{topic}: {k - MAX_REPORTED} more malformed messages')
    return counts


def check_bag(path: Path) -> list[str]:
    """Violations of §6 by the bag directory at ``path``."""
    if not path.is_dir():
        return [f'{path}: a bag is a directory with metadata.yaml and *.mcap']
    out: list[str] = []
    try:
        info = read_metadata(path)
        if info['storage_identifier'] != 'mcap':
            out.append(f"storage is '{info['storage_identifier']}', the contract says mcap")
        if not any(str(p).endswith('.mcap') for p in info['relative_file_paths']):
            out.append('metadata.yaml lists no .mcap file')
        topics = _topics(path, out)
        counts = _messages(path, topics, out)
    except BagError as exc:
        return out + [str(exc)]
    for name in REQUIRED_TOPICS:
        if name in topics and not counts[name]:
            out.append(f'{name} has no messages (a calibration session records it)')
    for name, t in topics.items():
        if t.message_count != counts[name]:
            out.append(f'metadata.yaml says {t.message_count} messages on {name}, '
                       f'the files hold {counts[name]}')
    return out
