"""The inference node's frame gate: which received spectra may reach the model, and why not.

One place holds every check a ``/fbg/spectra`` frame passes before the model and the counts
they keep, so the frame accounting of the node (``received = published + rejected + dropped +
model_failed (+ pending)``, :mod:`edgefbg_ros.nodes.infer`) has one side here and the other in
:class:`~edgefbg_ros.runtime.batching.BatchRunner`. :meth:`FrameGate.admit` takes one message
and its arrival time and checks, in this order:

1. its header stamp (:class:`~edgefbg_ros.runtime.stamps.StampTracker`: zero, duplicate and
   out-of-order stamps are refused; gaps count the frames lost before the node),
2. the wavelength axis last received on ``/fbg/wavelengths``: while it does not match the
   model's, every frame is refused (a shape from mislabelled bins would look plausible),
3. the frame itself (:func:`~edgefbg_ros.runtime.frames.check_image`: layout and counts, with
   the node's :class:`~edgefbg_ros.runtime.frames.FrameLimits`).

A frame that passes feeds the read-out noise monitor (:class:`~edgefbg_ros.runtime.noise.
NoiseMonitor`) and the input-distribution score (:class:`~edgefbg_ros.runtime.input_score.
InputScoreMonitor`) and comes back as :class:`Admitted`; one that does not is counted under its
reason and comes back as :class:`Refusal`, whose text the node logs. The reasons are the
``rejected_<reason>`` keys of ``/diagnostics`` (docs/design.md §3). Predictions the model
returns non-finite are refused after the model (:meth:`FrameGate.refuse_output`), counted with
the others under ``nonfinite_output``; shapes the fiber cannot take
(:mod:`edgefbg_ros.runtime.plausibility`) likewise (:meth:`FrameGate.refuse_implausible`),
under ``implausible_<reason>`` (:data:`IMPLAUSIBLE_KEYS`).

No ROS here: the message is read duck-typed (``header.stamp``, the Image fields), so the
rules are tested without a node.
"""

from __future__ import annotations

import collections
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.runtime.frames import FrameLimits, RejectReason, check_image
from edgefbg_ros.runtime.input_score import InputScoreMonitor
from edgefbg_ros.runtime.noise import NoiseMonitor
from edgefbg_ros.runtime.plausibility import REASONS as SHAPE_REASONS
from edgefbg_ros.runtime.stamps import STAMP_REJECTIONS, StampTracker, StampVerdict, time_to_ns
from edgefbg_ros.runtime.stats import RateMeter

WAVELENGTH_MISMATCH = 'wavelength_mismatch'
"""Reason of a frame refused while ``/fbg/wavelengths`` does not match the model."""
NONFINITE_OUTPUT = 'nonfinite_output'
"""Reason of a prediction that came back non-finite (refused after the model)."""
REJECT_REASONS = (*(x.value for x in RejectReason), *(x.value for x in STAMP_REJECTIONS),
                  WAVELENGTH_MISMATCH, NONFINITE_OUTPUT)
"""Every reason a frame is refused for, in the order ``/diagnostics`` lists them."""
IMPLAUSIBLE_KEYS = tuple(f'implausible_{r}' for r in SHAPE_REASONS if r != 'nonfinite')
"""The counts of shapes refused as implausible, per reason (the non-finite ones are
``nonfinite_output``); like it, they count in ``rejected``."""


@dataclass(frozen=True)
class Admitted:
    """A frame that may go to the model: counts ``[3, 125]`` float32, stamp, transport age."""

    spectra: np.ndarray
    stamp_ns: int
    age_s: float
    """Seconds the frame had been under way when it arrived (0 when the stamp is on another
    clock, :meth:`~edgefbg_ros.runtime.stamps.StampTracker.age_ns`); shortens its budget."""


@dataclass(frozen=True)
class Refusal:
    """Frames refused: the reason (a ``rejected_<reason>`` key), what was wrong, how many."""

    reason: str
    detail: str
    frames: int
    total: int
    """Frames rejected so far, these included."""

    @property
    def text(self) -> str:
        """The node's log line for it."""
        return f'rejected frame ({self.reason}): {self.detail}; {self.total} rejected so far'


