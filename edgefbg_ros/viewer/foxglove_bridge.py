"""The viewer's topics on the Foxglove WebSocket protocol, through the ``foxglove-sdk`` package.

A ROS install has ``foxglove_bridge``; the pip route has no such package, so with the viewer's
parameter ``foxglove_port`` > 0 the viewer itself serves ``ws://host:port`` for the Foxglove
app (open it as a "Foxglove WebSocket" data source, layout ``config/foxglove_layout.json``).
Each topic is one channel whose schema is the type's ``ros2msg`` definition (the text rosbag2
stores in MCAP, :func:`edgefbg_ros.data.bag.messages.message_definition`) and whose messages are
the CDR bytes exactly as they arrived, so Foxglove decodes them as it decodes a bag. The SDK
keeps a bounded backlog per client and drops its oldest messages, so a slow app never holds
the viewer back. ``foxglove-sdk`` is the optional extra ``[foxglove]``.
"""

from __future__ import annotations

from edgefbg_ros.data.bag.messages import message_definition
from edgefbg_ros.errors import ConfigError

try:
    import foxglove
except ImportError:  # the optional extra is not installed; FoxgloveBridge says so
    foxglove = None


class FoxgloveBridge:
    """A Foxglove WebSocket server with one CDR channel per topic (``{topic: msgtype}``)."""

    def __init__(self, host: str, port: int, topics: dict[str, str]) -> None:
        if foxglove is None:
            raise ConfigError('parameter foxglove_port needs the foxglove-sdk package '
                              "(pip install -c constraints.txt 'edgefbg_ros[foxglove]')")
        self.context = foxglove.Context()
        self.channels = {}
        for topic, msgtype in topics.items():
            text, _ = message_definition(msgtype)
            schema = foxglove.Schema(name=msgtype, encoding='ros2msg', data=text.encode())
            self.channels[topic] = foxglove.Channel(topic, schema=schema,
                                                    message_encoding='cdr',
                                                    context=self.context)
        try:
            self.server = foxglove.start_server(name='edgefbg viewer', host=host, port=port,
                                                context=self.context)
        except Exception as exc:  # the SDK raises its own error type for a busy port
            raise OSError(f'cannot serve Foxglove on {host}:{port} (parameters host, '
                          f'foxglove_port): {exc}') from None
        self.url = f'ws://{host}:{self.server.port}'

    def log(self, topic: str, raw, now_ns: int) -> None:
        """Forward one message's CDR bytes, logged at its arrival time."""
        self.channels[topic].log(bytes(raw), log_time=now_ns)

    def stop(self) -> None:
        """Close the server (clients see it go)."""
        self.server.stop()
