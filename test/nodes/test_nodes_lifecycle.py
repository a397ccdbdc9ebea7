"""Managed nodes through their services, as ``ros2 lifecycle``, ``ros2 service call`` and
``ros2 param set`` use them (docs/design.md §3, "Lifecycle and services").

One inference node (``autostart`` off) serves the whole module, brought to the state each
test needs through ``~/change_state``: unconfigured it has no model and no reader; inactive it
has its model and publishers but no reader on ``/fbg/spectra``; active it serves. ``~/reset``
zeroes what /diagnostics counts and the temporal state; a new ``model_path`` or
``~/reload_model`` swaps a checked model in, and a bad file is refused while the old model
keeps serving. The driver is tested on the other path: ``autostart`` on, then deactivated,
reset and activated again through its services.
"""

import shutil
import threading

import numpy as np
import pytest
from helpers_drivers import FakeTwin
from helpers_nodes import (
    Feeder,
    Params,
    image_msg,
    make_executor,
    positions,
    ros_context,
    spectra,
    spin_until,
    wavelengths_msg,
)
from helpers_onnx import build_dummy_model, dummy_points
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image
from std_srvs.srv import Trigger

from edgefbg_ros.drivers.sim import SimBackend
from edgefbg_ros.nodes.driver import DriverNode
from edgefbg_ros.nodes.infer import InferNode
from edgefbg_ros.runtime.batching import BatchRunner
from edgefbg_ros.runtime.health import FrameCounts
from edgefbg_ros.runtime.plausibility import ShapeLimits

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
TRANSITIONS = {'configure': Transition.TRANSITION_CONFIGURE,
               'activate': Transition.TRANSITION_ACTIVATE,
               'deactivate': Transition.TRANSITION_DEACTIVATE,
               'cleanup': Transition.TRANSITION_CLEANUP}
PATH_TO = {  # the transitions from each primary state toward another
    ('unconfigured', 'inactive'): ['configure'],
    ('unconfigured', 'active'): ['configure', 'activate'],
    ('inactive', 'active'): ['activate'],
    ('inactive', 'unconfigured'): ['cleanup'],
    ('active', 'inactive'): ['deactivate'],
    ('active', 'unconfigured'): ['deactivate', 'cleanup'],
}


class Services:
    """``ros2 lifecycle`` and ``ros2 service call`` for one node, from a client node."""

    def __init__(self, ex, ctx, remote: str) -> None:
        self.ex, self.remote = ex, remote
        self.node = Node(f'{remote}_caller', context=ctx, use_global_arguments=False)
        ex.add_node(self.node)
        self.clients = {}

    def call(self, srv_type, name: str, request=None):
        client = self.clients.get(name)
        if client is None:
            client = self.clients[name] = self.node.create_client(srv_type,
                                                                  f'/{self.remote}/{name}')
        assert spin_until(self.ex, client.service_is_ready), f'no service /{self.remote}/{name}'
        future = client.call_async(request or srv_type.Request())
        assert spin_until(self.ex, future.done), f'no answer from /{self.remote}/{name}'
        return future.result()

    def state(self) -> str:
        """``ros2 lifecycle get``: the label of the node's state."""
        return self.call(GetState, 'get_state').current_state.label

    def change(self, transition: str) -> bool:
        """``ros2 lifecycle set NODE TRANSITION``: whether it succeeded."""
        request = ChangeState.Request()
        request.transition.id = TRANSITIONS[transition]
        return self.call(ChangeState, 'change_state', request).success

    def go(self, state: str) -> None:
        """Bring the node to ``state`` (a primary state's label)."""
        for transition in PATH_TO.get((self.state(), state), []):
            assert self.change(transition), transition
        assert self.state() == state

    def trigger(self, name: str) -> Trigger.Response:
        """``ros2 service call /NODE/NAME std_srvs/srv/Trigger``."""
        return self.call(Trigger, name)


@pytest.fixture(scope='module')
def models(tmp_path_factory):
    root = tmp_path_factory.mktemp('lifecycle')
    return {'first': build_dummy_model(root / 'first.onnx'),
            'second': build_dummy_model(root / 'second.onnx', trained_on='second'),
            'root': root}


