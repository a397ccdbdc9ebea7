"""Bags → data sets: pair each spectra sample with the mocap frame nearest in stamp.

docs/design.md §6: a calibration session records ``/fbg/spectra`` and ``/mocap/markers``; a
data set is built by pairing each spectra triplet with the mocap frame nearest in ``header.stamp``
within a bounded tolerance. Header stamps, not log (receive) times, are compared, because the
stamp is the acquisition time of the newest spectrum and of the mocap frame. Everything that
is not paired is counted by reason in a :class:`PairingReport`. ``edgefbg dataset build``,
:func:`edgefbg_ros.data.dataset.load.load_dataset` on bags, and ``edgefbg evaluate --data BAG``
share this one implementation.

A lab's mocap (markers in a world frame, a base rigid body, unlabeled markers) is read by
:func:`read_mocap` with :class:`~edgefbg_ros.data.dataset.mocap.MocapOptions`, the geometry
being :mod:`edgefbg_ros.data.dataset.mocap`; without options the markers are read as the
contract has them (docs/design.md §5).
"""

from __future__ import annotations

import json
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

import edgefbg_ros.data.bag.messages as msgs
from edgefbg_ros.contract import (
    POINTS,
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    wavelength_grid,
)
from edgefbg_ros.data.bag.reader import read_messages, read_metadata
from edgefbg_ros.data.dataset.arrays import DatasetError
from edgefbg_ros.data.dataset.mocap import REFUSALS, MocapOptions, prepare_frames
from edgefbg_ros.data.dataset.session_bags import BagIds, bag_ids

DEFAULT_TOLERANCE_MS = 5.0
"""Half the frame period at 100 Hz: a mocap frame farther away belongs to another sample."""

REASONS = {
    'bad_spectra': 'spectra message not a 32FC1 3x125 Image',
    'nonfinite_spectra': 'spectra contain NaN/inf',
    'duplicate_spectra': 'a second spectra message with the same stamp',
    'bad_mocap': f'mocap message without {POINTS} markers',
    'duplicate_mocap': 'a second mocap frame with the same stamp',
    'no_mocap': 'the bag has no usable mocap frame at all',
    'outside_tolerance': 'nearest mocap frame farther than the tolerance',
    'all_markers_lost': 'the nearest mocap frame has every marker NaN',
    **{k: f'mocap frame refused: {v}' for k, v in REFUSALS.items()},
}
"""Why a spectra sample (or a mocap frame) is dropped; the mocap refusals of
:data:`~edgefbg_ros.data.dataset.mocap.REFUSALS` (and ``bad_mocap``/``duplicate_mocap``) count
mocap frames."""

TYPE_BASE_POSE = 'geometry_msgs/msg/PoseStamped'
"""Type of a ``--base-pose-topic``: the pose of ``fbg_base`` in the markers' frame."""


@dataclass
class BagPairing:
    """Pairing statistics of one bag."""

    bag: str
    session: int
    setup: int
    sensor: int = 0
    spectra: int = 0
    mocap: int = 0
    paired: int = 0
    dropped: dict[str, int] = field(default_factory=dict)
    """Spectra samples (and, for ``bad_mocap``/``duplicate_mocap`` and the mocap refusals,
    mocap frames) by reason."""
    mocap_reused: int = 0
    """Mocap frames that are the nearest frame of more than one spectra sample."""
    dt_ms_median: float | None = None
    dt_ms_max: float | None = None
    warnings: list[str] = field(default_factory=list)


@dataclass
class PairingReport:
    """What :func:`dataset_from_bags` paired and dropped, per bag and in total."""

    tolerance_ms: float
    bags: list[BagPairing] = field(default_factory=list)

    @property
    def paired(self) -> int:
        """Samples in the data set."""
        return sum(b.paired for b in self.bags)

    @property
    def dropped(self) -> dict[str, int]:
        """Dropped counts by reason, all bags."""
        total: Counter = Counter()
        for b in self.bags:
            total.update(b.dropped)
        return dict(total)

    mocap: MocapOptions = field(default_factory=MocapOptions)

    def to_dict(self) -> dict:
        """JSON-ready form (goes into the data set's ``meta``; ``mocap`` only with options)."""
        out = {'tolerance_ms': self.tolerance_ms, 'paired': self.paired,
               'dropped': self.dropped, 'bags': [asdict(b) for b in self.bags]}
        if not self.mocap.is_contract:
            out['mocap'] = self.mocap.to_dict()
        return out

    def summary(self) -> str:
        """Human-readable lines: one per bag, then the totals with the reasons spelled out."""
        lines = []
        for b in self.bags:
            drops = ', '.join(f'{k} {v}' for k, v in sorted(b.dropped.items())) or 'none'
            dt = (f' (|dt| median {b.dt_ms_median:.3g} ms, max {b.dt_ms_max:.3g} ms)'
                  if b.paired else '')
            lines.append(f'{b.bag}: session {b.session} setup {b.setup} sensor {b.sensor}: '
                         f'{b.spectra} spectra, '
                         f'{b.mocap} mocap -> {b.paired} paired{dt}; dropped: {drops}')
            refused = mocap_refusal_line(b.dropped, b.mocap)
            if refused:
                lines.append(f'  {refused}')
            lines.extend(f'  warning: {w}' for w in b.warnings)
        lines.append(f'total: {self.paired} samples within {self.tolerance_ms:g} ms')
        for reason, count in sorted(self.dropped.items()):
            lines.append(f'  dropped {count:6d}  {reason}: {REASONS[reason]}')
        return '\n'.join(lines)


