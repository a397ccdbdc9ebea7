"""``/diagnostics`` messages for the nodes (diagnostic_msgs/DiagnosticArray, docs/design.md §3).

The Python ``diagnostic_updater`` ships in an ament_cmake package that the ROS wheels here do
not include, so the nodes fill the (small) message themselves.
"""

from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

LEVELS = {'ok': DiagnosticStatus.OK, 'warn': DiagnosticStatus.WARN,
          'error': DiagnosticStatus.ERROR, 'stale': DiagnosticStatus.STALE}


def _fmt(value) -> str:
    if isinstance(value, float):
        return f'{value:.4g}'
    return str(value)


def diagnostic_array(stamp, name: str, level: str, message: str, hardware_id: str,
                     values: dict) -> DiagnosticArray:
    """One DiagnosticArray with one status; ``level`` is ok/warn/error/stale."""
    status = DiagnosticStatus()
    status.level = LEVELS[level]
    status.name = name
    status.message = message
    status.hardware_id = hardware_id
    status.values = [KeyValue(key=str(k), value=_fmt(v)) for k, v in values.items()]
    msg = DiagnosticArray()
    msg.header.stamp = stamp
    msg.status = [status]
    return msg


def status_values(msg: DiagnosticArray | DiagnosticStatus) -> dict[str, str]:
    """The key/value pairs of a status, or of an array's first status ({} if it has none)."""
    if isinstance(msg, DiagnosticArray):
        if not msg.status:
            return {}
        msg = msg.status[0]
    return {kv.key: kv.value for kv in msg.values}
