"""Inference node: ``/fbg/spectra`` triplets -> ``/fbg/shape`` (PoseArray) + ``/fbg/path``.

``ros2 run edgefbg_ros infer --ros-args --params-file config/infer.yaml`` (or ``infer``).
The model (docs/design.md §4) is validated and run at start (every batch size it will get);
a mismatch or a failing call exits 2 naming it, as does a parameter outside its range.
Each frame is checked (:func:`edgefbg_ros.runtime.frames.check_image`); a bad one is counted,
logged with throttling and never produces a shape. Stamps are checked too
(:class:`~edgefbg_ros.runtime.stamps.StampTracker`): zero, duplicate and out-of-order stamps
are rejected, and gaps in them count the frames lost before the node (``lost_in_transport``).
Validated frames go to a :class:`~edgefbg_ros.runtime.batching.BatchRunner` whose worker
thread runs the model (one batch over everything pending, or only the newest) and publishes
serialized shapes (:class:`~edgefbg_ros.nodes.shape_cdr.ShapeCdr`) with the spectra's stamp
copied. Under overload, batches are sized to ``latency_budget_ms`` from the model's measured
cost; frames that cannot make it are dropped (newest wins) and counted, so no shape is
published long after its spectra. With ``smoothing_ms`` > 0 the shapes pass a causal low-pass
filter first (:mod:`edgefbg_ros.runtime.smoothing`; off by default).

Every frame received is, in the end, published, rejected (per reason), dropped or lost to
a failed model call: ``received = published + rejected + dropped + model_failed (+ pending)``,
and with the driver's ``sent``: ``sent ≈ received + lost_in_transport``.
"""

from __future__ import annotations

import collections
import sys
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rclpy.node import Node
from rclpy.qos_overriding_options import QoSOverridingOptions
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from edgefbg_ros.contract import (
    FRAME_ID,
    SHIPPED_MODEL,
    TOPIC_DIAGNOSTICS,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
)
from edgefbg_ros.data.bag.messages import time_to_ns
from edgefbg_ros.nodes.common import (
    DIAGNOSTICS_QOS,
    SHAPE_QOS,
    SPECTRA_SUB_QOS,
    WAVELENGTHS_QOS,
    ParameterError,
    check_fields,
    declare_config,
    find_share_file,
    spin_node,
    take_pending,
)
from edgefbg_ros.nodes.common import param_doc as _doc
from edgefbg_ros.nodes.diagnostics import diagnostic_array
from edgefbg_ros.nodes.shape_cdr import ShapeCdr
from edgefbg_ros.runtime.batching import LATE_POLICIES, POLICIES, BatchConfig, BatchRunner
from edgefbg_ros.runtime.frames import FrameLimits, RejectReason, check_image
from edgefbg_ros.runtime.noise import NoiseMonitor, training_noise
from edgefbg_ros.runtime.onnx_model import ModelContractError, ShapeModel
from edgefbg_ros.runtime.poses import tangent_quaternions
from edgefbg_ros.runtime.smoothing import ShapeSmoother, SmoothingConfig
from edgefbg_ros.runtime.stamps import STAMP_REJECTIONS, StampTracker, StampVerdict
from edgefbg_ros.runtime.stats import LatencyStats, RateMeter, RecentCounts

WAVELENGTH_MISMATCH = 'wavelength_mismatch'
DIAGNOSTICS_WINDOW_PERIODS = 5
"""/diagnostics judges rejections, drops and model errors over the last this many periods."""


