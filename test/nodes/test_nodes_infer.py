import numpy as np
import pytest
from helpers_nodes import (
    Feeder,
    image_msg,
    make_executor,
    positions,
    quaternions,
    ros_context,
    running_infer,
    spectra,
    spin_until,
    stamp_ns,
    wavelengths_msg,
)
from helpers_onnx import build_dummy_model, dummy_points

from edgefbg_ros.nodes.infer import InferNode
from edgefbg_ros.runtime.noise import noise_fano
from edgefbg_ros.runtime.poses import tangent_quaternions

T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    return build_dummy_model(tmp_path_factory.mktemp('infer') / 'dummy.onnx')


@pytest.fixture
def running(model):
    with running_infer(model, diagnostics_period=0.2) as parts:
        yield parts


def _outcomes(node, feeder) -> tuple[int, int, int]:
    """(shapes received, frames rejected, frames dropped): where a sent frame can end up."""
    return len(feeder.shapes), sum(node.gate.rejected.values()), node.runner.dropped


def send_and_wait(node, feeder, ex, msg):
    """Publish ``msg`` and spin until the node has accounted for it: a shape, a rejection, or
    a drop (a frame that a stalled machine made miss the latency budget is dropped, counted,
    and is not an error of the node; the tests that need the shape assert on it)."""
    before = _outcomes(node, feeder)
    feeder.pub.publish(msg)
    ok = spin_until(ex, lambda: _outcomes(node, feeder) != before
                    and len(feeder.paths) == len(feeder.shapes))
    assert ok, 'the frame was neither published, rejected nor dropped'


def test_shape_arrives_with_stamp_frame_meters_and_tangents(running):
    node, feeder, ex = running
    x = spectra(1)
    stamp = T0 + 123_456_789
    send_and_wait(node, feeder, ex, image_msg(x, stamp))
    shape, path = feeder.shapes[-1], feeder.paths[-1]
    assert stamp_ns(shape.header) == stamp and stamp_ns(path.header) == stamp
    assert shape.header.frame_id == 'fbg_base' and path.header.frame_id == 'fbg_base'
    assert len(shape.poses) == 21 and len(path.poses) == 21
    assert all(p.header.frame_id == 'fbg_base' and stamp_ns(p.header) == stamp
               for p in path.poses)
    want = dummy_points(x[None])[0]
    np.testing.assert_allclose(positions(shape.poses), want, atol=1e-6)
    np.testing.assert_allclose(positions([p.pose for p in path.poses]), want, atol=1e-6)
    assert 0.25 < positions(shape.poses)[-1, 0] < 0.35
    np.testing.assert_allclose(quaternions(shape.poses), tangent_quaternions(want), atol=1e-6)


def test_every_malformed_frame_class_is_rejected_and_good_ones_served(running):
    node, feeder, ex = running
    good = spectra(2)
    nan, neg, sat = good.copy(), good.copy(), good.copy()
    nan[0, 5] = np.nan
    neg[1, 7] = -20000
    sat[2, 60] = 65535
    bad = {
        'encoding': image_msg(good, 0, encoding='mono16'),
        'height': image_msg(np.concatenate([good, good[:1]]), 0, height=4),
        'width': image_msg(good[:, :124], 0, width=124, step=496),
        'step': image_msg(good, 0, step=512),
        'data_size': image_msg(good[:, :100], 0),
        'nonfinite': image_msg(nan, 0),
        'negative': image_msg(neg, 0),
        'saturated': image_msg(sat, 0),
        'low_signal': image_msg(np.full_like(good, 40.0), 0),     # no light: read noise only
    }
    sent_good = []
    for k, (reason, msg) in enumerate(bad.items()):
        stamp = T0 + k * 10_000_000
        msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        send_and_wait(node, feeder, ex, msg)
        assert node.gate.rejected[reason] == 1, reason
        send_and_wait(node, feeder, ex, image_msg(good, stamp + 1))
        sent_good.append(stamp + 1)
    got = [stamp_ns(s.header) for s in feeder.shapes]
    assert got == sent_good
    assert spin_until(ex, lambda: int(feeder.last_diag().get('rejected', -1)) == len(bad)
                      and feeder.last_diag()['published'] == str(len(sent_good)))
    values = feeder.last_diag()
    assert values['rejected_saturated'] == '1' and values['published'] == str(len(sent_good))
    assert values['model_id'] == node.model.model_id
    assert feeder.diags[-1].status[0].level == b'\x01'


