"""rclpy side of recording and playing raw topics: message classes, QoS to and from bags.

The rules that choose an endpoint's QoS are ROS-free (:mod:`edgefbg_ros.data.bag.qos`); this
module only converts between ``rclpy`` profiles and the rosbag2 dicts those rules read and
bags store.
"""

from __future__ import annotations

import importlib

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

from edgefbg_ros.data.bag.qos import EndpointQos


def message_class(msgtype: str):
    """The rclpy message class of ``pkg/msg/Name``, or None when it is not installed."""
    pkg, kind, name = (msgtype.split('/') + ['', ''])[:3]
    try:
        return getattr(importlib.import_module(f'{pkg}.{kind}'), name)
    except (ImportError, AttributeError, ValueError):
        return None


def _duration(d) -> dict:
    ns = int(d.nanoseconds)
    return {'sec': ns // 10**9, 'nsec': ns % 10**9}


def profile_dict(p: QoSProfile) -> dict:
    """An rclpy profile in rosbag2's metadata version 9 spelling."""
    return {
        'history': p.history.name.lower(),
        'depth': int(p.depth),
        'reliability': p.reliability.name.lower(),
        'durability': p.durability.name.lower(),
        'deadline': _duration(p.deadline),
        'lifespan': _duration(p.lifespan),
        'liveliness': p.liveliness.name.lower(),
        'liveliness_lease_duration': _duration(p.liveliness_lease_duration),
        'avoid_ros_namespace_conventions': bool(p.avoid_ros_namespace_conventions),
    }


def rclpy_qos(q: EndpointQos) -> QoSProfile:
    """The rclpy profile (keep last) of an endpoint QoS chosen by the rules."""
    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=q.depth,
                      reliability=ReliabilityPolicy[q.reliability.upper()],
                      durability=DurabilityPolicy[q.durability.upper()])
