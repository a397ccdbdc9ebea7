"""``infer`` serving a model with a recurrent state (docs/design.md §3, §4).

The node runs it frame by frame in stamp order, carrying the state from frame to frame, and
starts it from zeros at the first frame, after a gap longer than ``reset_after_ms``, on
``~/reset``, at activate and on a model switch; ``/diagnostics`` says ``state`` and counts
``state_resets``. The reference is the stateful dummy's numpy step.
"""

import shutil

import numpy as np
from helpers_nodes import Params, image_msg, positions, running_infer, spectra, spin_until
from helpers_onnx import build_dummy_model, dummy_step
from std_srvs.srv import Trigger

from edgefbg_ros.runtime.recurrent import StreamStepper

T0 = 1_700_000_000_000_000_000
MS = 1_000_000
K, D = 3, 4


def test_a_stateful_model_is_served_frame_by_frame_and_its_state_reset(tmp_path):
    model = build_dummy_model(tmp_path / 'state.onnx', state=(K, D), reset_after_ms=50.0)
    other = shutil.copy(model, tmp_path / 'other.onnx')
    # (frame seed, ms after the previous frame, whether the state starts from zeros there)
    plan = [(1, 0, True), (2, 10, False), (3, 10, False), (4, 10, False),
            (5, 200, True),                      # a gap longer than reset_after_ms
            (6, 10, True), (7, 10, False),       # ~/reset before the first
            (8, 10, True),                       # deactivate + activate before it
            (9, 10, True)]                       # a model switch before it
    with running_infer(model, latency_budget_ms=0.0) as (node, feeder, ex):
        assert isinstance(node.stepper, StreamStepper) and node.runner.predict is node.stepper
        client = feeder.create_client(Trigger, '/infer/reset')
        params = Params(ex, node.context, 'infer')
        stamp, state = T0, None

        def send(k):
            nonlocal stamp, state
            seed, step, fresh = plan[k]
            stamp += step * MS
            x = spectra(seed)
            if fresh:
                state = np.zeros((1, K, D), np.float32)
            want, state = dummy_step(x[None], state)
            before = len(feeder.shapes)
            feeder.pub.publish(image_msg(x, stamp))
            assert spin_until(ex, lambda: len(feeder.shapes) > before), f'no shape for {k}'
            np.testing.assert_allclose(positions(feeder.shapes[-1].poses), want[0], atol=1e-6)

        for k in range(5):
            send(k)
        assert spin_until(ex, lambda: feeder.last_diag().get('state_resets') == '2')
        assert feeder.last_diag()['state'] == 'state_past'

        assert spin_until(ex, client.service_is_ready)
        future = client.call_async(Trigger.Request())
        assert spin_until(ex, future.done) and future.result().success
        assert 'state' in future.result().message
        assert node.health.values()['state_resets'] == 0
        send(5)
        send(6)
        assert node.health.values()['state_resets'] == 1

        node.trigger_deactivate()
        node.trigger_activate()
        assert spin_until(ex, lambda: node.sub_spectra.get_publisher_count() > 0)
        send(7)
        assert node.health.values()['state_resets'] == 2

        result = params.set('model_path', str(other))
        assert result.successful, result.reason
        assert node.runner.predict is node.stepper and node.stepper.model is node.model
        send(8)
        assert node.health.values()['state_resets'] == 3
        assert len(feeder.shapes) == len(plan) and not node.gate.rejected
        params.close()
