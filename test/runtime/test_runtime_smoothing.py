"""``runtime.smoothing``: the causal low-pass filter on published shapes."""

import math

import numpy as np
import pytest

from edgefbg_ros.runtime.smoothing import ShapeSmoother, SmoothingConfig, smooth_recording

MS = 1_000_000


def _shapes(n, value=0.0):
    return np.full((n, 21, 3), value, np.float32)


def test_off_returns_the_model_shapes_unchanged():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(10, 21, 3)).astype(np.float32)
    out = ShapeSmoother(SmoothingConfig()).apply(p, np.arange(10) * 10 * MS)
    np.testing.assert_array_equal(out, p)


@pytest.mark.parametrize('period_ms', [10, 1])
def test_a_step_is_followed_as_exp_of_time_whatever_the_frame_rate(period_ms):
    """After a step, the output at time t is ``1 - exp(-t / tau)`` of it at 100 Hz and 1 kHz."""
    tau = 30.0
    n = int(200 / period_ms) + 1
    p = np.concatenate([_shapes(1), _shapes(n, 1.0)])
    stamps = np.arange(n + 1) * period_ms * MS
    out = ShapeSmoother(SmoothingConfig(tau_ms=tau)).apply(p, stamps)
    t = (stamps - stamps[0]) * 1e-6
    np.testing.assert_allclose(out[:, 5, 1], 1.0 - np.exp(-t / tau), atol=1e-6)
    k = int(tau / period_ms)
    assert out[k, 0, 0] == pytest.approx(1 - 1 / math.e, abs=1e-6)


def test_a_constant_shape_stays_and_noise_shrinks():
    rng = np.random.default_rng(1)
    base = rng.normal(size=(21, 3))
    noisy = (base + 0.01 * rng.normal(size=(2000, 21, 3))).astype(np.float32)
    out = ShapeSmoother(SmoothingConfig(tau_ms=50)).apply(noisy, np.arange(2000) * 10 * MS)
    raw = np.abs(noisy[100:] - base).mean()
    smoothed = np.abs(out[100:] - base).mean()
    assert smoothed < raw / 2.5          # white noise: variance x a / (2 - a), a ~ 0.18
    np.testing.assert_allclose(out[100:].mean(0), base, atol=2e-3)


def test_a_gap_or_a_stamp_going_back_restarts_from_the_new_shape():
    f = ShapeSmoother(SmoothingConfig(tau_ms=30, reset_ms=100))
    f.update(_shapes(1)[0], 0)
    assert f.update(_shapes(1, 1.0)[0], 10 * MS)[0, 0] < 0.5          # blended
    np.testing.assert_array_equal(f.update(_shapes(1, 2.0)[0], 200 * MS), 2.0)   # gap > 100 ms
    np.testing.assert_array_equal(f.update(_shapes(1, 3.0)[0], 200 * MS), 3.0)   # same stamp
    np.testing.assert_array_equal(f.update(_shapes(1, 4.0)[0], 50 * MS), 4.0)    # back in time
    assert f.restarts == 3
    f.reset()
    np.testing.assert_array_equal(f.update(_shapes(1, 5.0)[0], 60 * MS), 5.0)


def test_a_recording_is_smoothed_per_session_and_in_stamp_order():
    """Two interleaved sessions are filtered apart; what comes out is in the input's order."""
    a, b = _shapes(5, 1.0), _shapes(5, -1.0)
    points = np.empty((10, 21, 3), np.float32)
    points[0::2], points[1::2] = a, b
    stamps = np.repeat(np.arange(5) * 10 * MS, 2)
    sessions = np.tile([0, 1], 5)
    out = smooth_recording(points, stamps, sessions, SmoothingConfig(tau_ms=20))
    np.testing.assert_array_equal(out[0::2], 1.0)
    np.testing.assert_array_equal(out[1::2], -1.0)
    by_setup = np.stack([sessions, np.zeros(10, int)], 1)    # (setup, session): rows name one
    np.testing.assert_array_equal(
        smooth_recording(points, stamps, by_setup, SmoothingConfig(tau_ms=20)), out)
    order = np.array([4, 0, 3, 1, 2])
    step = np.concatenate([_shapes(1), _shapes(4, 1.0)])
    want = smooth_recording(step, np.arange(5) * 10 * MS, np.zeros(5), SmoothingConfig(20))
    got = smooth_recording(step[order], (np.arange(5) * 10 * MS)[order], np.zeros(5),
                           SmoothingConfig(20))
    np.testing.assert_allclose(got, want[order])


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match='tau_ms >= 0 and reset_ms > 0'):
        SmoothingConfig(tau_ms=-1)
    with pytest.raises(ValueError, match='tau_ms >= 0 and reset_ms > 0'):
        SmoothingConfig(tau_ms=10, reset_ms=0)
