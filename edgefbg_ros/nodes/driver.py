"""Driver node: a spectrometer backend -> ``/fbg/spectra`` triplets (+ ``/mocap/markers``).

``ros2 run edgefbg_ros driver --ros-args --params-file config/driver.yaml`` (or ``driver``).
The backend (``sim``, ``replay`` or ``seabreeze``, :mod:`edgefbg_ros.drivers`) runs in its own
thread; every new spectrum publishes the window of the last three (docs/design.md §3) stamped with
the newest one's acquisition time. ``/fbg/wavelengths`` is published once, transient local.
Ground truth (the twin's markers, a replayed set's mocap) goes to ``/mocap/markers`` with the
same stamp as its triplet. The node is a managed one (:class:`DriverNode`; docs/design.md
§3, "Lifecycle and services").
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray, MultiArrayDimension

from edgefbg_ros.contract import (
    BINS,
    FRAME_ID,
    POINTS,
    SPECTRA_ENCODING,
    SPECTRA_PER_SAMPLE,
    SPECTRA_STEP,
    TOPIC_DIAGNOSTICS,
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    node_topic,
)
from edgefbg_ros.drivers import BACKENDS, make_backend
from edgefbg_ros.drivers.acquisition import Acquisition, AcquisitionConfig
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.nodes.common import (
    DIAGNOSTICS_QOS,
    SHAPE_QOS,
    SPECTRA_PUB_QOS,
    WAVELENGTHS_QOS,
    ManagedNode,
    ParameterError,
    declare_config,
    spin_node,
)
from edgefbg_ros.nodes.diagnostics import diagnostic_array
from edgefbg_ros.nodes.shape_cdr import ShapeCdr
from edgefbg_ros.params import check_fields
from edgefbg_ros.params import doc as _doc
from edgefbg_ros.runtime.frames import SATURATION_COUNTS


@dataclass
class DriverConfig:
    """Parameters of the driver node (``config/driver.yaml`` holds the same defaults).

    The ``live`` ones (the reconnect back-off, the saturation threshold) take effect at once on
    the running node (:meth:`DriverNode.apply_config`); the others choose and build the backend
    (the twin steps at ``rate_hz``), the publishers and timers: read-only.
    """

    backend: str = field(default='sim', metadata=_doc('sim | replay | seabreeze',
                                                      choices=BACKENDS))
    frame_id: str = field(default=FRAME_ID, metadata=_doc('frame_id of spectra and markers'))
    rate_hz: float = field(default=100.0, metadata=_doc('sim: spectra per second', gt=0.0))
    preset: str = field(default='paper', metadata=_doc('sim: twin preset (ideal/paper/harsh)'))
    seed: int = field(default=0, metadata=_doc('sim: twin seed'))
    sensor: int = field(default=0, metadata=_doc(
        'sim: which simulated fiber (its gratings; `edgefbg simulate --sensors`)', ge=0))
    setup: int = field(default=0, metadata=_doc(
        "sim: which setup of that fiber (a day's routing and connectors)", ge=0))
    publish_mocap: bool = field(default=True, metadata=_doc(
        'publish ground truth (sim twin / replayed mocap) on /mocap/markers'))
    source: str = field(default='', metadata=_doc('replay: .npz, directory of .npz, or bag'))
    replay_rate_hz: float = field(default=0.0, metadata=_doc(
        'replay: triplets per second; 0 = the recorded timing', ge=0.0))
    loop: bool = field(default=True, metadata=_doc('replay: start over at the end'))
    restamp: bool = field(default=True, metadata=_doc(
        'replay: stamp with the send time (live); false = the recorded stamps'))
    serial: str = field(default='', metadata=_doc('seabreeze: serial number; "" = first found'))
    integration_time_us: int = field(default=10000, metadata=_doc(
        'seabreeze: integration time (µs)', gt=0))
    correct_dark_counts: bool = field(default=False, metadata=_doc(
        "seabreeze: the device's electric-dark correction"))
    correct_nonlinearity: bool = field(default=False, metadata=_doc(
        "seabreeze: the device's nonlinearity correction"))
    dark_file: str = field(default='', metadata=_doc(
        'seabreeze: .npy dark spectrum on the 125-bin grid, subtracted; "" = none'))
    reconnect_min_s: float = field(default=0.5, metadata=_doc('first reconnect delay', gt=0.0,
                                                              live=True))
    reconnect_max_s: float = field(default=10.0, metadata=_doc('longest reconnect delay',
                                                               gt=0.0, live=True))
    saturation_counts: float = field(default=SATURATION_COUNTS, metadata=_doc(
        'counts at which a spectrum counts as saturated (when the device cannot tell)', gt=0.0,
        live=True))
    diagnostics_period: float = field(default=1.0, metadata=_doc(
        'seconds between /diagnostics', gt=0.0))
    wait_for_subscribers: int = field(default=0, metadata=_doc(
        'start acquiring once /fbg/spectra has this many subscribers (0 = at once)', ge=0))
    autostart: bool = field(default=True, metadata=_doc(
        'configure and activate at start (as a plain node); false = wait for '
        '`ros2 lifecycle set`'))

    def __post_init__(self) -> None:
        check_fields(self)
        if self.reconnect_max_s < self.reconnect_min_s:
            raise ParameterError(f"parameter 'reconnect_max_s' ({self.reconnect_max_s}) must "
                                 f"be >= 'reconnect_min_s' ({self.reconnect_min_s})")

    def acquisition_config(self) -> AcquisitionConfig:
        """The acquisition thread's back-off and saturation threshold."""
        return AcquisitionConfig(self.reconnect_min_s, self.reconnect_max_s,
                                 self.saturation_counts)


