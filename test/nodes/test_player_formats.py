"""The player publishes bags from the project's BagWriter, from rosbags and bare mcap-ros2 files.

Each test starts the real ``player`` console script and collects what it publishes with a raw
subscriber; the player waits for the subscribers (``wait_for_subscribers``), so nothing is
timed by sleeps.
"""

import signal
import tempfile
import time
from pathlib import Path

import numpy as np
import pytest
from helpers_nodes import make_executor, ros_context
from helpers_recorder import (
    REPO,
    T0,
    TYPES,
    Collector,
    session,
    start,
    stop,
    wait_for,
    write_bag,
    write_bare_mcap,
    write_rosbags_bag,
)
from rclpy.qos import DurabilityPolicy
from rosgraph_msgs.msg import Clock

from edgefbg_ros.contract import TOPIC_MOCAP, TOPIC_SPECTRA, TOPIC_WAVELENGTHS
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.play import PlayerConfig, Timed, schedule

pytestmark = pytest.mark.ros


def _play(bag, collector_topics, expected, *params, timeout=30.0):
    with ros_context() as ctx:
        col = Collector(ctx, collector_topics)
        ex = make_executor(ctx, col)
        proc = start('player', f'bag:={bag}', 'wait_for_subscribers:=1', *params)
        try:
            wait_for(lambda: col.get_publishers_info_by_topic(TOPIC_WAVELENGTHS)
                     or proc.poll() is not None, what='player publishers', executor=ex)
            qos = [i.qos_profile for i in col.get_publishers_info_by_topic(TOPIC_WAVELENGTHS)]
            wait_for(lambda: all(col.count(t) >= n for t, n in expected.items())
                     or proc.poll() is not None, timeout=timeout, what=f'{expected}',
                     executor=ex)
            rc, err = stop(proc, sig=None)
            for _ in range(20):
                ex.spin_once(timeout_sec=0.01)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        col.destroy_node()
    assert rc == 0, err
    return col.got, qos, err


@pytest.mark.slow
@pytest.mark.parametrize('writer', ['bagwriter', 'rosbags'])
def test_bag_directories_play_byte_for_byte_with_latched_wavelengths(tmp_path, writer):
    msgs = session(n=40)
    bag = (write_bag if writer == 'bagwriter' else write_rosbags_bag)(tmp_path / 'bag', msgs)
    expected = {t: sum(1 for x in msgs if x[0] == t) for t in TYPES}
    got, qos, err = _play(bag, TYPES, expected)
    for topic in TYPES:
        assert got[topic] == [raw for t, _, _, raw in msgs if t == topic], topic
    assert [q.durability for q in qos] == [DurabilityPolicy.TRANSIENT_LOCAL]
    assert f'played {len(msgs)} messages' in err


@pytest.mark.slow
def test_bare_mcap_from_mcap_ros2_support_plays(tmp_path):
    path = tmp_path / 'bare.mcap'
    stamps = write_bare_mcap(path, n=30)
    expected = {t: len(s) for t, s in stamps.items()}
    got, qos, _ = _play(path, TYPES, expected)
    assert [m.cdr_to_spectra(r)[1] for r in got[TOPIC_SPECTRA]] == stamps[TOPIC_SPECTRA]
    pts, stamp = m.posearray_cdr_to_points(got[TOPIC_MOCAP][5])
    assert stamp == stamps[TOPIC_MOCAP][5] and pts.shape == (21, 3)
    np.testing.assert_allclose(m.cdr_to_wavelengths(got[TOPIC_WAVELENGTHS][0]),
                               np.linspace(812, 871, 125), atol=1e-4)
    # No QoS in a bare file: docs/design.md §3 keeps the axis latched.
    assert [q.durability for q in qos] == [DurabilityPolicy.TRANSIENT_LOCAL]


