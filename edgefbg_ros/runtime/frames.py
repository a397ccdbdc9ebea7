"""Validation of one spectra frame (a ``sensor_msgs/Image`` as docs/design.md §3 lays it out).

A frame that is not ``32FC1``, 3 x 125, step 500 with the matching byte count, or whose counts
are non-finite, strongly negative (a broken dark correction) or saturated (the 16-bit ADC
clipped, docs/physics.md §4: peak shapes are lost), must never reach the model: a shape computed
from it would look plausible and be wrong. :func:`check_frame` says why a frame is refused
with a :class:`RejectReason`, so the node can count each class and the tests can provoke each.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.contract import BINS, SPECTRA_ENCODING, SPECTRA_PER_SAMPLE, SPECTRA_STEP

SATURATION_COUNTS = 62000.0
"""Counts at or above which a bin is clipped: the 16-bit ADC's 65535 full scale less a dark
offset (docs/physics.md §4). The inference node's frame check and the driver's saturation count
both default to it."""


class RejectReason(str, enum.Enum):
    """Why a frame was refused; the value is the key used in logs and diagnostics."""

    ENCODING = 'encoding'
    HEIGHT = 'height'
    WIDTH = 'width'
    STEP = 'step'
    DATA_SIZE = 'data_size'
    NONFINITE = 'nonfinite'
    NEGATIVE = 'negative'
    SATURATED = 'saturated'
    LOW_SIGNAL = 'low_signal'


@dataclass(frozen=True)
class FrameLimits:
    """Value limits of an acceptable frame, in raw dark-subtracted counts.

    ``negative_floor``: counts below this are a broken dark correction, not read noise (read
    noise is 0.05–0.3 % of the 16-bit full scale, i.e. up to ~200 counts rms, docs/physics.md §4).
    ``saturation_counts``: at or above this a bin counts as clipped (65535 full scale less a
    dark offset). ``max_saturated_bins``: clipped bins tolerated per frame.
    ``min_peak_counts``: a spectrum whose maximum stays below this has no light (source off,
    fiber unplugged, connector open) and would give a shape computed from noise; 0 disables the
    check. The default, 2000 counts, is ten times below the weakest grating peak of the twin's
    `paper` preset (~20,000 counts) and far above a dark-subtracted dark frame (read noise);
    set it from a real sensor's recordings (``edgefbg dataset info``).
    """

    negative_floor: float = -1000.0
    saturation_counts: float = SATURATION_COUNTS
    max_saturated_bins: int = 0
    min_peak_counts: float = 2000.0


@dataclass(frozen=True)
class FrameCheck:
    """Result of :func:`check_frame`: ``spectra`` (float32 [3, 125]) when ``ok``."""

    reason: RejectReason | None
    detail: str = ''
    spectra: np.ndarray | None = None

    @property
    def ok(self) -> bool:
        """True when the frame may be fed to the model."""
        return self.reason is None


def _reject(reason: RejectReason, detail: str) -> FrameCheck:
    return FrameCheck(reason, detail)


def decode_frame(encoding: str, height: int, width: int, step: int, data, *,
                 is_bigendian: int = 0) -> FrameCheck:
    """The layout rule of a spectra Image (docs/design.md §3) and the decoded counts.

    The one place the layout is checked: :func:`check_frame` (the inference node) and
    :func:`edgefbg_ros.data.bag.messages.image_to_spectra` (bags, data sets) both use it. ``data``
    is anything with the buffer protocol (bytes, ``array.array('B')`` as rclpy gives, a numpy
    array). Big-endian frames are decoded correctly rather than refused. No value checks.
    """
    if encoding != SPECTRA_ENCODING:
        return _reject(RejectReason.ENCODING, f"encoding '{encoding}', expected "
                                              f"'{SPECTRA_ENCODING}'")
    if height != SPECTRA_PER_SAMPLE:
        return _reject(RejectReason.HEIGHT, f'height {height}, expected {SPECTRA_PER_SAMPLE}')
    if width != BINS:
        return _reject(RejectReason.WIDTH, f'width {width}, expected {BINS}')
    if step != SPECTRA_STEP:
        return _reject(RejectReason.STEP, f'step {step}, expected {SPECTRA_STEP}')
    buf = memoryview(data).cast('B')
    want = SPECTRA_PER_SAMPLE * SPECTRA_STEP
    if buf.nbytes != want:
        return _reject(RejectReason.DATA_SIZE, f'{buf.nbytes} data bytes, expected {want}')
    x = np.frombuffer(buf, dtype='>f4' if is_bigendian else '<f4')
    return FrameCheck(None, '', x.reshape(SPECTRA_PER_SAMPLE, BINS).astype(np.float32))


def check_frame(encoding: str, height: int, width: int, step: int, data, *,
                is_bigendian: int = 0, limits: FrameLimits = FrameLimits()) -> FrameCheck:
    """Check the fields of a spectra Image (:func:`decode_frame`), then its counts."""
    frame = decode_frame(encoding, height, width, step, data, is_bigendian=is_bigendian)
    return check_counts(frame.spectra, limits) if frame.ok else frame


def check_counts(x: np.ndarray, limits: FrameLimits = FrameLimits()) -> FrameCheck:
    """Value checks on decoded counts ``[3, 125]`` (also used by the driver before publishing)."""
    finite = np.isfinite(x)
    if not finite.all():
        return _reject(RejectReason.NONFINITE, f'{int((~finite).sum())} non-finite values')
    lo = float(x.min())
    if lo < limits.negative_floor:
        return _reject(RejectReason.NEGATIVE, f'minimum {lo:.0f} counts, below '
                                              f'{limits.negative_floor:.0f}')
    n_sat = int((x >= limits.saturation_counts).sum())
    if n_sat > limits.max_saturated_bins:
        return _reject(RejectReason.SATURATED, f'{n_sat} bins at or above '
                                               f'{limits.saturation_counts:.0f} counts')
    if limits.min_peak_counts > 0:
        peak = x.max(axis=1)
        if (peak < limits.min_peak_counts).any():
            return _reject(RejectReason.LOW_SIGNAL, f'spectrum peak {float(peak.min()):.0f} '
                                                    f'counts, below {limits.min_peak_counts:.0f}')
    return FrameCheck(None, '', x)


def check_image(msg, limits: FrameLimits = FrameLimits()) -> FrameCheck:
    """:func:`check_frame` on any object with Image fields (rclpy or rosbags message)."""
    return check_frame(msg.encoding, msg.height, msg.width, msg.step, msg.data,
                       is_bigendian=msg.is_bigendian, limits=limits)
