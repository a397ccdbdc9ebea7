"""Parameters as a ROS user meets them, through the parameter services (``ros2 param``).

Typed (no dynamic typing), ranges and rules in the descriptors, read-only where a change needs a
restart, and live where the node can take a change at once: ``ros2 param set`` either takes
effect on the next frame or is refused with the line the node prints at start for that value.
"""

import dataclasses
import math
import time

import numpy as np
import pytest
from helpers_drivers import FakeTwin
from helpers_nodes import (
    Params,
    image_msg,
    make_executor,
    positions,
    ros_context,
    running_infer,
    spectra,
    spin_until,
)
from helpers_onnx import build_dummy_model, dummy_points
from rcl_interfaces.msg import ParameterType
from rclpy.node import Node
from rclpy.parameter import Parameter

from edgefbg_ros.data.bag.play import PlayerConfig
from edgefbg_ros.data.bag.record import RecorderConfig
from edgefbg_ros.drivers.sim import SimBackend
from edgefbg_ros.errors import ParameterError
from edgefbg_ros.nodes.common import declare_config
from edgefbg_ros.nodes.driver import DriverConfig, DriverNode
from edgefbg_ros.nodes.infer import InferConfig, InferNode
from edgefbg_ros.nodes.viewer import ViewerNode

T0 = 1_700_000_000_000_000_000
INFER_LIVE = {'model_path', 'overload_policy', 'max_pending', 'latency_budget_ms', 'late_shapes',
              'latency_headroom_ms', 'negative_floor', 'saturation_counts', 'max_saturated_bins',
              'min_peak_counts', 'smoothing_ms', 'smoothing_reset_ms', 'noise_warn_ratio',
              'shape_check', 'max_curvature', 'input_score_warn', 'input_score_warn_fraction',
              'tip_sigma_warn_m', 'log_throttle_s'}


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    return build_dummy_model(tmp_path_factory.mktemp('params') / 'dummy.onnx')


@pytest.fixture
def infer(model):
    """``(node, feeder, executor, params)``: a running infer and a parameter client for it."""
    with running_infer(model, diagnostics_period=0.1) as (node, feeder, ex):
        params = Params(ex, node.context, 'infer')
        try:
            yield node, feeder, ex, params
        finally:
            params.close()


def start_up_refusal(model, name: str, value) -> str:
    """The line the node refuses to start with, for ``name`` = ``value``."""
    with ros_context() as ctx, pytest.raises(ParameterError) as info:
        InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(model)), Parameter(name, value=value)])
    return str(info.value)


def shape_of(node, feeder, ex, counts, stamp: int) -> np.ndarray:
    before = len(feeder.shapes)
    feeder.pub.publish(image_msg(counts, stamp))
    assert spin_until(ex, lambda: len(feeder.shapes) > before), 'no shape came back'
    return positions(feeder.shapes[-1].poses)


def test_descriptors_give_type_range_rule_and_read_only(infer):
    node, _, _, params = infer
    names = [f.name for f in dataclasses.fields(InferConfig)]
    desc = params.describe(names)
    assert {n for n in names if not desc[n].read_only} == INFER_LIVE
    assert not any(d.dynamic_typing for d in desc.values())
    smoothing = desc['smoothing_ms']
    assert smoothing.type == ParameterType.PARAMETER_DOUBLE
    assert smoothing.additional_constraints == '>= 0.0'
    (r,) = smoothing.floating_point_range
    assert (r.from_value, r.to_value, r.step) == (0.0, math.inf, 0.0)
    # an exclusive bound: the ROS range holds the bound itself, the rule says '>'
    period = desc['diagnostics_period']
    assert period.read_only and period.additional_constraints == '> 0.0'
    assert period.floating_point_range[0].from_value == 0.0
    batch = desc['max_batch']
    assert batch.type == ParameterType.PARAMETER_INTEGER and batch.read_only
    assert batch.integer_range[0].from_value == 1
    assert desc['overload_policy'].additional_constraints == 'one of batch, latest'
    assert desc['negative_floor'].floating_point_range[0].to_value == 0.0
    assert not desc['model_path'].read_only and desc['model_path'].type == \
        ParameterType.PARAMETER_STRING
    assert desc['autostart'].read_only


@pytest.mark.parametrize('name, value', [
    ('smoothing_ms', 'abc'),               # a string for a float
    ('smoothing_ms', -1.0),                # outside the descriptor's range
    ('smoothing_reset_ms', 0.0),           # on an exclusive bound (inside the ROS range)
    ('latency_headroom_ms', 60.0),         # a rule between two fields
    ('late_shapes', 'later'),              # not one of the choices
    ('max_saturated_bins', 2.5),           # a float for an integer
])
def test_a_bad_value_is_refused_with_the_start_up_line(model, infer, name, value):
    node, _, _, params = infer
    before = params.get(name)
    result = params.set(name, value)
    assert not result.successful
    assert result.reason == start_up_refusal(model, name, value)
    assert f"'{name}'" in result.reason
    assert params.get(name) == before
    assert getattr(node.config, name) == before[1]


def test_a_read_only_parameter_is_refused(infer):
    node, _, _, params = infer
    for name, value in (('providers', 'cuda'), ('max_batch', 8), ('autostart', False)):
        result = params.set(name, value)
        assert not result.successful and name in result.reason and 'read-only' in result.reason
    assert node.runner.config.max_batch == 64