@pytest.fixture(scope='module')
def managed(models):
    """``(node, feeder, executor, services, params)``: one infer started with autostart off."""
    with ros_context() as ctx:
        node = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(models['first'])),
            Parameter('autostart', value=False), Parameter('diagnostics_period', value=0.1)])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        services, params = Services(ex, ctx, 'infer'), Params(ex, ctx, 'infer')
        try:
            yield node, feeder, ex, services, params
        finally:
            params.close()
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()


@pytest.fixture
def active(managed, models):
    """The module's infer, active on the first model, its reader matched."""
    node, feeder, ex, services, params = managed
    if params.get('model_path')[1] != str(models['first']):
        assert params.set('model_path', str(models['first'])).successful
    services.go('active')
    assert spin_until(ex, feeder.connected)
    return managed


def shape_of(feeder, ex, counts, stamp: int) -> np.ndarray:
    before = len(feeder.shapes)
    feeder.pub.publish(image_msg(counts, stamp))
    assert spin_until(ex, lambda: len(feeder.shapes) > before), 'no shape came back'
    return positions(feeder.shapes[-1].poses)


def diag_after(feeder, ex, cond) -> dict:
    """The first /diagnostics of the node that satisfies ``cond``."""
    assert spin_until(ex, lambda: feeder.diags and cond(feeder.last_diag())), feeder.last_diag()
    return feeder.last_diag()


def test_autostart_off_waits_unconfigured_then_serves_only_while_active(managed, models):
    node, feeder, ex, services, params = managed
    services.go('unconfigured')
    assert node.model is None and node.count_subscribers('/fbg/spectra') == 0
    assert node.count_publishers('/fbg/shape') == 0
    answer = services.trigger('reset')
    assert not answer.success and 'not configured' in answer.message

    assert services.change('configure') and services.state() == 'inactive'
    values = diag_after(feeder, ex, lambda v: v.get('lifecycle') == 'inactive')
    assert values['model_id'] == node.model.model_id
    assert feeder.diags[-1].status[0].level == b'\x00'
    assert feeder.pub.get_subscription_count() == 0           # not subscribed while inactive

    assert services.change('activate') and services.state() == 'active'
    assert spin_until(ex, feeder.connected)
    x = spectra(1)
    np.testing.assert_allclose(shape_of(feeder, ex, x, T0), dummy_points(x[None])[0],
                               atol=1e-6)

    assert services.change('deactivate') and services.state() == 'inactive'
    assert spin_until(ex, lambda: feeder.pub.get_subscription_count() == 0)
    shapes, received = len(feeder.shapes), node.gate.received
    feeder.pub.publish(image_msg(x, T0 + 10 * MS))
    spin_until(ex, lambda: False, 0.3)
    assert len(feeder.shapes) == shapes and node.gate.received == received


def test_a_refused_configure_leaves_the_node_unconfigured(managed, models, tmp_path):
    node, feeder, ex, services, params = managed
    services.go('unconfigured')
    missing = str(tmp_path / 'none.onnx')
    assert params.set('model_path', missing).successful      # only stored while unconfigured
    assert not services.change('configure')
    assert services.state() == 'unconfigured' and node.model is None
    assert 'not found' in str(node.refusal) and missing in str(node.refusal)
    assert params.set('model_path', str(models['first'])).successful
    services.go('active')
    assert node.model.path == models['first']


