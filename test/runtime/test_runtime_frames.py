import array

import numpy as np
import pytest

from edgefbg_ros.runtime.frames import FrameLimits, RejectReason, check_counts, check_frame
from edgefbg_ros.runtime.poses import tangent_quaternions
from edgefbg_ros.runtime.stats import LatencyStats, RateMeter


def good_counts():
    x = np.linspace(0, 1, 125, dtype=np.float32)
    return np.stack([1000 + 20000 * np.exp(-((x - c) / 0.05) ** 2) for c in (0.3, 0.5, 0.7)])


def fields(x=None, **over):
    x = good_counts() if x is None else x
    f = dict(encoding='32FC1', height=3, width=125, step=500,
             data=array.array('B', x.astype('<f4').tobytes()))
    f.update(over)
    return f


def test_good_frame_decodes():
    r = check_frame(**fields())
    assert r.ok and r.reason is None
    np.testing.assert_array_equal(r.spectra, good_counts())


def test_big_endian_is_decoded_not_refused():
    x = good_counts()
    r = check_frame(**fields(data=x.astype('>f4').tobytes()), is_bigendian=1)
    assert r.ok
    np.testing.assert_array_equal(r.spectra, x)


@pytest.mark.parametrize('over, reason', [
    ({'encoding': 'mono16'}, RejectReason.ENCODING),
    ({'height': 2}, RejectReason.HEIGHT),
    ({'width': 124}, RejectReason.WIDTH),
    ({'step': 496}, RejectReason.STEP),
    ({'data': b'\x00' * 1496}, RejectReason.DATA_SIZE),
])
def test_layout_rejections(over, reason):
    r = check_frame(**fields(**over))
    assert not r.ok and r.reason is reason and r.spectra is None and r.detail


@pytest.mark.parametrize('value, reason', [
    (np.nan, RejectReason.NONFINITE),
    (np.inf, RejectReason.NONFINITE),
    (-5000.0, RejectReason.NEGATIVE),
    (65535.0, RejectReason.SATURATED),
])
def test_value_rejections(value, reason):
    x = good_counts()
    x[1, 60] = value
    r = check_frame(**fields(x))
    assert r.reason is reason


def test_limits_are_configurable():
    x = good_counts()
    x[0, 10] = -300.0
    assert check_counts(x).ok
    assert check_counts(x, FrameLimits(negative_floor=-100)).reason is RejectReason.NEGATIVE
    x[0, 10] = 63000
    assert check_counts(x, FrameLimits(max_saturated_bins=1)).ok
    dark = np.full((3, 125), 50.0, np.float32)          # no light: read noise only
    assert check_counts(dark).reason is RejectReason.LOW_SIGNAL
    assert check_counts(dark, FrameLimits(min_peak_counts=0)).ok
    assert check_counts(dark, FrameLimits(min_peak_counts=40)).ok


def rot_x_axis(q):
    x, y, z, w = np.moveaxis(q, -1, 0)
    return np.stack([1 - 2 * (y * y + z * z), 2 * (x * y + w * z), 2 * (x * z - w * y)], -1)


def test_tangent_quaternions_point_x_along_fiber():
    s = np.linspace(0, np.pi, 21)
    arc = np.stack([0.1 * np.sin(s), 0.1 * (1 - np.cos(s)), 0.02 * s], -1)
    pts = np.stack([arc, arc[:, [0, 2, 1]], -arc])
    q = tangent_quaternions(pts)
    assert q.shape == (3, 21, 4)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-12)
    t = np.gradient(pts, axis=-2)
    t /= np.linalg.norm(t, axis=-1, keepdims=True)
    np.testing.assert_allclose(rot_x_axis(q), t, atol=1e-9)


def test_tangent_quaternion_edge_cases():
    straight = np.zeros((21, 3))
    straight[:, 0] = np.linspace(0, 0.3, 21)
    np.testing.assert_allclose(tangent_quaternions(straight), [[0, 0, 0, 1]] * 21, atol=1e-12)
    back = straight * -1
    np.testing.assert_allclose(rot_x_axis(tangent_quaternions(back)), [[-1, 0, 0]] * 21,
                               atol=1e-12)
    np.testing.assert_allclose(tangent_quaternions(np.zeros((21, 3))), [[0, 0, 0, 1]] * 21)


def test_latency_and_rate():
    lat = LatencyStats(size=100)
    assert np.isnan(lat.percentiles()[0])
    for k in range(250):
        lat.add(k * 1e-3)
    p50, p99 = lat.percentiles()
    assert 0.19 < p50 < 0.21 and p99 > 0.247 and lat.count == 250
    rate = RateMeter(window_s=1.0)
    for k in range(301):
        rate.tick(now=10.0 + k * 0.01)
    assert rate.rate(now=13.0) == pytest.approx(100, rel=0.02)
    assert rate.rate(now=20.0) == 0.0
