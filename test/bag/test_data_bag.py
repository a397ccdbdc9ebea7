"""Bag I/O: round trips on temporary files, interoperability with rosbags and mcap readers."""

import shutil
import struct

import numpy as np
import pytest
import yaml
from helpers_contract import assert_honours_contract
from helpers_data import fake_arrays
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
from rosbags.highlevel import AnyReader

from edgefbg_ros.contract import TOPIC_MOCAP, TOPIC_SPECTRA, TOPIC_WAVELENGTHS, TYPE_SPECTRA
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.qos import QOS_TRANSIENT_LOCAL
from edgefbg_ros.data.bag.reader import bag_files, bag_topics, read_messages
from edgefbg_ros.data.bag.repair import scan_mcap
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.data.dataset.session_bags import write_calibration_bag, write_calibration_bags

IMAGE_RIHS01 = 'RIHS01_d31d41a9a4c4bc8eae9be757b0beed306564f7526c88ea6a4588fb9582527d47'
"""sensor_msgs/msg/Image type hash of ROS 2 Jazzy (share/sensor_msgs/msg/Image.json)."""
pytestmark = pytest.mark.timeout(60)


@pytest.fixture(scope='module')
def arrays():
    return fake_arrays(40, sessions=(3,), setups=(1,), nan_frac=0.05)


@pytest.fixture(scope='module')
def calib_bag(tmp_path_factory, arrays):
    return write_calibration_bag(tmp_path_factory.mktemp('bags') / 'calib', arrays)


def test_calibration_bag_passes_contract(calib_bag):
    assert_honours_contract('bag', calib_bag)


