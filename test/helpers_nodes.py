"""Test helpers for the rclpy nodes: contexts, message builders, a collecting node, a parameter
client (``ros2 param``), spinning.

Each test gets its own rclpy Context (and helper nodes ignore process-wide ``--ros-args``);
the ROS_DOMAIN_ID is per test session (conftest.py). Waits are on conditions, never fixed
sleeps.
"""

from __future__ import annotations

import contextlib
import shutil
import sys
import time
from pathlib import Path as FilePath

import numpy as np
import pytest
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from nav_msgs.msg import Path
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.parameter import Parameter, parameter_value_to_python
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.nodes.common import SPECTRA_PUB_QOS, WAVELENGTHS_QOS
from edgefbg_ros.nodes.diagnostics import status_values
from edgefbg_ros.nodes.infer import InferNode


def script(name: str) -> str:
    """Path of a console script of this install (skips the test when it is not installed)."""
    path = FilePath(sys.executable).with_name(name)
    if not path.exists():
        found = shutil.which(name)
        if not found:
            pytest.skip(f'console script {name} not installed')
        path = FilePath(found)
    return str(path)


@contextlib.contextmanager
def ros_context():
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    try:
        yield ctx
    finally:
        rclpy.try_shutdown(context=ctx)


def spectra(seed: int = 0, n: int | None = None) -> np.ndarray:
    """Plausible raw counts: three Gaussian FBG-like peaks on a 1000-count floor, [3,125]."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0.0, 1.0, 125)
    shape = (3, 125) if n is None else (n, 3, 125)
    out = np.full(shape, 1000.0)
    for c in (0.25, 0.5, 0.75):
        amp = rng.uniform(15000, 30000, shape[:-1])[..., None]
        out += amp * np.exp(-((x - c + rng.uniform(-0.02, 0.02)) / 0.04) ** 2)
    return out.astype(np.float32)


def image_msg(counts: np.ndarray | None, stamp_ns: int, **over) -> Image:
    msg = Image()
    msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(int(stamp_ns), 1_000_000_000)
    msg.header.frame_id = 'fbg_base'
    msg.height, msg.width, msg.step, msg.encoding, msg.is_bigendian = 3, 125, 500, '32FC1', 0
    if counts is not None:
        msg.data = np.asarray(counts, '<f4').tobytes()
    for key, value in over.items():
        setattr(msg, key, value)
    return msg


def wavelengths_msg(values=None) -> Float32MultiArray:
    msg = Float32MultiArray()
    msg.data = np.asarray(wavelength_grid() if values is None else values, np.float32)
    return msg


class Feeder(Node):
    """Publishes spectra and wavelengths as a driver would, and collects the node's output."""

    def __init__(self, context, name: str = 'feeder') -> None:
        super().__init__(name, context=context, use_global_arguments=False)
        self.pub = self.create_publisher(Image, '/fbg/spectra', SPECTRA_PUB_QOS)
        self.pub_wl = self.create_publisher(Float32MultiArray, '/fbg/wavelengths',
                                            WAVELENGTHS_QOS)
        reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.shapes: list[PoseArray] = []
        self.paths: list[Path] = []
        self.diags: list[DiagnosticArray] = []
        self.sub_shape = self.create_subscription(PoseArray, '/fbg/shape', self.shapes.append,
                                                  reliable)
        self.sub_path = self.create_subscription(Path, '/fbg/path', self.paths.append, reliable)
        self.create_subscription(DiagnosticArray, '/diagnostics', self.diags.append, reliable)

    def last_diag(self) -> dict[str, str]:
        """Key/values of the newest /diagnostics status ({} before the first)."""
        return status_values(self.diags[-1]) if self.diags else {}

    def connected(self) -> bool:
        """Both ends of every topic matched: our writer sees the node's spectra reader, *and*
        the node's reader has matched our writer (its ``spectra_publishers`` diagnostic). DDS
        matches each end on its own; a best-effort burst sent before the reader matched is
        dropped whole, so the node would see only its tail."""
        return (self.pub.get_subscription_count() > 0
                and int(self.last_diag().get('spectra_publishers', 0)) > 0
                and self.sub_shape.get_publisher_count() > 0
                and self.sub_path.get_publisher_count() > 0)


class Params:
    """``ros2 param`` in a test: a client node on the executor, calls waited for."""

    def __init__(self, ex, ctx, remote: str) -> None:
        self.ex = ex
        self.node = Node('param_client', context=ctx, use_global_arguments=False)
        ex.add_node(self.node)
        self.client = AsyncParameterClient(self.node, remote)
        assert self.client.wait_for_services(timeout_sec=10.0)

    def _wait(self, future):
        assert spin_until(self.ex, future.done, 10.0), 'no answer from the parameter service'
        return future.result()

    def set(self, name: str, value):
        """``ros2 param set NODE name value``: the SetParametersResult."""
        return self._wait(self.client.set_parameters([Parameter(name, value=value)])).results[0]

    def get(self, name: str):
        value = self._wait(self.client.get_parameters([name])).values[0]
        return value.type, parameter_value_to_python(value)

    def describe(self, names: list[str]) -> dict:
        return {d.name: d for d in self._wait(self.client.describe_parameters(names)).descriptors}

    def close(self) -> None:
        self.ex.remove_node(self.node)
        self.node.destroy_node()


def spin_until(executor, cond, timeout: float = 10.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        executor.spin_once(timeout_sec=0.02)
    return bool(cond())


def make_executor(context, *nodes) -> SingleThreadedExecutor:
    ex = SingleThreadedExecutor(context=context)
    for n in nodes:
        ex.add_node(n)
    return ex


def stamp_ns(header) -> int:
    return header.stamp.sec * 1_000_000_000 + header.stamp.nanosec


def positions(poses) -> np.ndarray:
    return np.array([[p.position.x, p.position.y, p.position.z] for p in poses])


def quaternions(poses) -> np.ndarray:
    return np.array([[p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w]
                     for p in poses])


@contextlib.contextmanager
def running_infer(model, diagnostics_period: float = 0.2, **params):
    """``(node, feeder, executor)``: an in-process InferNode on ``model`` fed by a Feeder;
    ``params``: more parameters of the node."""
    with ros_context() as ctx:
        node = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(model)),
            Parameter('diagnostics_period', value=diagnostics_period),
            *(Parameter(k, value=v) for k, v in params.items())])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        assert spin_until(ex, feeder.connected)
        try:
            yield node, feeder, ex
        finally:
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()
