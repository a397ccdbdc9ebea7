import dataclasses
from pathlib import Path

import numpy as np
import yaml
from geometry_msgs.msg import PoseArray
from helpers_data import fake_arrays
from helpers_drivers import FakeTwin
from helpers_nodes import make_executor, ros_context, spin_until, stamp_ns
from helpers_onnx import build_dummy_model
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from edgefbg_ros.contract import wavelength_grid
from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.drivers.sim import SimBackend
from edgefbg_ros.nodes.common import WAVELENGTHS_QOS
from edgefbg_ros.nodes.driver import DriverConfig, DriverNode
from edgefbg_ros.nodes.infer import InferNode

REPO = Path(__file__).resolve().parents[2]


class Listener(Node):
    def __init__(self, ctx):
        super().__init__('listener', context=ctx, use_global_arguments=False)
        q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.spectra, self.mocap, self.wl, self.shapes = [], [], [], []
        self.create_subscription(Image, '/fbg/spectra', self.spectra.append, q)
        self.create_subscription(PoseArray, '/mocap/markers', self.mocap.append, q)
        self.create_subscription(PoseArray, '/fbg/shape', self.shapes.append, q)
        self.create_subscription(Float32MultiArray, '/fbg/wavelengths', self.wl.append,
                                 WAVELENGTHS_QOS)


def test_shipped_driver_yaml_has_the_config_defaults():
    params = yaml.safe_load((REPO / 'config' / 'driver.yaml').read_text())['/**'][
        'ros__parameters']
    fields = {f.name: f.default for f in dataclasses.fields(DriverConfig)}
    assert params == fields


def test_sim_driver_publishes_triplets_mocap_and_latched_wavelengths():
    with ros_context() as ctx:
        backend = SimBackend(rate_hz=200.0, twin_factory=FakeTwin)
        driver = DriverNode(context=ctx, backend=backend, parameter_overrides=[
            Parameter('rate_hz', value=200.0)])
        ex = make_executor(ctx, driver)
        try:
            assert spin_until(ex, lambda: driver.acquisition.triplets >= 5)
            late = Listener(ctx)
            ex.add_node(late)
            assert spin_until(ex, lambda: late.wl and len(late.spectra) >= 5 and late.mocap)
            np.testing.assert_allclose(np.asarray(late.wl[0].data), wavelength_grid())
            img = late.spectra[-1]
            assert (img.encoding, img.height, img.width, img.step, img.is_bigendian) == (
                '32FC1', 3, 125, 500, 0)
            assert img.header.frame_id == 'fbg_base'
            x = np.frombuffer(bytes(img.data), '<f4').reshape(3, 125)
            assert x[1, 0] == x[0, 0] + 1 and x[2, 0] == x[1, 0] + 1
            stamps = {stamp_ns(m.header): m for m in late.spectra}
            # topics are not ordered against each other: the newest mocap frame may be ahead
            assert spin_until(ex, lambda: any(stamp_ns(m.header) in stamps for m in late.mocap))
            m = next(m for m in reversed(late.mocap) if stamp_ns(m.header) in stamps)
            assert len(m.poses) == 21
            newest = np.frombuffer(bytes(stamps[stamp_ns(m.header)].data), '<f4')[250]
            k = int(newest) - 1000
            assert m.poses[-1].position.y == np.float32(k * 1e-4)
            assert driver.diagnostics_values()['state'] == 'connected'
        finally:
            ex.shutdown()
            driver.destroy_node()


def test_replay_yaml_driver_feeds_infer_every_triplet(tmp_path):
    arrays = fake_arrays(n=20)
    arrays['spectra'] = np.clip(arrays['spectra'], 100, 50000)
    data = save_dataset(tmp_path / 'set.npz', arrays)
    model = build_dummy_model(tmp_path / 'm.onnx')
    params = tmp_path / 'driver.yaml'
    params.write_text('/**:\n  ros__parameters:\n    backend: replay\n'
                      f'    source: "{data}"\n    replay_rate_hz: 100\n    loop: false\n'
                      '    wait_for_subscribers: 2\n')
    with ros_context() as ctx:
        listener = Listener(ctx)
        infer = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(model)),
            Parameter('latency_budget_ms', value=0.0),      # every triplet, however loaded
            Parameter('qos_overrides./fbg/spectra.subscription.reliability', value='reliable'),
            Parameter('qos_overrides./fbg/spectra.subscription.depth', value=100)])
        ex = make_executor(ctx, listener, infer)
        assert spin_until(ex, lambda: infer.count_publishers('/fbg/shape') == 1
                          and listener.count_subscribers('/fbg/spectra') >= 1)
        driver = DriverNode(context=ctx, cli_args=['--ros-args', '--params-file', str(params)])
        ex.add_node(driver)
        try:
            assert driver.config.backend == 'replay' and driver.config.loop is False
            assert driver.config.wait_for_subscribers == 2
            infer_sub = [i.qos_profile for i in listener.get_subscriptions_info_by_topic(
                '/fbg/spectra') if i.node_name == 'infer']
            assert infer_sub and infer_sub[0].reliability == ReliabilityPolicy.RELIABLE
            assert spin_until(ex, lambda: driver.acquisition.state == 'done'
                              and len(listener.shapes) == 20, 20), infer.health.values()
            sent = [stamp_ns(m.header) for m in listener.spectra]
            assert [stamp_ns(m.header) for m in listener.shapes] == sent
            assert len(listener.mocap) == 20
            assert infer.gate.wavelength_error is None and infer.gate.wavelengths_seen
        finally:
            ex.shutdown()
            for n in (driver, infer, listener):
                n.destroy_node()
