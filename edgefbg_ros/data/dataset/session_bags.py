"""Recordings as calibration bags, and the ids a bag carries (docs/design.md §5–§6).

A bag says which recording it is in its ``metadata.yaml`` ``custom_data`` (rosbag2's
free-form str → str map): ``edgefbg.session``, ``edgefbg.setup``, ``edgefbg.sensor`` and
``edgefbg.meta`` (JSON). The recorder writes setup and sensor from its parameters, and
:func:`write_calibration_bag` writes all four, so ``edgefbg dataset build`` (pairing) can fill
the data set's id columns from the bags; :func:`bag_ids` reads them back.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

import edgefbg_ros.data.bag.messages as msgs
from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
)
from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.qos import QOS_RELIABLE, QOS_TRANSIENT_LOCAL
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.data.dataset.arrays import Dataset, is_per_sample, validate_arrays

KEY_SESSION, KEY_SETUP, KEY_SENSOR, KEY_META = (
    'edgefbg.session', 'edgefbg.setup', 'edgefbg.sensor', 'edgefbg.meta')
"""``custom_data`` keys of a bag's ``metadata.yaml``."""


@dataclass(frozen=True)
class BagIds:
    """What a bag says about its recording; None where it says nothing (or nonsense)."""

    session: int | None = None
    setup: int | None = None
    sensor: int | None = None
    meta: dict = field(default_factory=dict)


def custom_data(*, session: int | None = None, setup: int | None = None,
                sensor: int | None = None, meta: str | None = None) -> dict[str, str]:
    """The ``custom_data`` entries for the given ids (None ones left out)."""
    out = {KEY_SESSION: session, KEY_SETUP: setup, KEY_SENSOR: sensor}
    out = {k: str(int(v)) for k, v in out.items() if v is not None}
    if meta is not None:
        out[KEY_META] = meta
    return out


def _int(custom: Mapping, key: str) -> int | None:
    try:
        return int(custom[key]) if key in custom else None
    except (TypeError, ValueError):
        return None


def bag_ids(custom: Mapping | None) -> BagIds:
    """Ids from a bag's ``custom_data``; an unparsable value counts as absent."""
    custom = custom or {}
    try:
        meta = json.loads(custom.get(KEY_META, '{}'))
    except (TypeError, json.JSONDecodeError):
        meta = {}
    return BagIds(_int(custom, KEY_SESSION), _int(custom, KEY_SETUP), _int(custom, KEY_SENSOR),
                  meta if isinstance(meta, dict) else {})


def write_calibration_bag(path: str | Path, arrays: Mapping | Dataset, *,
                          compression: str = 'zstd', **writer_options) -> Path:
    """Write one recording (a data set of one session) as a calibration bag.

    ``/fbg/wavelengths`` once (transient local), then per sample ``/fbg/spectra`` and
    ``/mocap/markers`` with the same ``header.stamp`` = ``stamp_ns`` (NaN markers stay NaN);
    log time = stamp. Session, setup, sensor and ``meta`` go to ``custom_data``.
    """
    clean = validate_arrays(arrays.arrays() if isinstance(arrays, Dataset) else arrays)
    ids = np.unique(np.stack([clean['sensor'], clean['setup'], clean['session']], 1), axis=0)
    if len(ids) != 1:
        raise BagError(f'a calibration bag holds one session, got {len(ids)} '
                       '(use write_calibration_bags)')
    sensor, setup, session = (int(v) for v in ids[0])
    custom = custom_data(session=session, setup=setup, sensor=sensor, meta=clean['meta'])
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


def write_calibration_bags(out_dir: str | Path, arrays: Mapping | Dataset,
                           **options) -> list[Path]:
    """One calibration bag per recording under ``out_dir``: ``setup<k>_session<m>``.

    With more than one sensor in the set the name gets a ``sensor<j>_`` prefix.
    """
    clean = validate_arrays(arrays.arrays() if isinstance(arrays, Dataset) else arrays)
    out_dir = Path(out_dir)
    ids = np.stack([clean['sensor'], clean['setup'], clean['session']], 1)
    several_sensors = len(np.unique(clean['sensor'])) > 1
    meta = json.loads(clean['meta'])
    paths = []
    for sensor, setup, session in np.unique(ids, axis=0).tolist():
        sel = (ids == (sensor, setup, session)).all(axis=1)
        part = {k: (v[sel] if is_per_sample(v, len(ids)) and k != 'wavelengths' else v)
                for k, v in clean.items()}
        part['meta'] = json.dumps({**meta, 'sensor': sensor, 'setup': setup,
                                   'session': session})
        name = f'setup{setup}_session{session}'
        if several_sensors:
            name = f'sensor{sensor}_{name}'
        paths.append(write_calibration_bag(out_dir / name, part, **options))
    return paths
