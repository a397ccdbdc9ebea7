"""The recorder's and the player's QoS rules (edgefbg_ros.data.bag.qos), side by side."""

import pytest

from edgefbg_ros.data.bag.qos import (
    BEST_EFFORT,
    QOS_RELIABLE,
    QOS_TRANSIENT_LOCAL,
    RELIABLE,
    TRANSIENT_LOCAL,
    VOLATILE,
    QosError,
    parse_qos_yaml,
    player_qos,
    qos_profile,
    qos_to_yaml,
    recorder_qos,
)

LATCHED = qos_profile(durability=TRANSIENT_LOCAL, depth=1)[0]
PLAIN = qos_profile()[0]
LOSSY = qos_profile(reliability=BEST_EFFORT)[0]


@pytest.mark.parametrize('offered, reliability, durability', [
    ([PLAIN], RELIABLE, VOLATILE),
    ([LATCHED], RELIABLE, TRANSIENT_LOCAL),
    ([LATCHED, LATCHED], RELIABLE, TRANSIENT_LOCAL),
    ([LATCHED, PLAIN], RELIABLE, VOLATILE),        # transient local only when every one is
    ([PLAIN, LOSSY], BEST_EFFORT, VOLATILE),       # a reliable reader cannot match best effort
    ([], RELIABLE, VOLATILE),
])
def test_recorder_subscribes_so_that_every_publisher_matches(offered, reliability, durability):
    q = recorder_qos(offered, depth=1000)
    assert (q.reliability, q.durability, q.depth) == (reliability, durability, 1000)


@pytest.mark.parametrize('topic, offered, reliability, durability, depth', [
    ('/fbg/spectra', [PLAIN], RELIABLE, VOLATILE, 100),
    ('/fbg/wavelengths', [LATCHED], RELIABLE, TRANSIENT_LOCAL, 1),
    ('/x', [LATCHED, PLAIN], RELIABLE, TRANSIENT_LOCAL, 1),   # latched if any was
    ('/x', [LOSSY, PLAIN], RELIABLE, VOLATILE, 100),          # best effort only if all were
    ('/x', [LOSSY, LOSSY], BEST_EFFORT, VOLATILE, 100),
    ('/fbg/wavelengths', [], RELIABLE, TRANSIENT_LOCAL, 1),   # bare .mcap: the contract's
    ('/fbg/spectra', [], RELIABLE, VOLATILE, 100),
])
def test_player_offers_what_the_recorded_publishers_offered(topic, offered, reliability,
                                                           durability, depth):
    q = player_qos(topic, offered, depth=100)
    assert (q.reliability, q.durability, q.depth) == (reliability, durability, depth)
    assert q.latched == (durability == TRANSIENT_LOCAL)


def test_a_recorded_latched_topic_is_latched_again_on_play():
    """What the recorder takes transient local, the player offers transient local."""
    recorded = recorder_qos([LATCHED], depth=1000)
    assert recorded.latched
    assert player_qos('/any', [LATCHED], depth=100).latched


def test_yaml_round_trip_and_rosbag2_v8_ints():
    assert parse_qos_yaml(QOS_TRANSIENT_LOCAL) == [LATCHED]
    assert parse_qos_yaml(QOS_RELIABLE) == [PLAIN]
    assert parse_qos_yaml(qos_to_yaml([PLAIN, LATCHED])) == [PLAIN, LATCHED]
    v8 = ('- history: 1\n  depth: 1\n  reliability: 1\n  durability: 1\n'
          '  deadline: {sec: 0, nsec: 0}\n  lifespan: {sec: 0, nsec: 0}\n  liveliness: 1\n'
          '  liveliness_lease_duration: {sec: 0, nsec: 0}\n'
          '  avoid_ros_namespace_conventions: false\n')
    (got,) = parse_qos_yaml(v8)
    assert (got['reliability'], got['durability']) == (RELIABLE, TRANSIENT_LOCAL)
    assert parse_qos_yaml('') == [] and qos_to_yaml([]) == ''


def test_bad_qos_text_is_one_error_naming_it():
    with pytest.raises(QosError, match='offered_qos_profiles'):
        parse_qos_yaml('- reliability: sometimes\n')
