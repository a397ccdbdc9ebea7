import numpy as np
import pytest

from edgefbg_ros.contract import TYPE_SPECTRA, wavelength_grid
from edgefbg_ros.data.bag import messages as m


def test_spectra_round_trip_and_layout():
    rng = np.random.default_rng(0)
    triplet = rng.uniform(0, 65535, (3, 125)).astype(np.float32)
    stamp = 1_700_000_123_456_789_012
    raw = m.spectra_to_cdr(triplet, stamp)
    got, got_stamp = m.cdr_to_spectra(raw)
    np.testing.assert_array_equal(got, triplet)
    assert got_stamp == stamp and got.dtype == np.float32
    msg = m.deserialize(raw, TYPE_SPECTRA)
    assert (msg.encoding, msg.height, msg.width, msg.step, msg.is_bigendian) == (
        '32FC1', 3, 125, 500, 0)
    assert msg.header.frame_id == 'fbg_base'
    assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (1_700_000_123, 456_789_012)
    np.testing.assert_array_equal(got[0], triplet[0])  # oldest first, row order kept


def test_spectra_layout_errors():
    with pytest.raises(m.MessageError, match=r'\[3,125\]'):
        m.spectra_to_cdr(np.zeros((3, 124)), 0)
    msg = m.deserialize(m.spectra_to_cdr(np.zeros((3, 125)), 0), TYPE_SPECTRA)
    msg.encoding = 'mono16'
    with pytest.raises(m.MessageError, match='mono16'):
        m.cdr_to_spectra(m.serialize(msg, TYPE_SPECTRA))
    with pytest.raises(m.MessageError, match='not a valid'):
        m.cdr_to_spectra(b'\x00\x01\x00\x00garbage')


def test_big_endian_image_is_decoded():
    msg = m.deserialize(m.spectra_to_cdr(np.zeros((3, 125)), 0), TYPE_SPECTRA)
    values = np.arange(375, dtype='>f4').reshape(3, 125)
    msg.is_bigendian = 1
    msg.data = np.frombuffer(values.tobytes(), np.uint8)
    got, _ = m.cdr_to_spectra(m.serialize(msg, TYPE_SPECTRA))
    np.testing.assert_array_equal(got, values.astype(np.float32))


def test_wavelengths_round_trip():
    wl = wavelength_grid()
    np.testing.assert_array_equal(m.cdr_to_wavelengths(m.wavelengths_to_cdr(wl)), wl)


@pytest.mark.parametrize('to_cdr, from_cdr', [
    (m.points_to_posearray_cdr, m.posearray_cdr_to_points),
    (m.points_to_path_cdr, m.path_cdr_to_points),
])
def test_poses_round_trip_with_nan(to_cdr, from_cdr):
    pts = np.random.default_rng(1).normal(0, 0.1, (21, 3)).astype(np.float32)
    pts[5] = np.nan
    got, stamp = from_cdr(to_cdr(pts, 42))
    assert stamp == 42
    np.testing.assert_array_equal(got, pts)


def test_orientations_and_path_frames():
    pts = np.zeros((21, 3))
    quats = np.tile([0.0, 0.0, np.sqrt(0.5), np.sqrt(0.5)], (21, 1))
    msg = m.deserialize(m.points_to_posearray_cdr(pts, 0, quats), 'geometry_msgs/msg/PoseArray')
    assert msg.poses[3].orientation.z == pytest.approx(np.sqrt(0.5))
    ident = m.deserialize(m.points_to_posearray_cdr(pts, 0), 'geometry_msgs/msg/PoseArray')
    assert ident.poses[0].orientation.w == 1.0
    path = m.deserialize(m.points_to_path_cdr(pts, 9), 'nav_msgs/msg/Path')
    assert {p.header.frame_id for p in path.poses} == {path.header.frame_id} == {'fbg_base'}
    with pytest.raises(m.MessageError, match='orientations'):
        m.points_to_posearray_cdr(pts, 0, quats[:3])
    with pytest.raises(m.MessageError, match=r'\[K,3\]'):
        m.points_to_posearray_cdr(np.zeros((21, 2)), 0)


def test_message_definition_is_ros2msg_with_jazzy_hash():
    text, rihs = m.message_definition('geometry_msgs/msg/PoseArray')
    assert text.startswith('std_msgs/Header header\ngeometry_msgs/Pose[] poses')
    assert '=' * 80 + '\nMSG: geometry_msgs/Point\n' in text
    assert rihs == 'RIHS01_af0cc36d190e104d546d168d6b39df04fa4b4ccecf59cb4c9ed328d3d5004aa0'