@dataclass
class InferConfig:
    """Parameters of the inference node (``config/infer.yaml`` holds the same defaults)."""

    model_path: str = field(default='', metadata=_doc(
        "ONNX model; '' = the shipped models/edgefbg_siamese.onnx (share dir or source tree)"))
    providers: str = field(default='cpu', metadata=_doc(
        'execution providers in order, comma separated: cpu, cuda, tensorrt (CPU fallback)'))
    intra_op_threads: int = field(default=1, metadata=_doc(
        'onnxruntime intra-op threads; 0 = one per core', ge=0))
    frame_id: str = field(default=FRAME_ID, metadata=_doc(
        'frame_id of the PoseArray, the Path and every pose in it'))
    overload_policy: str = field(default='batch', metadata=_doc(
        'batch: run all pending frames in one call; latest: run the newest, drop the rest',
        choices=POLICIES))
    max_batch: int = field(default=64, metadata=_doc('most frames per model call', ge=1))
    max_pending: int = field(default=64, metadata=_doc(
        'frames held while the model is busy; older ones beyond this are dropped', ge=1))
    inline: bool = field(default=True, metadata=_doc(
        'run a lone frame on the executor thread when the model is idle (skips a thread '
        'hand-over); a backlog always goes to the batching worker'))
    latency_budget_ms: float = field(default=50.0, metadata=_doc(
        'a shape is published within this of its stamp, or its frame is dropped (counted); '
        'batches are sized from the measured model cost; 0 = no budget', ge=0.0))
    late_shapes: str = field(default='drop', metadata=_doc(
        'a shape ready after its budget anyway (a call slower than its estimate): drop '
        '(counted in dropped_late and budget_misses) or publish it late', choices=LATE_POLICIES))
    latency_headroom_ms: float = field(default=5.0, metadata=_doc(
        'the end of the budget kept free for delivery to subscribers: shapes leave the node '
        'within latency_budget_ms minus this; below latency_budget_ms', ge=0.0))
    warmup: bool = field(default=True, metadata=_doc(
        'run the model on every batch size first (and time it for the budget)'))
    negative_floor: float = field(default=FrameLimits.negative_floor, metadata=_doc(
        'counts below this reject a frame (broken dark correction)', le=0.0))
    saturation_counts: float = field(default=FrameLimits.saturation_counts, metadata=_doc(
        'counts at or above this are a clipped bin', gt=0.0))
    max_saturated_bins: int = field(default=FrameLimits.max_saturated_bins, metadata=_doc(
        'clipped bins tolerated per frame', ge=0))
    min_peak_counts: float = field(default=FrameLimits.min_peak_counts, metadata=_doc(
        'reject a frame whose spectrum peak is below this (no light); 0 = off', ge=0.0))
    smoothing_ms: float = field(default=SmoothingConfig.tau_ms, metadata=_doc(
        'time constant of a causal low-pass filter on the published shapes (the shape at a '
        "stamp lags the fiber by about this); 0 = each frame's shape as the model gave it",
        ge=0.0))
    smoothing_reset_ms: float = field(default=SmoothingConfig.reset_ms, metadata=_doc(
        'a gap between frames longer than this (lost frames, a paused replay) restarts the '
        'filter from the new shape', gt=0.0))
    noise_warn_ratio: float = field(default=1.5, metadata=_doc(
        "/diagnostics warns while the spectra's read-out noise (standard deviation relative to "
        'the light, last 200 frames) exceeds this times the noise the model was trained at '
        "(its edgefbg.input_noise_fano; the shipped model's error doubles at 2x); 0 = off",
        ge=0.0))
    diagnostics_period: float = field(default=1.0, metadata=_doc(
        'seconds between /diagnostics', gt=0.0))
    log_throttle_s: float = field(default=2.0, metadata=_doc(
        'seconds between repeated warnings', ge=0.0))

    def __post_init__(self) -> None:
        check_fields(self)
        if self.latency_budget_ms and self.latency_headroom_ms >= self.latency_budget_ms:
            raise ParameterError(f"parameter 'latency_headroom_ms' must be below "
                                 f"latency_budget_ms ({self.latency_budget_ms:g}), got "
                                 f"{self.latency_headroom_ms:g}")


