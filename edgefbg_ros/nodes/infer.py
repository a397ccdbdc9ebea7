"""Inference node: ``/fbg/spectra`` triplets -> ``/fbg/shape`` (PoseArray) + ``/fbg/path``.

``ros2 run edgefbg_ros infer --ros-args --params-file config/infer.yaml`` (or ``infer``).
The model (docs/design.md §4) is validated and run at start (every batch size it will get);
a mismatch or a failing call exits 2 naming it, as does a parameter outside its range.

The node adapts ROS (topics, QoS, parameters and ``/diagnostics``: docs/design.md §3) to the
ROS-free runtime, which decides everything else. One frame's path:

1. :class:`~edgefbg_ros.runtime.gate.FrameGate` checks its stamp (zero, duplicate and
   out-of-order stamps are rejected; gaps in them count the frames lost before the node,
   ``lost_in_transport``), the wavelength axis and the frame itself
   (:func:`~edgefbg_ros.runtime.frames.check_image`). A bad frame is counted per reason,
   logged with throttling and never produces a shape.
2. :class:`~edgefbg_ros.runtime.batching.BatchRunner` runs the model on its worker thread
   (one batch over everything pending, or only the newest). Under overload, batches are sized
   to ``latency_budget_ms`` from the model's measured cost; frames that cannot make it are
   dropped (newest wins) and counted, so no shape is published long after its spectra.
3. :class:`~edgefbg_ros.runtime.sink.ShapeSink` passes the shapes through a causal low-pass
   filter when ``smoothing_ms`` > 0 (:mod:`edgefbg_ros.runtime.smoothing`; off by default),
   orients them and publishes them serialized (:class:`~edgefbg_ros.nodes.shape_cdr.ShapeCdr`)
   with the spectra's stamp copied.

:class:`~edgefbg_ros.runtime.health.InferHealth` reads the three parts for ``/diagnostics``.
Every frame received is, in the end, published, rejected (per reason), dropped or lost to
a failed model call: ``received = published + rejected + dropped + model_failed (+ pending)``,
and with the driver's ``sent``: ``sent ≈ received + lost_in_transport``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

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
    node_topic,
)
from edgefbg_ros.errors import EdgefbgError, ParameterError
from edgefbg_ros.nodes.common import (
    DIAGNOSTICS_QOS,
    SHAPE_QOS,
    SPECTRA_SUB_QOS,
    WAVELENGTHS_QOS,
    declare_config,
    find_share_file,
    spin_node,
    take_pending,
)
from edgefbg_ros.nodes.diagnostics import diagnostic_array
from edgefbg_ros.nodes.shape_cdr import ShapeCdr
from edgefbg_ros.params import check_fields
from edgefbg_ros.params import doc as _doc
from edgefbg_ros.runtime.batching import LATE_POLICIES, POLICIES, BatchConfig, BatchRunner
from edgefbg_ros.runtime.frames import FrameLimits
from edgefbg_ros.runtime.gate import FrameGate, Refusal
from edgefbg_ros.runtime.health import InferHealth
from edgefbg_ros.runtime.noise import training_noise
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.sink import ShapeSink
from edgefbg_ros.runtime.smoothing import SmoothingConfig


@dataclass
class InferConfig:
    """Parameters of the inference node (``config/infer.yaml`` holds the same defaults).

    The ``live`` ones (frame limits, scheduling under overload and its budget, smoothing, the
    noise warning, log throttling) take effect at once when set on the running node
    (:meth:`InferNode.apply_config`); the others (model, providers, threads, ``max_batch``,
    ``inline``, ``warmup``, ``frame_id``, ``diagnostics_period``) are read-only.
    """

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
        choices=POLICIES, live=True))
    max_batch: int = field(default=64, metadata=_doc('most frames per model call', ge=1))
    max_pending: int = field(default=64, metadata=_doc(
        'frames held while the model is busy; older ones beyond this are dropped', ge=1,
        live=True))
    inline: bool = field(default=True, metadata=_doc(
        'run a lone frame on the executor thread when the model is idle (skips a thread '
        'hand-over); a backlog always goes to the batching worker'))
    latency_budget_ms: float = field(default=50.0, metadata=_doc(
        'a shape is published within this of its stamp, or its frame is dropped (counted); '
        'batches are sized from the measured model cost; 0 = no budget (a change applies to '
        'the frames received after it)', ge=0.0, live=True))
    late_shapes: str = field(default='drop', metadata=_doc(
        'a shape ready after its budget anyway (a call slower than its estimate): drop '
        '(counted in dropped_late and budget_misses) or publish it late', choices=LATE_POLICIES,
        live=True))
    latency_headroom_ms: float = field(default=5.0, metadata=_doc(
        'the end of the budget kept free for delivery to subscribers: shapes leave the node '
        'within latency_budget_ms minus this; below latency_budget_ms', ge=0.0, live=True))
    warmup: bool = field(default=True, metadata=_doc(
        'run the model on every batch size first (and time it for the budget)'))
    negative_floor: float = field(default=FrameLimits.negative_floor, metadata=_doc(
        'counts below this reject a frame (broken dark correction)', le=0.0, live=True))
    saturation_counts: float = field(default=FrameLimits.saturation_counts, metadata=_doc(
        'counts at or above this are a clipped bin', gt=0.0, live=True))
    max_saturated_bins: int = field(default=FrameLimits.max_saturated_bins, metadata=_doc(
        'clipped bins tolerated per frame', ge=0, live=True))
    min_peak_counts: float = field(default=FrameLimits.min_peak_counts, metadata=_doc(
        'reject a frame whose spectrum peak is below this (no light); 0 = off', ge=0.0,
        live=True))
    smoothing_ms: float = field(default=SmoothingConfig.tau_ms, metadata=_doc(
        'time constant of a causal low-pass filter on the published shapes (the shape at a '
        "stamp lags the fiber by about this); 0 = each frame's shape as the model gave it",
        ge=0.0, live=True))
    smoothing_reset_ms: float = field(default=SmoothingConfig.reset_ms, metadata=_doc(
        'a gap between frames longer than this (lost frames, a paused replay) restarts the '
        'filter from the new shape', gt=0.0, live=True))
    noise_warn_ratio: float = field(default=1.5, metadata=_doc(
        "/diagnostics warns while the spectra's read-out noise (standard deviation relative to "
        'the light, last 200 frames) exceeds this times the noise the model was trained at '
        '(its edgefbg.input_noise_fano; how the error grows with the noise: '
        'benchmarks/bench_noise.py); 0 = off',
        ge=0.0, live=True))
    diagnostics_period: float = field(default=1.0, metadata=_doc(
        'seconds between /diagnostics', gt=0.0))
    log_throttle_s: float = field(default=2.0, metadata=_doc(
        'seconds between repeated warnings', ge=0.0, live=True))

    def __post_init__(self) -> None:
        check_fields(self)
        if self.latency_budget_ms and self.latency_headroom_ms >= self.latency_budget_ms:
            raise ParameterError(f"parameter 'latency_headroom_ms' must be below "
                                 f"latency_budget_ms ({self.latency_budget_ms:g}), got "
                                 f"{self.latency_headroom_ms:g}")

    def frame_limits(self) -> FrameLimits:
        """What the frame gate accepts."""
        return FrameLimits(self.negative_floor, self.saturation_counts, self.max_saturated_bins,
                           self.min_peak_counts)

    def batch_config(self) -> BatchConfig:
        """How the batch runner schedules the model."""
        return BatchConfig(self.overload_policy, self.max_batch, self.max_pending, self.inline,
                           self.latency_budget_ms * 1e-3, self.late_shapes,
                           self.latency_headroom_ms * 1e-3)

    def smoothing(self) -> SmoothingConfig:
        """The low-pass filter on the published shapes."""
        return SmoothingConfig(self.smoothing_ms, self.smoothing_reset_ms)


class InferNode(Node):
    """The inference node; ``config`` overrides the ROS parameters (used by the demo).

    ``gate``, ``runner``, ``sink`` and ``health`` are the ROS-free parts a frame passes
    (module docstring); the node owns the model, the publishers and the subscriptions.
    """

    def __init__(self, *, node_name: str = 'infer', config: InferConfig | None = None,
                 **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config or declare_config(self, InferConfig, apply=self.apply_config)
        cfg = self.config
        path = cfg.model_path or str(find_share_file(SHIPPED_MODEL))
        self.model = ShapeModel(path, providers=cfg.providers,
                                intra_op_threads=cfg.intra_op_threads)
        sizes = tuple(sorted({1, 2, 4, 8, 16, cfg.max_batch}))
        costs = self.model.warmup(sizes, repeats=2) if cfg.warmup else {}
        self.get_logger().info(f'model {self.model.model_id} ({path}) on '
                               f'{",".join(self.model.providers)}; policy {cfg.overload_policy}')
        self.gate = FrameGate(cfg.frame_limits(), self.model.check_wavelengths,
                              training_noise(self.model.metadata))
        clock = self.get_clock()
        self.sink = ShapeSink(ShapeCdr(cfg.frame_id).fill, self._publish_shape,
                              lambda: clock.now().nanoseconds, self._on_nonfinite,
                              cfg.smoothing())
        overrides = QoSOverridingOptions.with_default_policies()
        self.pub_shape = self.create_publisher(PoseArray, node_topic(TOPIC_SHAPE), SHAPE_QOS,
                                               qos_overriding_options=overrides)
        self.pub_path = self.create_publisher(Path, node_topic(TOPIC_PATH), SHAPE_QOS,
                                              qos_overriding_options=overrides)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        self.runner = BatchRunner(self.model.predict, self.sink, cfg.batch_config(),
                                  on_error=self._on_model_error)
        self.runner.cost.seed(costs)
        if costs and cfg.latency_budget_ms and costs[1] * 1e3 > cfg.latency_budget_ms:
            self.get_logger().warning(
                f'one model call takes {costs[1] * 1e3:.1f} ms, more than latency_budget_ms '
                f'({cfg.latency_budget_ms:g}): shapes will miss the budget (counted)')
        self.runner.start()
        self.sub_spectra = self.create_subscription(Image, node_topic(TOPIC_SPECTRA),
                                                    self._on_spectra, SPECTRA_SUB_QOS,
                                                    qos_overriding_options=overrides)
        self.create_subscription(Float32MultiArray, node_topic(TOPIC_WAVELENGTHS),
                                 self._on_wavelengths, WAVELENGTHS_QOS)
        self.health = InferHealth(self.gate, self.runner, self.sink, self.model, cfg,
                                  self.sub_spectra.get_publisher_count)
        self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)

    def apply_config(self, cfg: InferConfig) -> None:
        """Take the live parameters of ``cfg`` (``ros2 param set``), already checked.

        :func:`~edgefbg_ros.nodes.common.declare_config` calls it; the next frame is gated,
        scheduled, smoothed and judged with them. Each part takes its new value in one step,
        safe against the batching worker.
        """
        self.gate.set_limits(cfg.frame_limits())
        self.runner.configure(cfg.batch_config())
        self.sink.set_smoothing(cfg.smoothing())
        self.health.config = self.config = cfg

    def _log_refusal(self, refusal: Refusal) -> None:
        self.get_logger().warning(refusal.text, throttle_duration_sec=self.config.log_throttle_s)

    def _on_nonfinite(self, frames: int) -> None:
        self._log_refusal(self.gate.refuse_output(frames))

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
        frame = self.gate.admit(msg, self.get_clock().now().nanoseconds)
        if isinstance(frame, Refusal):
            self._log_refusal(frame)
            return
        self.runner.submit(frame.spectra, frame.stamp_ns, received, frame.age_s)

    def _on_wavelengths(self, msg: Float32MultiArray) -> None:
        error = self.gate.set_wavelengths(msg.data)
        if error:
            self.get_logger().error(f'/fbg/wavelengths does not match the model: {error}; '
                                    'frames are refused until it does')
        else:
            self.get_logger().info('/fbg/wavelengths matches the model')

    def _publish_shape(self, shape: bytes, path: bytes) -> None:
        self.pub_shape.publish(shape)
        self.pub_path.publish(path)

    def _publish_diagnostics(self) -> None:
        values = self.health.values()
        level, text = self.health.level(values, time.monotonic())
        # The publishers this node's reader has matched, keyed as the recorder keys them
        # (``TOPIC publishers``, the resolved name): what the player's wait_for_matched reads.
        values[f'{self.sub_spectra.topic_name} publishers'] = values['spectra_publishers']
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
executor thread takes a message every millisecond, so a worker about to publish a shape could
wait that long at every hand-over, a tenth of the default latency budget (the measurement:
``benchmarks/bench_pipeline.py``, benchmarks/README.md)."""


def main(args=None) -> int:
    """Console script ``infer``; exit 2 when the model is refused."""
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    return spin_node('infer', InferNode, (EdgefbgError, FileNotFoundError), args)


if __name__ == '__main__':
    sys.exit(main())