def mocap_refusal_line(dropped: dict[str, int], frames: int) -> str:
    """One line naming how many of ``frames`` mocap frames were refused and why ('' if none)."""
    refused = {k: v for k, v in dropped.items() if k in REFUSALS and v}
    if not refused:
        return ''
    why = ', '.join(f'{v} {k} ({REFUSALS[k]})' for k, v in sorted(refused.items()))
    return f'mocap: {sum(refused.values())} of {frames} frames refused: {why}'


def nearest_by_stamp(query_ns: np.ndarray, ref_ns: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each query stamp the index of the nearest reference stamp and the offset (ns).

    ``ref_ns`` must be sorted ascending. Ties go to the earlier reference. Offsets are
    ``ref - query``. With no references, indices are -1 and offsets the int64 maximum.
    """
    query_ns = np.asarray(query_ns, np.int64)
    ref_ns = np.asarray(ref_ns, np.int64)
    if len(ref_ns) == 0:
        return (np.full(len(query_ns), -1, np.int64),
                np.full(len(query_ns), np.iinfo(np.int64).max, np.int64))
    right = np.clip(np.searchsorted(ref_ns, query_ns), 0, len(ref_ns) - 1)
    left = np.clip(right - 1, 0, len(ref_ns) - 1)
    d_left, d_right = np.abs(ref_ns[left] - query_ns), np.abs(ref_ns[right] - query_ns)
    idx = np.where(d_left <= d_right, left, right)
    return idx, ref_ns[idx] - query_ns


def read_posearray_topic(bag: str | Path, topic: str = TOPIC_MOCAP,
                         report: BagPairing | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps int64 [M] sorted, points float32 [M,21,3])`` of a PoseArray topic.

    Frames without 21 poses or repeating a stamp are dropped (and counted in ``report``).
    Used for ``/mocap/markers`` and, by ``evaluate --recorded``, for ``/fbg/shape``.
    """
    stamps, frames = _read_posearray_frames(bag, topic, report, POINTS)
    points = np.stack(frames) if len(stamps) else np.zeros((0, POINTS, 3), np.float32)
    return stamps, points


def _read_posearray_frames(bag, topic: str, report: BagPairing | None, count: int | None
                           ) -> tuple[np.ndarray, list[np.ndarray]]:
    """Sorted stamps and their ``[K, 3]`` frames; ``K == count`` unless ``count`` is None."""
    drops: Counter = Counter()
    frames: dict[int, np.ndarray] = {}
    for m in read_messages(bag, [topic]):
        try:
            pts, stamp = msgs.posearray_cdr_to_points(m.rawdata)
        except msgs.MessageError:
            drops['bad_mocap'] += 1
            continue
        if count is not None and pts.shape != (count, 3):
            drops['bad_mocap'] += 1
        elif stamp in frames:
            drops['duplicate_mocap'] += 1
        else:
            frames[stamp] = pts
    if report is not None:
        report.mocap = len(frames) + sum(drops.values())
        _count(report, drops)
    stamps = np.array(sorted(frames), np.int64)
    return stamps, [frames[s] for s in stamps.tolist()]


def _count(report: BagPairing, drops) -> None:
    for k, v in drops.items():
        if v:
            report.dropped[k] = report.dropped.get(k, 0) + v


def read_pose_topic(bag: str | Path, topic: str, report: BagPairing | None = None
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(stamps int64 [P] sorted, translation [P,3], quaternion xyzw [P,4])`` of a topic.

    The topic holds ``geometry_msgs/msg/PoseStamped``: a base rigid body, the pose of
    ``fbg_base`` in the markers' frame (``--base-pose-topic``, docs/design.md §8).

    Unreadable messages and repeated stamps are left out, with a warning in ``report``.
    """
    poses: dict[int, tuple] = {}
    bad = 0
    for m in read_messages(bag, [topic]):
        try:
            msg = msgs.deserialize(m.rawdata, TYPE_BASE_POSE)
        except msgs.MessageError:
            bad += 1
            continue
        stamp = msgs.time_to_ns(msg.header.stamp)
        p, q = msg.pose.position, msg.pose.orientation
        poses.setdefault(stamp, ((p.x, p.y, p.z), (q.x, q.y, q.z, q.w)))
    if report is not None and bad:
        report.warnings.append(f'{bad} unreadable {TYPE_BASE_POSE} message(s) on {topic}')
    stamps = np.array(sorted(poses), np.int64)
    trans = np.array([poses[s][0] for s in stamps.tolist()], float).reshape(-1, 3)
    quats = np.array([poses[s][1] for s in stamps.tolist()], float).reshape(-1, 4)
    return stamps, trans, quats


def read_mocap(bag: str | Path, options: MocapOptions | None = None,
               tolerance_ms: float = DEFAULT_TOLERANCE_MS, report: BagPairing | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
    """``(stamps int64 [M] sorted, markers float32 [M,21,3] in fbg_base)`` of ``/mocap/markers``.

    Without ``options`` (or with the default ones) this is :func:`read_posearray_topic`: the
    contract's markers (docs/design.md §5). With them, each frame is moved to ``fbg_base`` by
    the fixed base pose or by the base pose on ``options.base_pose_topic`` nearest in stamp
    (within ``tolerance_ms``), ordered when unlabeled (any number of markers) and checked
    (:func:`~edgefbg_ros.data.dataset.mocap.prepare_frames`); refused frames are left out and
    counted in ``report`` by reason.
    """
    options = options or MocapOptions()
    if options.is_contract:
        return read_posearray_topic(bag, TOPIC_MOCAP, report)
    stamps, frames = _read_posearray_frames(bag, TOPIC_MOCAP, report,
                                            None if options.unlabeled else POINTS)
    poses = None
    if options.base_pose_topic:
        p_stamps, trans, quats = read_pose_topic(bag, options.base_pose_topic, report)
        if not len(p_stamps) and report is not None:
            report.warnings.append(f'no {TYPE_BASE_POSE} message on {options.base_pose_topic}')
        poses = (np.full((len(stamps), 3), np.nan), np.full((len(stamps), 4), np.nan))
        if len(p_stamps):
            idx, dt = nearest_by_stamp(stamps, p_stamps)
            near = np.abs(dt) <= tolerance_ms * 1e6
            poses[0][near], poses[1][near] = trans[idx[near]], quats[idx[near]]
    points, kept, refused = prepare_frames(frames, options, poses)
    if report is not None:
        _count(report, refused)
    return stamps[kept], points[kept]


def _read_spectra(bag: Path, rep: BagPairing) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    drops: Counter = Counter()
    wavelengths = None
    samples: dict[int, np.ndarray] = {}
    for m in read_messages(bag, [TOPIC_SPECTRA, TOPIC_WAVELENGTHS]):
        if m.topic == TOPIC_WAVELENGTHS:
            if wavelengths is None:
                try:
                    wavelengths = msgs.cdr_to_wavelengths(m.rawdata)
                except msgs.MessageError as exc:
                    rep.warnings.append(f'unreadable {TOPIC_WAVELENGTHS}: {exc}')
            continue
        rep.spectra += 1
        try:
            triplet, stamp = msgs.cdr_to_spectra(m.rawdata)
        except msgs.MessageError:
            drops['bad_spectra'] += 1
            continue
        if not np.isfinite(triplet).all():
            drops['nonfinite_spectra'] += 1
        elif stamp in samples:
            drops['duplicate_spectra'] += 1
        else:
            samples[stamp] = triplet
    for k, v in drops.items():
        rep.dropped[k] = rep.dropped.get(k, 0) + v
    if wavelengths is None:
        rep.warnings.append(f'no {TOPIC_WAVELENGTHS} message: assuming the contract grid '
                            '812-871 nm, 125 bins')
        wavelengths = wavelength_grid()
    stamps = np.array(sorted(samples), np.int64)
    spectra = (np.stack([samples[s] for s in stamps.tolist()]) if len(stamps)
               else np.zeros((0, 3, 125), np.float32))
    return wavelengths, stamps, spectra


def pair_bag(bag: str | Path, tolerance_ms: float = DEFAULT_TOLERANCE_MS,
             session: int = 0, setup: int = 0, sensor: int = 0,
             mocap: MocapOptions | None = None) -> tuple[dict, BagPairing]:
    """Pair one bag: arrays of its paired samples (no ``meta``) and its statistics.

    ``mocap``: how the bag's markers relate to the contract (:func:`read_mocap`).
    """
    bag = Path(bag)
    rep = BagPairing(bag=str(bag), session=session, setup=setup, sensor=sensor)
    wavelengths, s_stamps, spectra = _read_spectra(bag, rep)
    m_stamps, markers = read_mocap(bag, mocap, tolerance_ms, rep)
    keep = np.zeros(len(s_stamps), bool)
    idx = np.zeros(len(s_stamps), np.int64)
    if len(s_stamps) and not len(m_stamps):
        rep.dropped['no_mocap'] = rep.dropped.get('no_mocap', 0) + len(s_stamps)
    elif len(s_stamps):
        idx, dt = nearest_by_stamp(s_stamps, m_stamps)
        within = np.abs(dt) <= tolerance_ms * 1e6
        lost = ~np.isfinite(markers[idx]).any(axis=(1, 2))
        keep = within & ~lost
        for reason, count in (('outside_tolerance', int((~within).sum())),
                              ('all_markers_lost', int((within & lost).sum()))):
            if count:
                rep.dropped[reason] = rep.dropped.get(reason, 0) + count
        if keep.any():
            adt = np.abs(dt[keep]) / 1e6
            rep.dt_ms_median, rep.dt_ms_max = float(np.median(adt)), float(adt.max())
            used = np.bincount(idx[keep], minlength=len(m_stamps))
            rep.mocap_reused = int((used > 1).sum())
    rep.paired = int(keep.sum())
    arrays = {'spectra': spectra[keep], 'wavelengths': wavelengths,
              'points': markers[idx[keep]] if keep.any() else np.zeros((0, POINTS, 3),
                                                                         np.float32),
              'stamp_ns': s_stamps[keep],
              'session': np.full(rep.paired, session, np.int32),
              'setup': np.full(rep.paired, setup, np.int32),
              'sensor': np.full(rep.paired, sensor, np.int32)}
    return arrays, rep


def dataset_from_bags(paths, tolerance_ms: float = DEFAULT_TOLERANCE_MS,
                      mocap: MocapOptions | None = None) -> tuple[dict, PairingReport]:
    """Build a data set (docs/design.md §5 arrays) from calibration bags, and say what was dropped.

    ``mocap`` says how the bags' markers relate to the contract (a world frame with the base's
    pose, unlabeled markers: :class:`~edgefbg_ros.data.dataset.mocap.MocapOptions`,
    :func:`read_mocap`); None means the contract's ordered markers in ``fbg_base``.

    Session, setup and sensor ids come from the bag's ``custom_data``
    (:func:`~edgefbg_ros.data.dataset.session_bags.bag_ids`: written by the recorder from its
    ``session``/``setup``/``sensor`` parameters and by ``write_calibration_bag``); a bag without
    a session id becomes a new session (numbered after the largest known id), without a setup
    or sensor id setup or sensor 0. Raises :class:`DatasetError` when no sample at all could
    be paired, naming the reasons; :class:`~edgefbg_ros.data.bag.format.BagError` when a bag
    cannot be read.
    """
    if isinstance(paths, (str, Path)):
        paths = [paths]
    paths = [Path(p) for p in paths]
    if not paths:
        raise DatasetError('no bags given')
    if tolerance_ms < 0:
        raise DatasetError(f'tolerance must be >= 0 ms, got {tolerance_ms}')
    ids = [bag_ids(read_metadata(p).get('custom_data')) if p.is_dir() else BagIds()
           for p in paths]
    next_session = max([i.session for i in ids if i.session is not None], default=-1) + 1
    mocap = mocap or MocapOptions()
    report = PairingReport(tolerance_ms=float(tolerance_ms), mocap=mocap)
    parts = []
    for p, bag in zip(paths, ids):
        session = bag.session
        if session is None:
            session, next_session = next_session, next_session + 1
        arrays, rep = pair_bag(p, tolerance_ms, session=session, setup=bag.setup or 0,
                               sensor=bag.sensor or 0, mocap=mocap)
        report.bags.append(rep)
        parts.append(arrays)
    if report.paired == 0:
        raise DatasetError(f'no spectra sample could be paired with mocap within '
                           f'{tolerance_ms:g} ms:\n{report.summary()}')
    wl = [a['wavelengths'] for a in parts if len(a['spectra'])]
    if any(not np.allclose(w, wl[0], atol=1e-3) for w in wl):
        raise DatasetError('the bags have different wavelength axes')
    out = {k: np.concatenate([a[k] for a in parts])
           for k in ('spectra', 'points', 'stamp_ns', 'session', 'setup', 'sensor')}
    out['wavelengths'] = wl[0].astype(np.float32)
    out['meta'] = json.dumps({'source': 'bags', 'bags': [str(p) for p in paths],
                              'bag_meta': [i.meta for i in ids],
                              'pairing': report.to_dict()}, sort_keys=True)
    return out, report
