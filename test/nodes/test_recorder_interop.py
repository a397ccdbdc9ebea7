"""The recorder process writes bags that rosbags and mcap(+ros2) read back message for message.

A publisher node plays the sensor's topics (the wavelengths latched and published *before*
the recorder starts); the real ``recorder`` console script records them; the bag is checked
with ``rosbags``' AnyReader, with ``mcap`` + ``mcap-ros2-support``, with ``edgefbg bag info``
and with the shared contract check.
"""

import signal

import numpy as np
import pytest
import yaml
from diagnostic_msgs.msg import DiagnosticArray
from helpers_contract import assert_honours_contract
from helpers_nodes import make_executor, ros_context, spectra
from helpers_recorder import REPO, markers, matched_both_ways, reliable, start, stop, wait_for
from rclpy.node import Node
from rclpy.qos import QoSProfile

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_PATH,
    TYPE_SHAPE,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
    wavelength_grid,
)
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.nodes.common import SHAPE_QOS, SPECTRA_PUB_QOS, WAVELENGTHS_QOS
from edgefbg_ros.nodes.raw_topics import message_class

pytestmark = pytest.mark.ros
T0 = 1_700_000_000_000_000_000
N = 60


def _payloads():
    frames = spectra(3, N)
    out = {TOPIC_WAVELENGTHS: [m.wavelengths_to_cdr(wavelength_grid())],
           TOPIC_SPECTRA: [], TOPIC_MOCAP: [], TOPIC_SHAPE: [], TOPIC_PATH: []}
    for i in range(N):
        t = T0 + i * 10_000_000
        out[TOPIC_SPECTRA].append(m.spectra_to_cdr(frames[i], t))
        out[TOPIC_MOCAP].append(m.points_to_posearray_cdr(markers(i), t))
        out[TOPIC_SHAPE].append(m.points_to_posearray_cdr(markers(i + 1), t))
        out[TOPIC_PATH].append(m.points_to_path_cdr(markers(i + 1), t))
    return out


TYPES = {TOPIC_WAVELENGTHS: TYPE_WAVELENGTHS, TOPIC_SPECTRA: TYPE_SPECTRA,
         TOPIC_MOCAP: TYPE_MOCAP, TOPIC_SHAPE: TYPE_SHAPE, TOPIC_PATH: TYPE_PATH}


def _record(out, sig, *params, recorded=(TOPIC_SPECTRA, TOPIC_MOCAP, TOPIC_SHAPE, TOPIC_PATH),
            params_file=None):
    """Publish every payload to a recorder process, stop it with ``sig``; return the facts."""
    payloads = _payloads()
    diags = []
    with ros_context() as ctx:
        node = Node('feeder', context=ctx, use_global_arguments=False)
        pubs = {t: node.create_publisher(
            message_class(ty), t, WAVELENGTHS_QOS if t == TOPIC_WAVELENGTHS
            else holding(SPECTRA_PUB_QOS if t == TOPIC_SPECTRA else SHAPE_QOS, N))
            for t, ty in TYPES.items()}
        pubs[TOPIC_WAVELENGTHS].publish(payloads[TOPIC_WAVELENGTHS][0])
        node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, reliable())
        ex = make_executor(ctx, node)
        proc = start('recorder', f'output:={out}', *params, params_file=params_file)
        try:
            wait_for(lambda: matched_both_ways(pubs, _values(diags), recorded)
                     or proc.poll() is not None,
                     what=lambda: f'recorder subscriptions matched both ways: {_values(diags)}',
                     executor=ex)
            for i in range(N):
                for t in (TOPIC_SPECTRA, TOPIC_MOCAP, TOPIC_SHAPE, TOPIC_PATH):
                    pubs[t].publish(payloads[t][i])

            def recorded():
                values = _values(diags)
                return values.get(f'{TOPIC_PATH} messages') == str(N)
            wait_for(lambda: recorded() or proc.poll() is not None, what='diagnostics count',
                     executor=ex)
            rc, err = stop(proc, sig)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        node.destroy_node()
    return payloads, _values(diags), rc, err


def holding(qos, n):
    """``qos`` with a writer history of ``n``: the burst outlives a starved recorder."""
    return QoSProfile(history=qos.history, depth=n, reliability=qos.reliability,
                      durability=qos.durability)


def _values(diags):
    for d in reversed(diags):
        for s in d.status:
            if s.name == 'recorder':
                return {kv.key: kv.value for kv in s.values}
    return {}


@pytest.fixture(scope='module')
def recorded(tmp_path_factory):
    out = tmp_path_factory.mktemp('rec') / 'session'
    payloads, values, rc, err = _record(out, signal.SIGINT, 'compression:=lz4')
    return out, payloads, values, rc, err


@pytest.mark.slow
def test_sigint_closes_the_bag_with_metadata_and_counts(recorded):
    out, payloads, values, rc, err = recorded
    assert rc == 0, err
    assert 'Traceback' not in err
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    assert meta['version'] == 9 and meta['storage_identifier'] == 'mcap'
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    for topic, raws in payloads.items():
        assert counts[topic] == len(raws), topic
    qos = {t['topic_metadata']['name']: t['topic_metadata']['offered_qos_profiles']
           for t in meta['topics_with_message_count']}
    assert qos[TOPIC_WAVELENGTHS][0]['durability'] == 'transient_local'
    assert qos[TOPIC_SPECTRA][0]['reliability'] == 'reliable'
    # diagnostics while recording
    assert values[f'{TOPIC_SPECTRA} messages'] == str(N)
    assert int(values[f'{TOPIC_SPECTRA} bytes']) == sum(map(len, payloads[TOPIC_SPECTRA]))
    assert values['current_file'].endswith('session_0.mcap') and float(values['free_mb']) > 0
    assert_honours_contract('bag', out)


