"""The frame gate without ROS: messages are plain objects with the Image fields."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from edgefbg_ros.runtime.frames import FrameLimits
from edgefbg_ros.runtime.gate import (
    NONFINITE_OUTPUT,
    REJECT_REASONS,
    WAVELENGTH_MISMATCH,
    Admitted,
    FrameGate,
    Refusal,
)
from edgefbg_ros.runtime.noise import MIN_FRAMES

T0 = 1_700_000_000_000_000_000
PERIOD = 10_000_000
GOOD_AXIS = np.linspace(800.0, 860.0, 125)


def counts(seed=0):
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, 125)
    peaks = sum(20000 * np.exp(-((x - c) / 0.05) ** 2) for c in (0.3, 0.5, 0.7))
    return (1000 + peaks + rng.normal(0, 30, (3, 125))).astype(np.float32)


def image(x, stamp_ns, **over):
    """An object with the fields of a sensor_msgs/Image, as rclpy and rosbags give them."""
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    fields = dict(header=SimpleNamespace(stamp=SimpleNamespace(sec=sec, nanosec=nanosec)),
                  encoding='32FC1', height=3, width=125, step=500, is_bigendian=0,
                  data=np.asarray(x, '<f4').tobytes())
    fields.update(over)
    return SimpleNamespace(**fields)


def check_axis(wavelengths):
    wl = np.asarray(wavelengths, np.float64)
    if wl.shape != GOOD_AXIS.shape or np.abs(wl - GOOD_AXIS).max() > 0.01:
        return 'wavelength axis differs from the model'
    return None


def make_gate(**limits):
    return FrameGate(FrameLimits(**limits), check_axis, noise_reference=None)


def test_a_good_frame_is_admitted_with_its_stamp_and_age():
    gate = make_gate()
    x = counts()
    got = gate.admit(image(x, T0), T0 + 3_000_000)
    assert isinstance(got, Admitted)
    np.testing.assert_array_equal(got.spectra, x)
    assert got.spectra.dtype == np.float32 and got.stamp_ns == T0
    assert got.age_s == pytest.approx(3e-3)
    far = gate.admit(image(x, T0 + PERIOD), T0 + PERIOD + 10**12)   # another clock: no age
    assert isinstance(far, Admitted) and far.age_s == 0.0
    assert gate.received == 2 and gate.rejected_total == 0 and not gate.rejected


FRAME_FAULTS = [                # reason, Image fields to change, (spectrum, bin, counts) to set
    ('encoding', {'encoding': 'mono16'}, None),
    ('height', {'height': 4}, None),
    ('width', {'width': 124, 'step': 496}, None),
    ('step', {'step': 512}, None),
    ('data_size', {'data': bytes(1200)}, None),
    ('nonfinite', {}, (0, 5, np.nan)),
    ('negative', {}, (1, 7, -20000.0)),
    ('saturated', {}, (2, 60, 65535.0)),
    ('low_signal', {}, (slice(None), slice(None), 40.0)),
]


def faulty(stamp, over, value):
    x = counts()
    if value is not None:
        x[value[0], value[1]] = value[2]
    return image(x, stamp, **over)


@pytest.mark.parametrize('reason, over, value', FRAME_FAULTS)
def test_a_faulty_frame_is_refused_and_the_next_good_one_admitted(reason, over, value):
    gate = make_gate()
    got = gate.admit(faulty(T0, over, value), T0)
    assert isinstance(got, Refusal) and (got.reason, got.frames, got.total) == (reason, 1, 1)
    assert got.text == f'rejected frame ({reason}): {got.detail}; 1 rejected so far'
    assert isinstance(gate.admit(image(counts(), T0 + PERIOD), T0 + PERIOD), Admitted)
    assert gate.rejected == {reason: 1} and gate.received == 2


def test_every_reason_is_counted():
    gate = make_gate()
    good = counts()
    stamp = T0
    for k, (reason, over, value) in enumerate(FRAME_FAULTS):
        stamp = T0 + 2 * k * PERIOD
        got = gate.admit(faulty(stamp, over, value), stamp)
        assert got.reason == reason and got.total == k + 1 and got.detail
        assert isinstance(gate.admit(image(good, stamp + PERIOD), stamp + PERIOD), Admitted)
    newest = stamp + PERIOD
    for msg_stamp, reason in ((0, 'zero_stamp'), (newest, 'duplicate_stamp'),
                              (newest - PERIOD // 2, 'stamp_backwards')):
        got = gate.admit(image(good, msg_stamp), newest)
        assert isinstance(got, Refusal) and got.reason == reason
        assert got.detail == f'stamp {msg_stamp} ns after {newest} ns'
    assert gate.set_wavelengths(GOOD_AXIS + 1.0)
    assert gate.admit(image(good, newest + PERIOD), newest).reason == WAVELENGTH_MISMATCH
    out = gate.refuse_output(3)
    assert (out.reason, out.detail, out.frames) == (NONFINITE_OUTPUT, '3 non-finite predictions',
                                                    3)
    assert set(gate.rejected) == set(REJECT_REASONS)
    assert all(gate.rejected[r] == (3 if r == NONFINITE_OUTPUT else 1) for r in REJECT_REASONS)
    assert gate.received == 2 * len(FRAME_FAULTS) + 4
    assert gate.rejected_total == len(REJECT_REASONS) + 2
    assert gate.refused == len(REJECT_REASONS) - 1          # the predictions had been admitted


def test_only_admitted_frames_feed_the_noise_monitor():
    gate = FrameGate(FrameLimits(), check_axis, noise_reference=0.9)
    assert gate.noise.reference == 0.9
    stamp = T0
    for k in range(MIN_FRAMES - 1):
        stamp += PERIOD
        assert isinstance(gate.admit(image(counts(k), stamp), stamp), Admitted)
        bad = counts(k)
        bad[0, 0] = -5000                                   # finite, but refused
        stamp += PERIOD
        assert gate.admit(image(bad, stamp), stamp).reason == 'negative'
    assert math.isnan(gate.noise.estimate())
    stamp += PERIOD
    gate.admit(image(counts(99), stamp), stamp)
    assert gate.noise.estimate() > 0 and math.isfinite(gate.noise.ratio())


def test_a_wavelength_mismatch_refuses_every_frame_until_an_axis_matches():
    gate = make_gate()
    assert gate.wavelengths == 'not received'
    assert gate.set_wavelengths(np.linspace(700, 760, 125)) == \
        'wavelength axis differs from the model'
    assert gate.wavelengths == 'mismatch'
    for k in range(3):
        got = gate.admit(image(counts(k), T0 + k * PERIOD), T0 + k * PERIOD)
        assert isinstance(got, Refusal) and got.reason == WAVELENGTH_MISMATCH
        assert got.detail == 'wavelength axis differs from the model'
    assert gate.set_wavelengths(GOOD_AXIS.astype(np.float32)) is None
    assert gate.wavelengths == 'ok' and gate.wavelength_error is None
    assert isinstance(gate.admit(image(counts(5), T0 + 5 * PERIOD), T0 + 5 * PERIOD), Admitted)
    assert gate.rejected == {WAVELENGTH_MISMATCH: 3}


def test_limits_apply_and_the_stream_is_tracked():
    gate = make_gate(saturation_counts=40000.0)
    x = counts()
    x[0, 3] = 45000
    assert gate.admit(image(x, T0), T0).reason == 'saturated'
    for k in (1, 2, 3, 5, 6, 7, 8, 9, 10, 11, 12):        # frame 4 lost on the way
        assert isinstance(gate.admit(image(counts(k), T0 + k * PERIOD), T0 + k * PERIOD),
                          Admitted)
    assert gate.stamps.lost == 1 and gate.stamps.period_ns == PERIOD
