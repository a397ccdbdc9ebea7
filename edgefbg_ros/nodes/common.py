"""Node plumbing shared by the nodes: QoS, validated parameters, the entry point.

QoS profiles are exactly docs/design.md §3: every publisher offers reliable (a best-effort
publisher would starve reliable subscribers such as a recorder); only consumers of
``/fbg/spectra`` may choose best effort (REP 2003, docs/ros2_ml_ecosystem.md §0.4 and §1.7).

Parameters are dataclass fields (:func:`edgefbg_ros.params.doc` gives each its description
and range); :func:`declare_config` declares them,
converts strictly (``max_batch:=abc`` is an error naming ``max_batch``, not ``int('abc')``) and
:func:`~edgefbg_ros.params.check_fields` enforces the ranges, so a bad value stops the node at
start with one line instead of a spinning timer or an ``RCLError`` later.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
    qos_profile_sensor_data,
)
from rclpy.signals import SignalHandlerOptions

from edgefbg_ros.errors import ParameterError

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


def _convert(name: str, default, value):
    """``value`` as the type of ``default``; an int is accepted for a float, nothing else."""
    if isinstance(default, bool):
        if isinstance(value, bool):
            return value
        want = 'true or false'
    elif isinstance(default, int):
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        want = 'an integer'
    elif isinstance(default, float):
        if isinstance(value, (int, float)) and not isinstance(value, bool) \
                and math.isfinite(value):
            return float(value)
        want = 'a finite number'
    elif isinstance(default, str):
        if isinstance(value, (str, int, float)):
            return str(value)
        want = 'a string'
    else:
        return value
    raise ParameterError(f"parameter '{name}' must be {want}, got {value!r}")


def declare_config(node, cls, prefix: str = ''):
    """Declare one ROS parameter per field of the dataclass ``cls``; return the filled config.

    Types follow the field defaults; an int given where a float is expected (``rate_hz: 200``
    in YAML) is accepted and converted, so parameter files need not write ``200.0``. A value
    of another type raises :class:`ParameterError` naming the parameter; ranges are checked
    by the dataclass (``__post_init__`` calling :func:`edgefbg_ros.params.check_fields`).
    """
    values = {}
    for f in dataclasses.fields(cls):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()
        name = prefix + f.name
        node.declare_parameter(name, default, ParameterDescriptor(
            description=f.metadata.get('doc', ''), dynamic_typing=True))
        values[f.name] = _convert(name, default, node.get_parameter(name).value)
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


def run_node(name: str, make_node: Callable[[], object],
             refused: tuple[type[Exception], ...],
             body: Callable[[object, threading.Event], int], args=None) -> int:
    """A node's whole life in a console script: init, build, ``body``, destroy, shut down.

    An exception of a ``refused`` type (or :class:`ParameterError`, or a ROS argument rclpy
    cannot parse) while the node is built is printed as ``NAME: cannot start: ...``: exit 2.
    Otherwise ``body(node, stop)`` runs and its return value is the exit status; ``stop`` is
    set by SIGINT or SIGTERM (:func:`stop_signals`). rclpy's own signal handlers are off:
    they shut the context down at once, while the node's threads may still publish
    (``RCLError: publisher's context is invalid``). The node is destroyed, and only then
    rclpy shut down, however ``body`` ends.
    """
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # rclpy raises RCLError (not importable as a type) for bad args
        print(f'{name}: cannot start: {_one_line(exc)}', file=sys.stderr)
        return 2
    with stop_signals() as stop:
        node = None
        try:
            try:
                node = make_node()
            except (ParameterError, *refused) as exc:
                print(f'{name}: cannot start: {_one_line(exc)}', file=sys.stderr)
                return 2
            return body(node, stop)
        finally:
            if node is not None:
                node.destroy_node()
            rclpy.try_shutdown()


def spin_node(name: str, make_node: Callable[[], object],
              refused: tuple[type[Exception], ...], args=None) -> int:
    """Console script of one node: spin until SIGINT or SIGTERM, then shut down in order.

    As :func:`run_node`; the executor finishes its callback, the node's ``stop()`` (if it
    has one) joins its threads: exit 0. A callback that raises ends the node with one line
    and exit 1.
    """
    def spin(node, stop: threading.Event) -> int:
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        try:
            while not stop.is_set():
                executor.spin_once(timeout_sec=0.1)
        except Exception as exc:
            print(f'{name}: stopped by an error: {type(exc).__name__}: {_one_line(exc)}',
                  file=sys.stderr)
            return 1
        finally:
            if hasattr(node, 'stop'):
                node.stop()
            executor.shutdown()
        return 0

    return run_node(name, make_node, refused, spin, args)


@contextlib.contextmanager
def stop_signals(signals=(signal.SIGINT, signal.SIGTERM)) -> Iterator[threading.Event]:
    """An event that SIGINT or SIGTERM sets, for as long as the ``with`` block runs.

    The handler itself takes no lock: it writes a byte to a pipe, and a watcher thread sets
    the event. A Python handler runs on the main thread between two bytecodes, possibly while
    that thread is inside ``Event.wait`` holding the event's lock; ``Event.set`` called there
    waits for that lock forever (the signal module's documentation: no locks in handlers;
    python/cpython#126434); the player once hung so on SIGINT, in CI.
    The previous handlers are restored on exit.
    """
    stop = threading.Event()
    read_fd, write_fd = os.pipe()
    os.set_blocking(write_fd, False)

    def watch() -> None:
        while os.read(read_fd, 1):
            stop.set()

    def handler(_signum, _frame) -> None:
        with contextlib.suppress(BlockingIOError):
            os.write(write_fd, b'!')

    watcher = threading.Thread(target=watch, name='stop-signals', daemon=True)
    watcher.start()
    previous = {s: signal.signal(s, handler) for s in signals}
    try:
        yield stop
    finally:
        for s, old in previous.items():
            signal.signal(s, old)
        os.close(write_fd)
        watcher.join()
        os.close(read_fd)


def _one_line(exc: BaseException) -> str:
    return ' '.join(str(exc).split())
