"""Node plumbing shared by the driver and the inference node: QoS, parameters, entry point.

QoS profiles are exactly DESIGN §3: every publisher offers reliable (a best-effort publisher
would starve reliable subscribers such as a recorder); only consumers of ``/fbg/spectra`` may
choose best effort (REP 2003, research note §0.4 and §1.7).
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Callable, Iterator
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import ExternalShutdownException
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)

PACKAGE = 'edgefbg_ros'
SOURCE_ROOT = Path(__file__).resolve().parents[2]

SPECTRA_PUB_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.VOLATILE)
"""``/fbg/spectra`` as the driver offers it: reliable, keep last 10."""
SPECTRA_SUB_QOS = qos_profile_sensor_data
"""``/fbg/spectra`` as the inference node takes it by default: best effort, keep last 5."""
WAVELENGTHS_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
"""``/fbg/wavelengths``: reliable, transient local, depth 1 (latched; published once)."""
SHAPE_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE)
"""``/fbg/shape``, ``/fbg/path`` and ``/mocap/markers``: reliable, keep last 10."""
DIAGNOSTICS_QOS = QoSProfile(depth=10)
"""``/diagnostics``: the default profile."""


def find_share_file(relative: str) -> Path:
    """A file of the package: the installed share directory first, then the source tree.

    ``get_package_share_directory`` needs ``AMENT_PREFIX_PATH`` (colcon sets it; the Makefile
    and test/conftest.py point it at the venv; unset, it raises OSError). The source-tree
    fallback serves a plain checkout. Returns the share path (even if missing) when neither
    has the file.
    """
    candidates = []
    try:
        from ament_index_python.packages import (
            PackageNotFoundError,
            get_package_share_directory,
        )
        try:
            candidates.append(Path(get_package_share_directory(PACKAGE)) / relative)
        except (PackageNotFoundError, OSError):
            pass
    except ImportError:
        pass
    candidates.append(SOURCE_ROOT / relative)
    for path in candidates:
        if path.exists():
            return path
    return candidates[0]


def param_doc(text: str) -> dict:
    """Dataclass field metadata whose ``doc`` becomes the ROS parameter's description."""
    return {'doc': text}


def declare_config(node, cls, prefix: str = ''):
    """Declare one ROS parameter per field of the dataclass ``cls``; return the filled config.

    Types follow the field defaults; an int given where a float is expected (``rate_hz: 200``
    in YAML) is accepted and converted, so parameter files need not write ``200.0``.
    """
    values = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        name = prefix + f.name
        node.declare_parameter(name, default, ParameterDescriptor(
            description=f.metadata.get('doc', ''), dynamic_typing=True))
        value = node.get_parameter(name).value
        if isinstance(default, bool):
            value = bool(value)
        elif isinstance(default, float):
            value = float(value)
        elif isinstance(default, int):
            value = int(value)
        elif isinstance(default, str):
            value = str(value)
        values[f.name] = value
    return cls(**values)


def take_pending(sub, limit: int) -> Iterator:
    """Messages already waiting in ``sub``'s reader, at most ``limit``, without executor rounds.

    rclpy's executor costs a wait-set rebuild and a coroutine per message; after a stall (GIL,
    scheduling) that overhead alone can outlast a 5-deep best-effort reader queue at 1 kHz.
    This takes what is pending with the call the executor itself uses
    (``handle.take_message``), so a backlog is handled at once.
    """
    for _ in range(limit):
        with sub.handle:
            taken = sub.handle.take_message(sub.msg_type, sub.raw)
        if taken is None:
            return
        yield taken[0]


def stamp_to_ns(stamp) -> int:
    """``builtin_interfaces/Time`` -> int ns."""
    return stamp.sec * 1_000_000_000 + stamp.nanosec


def spin_node(name: str, make_node: Callable[[], object],
              refused: tuple[type[Exception], ...], args=None) -> int:
    """Console script of one node (Jazzy demo pattern): spin until Ctrl-C or SIGTERM.

    An exception of a ``refused`` type while the node is built (a bad configuration or
    model) is printed as ``NAME: cannot start: ...`` and gives exit code 2.
    """
    rclpy.init(args=args)
    try:
        node = make_node()
    except refused as exc:
        print(f'{name}: cannot start: {exc}', file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    try:
        rclpy.spin(node)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0
