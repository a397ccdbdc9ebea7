"""What the page shows, built from the topics alone (docs/design.md §3): the view model.

:class:`LiveState` takes each message as the CDR bytes the subscription delivered and the
time it arrived, and keeps only what the page needs: the newest shape and ground truth, the
tip error of every shape/mocap pair with the same stamp (the driver stamps both with the
spectra's acquisition time, the inference node copies it), rates and latency (arrival time -
``header.stamp``) as this process sees them, and the newest ``/diagnostics`` status of each
node. Nothing comes from a node's internals, so the page is what any subscriber would see.
:meth:`LiveState.snapshot` turns it into one JSON-able dict (mm, NaN -> ``None``) that the
server pushes as it is; its ``status`` is ``live``, ``rejecting`` (the inference node counts
refused frames, reasons from its ``rejected_<reason>`` values) or ``no data`` (``nodata``
names the silent topics). Thread-safe: ROS callbacks write, the server thread reads.
"""

from __future__ import annotations

import collections
import math
import threading
from dataclasses import dataclass, field

import numpy as np

from edgefbg_ros.contract import (
    BINS,
    TOPIC_DIAGNOSTICS,
    TOPIC_MOCAP,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TYPE_DIAGNOSTICS,
    wavelength_grid,
)
from edgefbg_ros.data.bag.messages import (
    MessageError,
    cdr_to_spectra,
    cdr_to_wavelengths,
    deserialize,
)
from edgefbg_ros.runtime.stats import LatencyStats, RateMeter
from edgefbg_ros.viewer.decode import header_stamp_ns, posearray_positions
from edgefbg_ros.viewer.viewer_config import ViewerConfig

REQUIRED = (TOPIC_SHAPE, TOPIC_SPECTRA)
"""Topics whose silence is "no data"; ``/mocap/markers`` only once it has been seen."""
WATCHED = (TOPIC_SHAPE, TOPIC_SPECTRA, TOPIC_MOCAP, TOPIC_DIAGNOSTICS)
LEVELS = {0: 'ok', 1: 'warn', 2: 'error', 3: 'stale'}
REJECTED_PREFIX = 'rejected_'
_PAIR_BACKLOG = 256
"""Stamps kept on each side while waiting for the other half of a shape/mocap pair."""


def _finite_or_none(x: float) -> float | None:
    return float(x) if math.isfinite(x) else None


def _mm(points: np.ndarray) -> list:
    """Positions in m -> nested lists in mm, rounded to 10 µm, ``None`` where not finite."""
    mm = np.round(1e3 * np.asarray(points, np.float64), 2)
    return [[_finite_or_none(v) for v in row] for row in mm.tolist()]


def _number(text: str) -> float | None:
    try:
        value = float(text)
    except (TypeError, ValueError):
        return None
    return value if math.isfinite(value) else None


@dataclass
class _Topic:
    rate: RateMeter
    count: int = 0
    last_ns: int | None = None
    bad: int = 0
    last_error: str = ''


@dataclass
class _Status:
    name: str
    level: str
    message: str
    hardware_id: str
    values: dict[str, str]
    received_ns: int
    rejected_recent: dict[str, int] = field(default_factory=dict)