class FrameGate:
    """The checks of each received frame and the counts they keep (module docstring).

    ``limits``: value limits of a frame. ``check_wavelengths``: the model's comparison of a
    received axis with its own (the mismatch in words, or None), e.g.
    :meth:`~edgefbg_ros.runtime.onnx_model.ShapeModel.check_wavelengths`.
    ``noise_reference``: the noise the model was trained at
    (:func:`~edgefbg_ros.runtime.noise.training_noise`; None if unknown). ``input_score``: the
    model's input-distribution score (None: none, nothing scored).
    """

    def __init__(self, limits: FrameLimits,
                 check_wavelengths: Callable[[np.ndarray], str | None],
                 noise_reference: float | None = None,
                 input_score: InputScoreMonitor | None = None) -> None:
        self.limits = limits
        self.check_wavelengths = check_wavelengths
        self.stamps = StampTracker()
        self.noise = NoiseMonitor(noise_reference)
        self.input_score = input_score or InputScoreMonitor(None)
        self.input_rate = RateMeter()
        """Every frame offered to :meth:`admit` (``total``: the ``received`` count)."""
        self.rejected: collections.Counter = collections.Counter()
        """Frames refused, per reason (:data:`REJECT_REASONS`)."""
        self.wavelength_error: str | None = None
        self.wavelengths_seen = False

    @property
    def received(self) -> int:
        """Frames offered to :meth:`admit` so far."""
        return self.input_rate.total

    @property
    def rejected_total(self) -> int:
        """Frames refused so far, for any reason (non-finite predictions included)."""
        return sum(self.rejected.values())

    @property
    def refused(self) -> int:
        """Frames refused before the model: the received ones that never reached the runner."""
        return self.rejected_total - self.rejected[NONFINITE_OUTPUT] - self.implausible

    @property
    def implausible(self) -> int:
        """Shapes refused as implausible so far, for any reason."""
        return sum(self.rejected[k] for k in IMPLAUSIBLE_KEYS)

    @property
    def wavelengths(self) -> str:
        """State of the wavelength axis: ``mismatch``, ``ok`` or ``not received``."""
        return ('mismatch' if self.wavelength_error else
                'ok' if self.wavelengths_seen else 'not received')

    def admit(self, msg, arrival_ns: int) -> Admitted | Refusal:
        """Check one spectra Image that arrived at ``arrival_ns`` (the receiver's clock)."""
        self.input_rate.tick()
        stamp = time_to_ns(msg.header.stamp)
        verdict = self.stamps.check(stamp)
        if verdict is not StampVerdict.OK:
            return self._refuse(verdict.value, f'stamp {stamp} ns after {self.stamps.newest} ns')
        if self.wavelength_error:
            return self._refuse(WAVELENGTH_MISMATCH, self.wavelength_error)
        check = check_image(msg, self.limits)
        if not check.ok:
            return self._refuse(check.reason.value, check.detail)
        self.noise.add(check.spectra)
        self.input_score.add(check.spectra)
        return Admitted(check.spectra, stamp, self.stamps.age_ns(stamp, arrival_ns) * 1e-9)

    def set_limits(self, limits: FrameLimits) -> None:
        """Check the frames admitted from now on against ``limits`` (any thread).

        One reference swap: :meth:`admit` reads ``limits`` once per frame, so a frame is checked
        against the old limits or the new ones, never a mix.
        """
        self.limits = limits

    def set_wavelengths(self, wavelengths) -> str | None:
        """Take a received wavelength axis; the mismatch in words, or None.

        While the last axis received does not match the model's, :meth:`admit` refuses every
        frame.
        """
        self.wavelengths_seen = True
        self.wavelength_error = self.check_wavelengths(np.asarray(wavelengths))
        return self.wavelength_error

    def reset(self) -> None:
        """Start afresh (the node's ``~/reset``, docs/design.md §3).

        No frame received or rejected, no stamp history (period, lost frames, resets, pauses;
        the next stamp is a first), no noise window. The wavelength axis last received holds.
        """
        self.stamps = StampTracker()
        self.noise = NoiseMonitor(self.noise.reference)
        self.input_score.reset()
        self.input_rate.reset()
        self.rejected.clear()

    def restart_stream(self) -> None:
        """Take the next stamp as the first of a stream, keeping every count.

        The node was inactive (docs/design.md §3, lifecycle) and not subscribed: the frames
        sent meanwhile were never received, so the gap is neither lost frames nor a pause.
        """
        self.stamps.newest = None

    def set_model(self, check_wavelengths: Callable[[np.ndarray], str | None],
                  noise_reference: float | None, wavelengths=None) -> str | None:
        """Judge frames for another model from now on (a model switch); the mismatch, or None.

        ``wavelengths``: the axis last received, checked again against the new model (None:
        none received yet).
        """
        self.check_wavelengths = check_wavelengths
        self.noise.reference = noise_reference
        return None if wavelengths is None else self.set_wavelengths(wavelengths)

    def refuse_output(self, frames: int) -> Refusal:
        """Count ``frames`` predictions that came back non-finite (they are not published)."""
        return self._refuse(NONFINITE_OUTPUT, f'{frames} non-finite predictions', frames)

    def refuse_implausible(self, reason: str, frames: int) -> Refusal:
        """Count ``frames`` shapes the fiber cannot take, for ``reason`` (not published).

        ``reason``: one of :data:`~edgefbg_ros.runtime.plausibility.REASONS` but
        ``nonfinite``; counted under ``implausible_<reason>``.
        """
        key = f'implausible_{reason}'
        if key not in IMPLAUSIBLE_KEYS:
            raise ValueError(f'unknown implausible-shape reason {reason!r}')
        return self._refuse(key, f'{frames} shapes the fiber cannot take ({reason})', frames)

    def _refuse(self, reason: str, detail: str, frames: int = 1) -> Refusal:
        self.rejected[reason] += frames
        return Refusal(reason, detail, frames, self.rejected_total)
