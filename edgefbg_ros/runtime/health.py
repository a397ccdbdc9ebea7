"""The inference node's health: what ``/diagnostics`` reports and how it judges it.

``/diagnostics`` (docs/design.md §3) carries, per node, its rates, latencies, frame counts and
model. For the inference node they come from three parts: the frame gate
(:class:`~edgefbg_ros.runtime.gate.FrameGate`: received, rejected per reason, stamps, noise,
wavelengths), the batch runner (:class:`~edgefbg_ros.runtime.batching.BatchRunner`: dropped,
budget, model calls) and the shape sink (:class:`~edgefbg_ros.runtime.sink.ShapeSink`:
published, latency). :class:`InferHealth` reads them into the key/value list
(:meth:`InferHealth.values`) and decides the level and text (:meth:`InferHealth.level`) from
what happened in the recent window (:class:`RecentCounts`), not from lifetime totals: a node
that rejected frames a minute ago and none since is OK again.

:class:`FrameCounts` is the frame accounting in one snapshot:
``received = published + rejected + dropped + model_failed (+ pending)``; the demo reads it to
know when every frame sent has gone through.

No ROS here: the node publishes what this module decides.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass

from edgefbg_ros.runtime.batching import BatchRunner
from edgefbg_ros.runtime.gate import IMPLAUSIBLE_KEYS, REJECT_REASONS, FrameGate
from edgefbg_ros.runtime.input_score import DEFAULT_WARN_FRACTION
from edgefbg_ros.runtime.sink import ShapeSink

TIP_SIGMA_WARN_FRACTION = 0.5
"""/diagnostics warns while more than this fraction of the window's shapes had a tip sigma
above the node's ``tip_sigma_warn_m``."""
DIAGNOSTICS_WINDOW_PERIODS = 5
"""/diagnostics judges rejections, drops and model errors over the last this many periods."""
WINDOWED = ('rejected', 'dropped', 'model_errors', 'budget_misses', 'lost_in_transport',
            'implausible', *IMPLAUSIBLE_KEYS, 'input_scored', 'input_score_high', 'tip_sigmas',
            'tip_sigma_high')
"""The totals whose growth over the window decides the level."""


def _calibration(metadata: dict[str, str]) -> dict | None:
    """The file's ``edgefbg.calibrated_on`` (docs/design.md §4).

    None where absent; ``{}`` where unreadable.
    """
    text = metadata.get('calibrated_on')
    if not text:
        return None
    try:
        cal = json.loads(text)
    except ValueError:
        return {}
    return cal if isinstance(cal, dict) else {}


def unrecovered_calibration(metadata: dict[str, str]) -> str | None:
    """Why a model file is a calibration that did not recover its day, or None.

    ``edgefbg calibrate`` records in ``edgefbg.calibrated_on`` whether the day's held-out tail
    came near the model's known-day figure (``recovered``, docs/design.md §4); a file that
    says ``false`` serves shapes whose error its own calibration measured far above the card.
    """
    cal = _calibration(metadata)
    if not cal or cal.get('recovered') is not False:
        return None
    try:
        tail = float(cal['holdout_tip_median_mm']['after'])
        known = float(cal['known_day_tip_median_mm'])
    except (TypeError, KeyError, ValueError):
        return 'the model is a calibration that did not recover its day (edgefbg.calibrated_on)'
    return (f'the model is a calibration that did not recover its day: held-out tail '
            f'{tail:.1f} mm against its known-day {known:.1f} mm; record more of the day or '
            'fine-tune on it')


class RecentCounts:
    """How much each running total grew over the last ``window_s`` seconds.

    ``update(now, totals)`` records the totals and returns each one's growth since the oldest
    record inside the window.
    """

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._history: list[tuple[float, dict[str, int]]] = [(-math.inf, {})]

    def update(self, now: float, totals: dict[str, int]) -> dict[str, int]:
        """Growth of each total since the last record at or before ``now - window_s``.

        Before the first window has passed, growth counts from zero (the start).
        """
        while len(self._history) > 1 and self._history[1][0] <= now - self.window_s:
            self._history.pop(0)
        base = self._history[0][1]
        self._history.append((now, dict(totals)))
        return {k: v - base.get(k, 0) for k, v in totals.items()}


@dataclass(frozen=True)
class FrameCounts:
    """The node's frame accounting at one moment (module docstring)."""

    received: int
    published: int
    rejected: int
    dropped: int
    model_failed: int
    pending: int
    idle: bool
    """Every frame received so far is published, rejected, dropped or lost to a failed call."""