def backend_options(cfg: DriverConfig, clock) -> dict:
    """Keyword options of the configured backend."""
    if cfg.backend == 'sim':
        return {'preset': cfg.preset, 'seed': cfg.seed, 'rate_hz': cfg.rate_hz, 'clock': clock,
                'sensor': cfg.sensor, 'setup': cfg.setup}
    if cfg.backend == 'replay':
        if not cfg.source:
            raise ParameterError("backend 'replay' needs the parameter 'source' (a data set or "
                                 'bag)')
        return {'source': cfg.source, 'rate_hz': cfg.replay_rate_hz, 'loop': cfg.loop,
                'restamp': cfg.restamp, 'clock': clock}
    if cfg.backend == 'seabreeze':
        return {'serial': cfg.serial, 'integration_time_us': cfg.integration_time_us,
                'correct_dark_counts': cfg.correct_dark_counts,
                'correct_nonlinearity': cfg.correct_nonlinearity,
                'dark': cfg.dark_file or None, 'clock': clock}
    return {}


ACQUISITION_COUNTS = ('triplets', 'spectra', 'saturated', 'reconnects')
"""The acquisition's counts that /diagnostics reports (with the node's ``sent``)."""


class DriverNode(ManagedNode):
    """The driver, a managed (lifecycle) node; ``backend`` and ``config`` override parameters.

    ``backend`` is an object (tests), ``config`` a :class:`DriverConfig` (the demo).
    States (docs/design.md §3, "Lifecycle and services"): configure makes the backend (an
    unknown preset, a missing replay source, no seabreeze library: refused) and the
    publishers; activate starts the acquisition thread, which opens the device and reconnects
    with back-off as before (a device not plugged in yet is waited for, not refused);
    deactivate stops it and closes the device; cleanup drops the backend. ``autostart``
    (default) configures and activates at construction. ``~/reset`` zeroes the counts of
    /diagnostics.

    The counts start at configure and survive a deactivation: each activation runs a new
    :class:`~edgefbg_ros.drivers.acquisition.Acquisition` (a stopped one cannot start again),
    and the node adds what the earlier ones counted (:meth:`counts`).
    """

    def __init__(self, *, node_name: str = 'driver', config: DriverConfig | None = None,
                 backend=None, **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config or declare_config(self, DriverConfig,
                                               apply=self.apply_config)
        self._given_backend = backend
        self.backend = self.acquisition = None
        self.pub_spectra = self.pub_wl = self.pub_mocap = self.pub_diag = None
        self._diag_timer = self._start_timer = None
        self._started = False
        self.sent = 0
        self._offsets = dict.fromkeys(('sent', *ACQUISITION_COUNTS), 0)
        self.create_trigger('reset', self.reset)
        if self.config.autostart:
            self.bring_up()

    def _configure(self) -> None:
        cfg = self.config
        self.backend = self._given_backend or make_backend(
            cfg.backend, **backend_options(cfg, self._now_ns))
        overrides = QoSOverridingOptions.with_default_policies()
        self.pub_spectra = self.create_lifecycle_publisher(
            Image, node_topic(TOPIC_SPECTRA), SPECTRA_PUB_QOS, qos_overriding_options=overrides)
        self.pub_wl = self.create_lifecycle_publisher(
            Float32MultiArray, node_topic(TOPIC_WAVELENGTHS), WAVELENGTHS_QOS)
        self.pub_mocap = (self.create_lifecycle_publisher(PoseArray, node_topic(TOPIC_MOCAP),
                                                          SHAPE_QOS)
                          if cfg.publish_mocap else None)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        self._image = Image()
        self._image.header.frame_id = cfg.frame_id
        self._image.height, self._image.width = SPECTRA_PER_SAMPLE, BINS
        self._image.encoding, self._image.is_bigendian = SPECTRA_ENCODING, 0
        self._image.step = SPECTRA_STEP
        self._mocap = ShapeCdr(cfg.frame_id, POINTS)
        self._identity = np.tile([0.0, 0.0, 0.0, 1.0], (POINTS, 1))
        self.wavelengths_published = False
        self.sent, self.acquisition = 0, None       # counts start with the parts
        self._offsets = dict.fromkeys(self._offsets, 0)
        self._fresh_acquisition()
        self._started = False
        self._diag_timer = self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)

    def _fresh_acquisition(self) -> None:
        """A new acquisition on the backend; the counts of the one it replaces are kept."""
        old = self.acquisition
        if old is not None:
            for key in ACQUISITION_COUNTS:
                self._offsets[key] += getattr(old, key)
        self.acquisition = Acquisition(self.backend, self._publish_triplet,
                                       self.config.acquisition_config(), on_state=self._on_state)

    def _activate(self) -> None:
        if self._started:                   # a stopped acquisition cannot start again
            self._fresh_acquisition()
        self._started = True
        if self.config.wait_for_subscribers > 0:
            self._start_timer = self.create_timer(0.02, self._start_when_subscribed)
        else:
            self.acquisition.start()

    def _deactivate(self) -> None:
        if self._start_timer is not None:
            self.destroy_timer(self._start_timer)
            self._start_timer = None
        self.stop()

    def _release(self) -> None:
        self._deactivate()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        for pub in (self.pub_spectra, self.pub_wl, self.pub_mocap):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        if self.pub_diag is not None:
            self.destroy_publisher(self.pub_diag)
        self.pub_spectra = self.pub_wl = self.pub_mocap = self.pub_diag = None
        self._diag_timer = self.backend = None

    def counts(self) -> dict[str, int]:
        """``sent`` and the acquisition's counts since configure or the last ``~/reset``."""
        a = self.acquisition
        now = {'sent': self.sent, **{k: getattr(a, k) for k in ACQUISITION_COUNTS}}
        return {k: v + self._offsets[k] for k, v in now.items()}

    def reset(self) -> str:
        """``~/reset``: ``sent``, the acquisition's counts and its rate start again from zero.

        The acquisition thread keeps counting meanwhile; the node subtracts what was counted
        up to now (no count is written by two threads).
        """
        for key, value in self.counts().items():
            self._offsets[key] -= value
        self.acquisition.rate.reset()
        self.get_logger().info('reset: sent, triplets, spectra, saturated, reconnects, rate')
        return 'reset: sent, triplets, spectra, saturated and reconnects counts, rate'

    def apply_config(self, cfg: DriverConfig) -> None:
        """Take the live parameters of ``cfg`` (``ros2 param set``), already checked.

        The acquisition thread reads its (frozen) configuration at each spectrum and each
        reconnect, so one reference swap is safe against it.
        """
        self.config = cfg
        if self.acquisition is not None:
            self.acquisition.config = cfg.acquisition_config()

    def _start_when_subscribed(self) -> None:
        if self.pub_spectra.get_subscription_count() >= self.config.wait_for_subscribers:
            self.destroy_timer(self._start_timer)
            self.get_logger().info(f'{self.config.wait_for_subscribers} subscriber(s) on '
                                   f'{self.pub_spectra.topic_name}; starting')
            self.acquisition.start()

    def _now_ns(self) -> int:
        return self.get_clock().now().nanoseconds

    def _on_state(self, state: str, detail: str) -> None:
        log = self.get_logger()
        if state == 'connected':
            log.info(f'{self.backend.name}: connected ({self.backend.hardware_id})')
            self._publish_wavelengths()
        elif state == 'disconnected':
            log.warning(f'{self.backend.name}: disconnected: {detail}',
                        throttle_duration_sec=5.0)
        elif state == 'done':
            log.info(f'{self.backend.name}: source exhausted')

    def _publish_wavelengths(self) -> None:
        if self.wavelengths_published:
            return
        msg = Float32MultiArray()
        wl = np.asarray(self.backend.wavelengths, np.float32)
        msg.layout.dim = [MultiArrayDimension(label='wavelength_nm', size=wl.size,
                                              stride=wl.size)]
        msg.data = wl
        self.pub_wl.publish(msg)
        self.wavelengths_published = True

    def _publish_triplet(self, triplet: np.ndarray, stamp_ns: int, markers) -> None:
        msg = self._image
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp_ns, 1_000_000_000)
        msg.data = np.ascontiguousarray(triplet, '<f4').tobytes()
        self.pub_spectra.publish(msg)
        self.sent += 1
        if self.pub_mocap is not None and markers is not None:
            self.pub_mocap.publish(self._mocap.fill_posearray(markers, self._identity, stamp_ns))

    def diagnostics_values(self) -> dict:
        """What ``/diagnostics`` reports (``state`` ``inactive``, rate 0 while the node is)."""
        a = self.acquisition
        active = self.active
        return {**self.backend.info(),
                'backend': self.backend.name, 'state': a.state if active else 'inactive',
                'rate_hz': a.rate.rate() if active else 0.0, **self.counts(),
                'last_error': a.last_error}

    @staticmethod
    def diagnostics_level(values: dict) -> tuple[str, str]:
        """``(level, text)``: OK while connected (or inactive), WARN while connecting, else ERROR.

        Saturated spectra turn OK into WARN; an ERROR (disconnected, or the acquisition thread
        ``failed``) carries ``last_error`` in its text.
        """
        state = values['state']
        level = {'connected': 'ok', 'done': 'ok', 'inactive': 'ok',
                 'connecting': 'warn'}.get(state, 'error')
        if level == 'ok' and values['saturated']:
            level = 'warn'
        text = f"{state}, {values['rate_hz']:.0f} Hz, {values['saturated']} saturated"
        if level == 'error' and values['last_error']:
            text += f": {values['last_error']}"
        return level, text

    def _publish_diagnostics(self) -> None:
        values = self.diagnostics_values()
        level, text = self.diagnostics_level(values)
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(),
                                               f'{self.get_name()}: spectrometer', level, text,
                                               self.backend.hardware_id, values))

    def stop(self) -> None:
        """Stop the acquisition thread and wait for it, while the context is still valid."""
        if self.acquisition is not None:
            self.acquisition.stop()

    def destroy_node(self) -> None:
        """Stop acquisition before the publishers go away."""
        self.stop()
        super().destroy_node()


def main(args=None) -> int:
    """Console script ``driver``; exit 2 on a configuration error."""
    return spin_node('driver', DriverNode, (EdgefbgError, RuntimeError, FileNotFoundError), args)


if __name__ == '__main__':
    sys.exit(main())