class InferNode(Node):
    """The inference node; ``config`` overrides the ROS parameters (used by the demo)."""

    def __init__(self, *, node_name: str = 'infer', config: InferConfig | None = None,
                 **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config or declare_config(self, InferConfig)
        cfg = self.config
        path = cfg.model_path or str(find_share_file(SHIPPED_MODEL))
        self.model = ShapeModel(path, providers=cfg.providers,
                                intra_op_threads=cfg.intra_op_threads)
        self.limits = FrameLimits(cfg.negative_floor, cfg.saturation_counts,
                                  cfg.max_saturated_bins, cfg.min_peak_counts)
        batch_cfg = BatchConfig(cfg.overload_policy, cfg.max_batch, cfg.max_pending, cfg.inline,
                                cfg.latency_budget_ms * 1e-3, cfg.late_shapes,
                                cfg.latency_headroom_ms * 1e-3)
        sizes = tuple(sorted({1, 2, 4, 8, 16, cfg.max_batch}))
        costs = self.model.warmup(sizes, repeats=2) if cfg.warmup else {}
        self.recent = RecentCounts(DIAGNOSTICS_WINDOW_PERIODS * cfg.diagnostics_period)
        self.get_logger().info(f'model {self.model.model_id} ({path}) on '
                               f'{",".join(self.model.providers)}; policy {cfg.overload_policy}')
        self.cdr = ShapeCdr(cfg.frame_id)
        self.smoother = ShapeSmoother(SmoothingConfig(cfg.smoothing_ms, cfg.smoothing_reset_ms))
        self.noise = NoiseMonitor(training_noise(self.model.metadata))
        self.latency = LatencyStats()
        self.processing = LatencyStats()
        self.input_rate = RateMeter()
        self.output_rate = RateMeter()
        self.rejected: collections.Counter = collections.Counter()
        self.published = 0
        self.wavelength_error: str | None = None
        self.wavelengths_seen = False
        overrides = QoSOverridingOptions.with_default_policies()
        self.pub_shape = self.create_publisher(PoseArray, TOPIC_SHAPE, SHAPE_QOS,
                                               qos_overriding_options=overrides)
        self.pub_path = self.create_publisher(Path, TOPIC_PATH, SHAPE_QOS,
                                              qos_overriding_options=overrides)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        self.stamps = StampTracker()
        self.runner = BatchRunner(self.model.predict, self._publish, batch_cfg,
                                  on_error=self._on_model_error)
        self.runner.cost.seed(costs)
        if costs and cfg.latency_budget_ms and costs[1] * 1e3 > cfg.latency_budget_ms:
            self.get_logger().warning(
                f'one model call takes {costs[1] * 1e3:.1f} ms, more than latency_budget_ms '
                f'({cfg.latency_budget_ms:g}): shapes will miss the budget (counted)')
        self.runner.start()
        self.sub_spectra = self.create_subscription(Image, TOPIC_SPECTRA, self._on_spectra,
                                                    SPECTRA_SUB_QOS,
                                                    qos_overriding_options=overrides)
        self.create_subscription(Float32MultiArray, TOPIC_WAVELENGTHS, self._on_wavelengths,
                                 WAVELENGTHS_QOS)
        self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)

    def _reject(self, reason: str, detail: str, frames: int = 1) -> None:
        self.rejected[reason] += frames
        self.get_logger().warning(f'rejected frame ({reason}): {detail}; '
                                  f'{sum(self.rejected.values())} rejected so far',
                                  throttle_duration_sec=self.config.log_throttle_s)

    def _on_model_error(self, text: str) -> None:
        self.get_logger().error(text, throttle_duration_sec=self.config.log_throttle_s)

    def _on_spectra(self, msg: Image) -> None:
        self._handle_spectra(msg)
        self._drain()
        self.runner.flush()

    def _drain(self) -> None:
        """Hand the spectra already waiting in the reader to the batch runner at once."""
        for msg in take_pending(self.sub_spectra, self.config.max_pending):
            self._handle_spectra(msg)

    def _handle_spectra(self, msg: Image) -> None:
        received = time.perf_counter()
        arrival_ns = self.get_clock().now().nanoseconds
        self.input_rate.tick()
        stamp = time_to_ns(msg.header.stamp)
        verdict = self.stamps.check(stamp)
        if verdict is not StampVerdict.OK:
            self._reject(verdict.value, f'stamp {stamp} ns after {self.stamps.newest} ns')
            return
        if self.wavelength_error:
            self._reject(WAVELENGTH_MISMATCH, self.wavelength_error)
            return
        check = check_image(msg, self.limits)
        if not check.ok:
            self._reject(check.reason.value, check.detail)
            return
        self.noise.add(check.spectra)
        self.runner.submit(check.spectra, stamp, received,
                           self.stamps.age_ns(stamp, arrival_ns) * 1e-9)

    def _on_wavelengths(self, msg: Float32MultiArray) -> None:
        self.wavelengths_seen = True
        self.wavelength_error = self.model.check_wavelengths(np.asarray(msg.data))
        if self.wavelength_error:
            self.get_logger().error(f'/fbg/wavelengths does not match the model: '
                                    f'{self.wavelength_error}; frames are refused until it does')
        else:
            self.get_logger().info('/fbg/wavelengths matches the model')

    def _publish(self, points: np.ndarray, stamps: np.ndarray, valid: np.ndarray,
                 received: np.ndarray) -> None:
        if not valid.all():
            bad = int((~valid).sum())
            self._reject('nonfinite_output', f'{bad} non-finite predictions', bad)
            points, stamps, received = points[valid], stamps[valid], received[valid]
        if len(points) == 0:
            return
        points = self.smoother.apply(points, stamps)
        quats = tangent_quaternions(points)
        clock = self.get_clock()
        for k in range(len(points)):
            shape, path = self.cdr.fill(points[k], quats[k], stamps[k])
            self.pub_shape.publish(shape)
            self.pub_path.publish(path)
            self.latency.add((clock.now().nanoseconds - int(stamps[k])) * 1e-9)
            self.processing.add(time.perf_counter() - received[k])
        self.published += len(points)
        self.output_rate.tick(len(points))

    def idle(self) -> bool:
        """Every frame received so far is published, rejected, dropped or lost to a failed call."""
        r = self.runner
        refused = sum(self.rejected.values()) - self.rejected['nonfinite_output']
        return self.input_rate.total == refused + r.submitted and r.idle

    def diagnostics_values(self) -> dict:
        """What ``/diagnostics`` reports (also read by the demo)."""
        lat = self.latency.summary_ms()
        proc = self.processing.summary_ms()
        model = self.runner.model_latency.summary_ms()
        r = self.runner
        noise = self.noise.estimate()
        values = {
            'input_rate_hz': self.input_rate.rate(),
            'output_rate_hz': self.output_rate.rate(),
            'latency_p50_ms': lat['p50'], 'latency_p99_ms': lat['p99'],
            'processing_p50_ms': proc['p50'], 'processing_p99_ms': proc['p99'],
            'model_call_p50_ms': model['p50'], 'model_call_p99_ms': model['p99'],
            'received': self.input_rate.total,
            'spectra_publishers': self.sub_spectra.get_publisher_count(),
            'lost_in_transport': self.stamps.lost,
            'published': self.published,
            'rejected': sum(self.rejected.values()),
            'dropped': r.dropped,
            'dropped_budget': r.dropped_budget,
            'budget_misses': r.budget_misses,
            'dropped_late': r.dropped_late,
            'latency_budget_ms': self.config.latency_budget_ms,
            'latency_headroom_ms': self.config.latency_headroom_ms,
            'frame_period_ms': (self.stamps.period_ns or float('nan')) * 1e-6,
            'stamp_resets': self.stamps.resets,
            'stream_pauses': self.stamps.pauses,
            'smoothing_ms': self.config.smoothing_ms,
            'smoothing_restarts': self.smoother.restarts,
            'input_noise_fano': noise,
            'trained_noise_fano': self.noise.reference or float('nan'),
            'noise_ratio': self.noise.ratio(noise),
            'pending': r.pending,
            'model_calls': r.calls,
            'mean_batch': r.processed / r.calls if r.calls else 0.0,
            'model_errors': r.errors,
            'model_failed': r.failed,
            'overload_policy': self.config.overload_policy,
            'model_id': self.model.model_id,
            'trained_on': self.model.metadata.get('trained_on', ''),
            'providers': ','.join(self.model.providers),
            'wavelengths': ('mismatch' if self.wavelength_error else
                            'ok' if self.wavelengths_seen else 'not received'),
        }
        for reason in [*(x.value for x in RejectReason), *(x.value for x in STAMP_REJECTIONS),
                       WAVELENGTH_MISMATCH, 'nonfinite_output']:
            values[f'rejected_{reason}'] = self.rejected.get(reason, 0)
        return values

    def diagnostics_level(self, values: dict, now: float) -> tuple[str, str]:
        """``(level, text)`` of /diagnostics from the recent window, not lifetime totals.

        ERROR while the wavelengths mismatch or model calls failed in the window, WARN while
        frames were rejected or dropped in it, or while the spectra are noisier than the model
        was trained for (``noise_warn_ratio``), else OK (docs/design.md §3).
        """
        recent = self.recent.update(now, {k: values[k] for k in (
            'rejected', 'dropped', 'model_errors', 'budget_misses', 'lost_in_transport')})
        if self.wavelength_error:
            return 'error', self.wavelength_error
        if recent['model_errors']:
            return 'error', (f"{recent['model_errors']} model calls failed recently: "
                             f'{self.runner.last_error}')
        if any(recent[k] for k in ('rejected', 'dropped', 'budget_misses', 'lost_in_transport')):
            return 'warn', (f"{recent['rejected']} rejected, {recent['dropped']} dropped, "
                            f"{recent['budget_misses']} over budget, "
                            f"{recent['lost_in_transport']} lost in transport in the last "
                            f'{self.recent.window_s:g} s')
        ratio, limit = values['noise_ratio'], self.config.noise_warn_ratio
        if limit and ratio > limit:
            return 'warn', (f'read-out noise {ratio:.2f}x that of the model\'s training '
                            f"(Fano factor {values['input_noise_fano']:.3g} against "
                            f"{values['trained_noise_fano']:.3g} counts): expect larger "
                            'shape errors; fine-tune at these spectrometer settings')
        return 'ok', f"{values['output_rate_hz']:.0f} Hz"

    def _publish_diagnostics(self) -> None:
        values = self.diagnostics_values()
        level, text = self.diagnostics_level(values, time.monotonic())
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(),
                                               f'{self.get_name()}: shape inference', level,
                                               text, self.model.model_id, values))

    def stop(self) -> None:
        """Stop the worker thread (after its call in flight) while the context is valid."""
        runner = getattr(self, 'runner', None)
        if runner is not None:
            runner.stop()

    def destroy_node(self) -> None:
        """Stop the worker thread before the publishers go away."""
        self.stop()
        super().destroy_node()


GIL_SWITCH_INTERVAL_S = 0.0005
"""How long the executor thread may hold the GIL while the batching worker waits to publish.

CPython's default (5 ms) lets a thread that wants the GIL wait up to that long; at 1 kHz the
executor thread takes a message every millisecond, so a worker about to publish a shape
waited ~5 ms per hand-over, a tenth of the latency budget (benchmarks/README.md)."""


def main(args=None) -> int:
    """Console script ``infer``; exit 2 when the model is refused."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    return spin_node('infer', InferNode, (ModelContractError, FileNotFoundError, ValueError), args)


if __name__ == '__main__':
    sys.exit(main())