def test_rosbags_anyreader_reads_every_message_unchanged(recorded):
    from rosbags.highlevel import AnyReader
    out, payloads, *_ = recorded
    got = {t: [] for t in payloads}
    with AnyReader([out]) as reader:
        types = {c.topic: c.msgtype for c in reader.connections}
        last = 0
        for con, stamp, raw in reader.messages():
            assert stamp >= last
            last = stamp
            if con.topic in got:
                got[con.topic].append(bytes(raw))
        msg = reader.deserialize(got[TOPIC_SPECTRA][7], TYPE_SPECTRA)
    assert all(types[t] == ty for t, ty in TYPES.items())
    assert got == payloads
    assert msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec == T0 + 7 * 10_000_000


def test_mcap_ros2_decodes_every_message(recorded):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    out, payloads, *_ = recorded
    decoded = {t: [] for t in payloads}
    for path in sorted(out.glob('*.mcap')):
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            assert reader.get_header().profile == 'ros2'
            for schema, channel, _, msg in reader.iter_decoded_messages():
                assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
                if channel.topic in decoded:
                    decoded[channel.topic].append(msg)
    assert {t: len(v) for t, v in decoded.items()} == {t: len(v) for t, v in payloads.items()}
    frames = [np.frombuffer(bytes(d.data), '<f4').reshape(3, 125)
              for d in decoded[TOPIC_SPECTRA]]
    expect = [m.cdr_to_spectra(r)[0] for r in payloads[TOPIC_SPECTRA]]
    np.testing.assert_array_equal(np.stack(frames), np.stack(expect))
    path0 = decoded[TOPIC_PATH][4]
    assert len(path0.poses) == 21 and path0.header.frame_id == 'fbg_base'
    np.testing.assert_allclose(decoded[TOPIC_WAVELENGTHS][0].data, wavelength_grid())


def test_bag_info_shows_topics_counts_and_sizes(recorded, capsys):
    out, payloads, *_ = recorded
    assert cli(['bag', 'info', str(out), '--verify']) == 0
    text = capsys.readouterr().out
    for topic, raws in payloads.items():
        assert f'Topic: {topic} | Type: {TYPES[topic]} | Count: {len(raws)} |' in text
    assert 'Storage id:        mcap' in text and 'session_0.mcap' in text


@pytest.mark.slow
def test_sigterm_closes_the_bag_too_and_splits_by_size(tmp_path):
    out = tmp_path / 'split'
    payloads, _, rc, err = _record(out, signal.SIGTERM, 'max_bag_size:=20000',
                                   'compression:=none', "topics:=['/fbg/spectra']",
                                   'regex:=/fbg/(shape|path)',
                                   recorded=(TOPIC_SPECTRA, TOPIC_SHAPE, TOPIC_PATH),
                                   params_file=REPO / 'config' / 'recorder.yaml')
    assert rc == 0, err
    meta = yaml.safe_load((out / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
    counts = {t['topic_metadata']['name']: t['message_count']
              for t in meta['topics_with_message_count']}
    assert counts == {TOPIC_SPECTRA: N, TOPIC_SHAPE: N, TOPIC_PATH: N}
    assert len(meta['relative_file_paths']) >= 3
    from edgefbg_ros.data.bag.reader import read_messages
    got = [r.rawdata for r in read_messages(out, [TOPIC_SPECTRA])]
    assert got == payloads[TOPIC_SPECTRA]


@pytest.mark.slow
def test_topics_that_appear_later_are_found_by_the_rescan(tmp_path):
    from std_msgs.msg import String
    out = tmp_path / 'late'
    with ros_context() as ctx:
        node = Node('late_feeder', context=ctx, use_global_arguments=False)
        ex = make_executor(ctx, node)
        proc = start('recorder', f'output:={out}', "topics:=['']", 'regex:=/late/.*',
                     'rescan_period:=0.1')
        try:
            diags = []
            node.create_subscription(DiagnosticArray, '/diagnostics', diags.append, reliable())
            wait_for(lambda: _values(diags) or proc.poll() is not None, what='recorder up',
                     executor=ex)
            pub = node.create_publisher(String, '/late/text', SHAPE_QOS)
            ignored = node.create_publisher(String, '/other/text', SHAPE_QOS)
            wait_for(lambda: matched_both_ways({'/late/text': pub}, _values(diags),
                                               ['/late/text']) or proc.poll() is not None,
                     what='subscription to a topic created after start', executor=ex)
            for i in range(5):
                pub.publish(String(data=f'msg {i}'))
                ignored.publish(String(data='not recorded'))
            wait_for(lambda: _values(diags).get('/late/text messages') == '5'
                     or proc.poll() is not None, what='5 written', executor=ex)
            rc, err = stop(proc, signal.SIGINT)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        node.destroy_node()
    assert rc == 0, err
    from edgefbg_ros.data.bag.reader import bag_topics, read_messages
    assert set(bag_topics(out)) == {'/late/text'}
    texts = [m.deserialize(r.rawdata, 'std_msgs/msg/String').data for r in read_messages(out)]
    assert texts == [f'msg {i}' for i in range(5)]
