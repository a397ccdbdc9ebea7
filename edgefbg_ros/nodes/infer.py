"""Inference node: ``/fbg/spectra`` triplets -> ``/fbg/shape`` (PoseArray) + ``/fbg/path``.

``ros2 run edgefbg_ros infer --ros-args --params-file config/infer.yaml`` (or ``infer``).
The model (docs/design.md §4) is validated and run at configure (every batch size it will
get); with ``autostart`` (the default) that is at start, and a mismatch or a failing call
exits 2 naming it, as does a parameter outside its range. The node is a managed one
(:class:`InferNode`; docs/design.md §3, "Lifecycle and services").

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

A model with a recurrent state (docs/design.md §4) runs through a
:class:`~edgefbg_ros.runtime.recurrent.StreamStepper` as the runner's predictor: frame by
frame in stamp order, its state carried from call to call, from zeros at the first frame and
after a gap. The state also starts from zeros on ``~/reset``, a model switch or reload, and
at activate (the frames sent while inactive were never seen); ``/diagnostics`` says
``state`` (the names) and counts ``state_resets``.

:class:`~edgefbg_ros.runtime.health.InferHealth` reads the three parts for ``/diagnostics``.
Every frame received is, in the end, published, rejected (per reason), dropped or lost to
a failed model call: ``received = published + rejected + dropped + model_failed (+ pending)``,
and with the driver's ``sent``: ``sent ≈ received + lost_in_transport``.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseWithCovarianceStamped
from nav_msgs.msg import Path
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
    TOPIC_TIP,
    TOPIC_WAVELENGTHS,
    node_topic,
)
from edgefbg_ros.errors import EdgefbgError, ModelContractError, ParameterError
from edgefbg_ros.nodes.common import (
    DIAGNOSTICS_QOS,
    REFUSALS,
    SHAPE_QOS,
    SPECTRA_SUB_QOS,
    WAVELENGTHS_QOS,
    ManagedNode,
    declare_config,
    find_share_file,
    spin_node,
    take_pending,
)
from edgefbg_ros.nodes.diagnostics import diagnostic_array
from edgefbg_ros.nodes.shape_cdr import ShapeCdr, TipCdr
from edgefbg_ros.params import check_fields
from edgefbg_ros.params import doc as _doc
from edgefbg_ros.runtime.batching import LATE_POLICIES, POLICIES, BatchConfig, BatchRunner
from edgefbg_ros.runtime.frames import FrameLimits
from edgefbg_ros.runtime.gate import FrameGate, Refusal
from edgefbg_ros.runtime.health import InferHealth
from edgefbg_ros.runtime.input_score import DEFAULT_WARN_FRACTION, InputScore, InputScoreMonitor
from edgefbg_ros.runtime.noise import training_noise
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.plausibility import ShapeLimits
from edgefbg_ros.runtime.recurrent import StreamStepper
from edgefbg_ros.runtime.sink import ShapeSink
from edgefbg_ros.runtime.smoothing import SmoothingConfig


@dataclass
class InferConfig:
    """Parameters of the inference node (``config/infer.yaml`` holds the same defaults).

    The ``live`` ones (the model file, frame limits, scheduling under overload and its budget,
    smoothing, the noise warning, log throttling) take effect at once when set on the running
    node (:meth:`InferNode.switch_model`, :meth:`InferNode.apply_config`); the others
    (providers, threads, ``max_batch``, ``inline``, ``warmup``, ``frame_id``,
    ``diagnostics_period``, ``autostart``) are read-only.
    """

    model_path: str = field(default='', metadata=_doc(
        "ONNX model; '' = the shipped models/edgefbg_siamese.onnx (share dir or source tree); "
        'set on the running node, the new file is loaded, checked and swapped in, or refused '
        'while the old model keeps serving', live=True))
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
    shape_check: bool = field(default=True, metadata=_doc(
        'refuse shapes the fiber cannot take (marker spacing, curvature, self-intersection, '
        "coils; limits: the model file's edgefbg.shape_limits, else conservative defaults), "
        'counted in implausible_<reason>; false = publish every finite shape', live=True))
    max_curvature: float = field(default=0.0, metadata=_doc(
        "shape_check's curvature limit in 1/m; 0 = the model file's (else the default)",
        ge=0.0, live=True))
    input_score_warn: float = field(default=0.0, metadata=_doc(
        "a frame whose input score (the model file's edgefbg.input_score) is above this counts "
        "as unlike the training data; 0 = the file's training 99.9th percentile",
        ge=0.0, live=True))
    input_score_warn_fraction: float = field(default=DEFAULT_WARN_FRACTION, metadata=_doc(
        '/diagnostics warns while more than this fraction of the frames in its window score '
        'above input_score_warn; 1 = off', ge=0.0, le=1.0, live=True))
    tip_sigma_warn_m: float = field(default=0.02, metadata=_doc(
        "for a model with points_sigma: /diagnostics warns while more than half of its "
        "window's shapes have a tip sigma above this (m; 0.02: the tip's 90 % radius, "
        '2.5 sigma, above 50 mm); the shapes are still published, /fbg/tip carries the sigma; '
        '0 = warn on every shape', ge=0.0, live=True))
    diagnostics_period: float = field(default=1.0, metadata=_doc(
        'seconds between /diagnostics', gt=0.0))
    log_throttle_s: float = field(default=2.0, metadata=_doc(
        'seconds between repeated warnings', ge=0.0, live=True))
    autostart: bool = field(default=True, metadata=_doc(
        'configure and activate at start (as a plain node); false = wait for '
        '`ros2 lifecycle set`'))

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

    def shape_limits(self, metadata) -> ShapeLimits | None:
        """What a published shape must satisfy for a model with ``metadata`` (None: no check)."""
        if not self.shape_check:
            return None
        limits = ShapeLimits.from_metadata(metadata)
        return limits.replace(max_curvature=self.max_curvature) if self.max_curvature else limits

    def input_score(self, metadata) -> InputScoreMonitor:
        """The input-distribution score of a model with ``metadata`` and its threshold."""
        return InputScoreMonitor(InputScore.from_metadata(metadata), self.input_score_warn)


class InferNode(ManagedNode):
    """The inference node, a managed (lifecycle) node; ``config`` overrides the parameters.

    (The demo passes ``config``.) States (docs/design.md §3, "Lifecycle and services"):
    configure loads, checks and warms the model and builds the ROS-free parts a frame passes
    (module docstring; :meth:`_build_runtime`), the shape publishers, ``/fbg/wavelengths`` and
    ``/diagnostics``; activate subscribes to ``/fbg/spectra``. While inactive the node is not
    subscribed, so a frame sent meanwhile never reaches it (it is neither received nor
    counted; /diagnostics says ``lifecycle: inactive``); deactivate unsubscribes and lets the
    frames already taken leave as shapes first. ``autostart`` (default) does both at construction.

    ``~/reset`` zeroes the counts and the temporal state; ``model_path`` is live and
    ``~/reload_model`` re-reads it: a new model is loaded, checked (also against the last
    ``/fbg/wavelengths``) and warmed before it replaces the old one between two model calls
    (:meth:`~edgefbg_ros.runtime.batching.BatchRunner.swap_model`); a file that fails is
    refused and the old model keeps serving.
    """

    def __init__(self, *, node_name: str = 'infer', config: InferConfig | None = None,
                 **node_kwargs) -> None:
        super().__init__(node_name, **node_kwargs)
        self.config = config or declare_config(self, InferConfig, apply=self.apply_config,
                                               check=self.switch_model)
        self.model: ShapeModel | None = None
        self.gate = self.runner = self.sink = self.health = None
        self.stepper: StreamStepper | None = None
        """The runner's predictor for a model with a state (None for one without)."""
        self.pub_shape = self.pub_path = self.pub_tip = self.pub_diag = self.sub_spectra = None
        self._sub_wavelengths = self._diag_timer = None
        self._wavelengths = None
        """The axis last received on /fbg/wavelengths (a new model is checked against it)."""
        self._refusal_logged = float('-inf')
        """``time.monotonic()`` of the last refusal logged (:meth:`_log_refusal`)."""
        self.spectra_topic = self.resolve_topic_name(node_topic(TOPIC_SPECTRA))
        self.create_trigger('reset', self.reset)
        self.create_trigger('reload_model', self.reload_model)
        if self.config.autostart:
            self.bring_up()

    def model_file(self, cfg: InferConfig) -> str:
        """The file ``cfg`` names: its ``model_path``, or the shipped model."""
        return cfg.model_path or str(find_share_file(SHIPPED_MODEL))

    def load_model(self, path: str, against_axis: bool = False) -> tuple[ShapeModel, dict]:
        """The model at ``path`` loaded, checked (docs/design.md §4) and warmed; its timings.

        ``against_axis``: also refuse it when it does not match the last ``/fbg/wavelengths``
        (a model switch: the stream is already running). Refusals are
        :class:`~edgefbg_ros.errors.EdgefbgError` lines naming the file.
        """
        cfg = self.config
        try:
            model = ShapeModel(path, providers=cfg.providers,
                               intra_op_threads=cfg.intra_op_threads)
        except FileNotFoundError as exc:
            raise ParameterError(f"parameter 'model_path': {exc}") from None
        if against_axis and self._wavelengths is not None:
            error = model.check_wavelengths(self._wavelengths)
            if error:
                raise ModelContractError(f'{model.path.name}: does not match the '
                                         f'/fbg/wavelengths received: {error}')
        sizes = tuple(sorted({1, 2, 4, 8, 16, cfg.max_batch}))
        timed = StreamStepper(model) if model.is_stateful else model
        costs = timed.warmup(sizes, repeats=2) if cfg.warmup else {}
        if costs and cfg.latency_budget_ms and costs[1] * 1e3 > cfg.latency_budget_ms:
            self.get_logger().warning(
                f'one model call takes {costs[1] * 1e3:.1f} ms, more than latency_budget_ms '
                f'({cfg.latency_budget_ms:g}): shapes will miss the budget (counted)')
        return model, costs

    def _configure(self) -> None:
        cfg = self.config
        path = self.model_file(cfg)
        self.model, costs = self.load_model(path)
        self.get_logger().info(f'model {self.model.model_id} ({path}) on '
                               f'{",".join(self.model.providers)}; policy {cfg.overload_policy}')
        self._build_runtime(self.model, costs)
        overrides = QoSOverridingOptions.with_default_policies()
        self.pub_shape = self.create_lifecycle_publisher(
            PoseArray, node_topic(TOPIC_SHAPE), SHAPE_QOS, qos_overriding_options=overrides)
        self.pub_path = self.create_lifecycle_publisher(
            Path, node_topic(TOPIC_PATH), SHAPE_QOS, qos_overriding_options=overrides)
        self.pub_tip = self.create_lifecycle_publisher(
            PoseWithCovarianceStamped, node_topic(TOPIC_TIP), SHAPE_QOS,
            qos_overriding_options=overrides)
        self.pub_diag = self.create_publisher(DiagnosticArray, TOPIC_DIAGNOSTICS,
                                              DIAGNOSTICS_QOS)
        self.runner.start()
        self._sub_wavelengths = self.create_subscription(
            Float32MultiArray, node_topic(TOPIC_WAVELENGTHS), self._on_wavelengths,
            WAVELENGTHS_QOS)
        self._diag_timer = self.create_timer(cfg.diagnostics_period, self._publish_diagnostics)

    def _build_runtime(self, model: ShapeModel, costs: dict) -> None:
        """Build the ROS-free parts a frame passes (module docstring) for ``model``.

        The gate, the runner, the sink, and the health that reads them; ``costs``: the model's
        warm-up timings, which seed the runner's cost model.
        """
        cfg = self.config
        self.gate = FrameGate(cfg.frame_limits(), model.check_wavelengths,
                              training_noise(model.metadata), cfg.input_score(model.metadata))
        clock = self.get_clock()
        self.sink = ShapeSink(ShapeCdr(cfg.frame_id).fill, self._publish_shape,
                              lambda: clock.now().nanoseconds, self._on_nonfinite,
                              cfg.smoothing(), limits=cfg.shape_limits(model.metadata),
                              on_implausible=self._on_implausible,
                              publish_tip=self._publisher_of_tip(),
                              tip_sigma_warn=cfg.tip_sigma_warn_m)
        self.runner = BatchRunner(self._predictor(model), self.sink, cfg.batch_config(),
                                  on_error=self._on_model_error)
        self.runner.cost.seed(costs)
        self.health = InferHealth(self.gate, self.runner, self.sink, model, cfg,
                                  self._spectra_publishers)

    def _predictor(self, model: ShapeModel):
        """What the runner calls for ``model``: its packed predictions, or a stream stepper.

        A model with a state gets a new :class:`StreamStepper` (held in ``stepper``, its state
        from zeros; the count of state resets goes on from the one before).
        """
        before = self.stepper.resets if self.stepper is not None else 0
        self.stepper = StreamStepper(model, resets=before) if model.is_stateful else None
        return self.stepper or model.predict_packed

    def _activate(self) -> None:
        self.gate.restart_stream()
        if self.stepper is not None:
            with self.runner.between_calls():
                self.stepper.reset()
        self.sub_spectra = self.create_subscription(
            Image, node_topic(TOPIC_SPECTRA), self._on_spectra, SPECTRA_SUB_QOS,
            qos_overriding_options=QoSOverridingOptions.with_default_policies())

    def _deactivate(self) -> None:
        self._unsubscribe()
        if not self.runner.drain():
            self.get_logger().warning('deactivating with frames still in the model')

    def _unsubscribe(self) -> None:
        if self.sub_spectra is not None:
            self.destroy_subscription(self.sub_spectra)
            self.sub_spectra = None

    def _release(self) -> None:
        self._unsubscribe()
        self.stop()
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
        if self._sub_wavelengths is not None:
            self.destroy_subscription(self._sub_wavelengths)
        for pub in (self.pub_shape, self.pub_path, self.pub_tip):
            if pub is not None:
                self.destroy_lifecycle_publisher(pub)
        if self.pub_diag is not None:
            self.destroy_publisher(self.pub_diag)
        self.pub_shape = self.pub_path = self.pub_tip = self.pub_diag = None
        self._sub_wavelengths = self._diag_timer = self._wavelengths = None
        self.model = self.gate = self.runner = self.sink = self.health = self.stepper = None

    def _spectra_publishers(self) -> int:
        return 0 if self.sub_spectra is None else self.sub_spectra.get_publisher_count()

    def switch_model(self, cfg: InferConfig) -> None:
        """Before a live change is stored: swap in the model of a new ``model_path``, or refuse.

        :func:`~edgefbg_ros.nodes.common.declare_config` calls it (its ``check``), so the one
        live change that can fail is made before ROS stores the value: the file is loaded,
        checked and warmed, then swapped in (:meth:`_swap`); what fails is the reason
        ``ros2 param set`` reports, logged, and the old model keeps serving. Unconfigured, the
        path is only stored (configure loads it); the same path again changes nothing
        (``~/reload_model`` re-reads it).
        """
        if self.model is None or cfg.model_path == self.config.model_path:
            return
        try:
            self._swap(*self.load_model(self.model_file(cfg), against_axis=True))
        except REFUSALS as exc:
            self.get_logger().error(f"model_path '{cfg.model_path}' refused; "
                                    f'{self.model.model_id} keeps serving: {exc}')
            raise

    def apply_config(self, cfg: InferConfig) -> None:
        """Take the live parameters of ``cfg`` (``ros2 param set``), already checked.

        :func:`~edgefbg_ros.nodes.common.declare_config` calls it; the next frame is gated,
        scheduled, smoothed and judged with them (a new model is in already:
        :meth:`switch_model`). Each part takes its new value in one step, safe against the
        batching worker. Unconfigured, the values wait for configure.
        """
        self.config = cfg
        if self.runner is None:
            return
        self.gate.set_limits(cfg.frame_limits())
        self.runner.configure(cfg.batch_config())
        self.sink.set_smoothing(cfg.smoothing())
        self.sink.set_limits(cfg.shape_limits(self.model.metadata))
        self.sink.set_tip_sigma_warn(cfg.tip_sigma_warn_m)
        self.gate.input_score.set_threshold(cfg.input_score_warn)
        self.health.config = cfg

    def _swap(self, model: ShapeModel, costs: dict) -> str:
        """Serve with ``model`` from the next model call on; the log line of the switch."""
        old = self.model
        self.runner.swap_model(self._predictor(model), costs)
        self.gate.set_model(model.check_wavelengths, training_noise(model.metadata),
                            self._wavelengths)
        self.sink.set_limits(self.config.shape_limits(model.metadata))
        self.gate.input_score = self.config.input_score(model.metadata)
        self.health.model = self.model = model
        text = f'model {old.model_id} -> {model.model_id} ({model.path})'
        self.get_logger().info(text)
        return text

    def reset(self) -> str:
        """``~/reset``: the counts, statistics and temporal state start again.

        Every count and statistic of /diagnostics, the stamp history, the noise window, the
        smoothing filter and a model's recurrent state (frames still pending are discarded);
        made between two model calls, so no count is half-reset (docs/design.md §3).
        """
        with self.runner.between_calls():
            self.runner.reset()
            self.sink.reset()
            self.gate.reset()
            self.health.reset()
            if self.stepper is not None:
                self.stepper.reset(counts=True)
        self.get_logger().info('reset: counts, statistics, stamp history, smoothing, state')
        return ('reset: frame counts, rejections, drops, latencies, rates, model-call counts, '
                "stamp history, noise window, smoothing filter and the model's state")

    def reload_model(self) -> str:
        """``~/reload_model``: load ``model_path`` again and swap it in as a switch does.

        For a file rewritten in place (e.g. by ``edgefbg calibrate``); a refused file leaves
        the old model serving.
        """
        path = self.model_file(self.config)
        try:
            model, costs = self.load_model(path, against_axis=True)
        except EdgefbgError as exc:
            raise type(exc)(f'{exc}; {self.model.model_id} keeps serving') from None
        return 'reloaded: ' + self._swap(model, costs)

    def _log_refusal(self, refusal: Refusal) -> None:
        """Log a refusal at most once per ``log_throttle_s`` (the count is in /diagnostics).

        Throttled here, not by rclpy's ``throttle_duration_sec``: rclpy reads the caller's
        frame on every call, suppressed or not, and refusals of shapes come on the batching
        worker's per-shape path, whose cost the latency budget measures.
        """
        now = time.monotonic()
        if now - self._refusal_logged < self.config.log_throttle_s:
            return
        self._refusal_logged = now
        self.get_logger().warning(refusal.text)

    def _on_nonfinite(self, frames: int) -> None:
        self._log_refusal(self.gate.refuse_output(frames))

    def _on_implausible(self, reason: str, frames: int) -> None:
        self._log_refusal(self.gate.refuse_implausible(reason, frames))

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
        self._wavelengths = np.asarray(msg.data, np.float64)
        error = self.gate.set_wavelengths(self._wavelengths)
        if error:
            self.get_logger().error(f'/fbg/wavelengths does not match the model: {error}; '
                                    'frames are refused until it does')
        else:
            self.get_logger().info('/fbg/wavelengths matches the model')

    def _publish_shape(self, shape: bytes, path: bytes) -> None:
        self.pub_shape.publish(shape)
        self.pub_path.publish(path)

    def _publisher_of_tip(self):
        """``/fbg/tip``'s publish for the sink: the tip pose and its covariance, serialized."""
        encode = TipCdr(self.config.frame_id).fill

        def publish(position, quat, variance, stamp_ns: int) -> None:
            self.pub_tip.publish(encode(position, quat, variance, stamp_ns))
        return publish

    def _publish_diagnostics(self) -> None:
        values = self.health.values()
        level, text = self.health.level(values, time.monotonic())
        if not self.active:
            level, text = 'ok', f'inactive: not subscribed to {self.spectra_topic}'
        values['lifecycle'] = self.lifecycle_label
        # The publishers this node's reader has matched, keyed as the recorder keys them
        # (``TOPIC publishers``, the resolved name): what the player's wait_for_matched reads.
        values[f'{self.spectra_topic} publishers'] = values['spectra_publishers']
        self.pub_diag.publish(diagnostic_array(self.get_clock().now().to_msg(),
                                               f'{self.get_name()}: shape inference', level,
                                               text, self.model.model_id, values))

    def stop(self) -> None:
        """Stop the worker thread (after its call in flight) while the context is valid."""
        if self.runner is not None:
            self.runner.stop()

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
