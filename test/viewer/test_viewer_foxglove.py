"""The viewer's optional Foxglove WebSocket bridge (foxglove-sdk), spoken to as the app does."""

import asyncio
import json
import socket
import struct
import sys
import time
from pathlib import Path

import aiohttp
import numpy as np
import pytest

from edgefbg_ros.contract import TOPIC_MARKERS, TOPIC_SHAPE, TOPIC_TYPES, TYPE_MARKERS
from edgefbg_ros.data.bag.messages import message_definition, points_to_posearray_cdr
from edgefbg_ros.viewer import foxglove_bridge
from edgefbg_ros.viewer.decode import header_stamp_ns, posearray_positions

pytestmark = pytest.mark.skipif(foxglove_bridge.foxglove is None,
                                reason='foxglove-sdk not installed (extra [foxglove])')
SUBPROTOCOL = 'foxglove.sdk.v1'
T0 = 1_700_000_000_000_000_000


async def first_message(url, topic, send=None, timeout=60.0):
    """Connect, check the advertisement of ``topic``, subscribe; (channel, log time, payload)."""
    deadline = time.monotonic() + timeout
    async with aiohttp.ClientSession() as s:
        while True:
            try:
                ws = await s.ws_connect(url, protocols=[SUBPROTOCOL])
                break
            except aiohttp.ClientError:
                if time.monotonic() > deadline:
                    raise
                await asyncio.sleep(0.2)
        async with ws:
            channel = None
            while channel is None:
                msg = json.loads((await ws.receive(timeout=timeout)).data)
                if msg['op'] == 'advertise':
                    channel = next((c for c in msg['channels'] if c['topic'] == topic), None)
            subscribe = {'op': 'subscribe',
                         'subscriptions': [{'id': 7, 'channelId': channel['id']}]}
            await ws.send_str(json.dumps(subscribe))
            while True:
                if send is not None:
                    send()
                try:
                    msg = await ws.receive(timeout=0.5)
                except asyncio.TimeoutError:
                    assert time.monotonic() < deadline, f'no message on {topic}'
                    continue
                if msg.type == aiohttp.WSMsgType.BINARY:
                    opcode, sub_id, log_time = struct.unpack_from('<BIQ', msg.data)
                    assert (opcode, sub_id) == (1, 7)
                    return channel, log_time, msg.data[13:]


async def advertised(url, timeout=30.0) -> dict[str, str]:
    """``{topic: schema name}`` of the channels the server advertises first."""
    async with aiohttp.ClientSession() as s, s.ws_connect(url, protocols=[SUBPROTOCOL]) as ws:
        while True:
            msg = json.loads((await ws.receive(timeout=timeout)).data)
            if msg['op'] == 'advertise':
                return {c['topic']: c['schemaName'] for c in msg['channels']}


def test_bridge_advertises_ros2msg_schemas_and_forwards_cdr_bytes():
    msgtype = TOPIC_TYPES[TOPIC_SHAPE]
    bridge = foxglove_bridge.FoxgloveBridge('127.0.0.1', 0, {TOPIC_SHAPE: msgtype})
    raw = points_to_posearray_cdr(np.linspace(0, 0.3, 63).reshape(21, 3), T0)
    try:
        channel, log_time, payload = asyncio.run(first_message(
            bridge.url, TOPIC_SHAPE, send=lambda: bridge.log(TOPIC_SHAPE, raw, T0 + 5)))
    finally:
        bridge.stop()
    assert channel['encoding'] == 'cdr' and channel['schemaEncoding'] == 'ros2msg'
    assert channel['schemaName'] == msgtype
    assert channel['schema'] == message_definition(msgtype)[0]
    assert payload == raw and log_time == T0 + 5


def free_port():
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


def test_viewer_node_serves_live_topics_to_foxglove():
    import subprocess

    from geometry_msgs.msg import PoseArray
    from helpers_nodes import make_executor, ros_context
    from rclpy.serialization import serialize_message

    from edgefbg_ros.nodes.common import SHAPE_QOS

    exe = Path(sys.executable).with_name('viewer')
    if not exe.exists():
        pytest.skip('console script viewer not installed')
    port = free_port()
    proc = subprocess.Popen([str(exe), '--ros-args', '-p', 'port:=0', '-p',
                             f'foxglove_port:={port}'], stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, text=True)
    try:
        with ros_context() as ctx:
            from rclpy.node import Node
            node = Node('foxglove_feeder', context=ctx, use_global_arguments=False)
            pub = node.create_publisher(PoseArray, TOPIC_SHAPE, SHAPE_QOS)
            ex = make_executor(ctx, node)
            msg = PoseArray()
            msg.header.frame_id = 'fbg_base'
            msg.header.stamp.sec = 1_700_000_000
            sent = serialize_message(msg)

            def send():
                ex.spin_once(timeout_sec=0)
                pub.publish(msg)

            _, _, payload = asyncio.run(first_message(f'ws://127.0.0.1:{port}', TOPIC_SHAPE,
                                                      send=send, timeout=90.0))
            channels = asyncio.run(advertised(f'ws://127.0.0.1:{port}'))
            node.destroy_node()
        # the bytes as they arrived (CDR padding is not zeroed by rclpy, so compare the fields)
        assert len(payload) == len(sent) and header_stamp_ns(payload) == T0
        assert payload[:25] == sent[:25] and posearray_positions(payload)[0].shape == (0, 3)
    finally:
        proc.terminate()
        out, _ = proc.communicate(timeout=30)
    assert f'viewer: Foxglove WebSocket on ws://127.0.0.1:{port}' in out
    # the layout's 3-D panel draws the markers node's output: the bridge forwards it too
    assert channels[TOPIC_MARKERS] == TYPE_MARKERS and channels[TOPIC_SHAPE] == TOPIC_TYPES[
        TOPIC_SHAPE]
