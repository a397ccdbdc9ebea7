"""QoS of bag topics: rosbag2's ``offered_qos_profiles``, the recorder's and the player's rules.

A bag stores, per topic, the QoS profiles its publishers offered (rosbag2 metadata version 9
spelling: policy names such as ``reliable``/``transient_local``, infinite durations as
``{sec: 9223372036, nsec: 854775807}``; docs/design.md §3 and §6). Two rules turn them into
the QoS of an endpoint, side by side here so they stay consistent:

* :func:`recorder_qos`, when recording: the subscription that receives everything the
  publishers send (rosbag2's adaptation). Reliable unless some publisher is best effort (a
  reliable reader cannot match it); transient local only when *every* publisher offers it,
  so a recorder that starts second still gets the latched ``/fbg/wavelengths`` while
  volatile publishers stay compatible.
* :func:`player_qos`, when playing: the publisher that stands in for the recorded ones.
  Best effort only when every recorded publisher was; latched (transient local, depth 1) if
  *any* was, so a late subscriber still gets the latched topic; without recorded QoS (a bare
  ``.mcap``) the contract's: latched for ``/fbg/wavelengths`` only.

Profiles are plain dicts, so the rules need no ROS; the nodes convert to ``rclpy`` profiles.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import yaml
from rosbags.rosbag2.metadata import dump_qos_v9, parse_qos

from edgefbg_ros.contract import TOPIC_WAVELENGTHS
from edgefbg_ros.errors import QosError  # noqa: F401 (re-exported)

INFINITE = {'sec': 9223372036, 'nsec': 854775807}
"""rosbag2's spelling of an infinite duration (deadline, lifespan, lease)."""
RELIABLE, BEST_EFFORT = 'reliable', 'best_effort'
VOLATILE, TRANSIENT_LOCAL = 'volatile', 'transient_local'


def qos_profile(reliability: str = RELIABLE, durability: str = VOLATILE,
                history: str = 'keep_last', depth: int = 10) -> list[dict]:
    """One offered QoS profile in the rosbag2 v9 form (names, infinite deadline/lifespan)."""
    return [{'history': history, 'depth': int(depth), 'reliability': reliability,
             'durability': durability, 'deadline': dict(INFINITE),
             'lifespan': dict(INFINITE), 'liveliness': 'automatic',
             'liveliness_lease_duration': dict(INFINITE),
             'avoid_ros_namespace_conventions': False}]


def qos_to_yaml(profiles: list[dict]) -> str:
    """Profiles as the YAML string rosbag2 puts into the channel's ``offered_qos_profiles``."""
    if not profiles:
        return ''
    return yaml.safe_dump(profiles, sort_keys=False, default_flow_style=False).strip()


QOS_RELIABLE = qos_to_yaml(qos_profile())
"""Reliable, volatile, keep last 10: what every publisher of this project offers."""
QOS_TRANSIENT_LOCAL = qos_to_yaml(qos_profile(durability=TRANSIENT_LOCAL, depth=1))
"""Reliable, transient local, depth 1: ``/fbg/wavelengths`` (latched)."""


def parse_qos_yaml(text: str | list) -> list[dict]:
    """Offered QoS profiles from rosbag2 YAML of any metadata version (v8 ints, v9 names)."""
    if isinstance(text, str) and not text.strip():
        return []
    try:
        return [dict(p) for p in dump_qos_v9(parse_qos(text))]
    except Exception as exc:  # rosbags raises ReaderError, KeyError, TypeError for bad QoS
        raise QosError(f'invalid offered_qos_profiles {text!r}: {exc}') from None


@dataclass(frozen=True)
class EndpointQos:
    """The policies an endpoint is created with (history is always keep last)."""

    reliability: str
    durability: str
    depth: int

    @property
    def latched(self) -> bool:
        """Transient local: late joiners get the last message."""
        return self.durability == TRANSIENT_LOCAL


def recorder_qos(offered: Sequence[dict], depth: int) -> EndpointQos:
    """The recorder's subscription for publishers offering ``offered`` (see the module doc)."""
    reliable = all(p.get('reliability') != BEST_EFFORT for p in offered)
    latched = bool(offered) and all(p.get('durability') == TRANSIENT_LOCAL for p in offered)
    return EndpointQos(RELIABLE if reliable else BEST_EFFORT,
                       TRANSIENT_LOCAL if latched else VOLATILE, int(depth))


def player_qos(topic: str, offered: Sequence[dict], depth: int) -> EndpointQos:
    """The player's publisher of ``topic`` recorded with ``offered`` (see the module doc)."""
    if offered:
        latched = any(p.get('durability') == TRANSIENT_LOCAL for p in offered)
        best_effort = all(p.get('reliability') == BEST_EFFORT for p in offered)
    else:
        latched, best_effort = topic == TOPIC_WAVELENGTHS, False
    return EndpointQos(BEST_EFFORT if best_effort else RELIABLE,
                       TRANSIENT_LOCAL if latched else VOLATILE, 1 if latched else int(depth))