def test_reset_zeroes_the_counts_and_forgets_stamps_and_smoothing(active):
    node, feeder, ex, services, params = active
    assert params.set('smoothing_ms', 20.0).successful
    try:
        xa, xb = spectra(1), spectra(2)
        pa, pb = (dummy_points(x[None])[0] for x in (xa, xb))
        stamp = T0 + 1000 * MS
        shape_of(feeder, ex, xa, stamp)
        blended = shape_of(feeder, ex, xb, stamp + 10 * MS)
        assert np.abs(blended - pb).max() > 1e-4                          # smoothed
        feeder.pub.publish(image_msg(xb, stamp + 10 * MS))                # a duplicate stamp
        assert spin_until(ex, lambda: node.gate.rejected['duplicate_stamp'] == 1)
        before = diag_after(feeder, ex, lambda v: int(v['published']) >= 2)
        assert int(before['received']) >= 3 and int(before['model_calls']) >= 2

        answer = services.trigger('reset')
        assert answer.success and 'smoothing' in answer.message and 'stamp' in answer.message
        values = node.health.values()
        assert (values['received'], values['published'], values['rejected'],
                values['model_calls'], values['dropped']) == (0, 0, 0, 0, 0)
        assert node.sink.smoother.state is None and node.gate.stamps.newest is None
        after = diag_after(feeder, ex, lambda v: v['published'] == '0')
        assert after['rejected_duplicate_stamp'] == '0' and after['lost_in_transport'] == '0'
        # the same stamp again is a first frame now, published as the model gave it
        np.testing.assert_allclose(shape_of(feeder, ex, xb, stamp + 10 * MS), pb, atol=1e-6)
        assert spin_until(ex, lambda: node.health.counts() == FrameCounts(1, 1, 0, 0, 0, 0,
                                                                            True))
    finally:
        assert params.set('smoothing_ms', 0.0).successful


def test_a_new_model_path_is_swapped_in_and_bad_files_are_refused(active, models):
    node, feeder, ex, services, params = active
    root = models['root']
    feeder.pub_wl.publish(wavelengths_msg())
    assert spin_until(ex, lambda: node.gate.wavelengths == 'ok')
    first = node.model.model_id

    result = params.set('model_path', str(models['second']))
    assert result.successful, result.reason
    second = node.model.model_id
    assert second != first and node.runner.predict == node.model.predict_packed
    diag_after(feeder, ex, lambda v: v['model_id'] == second)
    assert node.health.values()['trained_on'] == 'second'

    corrupt = root / 'corrupt.onnx'
    corrupt.write_bytes(b'not an onnx file')
    bad = {
        str(root / 'missing.onnx'): 'not found',
        str(corrupt): 'not a loadable ONNX model',
        str(build_dummy_model(root / 'bins.onnx', bins=100)): '[N, 3, 125]',
    }
    for k, (path, reason) in enumerate(bad.items()):
        result = params.set('model_path', path)
        assert not result.successful and reason in result.reason, (path, result.reason)
        assert params.get('model_path')[1] == str(models['second'])
        assert node.model.model_id == second
        x = spectra(k)                                       # the old model keeps serving
        np.testing.assert_allclose(shape_of(feeder, ex, x, T0 + (2000 + k) * MS),
                                   dummy_points(x[None])[0], atol=1e-6)
    assert diag_after(feeder, ex, lambda v: True)['model_id'] == second

    # a good file that does not match the axis the driver publishes is refused too
    feeder.pub_wl.publish(wavelengths_msg(np.linspace(800.0, 860.0, 125)))
    assert spin_until(ex, lambda: node.gate.wavelengths == 'mismatch')
    result = params.set('model_path', str(models['first']))
    assert not result.successful and 'does not match the /fbg/wavelengths' in result.reason
    assert node.model.model_id == second
    feeder.pub_wl.publish(wavelengths_msg())
    assert spin_until(ex, lambda: node.gate.wavelengths == 'ok')


def test_reload_model_rereads_the_file_and_keeps_the_old_model_on_a_broken_one(active,
                                                                                 models):
    node, feeder, ex, services, params = active
    live = models['root'] / 'live.onnx'
    shutil.copyfile(models['first'], live)
    assert params.set('model_path', str(live)).successful
    before = node.model.model_id
    build_dummy_model(live, trained_on='recalibrated')          # `edgefbg calibrate` rewrote it
    answer = services.trigger('reload_model')
    assert answer.success, answer.message
    assert node.model.model_id != before and node.model.model_id in answer.message
    diag_after(feeder, ex, lambda v: v['trained_on'] == 'recalibrated')

    reloaded = node.model.model_id
    live.write_bytes(b'half a file')
    answer = services.trigger('reload_model')
    assert not answer.success and 'keeps serving' in answer.message, answer.message
    assert node.model.model_id == reloaded
    x = spectra(9)
    np.testing.assert_allclose(shape_of(feeder, ex, x, T0 + 3000 * MS),
                               dummy_points(x[None])[0], atol=1e-6)