class InferHealth:
    """``/diagnostics`` of the inference node from its gate, runner and sink (module docstring).

    ``model``: the running :class:`~edgefbg_ros.runtime.onnx_model.ShapeModel` (its
    ``model_id``, ``metadata``, ``providers``, ``states``; the count of state resets is the
    runner's predictor's, a :class:`~edgefbg_ros.runtime.recurrent.StreamStepper` for a
    model with a state). ``config``: the node's parameters
    (:class:`~edgefbg_ros.nodes.infer.InferConfig`; read: ``latency_budget_ms``,
    ``latency_headroom_ms``, ``smoothing_ms``, ``overload_policy``, ``noise_warn_ratio``,
    ``diagnostics_period``, and ``input_score_warn_fraction`` where it has it).
    ``spectra_publishers``: how many publishers ``/fbg/spectra`` has.
    """

    def __init__(self, gate: FrameGate, runner: BatchRunner, sink: ShapeSink, model, config,
                 spectra_publishers: Callable[[], int]) -> None:
        self.gate = gate
        self.runner = runner
        self.sink = sink
        self.model = model
        self.config = config
        self.spectra_publishers = spectra_publishers
        self.recent = RecentCounts(DIAGNOSTICS_WINDOW_PERIODS * config.diagnostics_period)

    def reset(self) -> None:
        """Forget the recent window (the node's ``~/reset`` zeroed the totals it is made of)."""
        self.recent = RecentCounts(self.recent.window_s)

    def counts(self) -> FrameCounts:
        """The frame accounting now."""
        gate, r = self.gate, self.runner
        return FrameCounts(gate.received, self.sink.published, gate.rejected_total, r.dropped,
                           r.failed, r.pending,
                           gate.received == gate.refused + r.submitted and r.idle)

    def values(self) -> dict:
        """The key/value pairs of ``/diagnostics``, in the order it lists them."""
        gate, r, sink, cfg, model = self.gate, self.runner, self.sink, self.config, self.model
        lat = sink.latency.summary_ms()
        proc = sink.processing.summary_ms()
        call = r.model_latency.summary_ms()
        noise = gate.noise.estimate()
        values = {
            'input_rate_hz': gate.input_rate.rate(),
            'output_rate_hz': sink.output_rate.rate(),
            'latency_p50_ms': lat['p50'], 'latency_p99_ms': lat['p99'],
            'processing_p50_ms': proc['p50'], 'processing_p99_ms': proc['p99'],
            'model_call_p50_ms': call['p50'], 'model_call_p99_ms': call['p99'],
            'received': gate.received,
            'spectra_publishers': self.spectra_publishers(),
            'lost_in_transport': gate.stamps.lost,
            'published': sink.published,
            'rejected': gate.rejected_total,
            'dropped': r.dropped,
            'dropped_budget': r.dropped_budget,
            'budget_misses': r.budget_misses,
            'dropped_late': r.dropped_late,
            'latency_budget_ms': cfg.latency_budget_ms,
            'latency_headroom_ms': cfg.latency_headroom_ms,
            'frame_period_ms': (gate.stamps.period_ns or float('nan')) * 1e-6,
            'stamp_resets': gate.stamps.resets,
            'stream_pauses': gate.stamps.pauses,
            'smoothing_ms': cfg.smoothing_ms,
            'smoothing_restarts': sink.smoother.restarts,
            'input_noise_fano': noise,
            'trained_noise_fano': gate.noise.reference or float('nan'),
            'noise_ratio': gate.noise.ratio(noise),
            'shape_limits': sink.limits.source if sink.limits is not None else 'off',
            'implausible': gate.implausible,
            **{k: gate.rejected.get(k, 0) for k in IMPLAUSIBLE_KEYS},
            **{f'input_score_{k}': v for k, v in gate.input_score.recent().items()},
            'input_score_threshold': gate.input_score.threshold,
            'input_scored': gate.input_score.scored,
            'input_score_high': gate.input_score.high,
            **{f'tip_sigma_{k}{"" if k == "high_fraction" else "_m"}': v
               for k, v in sink.tip_sigma.recent().items()},
            'tip_sigma_warn_m': sink.tip_sigma.threshold,
            'tip_sigmas': sink.tip_sigma.count,
            'tip_sigma_high': sink.tip_sigma.high,
            'pending': r.pending,
            'model_calls': r.calls,
            'mean_batch': r.processed / r.calls if r.calls else 0.0,
            'model_errors': r.errors,
            'model_failed': r.failed,
            'overload_policy': cfg.overload_policy,
            'model_id': model.model_id,
            'state': ','.join(st.name for st in getattr(model, 'states', ())) or 'none',
            # the runner's predictor is the stream stepper for a model with a state
            'state_resets': getattr(r.predict, 'resets', 0),
            'trained_on': model.metadata.get('trained_on', ''),
            'calibration_recovered': _recovered(model.metadata),
            'providers': ','.join(model.providers),
            'wavelengths': gate.wavelengths,
        }
        for reason in REJECT_REASONS:
            values[f'rejected_{reason}'] = gate.rejected.get(reason, 0)
        return values

    def level(self, values: dict, now: float) -> tuple[str, str]:
        """``(level, text)`` of /diagnostics from the window ending ``now`` (monotonic s).

        ERROR while the wavelengths mismatch or model calls failed in the window, WARN while
        the model gave shapes the fiber cannot take in it (not published), while frames were
        rejected or dropped in it, while more than ``input_score_warn_fraction`` of its frames
        scored above the input-score threshold (an input unlike the training data), while more
        than half of its shapes had a tip sigma above ``tip_sigma_warn_m`` (a model with
        ``points_sigma``), or while
        the spectra are noisier than the model was trained for (``noise_warn_ratio``), or while
        it serves a calibration that did not recover its day (`unrecovered_calibration`), else
        OK (docs/design.md §3).
        """
        recent = self.recent.update(now, {k: values[k] for k in WINDOWED})
        if self.gate.wavelength_error:
            return 'error', self.gate.wavelength_error
        if recent['model_errors']:
            return 'error', (f"{recent['model_errors']} model calls failed recently: "
                             f'{self.runner.last_error}')
        window = self.recent.window_s
        if recent['implausible']:
            why = ', '.join(f"{k.removeprefix('implausible_')} {recent[k]}"
                            for k in IMPLAUSIBLE_KEYS if recent[k])
            return 'warn', (f"{recent['implausible']} shapes the fiber cannot take were not "
                            f'published in the last {window:g} s ({why})')
        if any(recent[k] for k in ('rejected', 'dropped', 'budget_misses', 'lost_in_transport')):
            return 'warn', (f"{recent['rejected']} rejected, {recent['dropped']} dropped, "
                            f"{recent['budget_misses']} over budget, "
                            f"{recent['lost_in_transport']} lost in transport in the last "
                            f'{window:g} s')
        scored, high = recent['input_scored'], recent['input_score_high']
        fraction = getattr(self.config, 'input_score_warn_fraction', DEFAULT_WARN_FRACTION)
        if scored and high > fraction * scored:
            return 'warn', (f'input unlike the training data: {high} of {scored} frames in the '
                            f'last {window:g} s scored above '
                            f"{values['input_score_threshold']:.4g}: a new day or setup? "
                            'calibrate the model on it (edgefbg calibrate)')
        shapes, high = recent['tip_sigmas'], recent['tip_sigma_high']
        if shapes and high > TIP_SIGMA_WARN_FRACTION * shapes:
            return 'warn', (f'uncertain shapes: the tip sigma of {high} of {shapes} shapes in the '
                            f"last {window:g} s above {values['tip_sigma_warn_m'] * 1e3:.1f} mm "
                            f"(median {values['tip_sigma_p50_m'] * 1e3:.1f} mm; /fbg/tip)")
        ratio, limit = values['noise_ratio'], self.config.noise_warn_ratio
        if limit and ratio > limit:
            return 'warn', (f'read-out noise {ratio:.2f}x that of the model\'s training '
                            f"(Fano factor {values['input_noise_fano']:.3g} against "
                            f"{values['trained_noise_fano']:.3g} counts): expect larger "
                            'shape errors; fine-tune at these spectrometer settings')
        unrecovered = unrecovered_calibration(self.model.metadata)
        if unrecovered:
            return 'warn', unrecovered
        return 'ok', f"{values['output_rate_hz']:.0f} Hz"


def _recovered(metadata: dict[str, str]) -> str:
    """``/diagnostics``' ``calibration_recovered``: yes, no, or n/a.

    n/a: not a calibrated file, or one that states no known-day figure.
    """
    value = (_calibration(metadata) or {}).get('recovered')
    return {True: 'yes', False: 'no'}.get(value, 'n/a')