def test_wavelength_axis_is_checked(running):
    node, feeder, ex = running
    feeder.pub_wl.publish(wavelengths_msg(np.linspace(800, 860, 125)))
    assert spin_until(ex, lambda: node.gate.wavelength_error is not None)
    send_and_wait(node, feeder, ex, image_msg(spectra(3), T0))
    assert node.gate.rejected['wavelength_mismatch'] == 1 and not feeder.shapes
    feeder.pub_wl.publish(wavelengths_msg())
    assert spin_until(ex, lambda: node.gate.wavelength_error is None)
    send_and_wait(node, feeder, ex, image_msg(spectra(3), T0 + 1))
    assert [stamp_ns(s.header) for s in feeder.shapes] == [T0 + 1]


def test_parameters_from_yaml_apply(model, tmp_path):
    yaml = tmp_path / 'infer.yaml'
    yaml.write_text('/**:\n  ros__parameters:\n'
                    f'    model_path: "{model}"\n    frame_id: "fiber_root"\n'
                    '    overload_policy: "latest"\n    saturation_counts: 40000\n')
    with ros_context() as ctx:
        node = InferNode(context=ctx, cli_args=['--ros-args', '--params-file', str(yaml)])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        try:
            assert node.config.overload_policy == 'latest'
            assert node.runner.config.policy == 'latest'
            assert node.gate.limits.saturation_counts == 40000.0
            assert spin_until(ex, feeder.connected)
            x = spectra(4)
            x[0, 3] = 45000
            send_and_wait(node, feeder, ex, image_msg(x, T0))
            assert node.gate.rejected['saturated'] == 1
            send_and_wait(node, feeder, ex, image_msg(spectra(4), T0 + 5))
            assert feeder.shapes[-1].header.frame_id == 'fiber_root'
            assert {p.header.frame_id for p in feeder.paths[-1].poses} == {'fiber_root'}
        finally:
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()


def test_smoothing_blends_consecutive_shapes_and_restarts_after_a_gap(model):
    """``smoothing_ms``: the second of two frames 10 ms apart is published as the first moved
    ``1 - exp(-10 / tau)`` toward it; a rejected frame changes nothing; after a gap longer than
    ``smoothing_reset_ms`` a shape is published as the model gave it."""
    from rclpy.parameter import Parameter
    tau = 20.0
    with ros_context() as ctx:
        node = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(model)), Parameter('smoothing_ms', value=tau),
            Parameter('smoothing_reset_ms', value=50.0)])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        try:
            assert spin_until(ex, feeder.connected)
            xa, xb, xc = spectra(1), spectra(2), spectra(3)
            pa, pb, pc = (dummy_points(x[None])[0] for x in (xa, xb, xc))
            send_and_wait(node, feeder, ex, image_msg(xa, T0))
            np.testing.assert_allclose(positions(feeder.shapes[-1].poses), pa, atol=1e-6)
            bad = xb.copy()
            bad[0, 7] = np.nan
            send_and_wait(node, feeder, ex, image_msg(bad, T0 + 5_000_000))
            assert node.gate.rejected['nonfinite'] == 1 and len(feeder.shapes) == 1
            send_and_wait(node, feeder, ex, image_msg(xb, T0 + 10_000_000))
            a = 1 - np.exp(-10 / tau)
            got = positions(feeder.shapes[-1].poses)
            np.testing.assert_allclose(got, pa + a * (pb - pa), atol=1e-6)
            assert np.abs(got - pb).max() > 1e-4                    # not the raw shape
            np.testing.assert_allclose(positions([p.pose for p in feeder.paths[-1].poses]), got,
                                       atol=1e-6)
            send_and_wait(node, feeder, ex, image_msg(xc, T0 + 200_000_000))
            np.testing.assert_allclose(positions(feeder.shapes[-1].poses), pc, atol=1e-6)
            assert node.health.values()['smoothing_restarts'] == 1
        finally:
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()


