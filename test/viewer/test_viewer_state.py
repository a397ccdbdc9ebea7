"""The viewer's view model and CDR readers, without ROS: bytes made by the rosbags typestore."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from edgefbg_ros.contract import TYPE_DIAGNOSTICS, wavelength_grid
from edgefbg_ros.data.bag.messages import (
    TYPESTORE,
    MessageError,
    header,
    points_to_posearray_cdr,
    posearray_cdr_to_points,
    serialize,
    spectra_to_cdr,
    wavelengths_to_cdr,
)
from edgefbg_ros.viewer.decode import header_stamp_ns, posearray_positions
from edgefbg_ros.viewer.state import LiveState
from edgefbg_ros.viewer.viewer_config import ViewerConfig

REPO = Path(__file__).resolve().parents[2]
T0 = 1_700_000_000_000_000_000
MS = 1_000_000
_T = TYPESTORE.types


def fiber(seed=0, k=21):
    rng = np.random.default_rng(seed)
    pts = np.zeros((k, 3))
    pts[:, 0] = np.linspace(0.0, 0.3, k)
    pts[:, 1:] = rng.normal(0.0, 0.02, (k, 2)).cumsum(axis=0)
    return pts


def diagnostics_cdr(stamp_ns, statuses):
    """``statuses``: (name, level, message, hardware_id, {key: value})."""
    msg = _T[TYPE_DIAGNOSTICS](header=header(stamp_ns, ''), status=[
        _T['diagnostic_msgs/msg/DiagnosticStatus'](
            level=level, name=name, message=text, hardware_id=hw,
            values=[_T['diagnostic_msgs/msg/KeyValue'](key=k, value=str(v))
                    for k, v in values.items()])
        for name, level, text, hw, values in statuses])
    return serialize(msg, TYPE_DIAGNOSTICS)


def infer_status(rejected=0, **reasons):
    values = {'model_id': 'edgefbg_siamese@abc', 'received': 100, 'published': 100 - rejected,
              'rejected': rejected, 'dropped': 3, 'latency_p50_ms': 4.5, 'latency_p99_ms': 9.25,
              'rejected_low_signal': 0, 'rejected_saturated': 0}
    values.update({f'rejected_{k}': v for k, v in reasons.items()})
    return ('infer: shape inference', 1 if rejected else 0, 'x', 'edgefbg_siamese@abc', values)


@pytest.mark.parametrize('frame_id', ['', 'a', 'ab', 'abc', 'fbg_base', 'fbg_base_1',
                                      'a_much_longer_frame'])
def test_posearray_reader_equals_the_typestore(frame_id):
    pts = fiber(len(frame_id))
    pts[4] = np.nan
    quats = np.random.default_rng(1).normal(size=(21, 4))
    raw = points_to_posearray_cdr(pts, T0 + 123_456_789, quats, frame_id=frame_id)
    got, stamp = posearray_positions(raw)
    want, want_stamp = posearray_cdr_to_points(raw)
    assert stamp == want_stamp == T0 + 123_456_789 == header_stamp_ns(raw)
    np.testing.assert_array_equal(got, pts)      # float64, no float32 round trip
    np.testing.assert_allclose(got, want, rtol=1e-6)


def test_posearray_reader_equals_rclpy_bytes():
    from geometry_msgs.msg import Pose, PoseArray
    from rclpy.serialization import serialize_message
    msg = PoseArray()
    msg.header.frame_id = 'fbg_base'
    msg.header.stamp.sec, msg.header.stamp.nanosec = 1_700_000_123, 987
    pts = fiber(3)
    for p in pts:
        pose = Pose()
        pose.position.x, pose.position.y, pose.position.z = map(float, p)
        msg.poses.append(pose)
    got, stamp = posearray_positions(serialize_message(msg))
    assert stamp == 1_700_000_123 * 1_000_000_000 + 987
    np.testing.assert_array_equal(got, pts)


def test_posearray_reader_refuses_broken_bytes():
    raw = points_to_posearray_cdr(fiber(), T0)
    with pytest.raises(MessageError, match='21 poses'):
        posearray_positions(raw[:-8])
    with pytest.raises(MessageError, match='little endian'):
        posearray_positions(b'\x00\x00' + raw[2:])
    with pytest.raises(MessageError, match='too short'):
        posearray_positions(raw[:10])
    empty, _ = posearray_positions(points_to_posearray_cdr(np.zeros((0, 3)), T0))
    assert empty.shape == (0, 3)


def test_tip_error_pairs_by_stamp_in_either_order():
    state = LiveState()
    truth = fiber(0)
    errs = []
    for k in range(6):
        stamp = T0 + k * 10 * MS
        pred = truth.copy()
        pred[-1, 2] += 0.001 * (k + 1)          # k+1 mm off at the tip
        shape, mocap = (points_to_posearray_cdr(pred, stamp),
                        points_to_posearray_cdr(truth, stamp))
        first, second = ((state.on_shape, shape), (state.on_mocap, mocap))[::1 - 2 * (k % 2)]
        first[0](first[1], stamp + 2 * MS)
        second[0](second[1], stamp + 3 * MS)
        errs.append(k + 1.0)
    # a shape whose mocap lost the tip marker does not count
    lost = truth.copy()
    lost[-1] = np.nan
    state.on_mocap(points_to_posearray_cdr(lost, T0 + 99 * MS), T0 + 99 * MS)
    state.on_shape(points_to_posearray_cdr(truth, T0 + 99 * MS), T0 + 100 * MS)
    view = state.snapshot(T0 + 101 * MS)
    assert view['tip_error_n'] == 6
    assert view['tip_error_mm'] == pytest.approx(6.0, abs=1e-6)
    assert view['tip_error_median_mm'] == pytest.approx(np.median(errs), abs=1e-6)
    assert view['truth']['paired'] is True and view['truth']['points_mm'][-1] == [None] * 3
    assert view['tip_mm'] == pytest.approx(1e3 * truth[-1], abs=0.01)
    json.dumps(view, allow_nan=False)           # NaN markers went out as null


def test_rates_latency_and_silence():
    cfg = ViewerConfig(stale_s=1.0, rate_window_s=2.0)
    state = LiveState(cfg)
    view = state.snapshot(T0)
    assert view['status'] == 'no data' and view['nodata'] == ['/fbg/shape', '/fbg/spectra']
    assert 'no ground truth' in ' '.join(a['text'] for a in view['alerts'])
    for k in range(300):                        # 3 s at 100 Hz, each shape 7 ms after its stamp
        stamp = T0 + k * 10 * MS
        state.on_spectra(spectra_to_cdr(np.full((3, 125), 5000.0), stamp), stamp + 1 * MS)
        state.on_shape(points_to_posearray_cdr(fiber(k), stamp), stamp + 7 * MS)
        state.on_mocap(points_to_posearray_cdr(fiber(k), stamp), stamp + 1 * MS)
    end = T0 + 3000 * MS
    view = state.snapshot(end)
    assert view['status'] == 'live' and view['nodata'] == []
    assert view['rate_out_hz'] == pytest.approx(100.0, rel=0.02)
    assert view['rate_in_hz'] == pytest.approx(100.0, rel=0.02)
    assert view['latency_ms']['p50'] == pytest.approx(7.0) == view['latency_ms']['p99']
    assert view['shape']['stamp_ns'] == str(T0 + 2990 * MS)
    # nothing for longer than stale_s: no data on the topics that went silent, mocap included
    view = state.snapshot(end + 1100 * MS)
    assert view['status'] == 'no data'
    assert view['nodata'] == ['/fbg/shape', '/fbg/spectra', '/mocap/markers']
    assert any('no data on /fbg/shape (last 1.1 s ago)' in a['text'] for a in view['alerts'])
    assert view['shape'] is not None            # the last shape stays on screen


def test_diagnostics_give_model_counts_and_rejection_reasons():
    state = LiveState(ViewerConfig(diagnostics_stale_s=3.0))
    driver = ('driver: spectrometer', 0, 'connected, 100 Hz', 'sim:paper',
              {'backend': 'sim', 'state': 'connected', 'rate_hz': 99.5, 'saturated': 0})
    state.on_diagnostics(diagnostics_cdr(T0, [infer_status(), driver]), T0)
    for k in range(10):
        stamp = T0 + k * 10 * MS
        state.on_shape(points_to_posearray_cdr(fiber(), stamp), stamp + MS)
    view = state.snapshot(T0 + 100 * MS)
    assert view['status'] == 'live'
    inf, = view['inference']
    assert inf['model_id'] == 'edgefbg_siamese@abc' and inf['dropped'] == 3
    assert inf['latency_p99_ms'] == 9.25 and inf['rejected_recent'] == {}
    assert view['drivers'][0]['rate_hz'] == 99.5 and view['drivers'][0]['backend'] == 'sim'
    # the next status counts 40 more frames refused for no light
    state.on_diagnostics(diagnostics_cdr(T0, [infer_status(40, low_signal=40)]), T0 + 1000 * MS)
    state.on_shape(points_to_posearray_cdr(fiber(), T0 + 1000 * MS), T0 + 1001 * MS)
    view = state.snapshot(T0 + 1010 * MS)
    assert view['status'] == 'rejecting'
    assert view['inference'][0]['rejected_recent'] == {'low_signal': 40}
    assert any('rejecting frames (low_signal +40)' in a['text'] for a in view['alerts'])
    # diagnostics older than diagnostics_stale_s are not shown as current
    state.on_shape(points_to_posearray_cdr(fiber(), T0 + 4500 * MS), T0 + 4500 * MS)
    view = state.snapshot(T0 + 4600 * MS)
    assert view['inference'] == [] and '/diagnostics' not in view['nodata']
    assert view['topics']['/diagnostics']['silent'] is True


def test_unreadable_messages_are_counted_not_shown():
    state = LiveState()
    state.on_shape(b'\x00\x01\x00\x00' + b'\x00' * 8, T0)
    state.on_diagnostics(b'\x00\x01\x00\x00garbage', T0)
    view = state.snapshot(T0)
    assert view['shape'] is None and view['topics']['/fbg/shape']['refused'] == 1
    texts = ' '.join(a['text'] for a in view['alerts'])
    assert '1 unreadable messages on /fbg/shape' in texts
    assert '1 unreadable messages on /diagnostics' in texts


def test_spectra_are_decoded_only_when_newer():
    state = LiveState()
    assert state.spectra_view(0) == (0, None)
    wl = wavelength_grid() + 0.5
    state.on_wavelengths(wavelengths_to_cdr(wl))
    counts = np.arange(375, dtype=np.float32).reshape(3, 125) * 10
    counts[1, 7] = np.nan
    for k in range(5):
        state.on_spectra(spectra_to_cdr(counts + k, T0 + k), T0 + k)
    seq, msg = state.spectra_view(0)
    assert seq == 5 and msg['stamp_ns'] == str(T0 + 4)
    assert msg['counts'][0][:3] == [4.0, 14.0, 24.0] and msg['counts'][1][7] is None
    assert msg['peak'] == pytest.approx(3744.0)
    np.testing.assert_allclose(msg['wavelengths_nm'], wl, atol=1e-3)
    assert state.spectra_view(seq) == (5, None)
    state.on_wavelengths(wavelengths_to_cdr(np.arange(10.0)))
    assert 'has 10 values' in state.snapshot(T0)['alerts'][-1]['text']


def test_shipped_viewer_yaml_has_the_config_defaults():
    text = (REPO / 'config' / 'viewer.yaml').read_text()
    params = yaml.safe_load(text)['/**']['ros__parameters']
    fields = {f.name: f.default for f in dataclasses.fields(ViewerConfig)}
    assert params == fields


@pytest.mark.parametrize('kwargs, name', [({'port': 70000}, 'port'), ({'send_hz': 0}, 'send_hz'),
                                          ({'stale_s': -1}, 'stale_s'), ({'host': ''}, 'host'),
                                          ({'qos_depth': 0}, 'qos_depth')])
def test_config_names_the_bad_parameter(kwargs, name):
    with pytest.raises(ValueError, match=f"parameter '{name}' "):
        ViewerConfig(**kwargs)