def test_metadata_yaml_is_rosbag2_v9(calib_bag):
    info = yaml.safe_load((calib_bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert info['version'] == 9 and info['storage_identifier'] == 'mcap'
    assert info['relative_file_paths'] == ['calib_0.mcap']
    assert info['message_count'] == 81 and sum(f['message_count'] for f in info['files']) == 81
    topics = {t['topic_metadata']['name']: t for t in info['topics_with_message_count']}
    assert {k: v['message_count'] for k, v in topics.items()} == {
        TOPIC_WAVELENGTHS: 1, TOPIC_SPECTRA: 40, TOPIC_MOCAP: 40}
    spectra = topics[TOPIC_SPECTRA]['topic_metadata']
    assert spectra['type'] == TYPE_SPECTRA and spectra['serialization_format'] == 'cdr'
    assert spectra['type_description_hash'] == IMAGE_RIHS01
    wl_qos = topics[TOPIC_WAVELENGTHS]['topic_metadata']['offered_qos_profiles']
    assert wl_qos[0]['durability'] == 'transient_local' and wl_qos[0]['reliability'] == 'reliable'
    assert info['duration']['nanoseconds'] == 39 * 10_000_000
    assert info['custom_data']['edgefbg.session'] == '3'


def test_read_back_equals_arrays(calib_bag, arrays):
    got = list(read_messages(calib_bag))
    assert [x.log_time_ns for x in got] == sorted(x.log_time_ns for x in got)
    assert got[0].topic == TOPIC_WAVELENGTHS
    np.testing.assert_array_equal(m.cdr_to_wavelengths(got[0].rawdata), arrays['wavelengths'])
    spectra = [x for x in got if x.topic == TOPIC_SPECTRA]
    mocap = [x for x in got if x.topic == TOPIC_MOCAP]
    for k, (s, p) in enumerate(zip(spectra, mocap)):
        triplet, stamp = m.cdr_to_spectra(s.rawdata)
        pts, pstamp = m.posearray_cdr_to_points(p.rawdata)
        assert stamp == pstamp == s.log_time_ns == arrays['stamp_ns'][k]
        np.testing.assert_array_equal(triplet, arrays['spectra'][k])
        np.testing.assert_array_equal(pts, arrays['points'][k])  # NaN stays NaN
    assert np.isnan(arrays['points']).any()
    only = list(read_messages(calib_bag, topics=[TOPIC_MOCAP]))
    assert [x.rawdata for x in only] == [x.rawdata for x in mocap]


def test_rosbags_anyreader_reads_message_for_message(calib_bag):
    ours = list(read_messages(calib_bag))
    with AnyReader([calib_bag]) as reader:
        theirs = [(c.topic, c.msgtype, t, bytes(raw)) for c, t, raw in reader.messages()]
        first = next(c for c in reader.connections if c.topic == TOPIC_SPECTRA)
        assert first.digest == IMAGE_RIHS01
    assert [tuple(x) for x in ours] == theirs
    msg = m.TYPESTORE.deserialize_cdr(ours[1].rawdata, ours[1].msgtype)
    assert msg.encoding == '32FC1' and msg.header.frame_id == 'fbg_base'


def test_mcap_ros2_decoder_reads_message_for_message(calib_bag, arrays):
    ours = list(read_messages(calib_bag))
    with open(bag_files(calib_bag)[0], 'rb') as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_header().profile == 'ros2'
        decoded = list(reader.iter_decoded_messages(log_time_order=True))
    assert len(decoded) == len(ours)
    k = 0
    for (schema, channel, message, ros), mine in zip(decoded, ours):
        assert (channel.topic, schema.name, message.log_time, message.data) == (
            mine.topic, mine.msgtype, mine.log_time_ns, mine.rawdata)
        assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
        assert 'offered_qos_profiles' in channel.metadata
        if channel.topic == TOPIC_SPECTRA:
            data = np.frombuffer(bytes(ros.data), '<f4').reshape(3, 125)
            np.testing.assert_array_equal(data, arrays['spectra'][k])
        elif channel.topic == TOPIC_MOCAP:
            pts = np.array([[p.position.x, p.position.y, p.position.z] for p in ros.poses])
            np.testing.assert_array_equal(pts.astype(np.float32), arrays['points'][k])
            k += 1
    assert k == 40
    assert '=' * 80 + '\nMSG: std_msgs/Header' in decoded[1][0].data.decode()


def test_real_rclpy_deserialises_our_bytes(calib_bag):
    ser = pytest.importorskip('rclpy.serialization')
    image = pytest.importorskip('sensor_msgs.msg').Image
    raw = next(x for x in read_messages(calib_bag) if x.topic == TOPIC_SPECTRA).rawdata
    msg = ser.deserialize_message(raw, image)
    assert (msg.height, msg.width, msg.step, msg.encoding) == (3, 125, 500, '32FC1')


@pytest.mark.parametrize('compression, tag', [('zstd', 'zstd'), ('lz4', 'lz4'), ('none', '')])
def test_chunk_compression(tmp_path, arrays, compression, tag):
    bag = write_calibration_bag(tmp_path / 'c', arrays, compression=compression)
    with open(bag_files(bag)[0], 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary.chunk_indexes and {c.compression for c in summary.chunk_indexes} == {tag}
    assert len(list(read_messages(bag))) == 81


def _write_stream(path, n, **kw):
    rng = np.random.default_rng(1)
    with BagWriter(path, **kw) as w:
        w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
        for i in range(n):
            t = 1_000_000_000 + i * 1_000_000
            w.write(TOPIC_SPECTRA, m.spectra_to_cdr(rng.uniform(0, 1e4, (3, 125)), t), t)
    return path


@pytest.mark.parametrize('limit', [{'max_bag_bytes': 200_000}, {'max_bag_duration_s': 0.1}])
def test_split_files_read_back_complete(tmp_path, limit):
    bag = _write_stream(tmp_path / 'split', 500, compression='none', chunk_bytes=32_000, **limit)
    info = yaml.safe_load((bag / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    files = info['relative_file_paths']
    assert len(files) >= 3 and files[0] == 'split_0.mcap' and files[1] == 'split_1.mcap'
    assert sorted(p.name for p in bag.glob('*.mcap')) == sorted(files)
    assert sum(f['message_count'] for f in info['files']) == info['message_count'] == 500
    counts = []
    for f in files:
        with open(bag / f, 'rb') as fh:
            counts.append(sum(1 for _ in make_reader(fh).iter_messages()))
    assert counts == [f['message_count'] for f in info['files']]
    if 'max_bag_bytes' in limit:
        assert all((bag / f).stat().st_size < 200_000 + 40_000 for f in files)
    else:
        assert all(f['duration']['nanoseconds'] < 100_000_000 for f in info['files'])
    stamps = [x.log_time_ns for x in read_messages(bag)]
    assert stamps == [1_000_000_000 + i * 1_000_000 for i in range(500)]
    with AnyReader([bag]) as reader:
        assert sum(1 for _ in reader.messages()) == 500


def test_chunks_on_disk_before_close(tmp_path):
    """What a kill -9 leaves: every flushed chunk is complete and salvageable."""
    w = BagWriter(tmp_path / 'live', chunk_bytes=10**9, chunk_duration_s=1e9)
    w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
    raw = m.spectra_to_cdr(np.zeros((3, 125)), 0)
    for i in range(30):
        w.write(TOPIC_SPECTRA, raw, i)
        if i in (9, 19):
            w.flush()
    snapshot = tmp_path / 'snapshot.mcap'
    shutil.copy(w.current_file, snapshot)
    assert not (tmp_path / 'live' / 'metadata.yaml').exists()
    salvaged = list(scan_mcap(snapshot))
    assert [msg.log_time_ns for msg in salvaged] == list(range(20))
    assert all(msg.topic == TOPIC_SPECTRA and msg.msgtype == TYPE_SPECTRA for msg in salvaged)
    with pytest.raises(BagError, match='truncated'):
        list(read_messages(snapshot))
    w.close()
    w.close()
    assert len(list(read_messages(tmp_path / 'live'))) == 30


def test_automatic_chunk_flush_by_time(tmp_path):
    w = BagWriter(tmp_path / 'timed', chunk_bytes=10**9, chunk_duration_s=0.25)
    w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
    raw = m.spectra_to_cdr(np.zeros((3, 125)), 0)
    for i in range(100):
        w.write(TOPIC_SPECTRA, raw, i * 10_000_000)   # 100 Hz for 1 s
    assert len(list(scan_mcap(w.current_file))) >= 75
    w.close()


def test_exception_inside_with_still_closes(tmp_path):
    bag = tmp_path / 'boom'
    with pytest.raises(RuntimeError), BagWriter(bag) as w:
        w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
        w.write(TOPIC_SPECTRA, m.spectra_to_cdr(np.zeros((3, 125)), 5), 5)
        raise RuntimeError('driver died')
    assert [x.log_time_ns for x in read_messages(bag)] == [5]


def test_writer_errors(tmp_path):
    with pytest.raises(BagError, match='compression'):
        BagWriter(tmp_path / 'a', compression='bz2')
    (tmp_path / 'full').mkdir()
    (tmp_path / 'full' / 'x').write_text('x')
    with pytest.raises(BagError, match='not empty'):
        BagWriter(tmp_path / 'full')
    with BagWriter(tmp_path / 'b') as w:
        w.add_topic('/x', TYPE_SPECTRA)
        w.add_topic('/x', TYPE_SPECTRA)
        with pytest.raises(BagError, match='already has type'):
            w.add_topic('/x', 'std_msgs/msg/String')
        with pytest.raises(BagError, match='not added'):
            w.write('/y', b'', 0)
        with pytest.raises(BagError, match='unknown message type'):
            w.add_topic('/z', 'nope_msgs/msg/Nothing')
    with pytest.raises(BagError, match='closed'):
        w.write('/x', b'', 0)


def test_reads_rosbags_writer_bag(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer

    path = tmp_path / 'rosbags_bag'
    with Writer(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        conn = w.add_connection(TOPIC_SPECTRA, TYPE_SPECTRA, typestore=m.TYPESTORE)
        for i in range(5):
            w.write(conn, 100 + i, m.spectra_to_cdr(np.full((3, 125), i), 100 + i))
    got = list(read_messages(path))
    assert [x.log_time_ns for x in got] == [100, 101, 102, 103, 104]
    assert m.cdr_to_spectra(got[3].rawdata)[0][0, 0] == 3
    assert bag_topics(path)[TOPIC_SPECTRA].message_count == 5


def test_reads_bare_mcap_from_mcap_ros2_support(tmp_path):
    from mcap_ros2.writer import Writer

    path = tmp_path / 'bare.mcap'
    text, _ = m.message_definition(TYPE_SPECTRA)
    with open(path, 'wb') as f:
        w = Writer(f)
        schema = w.register_msgdef(TYPE_SPECTRA, text)
        for i in range(4):
            data = np.full((3, 125), i, '<f4').tobytes()
            w.write_message(TOPIC_SPECTRA, schema, {
                'header': {'stamp': {'sec': 7, 'nanosec': i}, 'frame_id': 'fbg_base'},
                'height': 3, 'width': 125, 'encoding': '32FC1', 'is_bigendian': 0,
                'step': 500, 'data': data}, log_time=7_000_000_000 + i)
        w.finish()
    got = list(read_messages(path))
    assert [(x.topic, x.msgtype) for x in got] == [(TOPIC_SPECTRA, TYPE_SPECTRA)] * 4
    triplet, stamp = m.cdr_to_spectra(got[2].rawdata)
    assert stamp == 7_000_000_002 and (triplet == 2).all()
    assert bag_topics(path)[TOPIC_SPECTRA].message_count == 4


def test_per_session_bags(tmp_path):
    paths = write_calibration_bags(tmp_path, fake_arrays(30, sessions=(0, 1, 2)))
    assert [p.name for p in paths] == ['setup0_session0', 'setup0_session1', 'setup0_session2']
    assert sum(bag_topics(p)[TOPIC_SPECTRA].message_count for p in paths) == 30
    with pytest.raises(BagError, match='one session'):
        write_calibration_bag(tmp_path / 'x', fake_arrays(10, sessions=(0, 1)))


def test_qos_yaml_round_trip(calib_bag):
    topics = bag_topics(calib_bag)
    assert topics[TOPIC_WAVELENGTHS].offered_qos[0]['durability'] == 'transient_local'
    assert topics[TOPIC_SPECTRA].offered_qos[0]['durability'] == 'volatile'
    with open(bag_files(calib_bag)[0], 'rb') as f:
        chans = make_reader(f).get_summary().channels.values()
    wl = next(c for c in chans if c.topic == TOPIC_WAVELENGTHS)
    assert wl.metadata['offered_qos_profiles'] == QOS_TRANSIENT_LOCAL
    assert 'durability: transient_local' in QOS_TRANSIENT_LOCAL


# -- broken bags: a clear BagError, never a traceback from below, never a hang -------------

def _copy(bag, tmp_path, name='broken'):
    dst = tmp_path / name
    shutil.copytree(bag, dst)
    return dst


def test_missing_and_metadata_errors(tmp_path, calib_bag):
    with pytest.raises(BagError, match='no such bag'):
        list(read_messages(tmp_path / 'nothing'))
    bag = _copy(calib_bag, tmp_path, 'nometa')
    (bag / 'metadata.yaml').unlink()
    with pytest.raises(BagError, match='no metadata.yaml.*repair'):
        list(read_messages(bag))
    for text in ('{{{ not yaml', 'just a string', 'rosbag2_bagfile_information: {version: x}'):
        (bag / 'metadata.yaml').write_text(text)
        with pytest.raises(BagError, match='corrupt metadata.yaml'):
            list(read_messages(bag))
    bag = _copy(calib_bag, tmp_path, 'lost_file')
    (bag / 'calib_0.mcap').unlink()
    with pytest.raises(BagError, match='missing.*calib_0.mcap'):
        list(read_messages(bag))


@pytest.mark.parametrize('keep', [0.0, 0.1, 0.5, 0.9, 0.999])
def test_truncated_mcap(tmp_path, calib_bag, keep):
    bag = _copy(calib_bag, tmp_path)
    f = bag / 'calib_0.mcap'
    data = f.read_bytes()
    f.write_bytes(data[:int(len(data) * keep)])
    with pytest.raises(BagError, match='calib_0.mcap'):
        list(read_messages(bag))
    assert len(list(scan_mcap(f))) <= 81


@pytest.mark.parametrize('chunk', [0, -1])
@pytest.mark.parametrize('compression', ['zstd', 'none'])
def test_corrupted_chunk(tmp_path, arrays, chunk, compression):
    bag = write_calibration_bag(tmp_path / 'calib', arrays, compression=compression)
    f = bag / 'calib_0.mcap'
    with open(f, 'rb') as fh:
        index = make_reader(fh).get_summary().chunk_indexes[chunk]
    data = bytearray(f.read_bytes())
    at = index.chunk_start_offset + index.chunk_length // 2
    data[at:at + 64] = bytes(64)
    f.write_bytes(bytes(data))
    with pytest.raises(BagError, match='calib_0.mcap.*corrupt'):
        list(read_messages(bag))


@pytest.mark.parametrize('footer_crc', [True, False])
def test_corrupted_summary_statistics(tmp_path, calib_bag, footer_crc):
    """A flipped byte in the summary's message count is an error, not 2**40 more messages."""
    bag = _copy(calib_bag, tmp_path)
    f = bag / 'calib_0.mcap'
    with open(f, 'rb') as fh:
        stats = make_reader(fh).get_summary().statistics
    data = bytearray(f.read_bytes())
    at = data.rindex(struct.pack('<QHI', stats.message_count, stats.schema_count,
                                 stats.channel_count))
    data[at + 5] ^= 0x01
    if not footer_crc:
        data[-12:-8] = bytes(4)
    f.write_bytes(bytes(data))
    match = r'summary \(summary CRC' if footer_crc else \
        rf'statistics \({stats.message_count + 2**40} messages, the channels count ' \
        rf'{stats.message_count}\)'
    with pytest.raises(BagError, match=f'calib_0.mcap: corrupt MCAP {match}'):
        list(read_messages(bag))
    with pytest.raises(BagError, match='corrupt MCAP'):
        bag_topics(f)
    from edgefbg_ros.cli.bag import bag_info
    with pytest.raises(BagError, match=f'calib_0.mcap: corrupt MCAP {match}'):
        bag_info(bag)


def test_reads_unchunked_mcap_like_rosbag2_fastwrite(tmp_path):
    """rosbag2's `fastwrite` preset writes no chunks (and no chunk index)."""
    from mcap.writer import Writer

    path = tmp_path / 'fast.mcap'
    text, rihs = m.message_definition(TYPE_SPECTRA)
    with open(path, 'wb') as f:
        w = Writer(f, use_chunking=False, enable_crcs=False)
        w.start(profile='ros2', library='rosbag2-like')
        sid = w.register_schema(TYPE_SPECTRA, 'ros2msg', text.encode())
        cid = w.register_channel(TOPIC_SPECTRA, 'cdr', sid,
                                 {'offered_qos_profiles': '', 'topic_type_hash': rihs})
        for t in (30, 10, 20):
            w.add_message(cid, t, m.spectra_to_cdr(np.full((3, 125), t), t), t)
        w.finish()
    assert [x.log_time_ns for x in read_messages(path)] == [10, 20, 30]