def test_shapes_the_model_file_says_the_fiber_cannot_take_are_counted_and_not_published(
        active, models):
    """issue 34 item 1 through the node: a model whose file states 10-mm marker spacing gives
    the dummy's 15-mm chords; every shape is refused (``implausible_spacing``), /diagnostics
    WARNs, and ``shape_check:=false`` (live) publishes them again."""
    node, feeder, ex, services, params = active
    limited = build_dummy_model(models['root'] / 'limited.onnx', shape_limits=ShapeLimits(
        spacing_m=0.010).to_json(fitted_on='test'))
    assert params.set('model_path', str(limited)).successful
    before = len(feeder.shapes)
    for k in range(3):
        feeder.pub.publish(image_msg(spectra(k), T0 + (4000 + k) * MS))
    values = diag_after(feeder, ex, lambda v: int(v['implausible_spacing']) >= 3)
    assert int(values['implausible']) == 3 and values['shape_limits'] == 'model file'
    assert feeder.diags[-1].status[0].level == b'\x01'
    assert 'cannot take' in feeder.diags[-1].status[0].message
    assert len(feeder.shapes) == before
    assert params.set('shape_check', False).successful
    x = spectra(9)
    np.testing.assert_allclose(shape_of(feeder, ex, x, T0 + 4010 * MS),
                               dummy_points(x[None])[0], atol=1e-6)
    assert params.set('shape_check', True).successful
    assert params.set('model_path', str(models['first'])).successful


def test_a_swap_lets_the_call_in_flight_end_on_the_old_model_and_runs_the_next_on_the_new():
    entered, release, calls, sunk = threading.Event(), threading.Event(), [], []

    def model(name, value):
        def predict(x):
            calls.append(name)
            entered.set()
            release.wait(5)
            return np.full((len(x), 21, 3), value, np.float32)
        return predict

    old, new = model('old', 0.0), model('new', 1.0)
    runner = BatchRunner(old, lambda y, *_: sunk.append(float(y[0, 0, 0]))).start()
    try:
        runner.submit(spectra(1), 1)
        assert entered.wait(5)                                  # a call in flight on `old`
        swapper = threading.Thread(target=runner.swap_model, args=(new, {1: 1e-3}))
        swapper.start()
        swapper.join(0.2)
        assert swapper.is_alive() and runner.predict is old     # it waits for that call
        release.set()
        swapper.join(5)
        assert not swapper.is_alive() and runner.predict is new
        runner.submit(spectra(2), 2)
        assert runner.drain()
        assert calls == ['old', 'new'] and sunk == [0.0, 1.0]
    finally:
        runner.stop()


class Spectra(Node):
    def __init__(self, ctx) -> None:
        super().__init__('spectra_listener', context=ctx, use_global_arguments=False)
        self.got = []
        self.create_subscription(Image, '/fbg/spectra', self.got.append,
                                 QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))


def test_driver_autostarts_then_deactivates_resets_and_activates_through_services():
    with ros_context() as ctx:
        driver = DriverNode(context=ctx, backend=SimBackend(rate_hz=200.0,
                                                            twin_factory=FakeTwin))
        listener = Spectra(ctx)
        ex = make_executor(ctx, driver, listener)
        services = Services(ex, ctx, 'driver')
        try:
            assert services.state() == 'active'
            assert spin_until(ex, lambda: len(listener.got) >= 5)
            assert services.change('deactivate') and services.state() == 'inactive'
            assert driver.diagnostics_level(driver.diagnostics_values()) == (
                'ok', 'inactive, 0 Hz, 0 saturated')
            sent = driver.counts()['sent']
            spin_until(ex, lambda: False, 0.2)
            assert driver.counts()['sent'] == sent and not driver.acquisition.running

            answer = services.trigger('reset')
            assert answer.success and 'sent' in answer.message
            assert set(driver.counts().values()) == {0}
            assert services.change('activate')
            assert spin_until(ex, lambda: driver.counts()['sent'] >= 5)
            values = driver.diagnostics_values()
            assert values['state'] == 'connected' and values['sent'] < sent + 5
        finally:
            services.node.destroy_node()
            ex.shutdown()
            driver.destroy_node()
            listener.destroy_node()
