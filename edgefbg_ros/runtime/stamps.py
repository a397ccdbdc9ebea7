"""The stream of ``/fbg/spectra`` header stamps: order, frames missing from it, transport age.

A best-effort subscription loses frames without a word (issue 14: ~4,800 of a 5,000-frame
burst, 32 in a 180-s soak). The driver stamps every triplet with its acquisition time at a
steady rate, so frames lost on the way show up as gaps: :class:`StampTracker` estimates the
frame period from the recent stamp differences and counts ``round(gap / period) - 1`` frames
missing in each gap (a frame that came late and the next one early cancel out). The period is
the median of the differences near the smallest one when nine in ten of all differences are
close to a whole multiple of it (a steady grid: right even when most gaps hold losses, as in a
burst into a 5-deep reader), else the median of all (a jittery stream).

Stamp policy (docs/design.md §3, README): a zero stamp, a stamp equal to the newest one seen
(duplicate) and a stamp behind it by up to ``reset_s`` (out of order) are rejected and counted
by reason; shapes therefore always leave in stamp order. A stamp further behind (more than
``reset_periods`` frame periods once the period is known, else ``reset_s``) is a restarted
source (a replay looping with its recorded stamps, a new driver): accepted, counted in
``resets``, and the age estimate starts over. A forward gap longer than
``pause_s`` is a pause of the source, counted in ``pauses``, not as lost frames.

Age: the latency budget counts from a frame's stamp when the stamp is on the receiver's
clock, i.e. when ``0 <= arrival - stamp < same_clock_s`` (a live driver on this machine, or on
one whose clock is synchronised): then :meth:`StampTracker.age_ns` is the time since the
stamp. Stamps further off (a bag replayed with its recorded stamps, a clock not synchronised)
say nothing about transport, and the age is 0: the budget then counts from arrival. A skew
below ``same_clock_s`` between two machines' clocks counts as age (keep them synchronised).
"""

from __future__ import annotations

import collections
import enum

import numpy as np


class StampVerdict(str, enum.Enum):
    """What :meth:`StampTracker.check` decided; the value is the diagnostics key."""

    OK = 'ok'
    ZERO = 'zero_stamp'
    DUPLICATE = 'duplicate_stamp'
    BACKWARDS = 'stamp_backwards'


STAMP_REJECTIONS = (StampVerdict.ZERO, StampVerdict.DUPLICATE, StampVerdict.BACKWARDS)
MIN_DIFFS = 8
"""Stamp differences needed before the period is trusted; earlier gaps are judged then."""


def time_to_ns(stamp) -> int:
    """Nanoseconds since the epoch of a ``builtin_interfaces/msg/Time`` (rclpy's or rosbags')."""
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


class StampTracker:
    """Checks each stamp against the newest one, counts missing frames, estimates age.

    ``reset_s``/``reset_periods``/``pause_s``/``same_clock_s``: see the module docstring;
    ``window``: stamp differences the period is the median of.
    """

    def __init__(self, reset_s: float = 1.0, reset_periods: int = 10, pause_s: float = 1.0,
                 window: int = 64, same_clock_s: float = 1.0) -> None:
        self.reset_ns = int(reset_s * 1e9)
        self.reset_periods = int(reset_periods)
        self.pause_ns = int(pause_s * 1e9)
        self.same_clock_ns = int(same_clock_s * 1e9)
        self.newest: int | None = None
        self.missing = 0
        self.resets = 0
        self.pauses = 0
        self.period_ns: float | None = None
        self._diffs: collections.deque = collections.deque(maxlen=int(window))
        self._unjudged: list[int] = []
        self._gaps = 0

    @property
    def lost(self) -> int:
        """Frames missing from the stream so far (never negative)."""
        return max(0, self.missing)

    def check(self, stamp_ns: int) -> StampVerdict:
        """Judge one frame's stamp against the newest accepted one; update on OK."""
        if stamp_ns == 0:
            return StampVerdict.ZERO
        if self.newest is not None:
            step = stamp_ns - self.newest
            if step == 0:
                return StampVerdict.DUPLICATE
            reset_ns = (self.reset_ns if self.period_ns is None
                        else min(self.reset_ns, self.reset_periods * self.period_ns))
            if step < 0 and -step <= reset_ns:
                return StampVerdict.BACKWARDS
            if step < 0:
                self.resets += 1
            elif step > self.pause_ns:
                self.pauses += 1
            else:
                self._gap(step)
        self.newest = stamp_ns
        return StampVerdict.OK

    def age_ns(self, stamp_ns: int, now_ns: int) -> int:
        """Time since the stamp when it is on the receiver's clock, else 0."""
        age = now_ns - stamp_ns
        return age if 0 <= age < self.same_clock_ns else 0

    def _gap(self, step: int) -> None:
        self._diffs.append(step)
        if len(self._diffs) < MIN_DIFFS:
            self._unjudged.append(step)
            return
        self._gaps += 1
        if self.period_ns is None or self._gaps % 8 == 0:
            self.period_ns = _period(np.fromiter(self._diffs, np.float64))
        for gap in self._unjudged:
            self.missing += round(gap / self.period_ns) - 1
        self._unjudged.clear()
        self.missing += round(step / self.period_ns) - 1


def _period(diffs: np.ndarray) -> float:
    """The frame period of stamp differences (module docstring)."""
    step = float(np.median(diffs[diffs <= 1.5 * diffs.min()]))
    multiples = diffs / step
    if np.mean(np.abs(multiples - np.round(multiples)) < 0.2) >= 0.9:
        return step
    return float(np.median(diffs))