@pytest.mark.slow
def test_diagnostics_warn_when_the_spectra_are_noisier_than_the_training(tmp_path):
    """A model file that cites its training noise (``edgefbg.input_noise_fano``): the node
    serves every frame but warns on /diagnostics while the stream's noise is over
    ``noise_warn_ratio`` times it, and is OK again once the stream is as quiet as training."""
    base = np.repeat(spectra(7)[:1], 3, axis=0)      # a still fiber: frames differ by noise
    rng = np.random.default_rng(0)
    trained = noise_fano(base + rng.normal(0, 30.0, (400, *base.shape)))
    model = build_dummy_model(tmp_path / 'noisy.onnx', input_noise_fano=f'{trained:.6g}')
    with running_infer(model, diagnostics_period=0.1) as (node, feeder, ex):
        assert node.gate.noise.reference == pytest.approx(trained, rel=1e-5)
        for sd, k0 in ((60.0, 0), (30.0, 40), (30.0, 240)):   # 2x the training's, then 1x
            for k in range(k0, k0 + (40 if k0 == 0 else 200)):
                noisy = base + rng.normal(0, sd, base.shape).astype(np.float32)
                send_and_wait(node, feeder, ex, image_msg(noisy, T0 + k * 10_000_000))
            if k0 == 0:
                values = node.health.values()
                assert values['noise_ratio'] == pytest.approx(2.0, rel=0.15)
                level, text = node.health.level(values, 0.0)
                assert level == 'warn' and f'against {trained:.3g} counts' in text, text
                assert spin_until(ex, lambda: feeder.diags and
                                  feeder.diags[-1].status[0].level == b'\x01')
        values = node.health.values()
        assert values['noise_ratio'] == pytest.approx(1.0, rel=0.15)
        assert node.health.level(values, 1e6)[0] == 'ok'
        assert len(feeder.shapes) == 440 and not node.gate.rejected


def test_a_model_with_sigma_publishes_the_tip_with_its_covariance(tmp_path):
    """A model with ``points_sigma`` (§4): beside each shape, ``/fbg/tip`` carries the tip's
    pose (the shape's last, same stamp and frame) with the position covariance sigma² on the
    diagonal; above ``tip_sigma_warn_m`` /diagnostics warns and the shapes still arrive."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    model = build_dummy_model(tmp_path / 'sigma.onnx', sigma=0.03)
    with running_infer(model) as (node, feeder, ex):
        tips = []
        feeder.create_subscription(PoseWithCovarianceStamped, '/fbg/tip', tips.append,
                                   QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE))
        assert spin_until(ex, lambda: node.pub_tip.get_subscription_count() > 0)
        x = spectra(2)
        for k in range(3):
            send_and_wait(node, feeder, ex, image_msg(x, T0 + (k + 1) * 10_000_000))
        assert spin_until(ex, lambda: len(tips) == 3)
        tip, shape = tips[-1], feeder.shapes[-1]
        assert stamp_ns(tip.header) == stamp_ns(shape.header) == T0 + 30_000_000
        assert tip.header.frame_id == 'fbg_base'
        np.testing.assert_allclose(positions([tip.pose.pose]), positions(shape.poses)[-1:],
                                   atol=1e-9)
        cov = np.asarray(tip.pose.covariance).reshape(6, 6)
        np.testing.assert_allclose(np.diag(cov)[:3], [0.03 ** 2] * 3, rtol=1e-5)
        assert spin_until(ex, lambda: feeder.last_diag().get('tip_sigmas') == '3')
        values = feeder.last_diag()
        assert float(values['tip_sigma_p50_m']) == pytest.approx(0.03, rel=1e-5)
        assert feeder.diags[-1].status[0].message.startswith('uncertain shapes')