@pytest.mark.slow
def test_selection_remap_offset_and_clock(tmp_path):
    msgs = session(n=40)
    bag = write_bag(tmp_path / 'bag', msgs)
    topics = {'/replay/spectra': TYPES[TOPIC_SPECTRA], TOPIC_WAVELENGTHS: TYPES[TOPIC_WAVELENGTHS],
              TOPIC_MOCAP: TYPES[TOPIC_MOCAP]}
    clocks = []
    with ros_context() as ctx:
        col = Collector(ctx, topics)
        col.create_subscription(Clock, '/clock', clocks.append, 100)
        ex = make_executor(ctx, col)
        proc = start('player', f'bag:={bag}', 'wait_for_subscribers:=1', 'start_offset:=0.2',
                     "topics:=['/fbg/spectra', '/fbg/wavelengths']", 'clock:=200.0',
                     "remap:=['/fbg/spectra:=/replay/spectra']")
        try:
            wait_for(lambda: col.count('/replay/spectra') >= 20 or proc.poll() is not None,
                     what='20 spectra', executor=ex)
            mocap_publishers = col.count_publishers(TOPIC_MOCAP)
            rc, err = stop(proc, sig=None)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
    assert rc == 0, err
    stamps = [m.cdr_to_spectra(r)[1] for r in col.got['/replay/spectra']]
    assert stamps == [T0 + i * 10_000_000 for i in range(20, 40)]
    assert len(col.got[TOPIC_WAVELENGTHS]) == 1   # latched, sent although before the offset
    assert col.got[TOPIC_MOCAP] == [] and mocap_publishers == 0
    assert clocks, 'no /clock'
    ns = [c.clock.sec * 10**9 + c.clock.nanosec for c in clocks]
    assert ns == sorted(ns) and T0 + 200_000_000 <= ns[0] and ns[-1] < T0 + 2 * 10**9


@pytest.mark.slow
def test_loop_repeats_until_stopped(tmp_path):
    msgs = session(n=10)
    bag = write_bag(tmp_path / 'bag', msgs)
    with ros_context() as ctx:
        col = Collector(ctx, {TOPIC_SPECTRA: TYPES[TOPIC_SPECTRA]})
        ex = make_executor(ctx, col)
        proc = start('player', f'bag:={bag}', 'wait_for_subscribers:=1', 'loop:=true',
                     'rate:=5.0', "topics:=['/fbg/spectra']",
                     params_file=REPO / 'config' / 'player.yaml')
        try:
            wait_for(lambda: col.count(TOPIC_SPECTRA) >= 25 or proc.poll() is not None,
                     what='three passes', executor=ex)
        finally:
            rc, err = stop(proc, signal.SIGINT)
    assert proc.returncode is not None and rc == 0, err
    stamps = [m.cdr_to_spectra(r)[1] for r in col.got[TOPIC_SPECTRA][:25]]
    assert stamps[:10] == stamps[10:20] == [T0 + i * 10_000_000 for i in range(10)]


def test_schedule_follows_log_time_rate_and_offset():
    msgs = [('/a', 't', T0 + k * 10_000_000, bytes([k])) for k in range(10)]
    msgs.insert(1, ('/latched', 't', T0 + 5_000_000, b'L'))
    plan = list(schedule(msgs, rate=2.0, start_offset_s=0.03, latched=frozenset({'/latched'})))
    assert plan[0] == Timed(0.0, '/latched', T0 + 5_000_000, b'L', T0 + 30_000_000)
    assert [p.data for p in plan[1:]] == [bytes([k]) for k in range(3, 10)]
    np.testing.assert_allclose([p.due_s for p in plan[1:]], [k * 0.005 for k in range(7)])
    assert [p.due_s for p in schedule(msgs[:3])] == [0.0, 0.005, 0.01]


@pytest.mark.parametrize('params, words', [
    ({}, "'bag' is required"),
    ({'bag': '/x', 'rate': 0.0}, 'rate'),
    ({'bag': '/x', 'remap': ['/a=/b']}, 'FROM:=TO'),
    ({'bag': '/x', 'wait_for_topics': ['/a:=x']}, 'integer'),
    ({'bag': '/x', 'delay': -1.0}, "'delay' must be >= 0"),
])
def test_config_errors_name_the_parameter(params, words):
    with pytest.raises(ValueError, match=words):
        PlayerConfig(**params)


@pytest.mark.slow
def test_delay_waits_after_the_subscribers_are_there():
    """``delay``: nothing is played until that long after the subscriber was matched."""
    with ros_context() as ctx, tempfile.TemporaryDirectory() as tmp:
        bag = write_bag(Path(tmp) / 'bag', session(n=5))
        col = Collector(ctx, {TOPIC_SPECTRA: TYPES[TOPIC_SPECTRA]})
        ex = make_executor(ctx, col)
        proc = start('player', f'bag:={bag}', 'wait_for_subscribers:=1', 'delay:=1.5',
                     "topics:=['/fbg/spectra']")
        try:
            wait_for(lambda: col.subs[TOPIC_SPECTRA].get_publisher_count() > 0
                     or proc.poll() is not None, what='the player', executor=ex)
            matched = time.monotonic()
            wait_for(lambda: col.count(TOPIC_SPECTRA) >= 1 or proc.poll() not in (None, 0),
                     what='the first spectrum', executor=ex)
            first = time.monotonic()
            rc, err = stop(proc, sig=None)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
    assert rc == 0, err
    assert first - matched >= 0.75      # half the delay: the two ends match at about one time