def test_smoothing_ms_set_on_a_running_node_smooths_the_next_shapes(infer):
    node, feeder, ex, params = infer
    xa, xb, xc = spectra(1), spectra(2), spectra(3)
    pa, pb, pc = (dummy_points(x[None])[0] for x in (xa, xb, xc))
    np.testing.assert_allclose(shape_of(node, feeder, ex, xa, T0), pa, atol=1e-6)
    result = params.set('smoothing_ms', 20)          # `ros2 param set /infer smoothing_ms 20`
    assert result.successful, result.reason
    assert params.get('smoothing_ms') == (ParameterType.PARAMETER_DOUBLE, 20.0)
    assert node.sink.smoother.config.tau_ms == 20.0
    assert spin_until(ex, lambda: float(feeder.last_diag().get('smoothing_ms', 0)) == 20.0)
    np.testing.assert_allclose(shape_of(node, feeder, ex, xb, T0 + 10_000_000), pb, atol=1e-6)
    a = 1 - np.exp(-10 / 20.0)
    got = shape_of(node, feeder, ex, xc, T0 + 20_000_000)
    np.testing.assert_allclose(got, pb + a * (pc - pb), atol=1e-6)
    assert np.abs(got - pc).max() > 1e-4                                 # not the raw shape
    assert params.set('smoothing_ms', 0.0).successful
    np.testing.assert_allclose(shape_of(node, feeder, ex, xa, T0 + 30_000_000), pa, atol=1e-6)


def test_frame_limits_and_budget_are_live(infer):
    node, feeder, ex, params = infer
    x = spectra(4)
    x[0, 3] = 45000.0
    shape_of(node, feeder, ex, x, T0)                       # under the default 62000
    assert params.set('saturation_counts', 40000).successful
    assert node.gate.limits.saturation_counts == 40000.0
    feeder.pub.publish(image_msg(x, T0 + 10_000_000))
    assert spin_until(ex, lambda: node.gate.rejected['saturated'] == 1)
    assert params.set('latency_budget_ms', 0.0).successful
    assert node.runner.config.budget_s == 0.0
    assert spin_until(ex, lambda: float(feeder.last_diag().get('latency_budget_ms', -1)) == 0.0)


def test_noise_warn_ratio_changes_the_health_rule(infer):
    node, _, _, params = infer
    values = {**node.health.values(), 'noise_ratio': 2.0, 'input_noise_fano': 2.0,
              'trained_noise_fano': 1.0}
    assert node.health.level(values, time.monotonic())[0] == 'warn'      # default 1.5
    assert params.set('noise_warn_ratio', 2.5).successful
    assert node.health.level(values, time.monotonic())[0] == 'ok'
    assert params.set('noise_warn_ratio', 0).successful                  # 0 = off
    assert node.health.level({**values, 'noise_ratio': 10.0}, time.monotonic())[0] == 'ok'


def test_driver_backoff_and_saturation_are_live_the_rest_read_only():
    with ros_context() as ctx:
        driver = DriverNode(context=ctx, parameter_overrides=[
            Parameter('autostart', value=False)],
            backend=SimBackend(rate_hz=100.0, twin_factory=FakeTwin))
        driver.bring_up(activate=False)         # configured: its acquisition is built
        ex = make_executor(ctx, driver)
        params = Params(ex, ctx, 'driver')
        try:
            desc = params.describe(['rate_hz', 'backend', 'saturation_counts'])
            assert desc['rate_hz'].read_only and desc['backend'].read_only
            assert not desc['saturation_counts'].read_only
            assert params.set('saturation_counts', 50000.0).successful
            assert driver.acquisition.config.saturation_counts == 50000.0
            result = params.set('reconnect_max_s', 0.1)
            with pytest.raises(ParameterError) as start:
                DriverConfig(reconnect_max_s=0.1)
            assert not result.successful and result.reason == str(start.value)
            assert not params.set('rate_hz', 10.0).successful
        finally:
            params.close()
            ex.shutdown()
            driver.destroy_node()


def test_viewer_staleness_is_live(tmp_path):
    with ros_context() as ctx:
        viewer = ViewerNode(context=ctx, parameter_overrides=[
            Parameter('port', value=0), Parameter('nice', value=0)])
        ex = make_executor(ctx, viewer)
        params = Params(ex, ctx, 'viewer')
        try:
            assert params.set('stale_s', 5).successful
            assert viewer.state.config.stale_s == 5.0
            result = params.set('stale_s', 0.0)
            assert not result.successful and result.reason == \
                "parameter 'stale_s' must be > 0, got 0.0"
            assert not params.set('send_hz', 10.0).successful         # read-only
        finally:
            params.close()
            ex.shutdown()
            viewer.destroy_node()


def test_recorder_and_player_parameters_are_typed_and_read_only():
    with ros_context() as ctx:
        node = Node('bare', context=ctx, use_global_arguments=False, parameter_overrides=[
            Parameter('player.bag', value='some.mcap')])
        try:
            declare_config(node, RecorderConfig)
            declare_config(node, PlayerConfig, prefix='player.')
            desc = node.describe_parameters(
                [f.name for f in dataclasses.fields(RecorderConfig)]
                + [f'player.{f.name}' for f in dataclasses.fields(PlayerConfig)])
            assert all(d.read_only and not d.dynamic_typing for d in desc)
            assert node.describe_parameter('topics').type == ParameterType.PARAMETER_STRING_ARRAY
            assert node.describe_parameter('player.topics').type == \
                ParameterType.PARAMETER_STRING_ARRAY
            assert node.get_parameter('player.topics').value == []
            with pytest.raises(TypeError, match='live fields'):
                declare_config(node, InferConfig, prefix='infer.')
        finally:
            node.destroy_node()