class LiveState:
    """The viewer's state; ``on_*`` take ``(raw CDR bytes, arrival time in ns)``."""

    def __init__(self, config: ViewerConfig | None = None) -> None:
        self.config = cfg = config or ViewerConfig()
        self._lock = threading.Lock()
        self.topics = {t: _Topic(RateMeter(window_s=cfg.rate_window_s)) for t in WATCHED}
        self.latency = LatencyStats(size=2000)
        self.shape: tuple[np.ndarray, int] | None = None
        self.mocap: tuple[np.ndarray, int] | None = None
        self._mocap_tips: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self._shape_tips: collections.OrderedDict[int, np.ndarray] = collections.OrderedDict()
        self.tip_errors_mm: collections.deque[float] = collections.deque(
            maxlen=int(cfg.error_window))
        self._spectra: tuple[bytes, int] | None = None
        self.spectra_seq = 0
        self.wavelengths = wavelength_grid()
        self.wavelengths_error = ''
        self.statuses: dict[str, _Status] = {}

    # -- input ---------------------------------------------------------------------------

    def _arrived(self, topic: str, now_ns: int) -> None:
        meter = self.topics[topic]
        meter.count += 1
        meter.last_ns = now_ns
        meter.rate.tick(now=now_ns * 1e-9)

    def _refused(self, topic: str, error: Exception) -> None:
        with self._lock:
            meter = self.topics[topic]
            meter.bad += 1
            meter.last_error = str(error)

    def _poses(self, topic: str, raw) -> tuple[np.ndarray, int] | None:
        try:
            return posearray_positions(raw)
        except MessageError as exc:
            self._refused(topic, exc)
            return None

    def _match(self, stamp: int, points: np.ndarray, waiting: collections.OrderedDict,
               book: collections.OrderedDict) -> None:
        """Pair this tip with the other topic's at the same stamp, or keep it for that one."""
        if not len(points):
            return
        other = waiting.pop(stamp, None)
        if other is None:
            book[stamp] = points[-1]
            while len(book) > _PAIR_BACKLOG:
                book.popitem(last=False)
        elif np.isfinite(points[-1]).all() and np.isfinite(other).all():
            self.tip_errors_mm.append(1e3 * float(np.linalg.norm(points[-1] - other)))

    def on_shape(self, raw, now_ns: int) -> None:
        """One ``/fbg/shape`` PoseArray."""
        decoded = self._poses(TOPIC_SHAPE, raw)
        if decoded is None:
            return
        with self._lock:
            self._arrived(TOPIC_SHAPE, now_ns)
            self.latency.add((now_ns - decoded[1]) * 1e-9)
            self.shape = decoded
            self._match(decoded[1], decoded[0], self._mocap_tips, self._shape_tips)

    def on_mocap(self, raw, now_ns: int) -> None:
        """One ``/mocap/markers`` PoseArray (ground truth; NaN where a marker was lost)."""
        decoded = self._poses(TOPIC_MOCAP, raw)
        if decoded is None:
            return
        with self._lock:
            self._arrived(TOPIC_MOCAP, now_ns)
            self.mocap = decoded
            self._match(decoded[1], decoded[0], self._shape_tips, self._mocap_tips)

    def on_spectra(self, raw, now_ns: int) -> None:
        """One ``/fbg/spectra`` Image: counted; only the newest is kept, decoded on demand."""
        try:
            header_stamp_ns(raw)
        except MessageError as exc:
            self._refused(TOPIC_SPECTRA, exc)
            return
        with self._lock:
            self._arrived(TOPIC_SPECTRA, now_ns)
            self._spectra = (bytes(raw), now_ns)
            self.spectra_seq += 1

    def on_wavelengths(self, raw) -> None:
        """``/fbg/wavelengths`` (latched): the x axis of the spectra plot."""
        try:
            wl = cdr_to_wavelengths(raw)
        except MessageError as exc:
            self.wavelengths_error = str(exc)
            return
        with self._lock:
            if wl.size == BINS and np.isfinite(wl).all():
                self.wavelengths, self.wavelengths_error = wl, ''
            else:
                self.wavelengths_error = (f'/fbg/wavelengths has {wl.size} values, '
                                          f'expected {BINS} finite bin centres')

    def on_diagnostics(self, raw, now_ns: int) -> None:
        """One ``/diagnostics`` DiagnosticArray: the newest status per name is kept."""
        try:
            msg = deserialize(raw, TYPE_DIAGNOSTICS)
        except MessageError as exc:
            self._refused(TOPIC_DIAGNOSTICS, exc)
            return
        with self._lock:
            self._arrived(TOPIC_DIAGNOSTICS, now_ns)
            for st in msg.status:
                values = {kv.key: kv.value for kv in st.values}
                prev = self.statuses.get(st.name)
                recent = {}
                for key, value in values.items():
                    if key.startswith(REJECTED_PREFIX):
                        before = _number(prev.values.get(key, '0')) if prev else 0.0
                        delta = (_number(value) or 0.0) - (before or 0.0)
                        if delta > 0:
                            recent[key[len(REJECTED_PREFIX):]] = int(delta)
                self.statuses[st.name] = _Status(
                    st.name, LEVELS.get(int(st.level), str(st.level)), st.message,
                    st.hardware_id, values, now_ns, recent)

    # -- output --------------------------------------------------------------------------

    def _topic_view(self, topic: str, now_ns: int) -> dict:
        meter = self.topics[topic]
        stale = (self.config.diagnostics_stale_s if topic == TOPIC_DIAGNOSTICS
                 else self.config.stale_s)
        age = None if meter.last_ns is None else (now_ns - meter.last_ns) * 1e-9
        return {'count': meter.count, 'age_s': age, 'rate_hz': meter.rate.rate(now_ns * 1e-9),
                'silent': age is None or age > stale, 'refused': meter.bad,
                'refused_error': meter.last_error}

    def _fresh_statuses(self, now_ns: int) -> list[_Status]:
        limit = self.config.diagnostics_stale_s * 1e9
        return [s for s in self.statuses.values() if now_ns - s.received_ns <= limit]

    @staticmethod
    def _inference_view(st: _Status) -> dict:
        v = st.values
        return {'name': st.name, 'level': st.level, 'message': st.message,
                'model_id': v.get('model_id', st.hardware_id),
                **{k: _number(v.get(k)) for k in (
                    'received', 'published', 'rejected', 'dropped', 'input_rate_hz',
                    'output_rate_hz', 'latency_p50_ms', 'latency_p99_ms',
                    'model_call_p99_ms')},
                'rejected_recent': dict(st.rejected_recent)}

    @staticmethod
    def _driver_view(st: _Status) -> dict:
        v = st.values
        return {'name': st.name, 'level': st.level, 'message': st.message,
                'backend': v.get('backend', ''), 'state': v.get('state', ''),
                'rate_hz': _number(v.get('rate_hz')), 'saturated': _number(v.get('saturated'))}

    def _alerts(self, topics: dict, statuses: list[_Status]) -> list[dict]:
        alerts = []
        for topic, view in topics.items():
            if topic == TOPIC_MOCAP and view['count'] == 0:
                alerts.append({'level': 'info', 'text': f'no ground truth: nothing on {topic}'})
            elif view['silent']:
                since = ('never received' if view['age_s'] is None
                         else f'last {view["age_s"]:.1f} s ago')
                alerts.append({'level': 'error' if topic in REQUIRED else 'warn',
                               'text': f'no data on {topic} ({since})'})
            if view['refused']:
                alerts.append({'level': 'warn', 'text': f'{view["refused"]} unreadable '
                               f'messages on {topic}: {view["refused_error"]}'})
        for st in statuses:
            if st.rejected_recent:
                why = ', '.join(f'{k} +{n}' for k, n in sorted(st.rejected_recent.items()))
                alerts.append({'level': 'error', 'text': f'{st.name}: rejecting frames ({why})'})
            elif st.level in ('warn', 'error'):
                alerts.append({'level': st.level, 'text': f'{st.name}: {st.message}'})
        if self.wavelengths_error:
            alerts.append({'level': 'warn', 'text': self.wavelengths_error})
        return alerts

    def snapshot(self, now_ns: int) -> dict:
        """The view model at ``now_ns``: everything the page draws and prints."""
        with self._lock:
            topics = {t: self._topic_view(t, now_ns) for t in WATCHED}
            statuses = self._fresh_statuses(now_ns)
            lat = self.latency.summary_ms() if self.latency.count else None
            errors = np.asarray(self.tip_errors_mm, np.float64)
            shape, mocap = self.shape, self.mocap
            alerts = self._alerts(topics, statuses)
            inference = [self._inference_view(s) for s in statuses if 'model_id' in s.values]
            drivers = [self._driver_view(s) for s in statuses if 'backend' in s.values]
        truth = None
        if mocap is not None:
            paired = shape is not None and mocap[1] == shape[1]
            truth = {'stamp_ns': str(mocap[1]), 'points_mm': _mm(mocap[0]), 'paired': paired}
        nodata = [t for t in WATCHED if topics[t]['silent']
                  and (t in REQUIRED or (t == TOPIC_MOCAP and topics[t]['count']))]
        if topics[TOPIC_SHAPE]['silent']:
            status = 'no data'
        elif any(s['rejected_recent'] for s in inference):
            status = 'rejecting'
        else:
            status = 'live'
        tip = _mm(shape[0][-1:])[0] if shape is not None and len(shape[0]) else None
        return {
            'type': 'frame', 'now_ns': str(now_ns), 'status': status, 'nodata': nodata,
            'alerts': alerts, 'topics': topics,
            'shape': None if shape is None else {'stamp_ns': str(shape[1]),
                                                 'points_mm': _mm(shape[0])},
            'truth': truth, 'tip_mm': tip,
            'tip_error_mm': float(errors[-1]) if errors.size else None,
            'tip_error_median_mm': float(np.median(errors)) if errors.size else None,
            'tip_error_n': int(errors.size),
            'rate_in_hz': topics[TOPIC_SPECTRA]['rate_hz'],
            'rate_out_hz': topics[TOPIC_SHAPE]['rate_hz'],
            'latency_ms': None if lat is None else {'p50': lat['p50'], 'p99': lat['p99']},
            'inference': inference, 'drivers': drivers,
        }

    def spectra_view(self, after_seq: int = 0) -> tuple[int, dict | None]:
        """``(seq, message)`` of the newest triplet if it is newer than ``after_seq``.

        Decoded here, at the page's spectra rate, not per message.
        """
        with self._lock:
            seq, newest, wl = self.spectra_seq, self._spectra, self.wavelengths
        if newest is None or seq <= after_seq:
            return seq, None
        try:
            counts, stamp = cdr_to_spectra(newest[0])
        except MessageError as exc:
            self._refused(TOPIC_SPECTRA, exc)
            return seq, None
        finite = counts[np.isfinite(counts)]
        return seq, {'type': 'spectra', 'stamp_ns': str(stamp),
                     'wavelengths_nm': [round(float(x), 3) for x in wl],
                     'counts': [[_finite_or_none(round(float(x), 1)) for x in row]
                                for row in counts],
                     'peak': float(finite.max()) if finite.size else None}
