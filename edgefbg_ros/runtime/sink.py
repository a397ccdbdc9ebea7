"""Where the inference node's predictions go: from the model's points to published shapes.

:class:`ShapeSink` is the :data:`~edgefbg_ros.runtime.batching.ResultSink` of the node's
:class:`~edgefbg_ros.runtime.batching.BatchRunner`, called on the runner's worker (or inline)
with the points of one call. It leaves out predictions that are not finite (reported, so the
frame gate counts them as ``nonfinite_output``) and, given limits, shapes the fiber cannot take
(:mod:`edgefbg_ros.runtime.plausibility`; reported per reason, counted as
``implausible_<reason>``), smooths the rest (:mod:`edgefbg_ros.runtime.smoothing`; off by
default), orients each pose along the fiber (docs/design.md §3: x axis =
tangent, :func:`~edgefbg_ros.runtime.poses.tangent_quaternions`), encodes each shape
(``/fbg/shape`` and ``/fbg/path``, the spectra's stamp copied) and hands it to ``publish``,
and keeps the output side of ``/diagnostics``: the latency from stamp to publish, the node's
own processing time, the output rate and the ``published`` count.

A model with ``points_sigma`` (docs/design.md §4) hands the sink packed predictions
``[n, 21, 3 + c]`` (:meth:`~edgefbg_ros.runtime.onnx_model.ShapeModel.predict_packed`): the
points, then one sigma per point (c = 1) or per coordinate (c = 3), in metres. For each shape
published the sink also hands the tip's position, orientation and position variance to
``publish_tip`` (``/fbg/tip``, §3) and counts the tip's sigma against ``tip_sigma_warn``
(:class:`~edgefbg_ros.runtime.stats.ThresholdWindow`; the tip's sigma is the RMS over the
coordinates). The sigma is the model's, for the unsmoothed shape: what ``smoothing_ms`` does
to the error (less noise, more lag) is not in it.

No ROS here: the encoder (the node's :class:`~edgefbg_ros.nodes.shape_cdr.ShapeCdr`), the
publishers and the ROS clock come in as callables.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from edgefbg_ros.runtime.plausibility import REASONS, ShapeLimits
from edgefbg_ros.runtime.poses import tangent_quaternions
from edgefbg_ros.runtime.smoothing import ShapeSmoother, SmoothingConfig
from edgefbg_ros.runtime.stats import LatencyStats, RateMeter, ThresholdWindow

Encoder = Callable[[np.ndarray, np.ndarray, int], tuple[bytes, bytes]]
"""``encode(points [21,3] m, quats [21,4] xyzw, stamp_ns) -> (posearray, path)`` bytes."""
TipPublisher = Callable[[np.ndarray, np.ndarray, np.ndarray, int], None]
"""``publish_tip(position [3] m, quat [4] xyzw, position_variance [3] m², stamp_ns)``."""


class ShapeSink:
    """Publishes the finite predictions of each call, smoothed and oriented (module docstring).

    ``encode``: one shape to its two serialized messages. ``publish(posearray, path)``: sends
    them. ``now_ns``: the clock the stamps are on (the node's ROS clock), for the latency.
    ``on_nonfinite(n)``: ``n`` predictions of a call were not finite and are left out.
    ``smoothing``: the low-pass filter (default off). ``clock``: seconds on the clock of the
    runner's ``received`` values, for processing time. ``limits``: what a shape of the fiber
    can be (None: every finite shape is published); ``on_implausible(reason, n)``: ``n`` shapes
    of a call broke ``reason`` and are left out (e.g. the gate's
    :meth:`~edgefbg_ros.runtime.gate.FrameGate.refuse_implausible`). ``publish_tip`` and
    ``tip_sigma_warn`` (m): for packed predictions with sigmas (module docstring).
    """

    def __init__(self, encode: Encoder, publish: Callable[[bytes, bytes], None],
                 now_ns: Callable[[], int], on_nonfinite: Callable[[int], None],
                 smoothing: SmoothingConfig | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 limits: ShapeLimits | None = None,
                 on_implausible: Callable[[str, int], None] | None = None,
                 publish_tip: TipPublisher | None = None,
                 tip_sigma_warn: float = float('nan')) -> None:
        self.encode = encode
        self.publish = publish
        self.now_ns = now_ns
        self.on_nonfinite = on_nonfinite
        self.clock = clock
        self.limits = limits
        self.on_implausible = on_implausible or (lambda reason, n: None)
        self.smoother = ShapeSmoother(smoothing or SmoothingConfig())
        self.latency = LatencyStats()
        """Seconds from a shape's stamp to its publishing (the stamp's clock)."""
        self.processing = LatencyStats()
        """Seconds from a frame's arrival at the node to its shape's publishing."""
        self.output_rate = RateMeter()
        self.published = 0
        self.publish_tip = publish_tip
        self.tip_sigma = ThresholdWindow(tip_sigma_warn)
        """The tip's sigma (m) of each shape published, against ``tip_sigma_warn``."""

    def set_smoothing(self, smoothing: SmoothingConfig) -> None:
        """Smooth the shapes of the calls that follow with ``smoothing`` (any thread).

        :meth:`~edgefbg_ros.runtime.smoothing.ShapeSmoother.configure`: the filter keeps its
        state, so a new time constant blends on from the last shape; switched off, it forgets
        it, and switched on again it starts from the next shape.
        """
        self.smoother.configure(smoothing)

    def reset(self) -> None:
        """Start afresh (the node's ``~/reset``, docs/design.md §3).

        No smoothing state (the next shape is published as the model gave it), no restarts,
        latencies, rate or ``published`` count. Call it between two calls of the runner
        (:meth:`~edgefbg_ros.runtime.batching.BatchRunner.between_calls`).
        """
        self.smoother = ShapeSmoother(self.smoother.config)
        self.latency.reset()
        self.processing.reset()
        self.output_rate.reset()
        self.published = 0
        self.tip_sigma.reset()

    def set_limits(self, limits: ShapeLimits | None) -> None:
        """Check the shapes of the calls that follow against ``limits`` (None: off; any thread).

        One reference swap: a call reads ``limits`` once.
        """
        self.limits = limits

    def check(self, points: np.ndarray) -> np.ndarray | None:
        """The limits' codes of shapes ``points [n, 21, 3]`` (0: plausible; None: no limits).

        The runner asks for a whole call's codes once when it then publishes shape by shape
        (:data:`~edgefbg_ros.runtime.batching.ResultSink`).
        """
        limits = self.limits
        return None if limits is None or not len(points) else limits.check(points[..., :3])

    def set_tip_sigma_warn(self, threshold: float) -> None:
        """Count the shapes whose tip sigma is above ``threshold`` (m) from now on."""
        self.tip_sigma.threshold = float(threshold)

    def __call__(self, points: np.ndarray, stamps: np.ndarray, valid: np.ndarray,
                 received: np.ndarray, codes: np.ndarray | None = None) -> None:
        """One call's results, as :data:`~edgefbg_ros.runtime.batching.ResultSink` gives them.

        ``codes``: `check`'s codes of these ``points``, where the caller has them already.
        """
        if not valid.all():
            self.on_nonfinite(int((~valid).sum()))
            points, stamps, received = points[valid], stamps[valid], received[valid]
            codes = None if codes is None else codes[valid]
        if codes is None:
            codes = self.check(points)
        if codes is not None and codes.any():
            for code in np.unique(codes[codes > 0]):
                n = int((codes == code).sum())
                if REASONS[code - 1] == 'nonfinite':
                    self.on_nonfinite(n)
                else:
                    self.on_implausible(REASONS[code - 1], n)
            keep = codes == 0
            points, stamps, received = points[keep], stamps[keep], received[keep]
        if len(points) == 0:
            return
        sigma = points[:, -1, 3:] if points.shape[-1] > 3 else None
        points = self.smoother.apply(points[..., :3], stamps)
        quats = tangent_quaternions(points)
        if sigma is not None:
            variance = np.broadcast_to(sigma ** 2, (len(points), 3))
            tip_sigma = np.sqrt(variance.mean(axis=1))
        for k in range(len(points)):
            self.publish(*self.encode(points[k], quats[k], stamps[k]))
            if sigma is not None:
                if self.publish_tip is not None:
                    self.publish_tip(points[k, -1], quats[k, -1], variance[k], int(stamps[k]))
                self.tip_sigma.add(float(tip_sigma[k]))
            self.latency.add((self.now_ns() - int(stamps[k])) * 1e-9)
            self.processing.add(self.clock() - received[k])
        self.published += len(points)
        self.output_rate.tick(len(points))
