"""A model of the recent past (docs/design.md §4): its state along a stream and along recordings.

The stateful dummy (``build_dummy_model(state=(K, D))``) and its numpy twin ``dummy_step`` are
the reference: a hand-rolled loop over ``dummy_step`` is what the node and evaluate must
compute.
"""

import numpy as np
import pytest
from helpers_onnx import build_dummy_model, dummy_points, dummy_step

from edgefbg_ros.runtime.batching import BatchConfig, BatchRunner
from edgefbg_ros.runtime.onnx_model import ShapeModel, StateSpec
from edgefbg_ros.runtime.recurrent import StreamStepper, run_recordings

K, D = 4, 5
MS = 1_000_000
T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope='module')
def model(tmp_path_factory):
    return ShapeModel(build_dummy_model(tmp_path_factory.mktemp('rec') / 'state.onnx',
                                        state=(K, D), reset_after_ms=50.0))


def frames(n, seed=0):
    return np.random.default_rng(seed).uniform(0, 40000, (n, 3, 125)).astype(np.float32)


def loop(x, fresh):
    """The hand-rolled reference: ``dummy_step`` frame by frame, zeros where ``fresh``."""
    state, out = None, []
    for k in range(len(x)):
        if fresh[k]:
            state = np.zeros((1, K, D), np.float32)
        p, state = dummy_step(x[k:k + 1], state)
        out.append(p[0])
    return np.stack(out)


def test_the_model_reads_its_state_and_runs_each_sample_from_zeros(model):
    assert model.is_stateful
    assert model.states == [StateSpec('state_past', (K, D), 50.0)]
    assert model.states[0].output == 'state_past_out'
    zero = model.zero_states(3)
    assert set(zero) == {'state_past'} and zero['state_past'].shape == (3, K, D)
    assert not zero['state_past'].any()
    x = frames(6)
    # predict / predict_packed: every sample as after a reset
    np.testing.assert_allclose(model.predict(x), dummy_points(x), atol=1e-6)
    np.testing.assert_allclose(model.predict_packed(x), dummy_points(x), atol=1e-6)
    packed, nxt = model.step_packed(x, zero | {'state_past': np.ones((6, K, D), np.float32)})
    want, want_state = dummy_step(x, np.ones((6, K, D), np.float32))
    np.testing.assert_allclose(packed, want, atol=1e-6)
    np.testing.assert_allclose(nxt['state_past'], want_state, rtol=1e-5)
    assert np.abs(packed - dummy_points(x)).max() > 1e-4     # the state moves the points
    with pytest.raises(ValueError, match='state_past'):
        model.step_packed(x, {})


def test_a_stateful_model_with_sigma_packs_it_after_the_points(tmp_path):
    m = ShapeModel(build_dummy_model(tmp_path / 's.onnx', state=(2, 3), sigma=0.01))
    packed, nxt = m.step_packed(frames(2), m.zero_states(2))
    assert packed.shape == (2, 21, 4) and nxt['state_past'].shape == (2, 2, 3)
    np.testing.assert_allclose(packed[..., 3], 0.01, rtol=1e-6)


def test_stepping_a_stream_equals_the_hand_rolled_loop_across_calls(model):
    x = frames(12, seed=1)
    stamps = T0 + 10 * MS * np.arange(12)
    stepper = StreamStepper(model)
    got = np.concatenate([stepper(x[a:b], stamps[a:b]) for a, b in ((0, 5), (5, 6), (6, 12))])
    fresh = np.zeros(12, bool)
    fresh[0] = True
    np.testing.assert_allclose(got, loop(x, fresh), atol=1e-6)
    assert stepper.resets == 1


def test_a_gap_and_a_stamp_going_back_start_the_state_from_zeros(model):
    x = frames(10, seed=2)
    steps = [10, 10, 51, 10, 10, -5, 10, 0, 10]      # ms: a gap above 50 ms, back, a repeat
    stamps = T0 + MS * np.concatenate([[0], np.cumsum(steps)])
    stepper = StreamStepper(model)
    got = stepper(x, stamps)
    fresh = np.array([True, False, False, True, False, False, True, False, True, False])
    np.testing.assert_allclose(got, loop(x, fresh), atol=1e-6)
    assert stepper.resets == 4
    # exactly reset_after_ms is not a gap
    again = StreamStepper(model)
    again(x[:2], T0 + MS * np.array([0, 50]))
    assert again.resets == 1
    stepper.reset()
    np.testing.assert_allclose(stepper(x[:1], stamps[-1:] + 10 * MS), dummy_points(x[:1]),
                               atol=1e-6)
    assert stepper.resets == 5
    stepper.reset(counts=True)
    assert stepper.resets == 0 and stepper.states is None


class NanStateModel:
    """A duck-typed model whose state turns NaN on a frame of all-zero counts."""

    states = [StateSpec('state_x', (1,), 50.0)]
    sigma_columns = 0

    def zero_states(self, n):
        return {'state_x': np.zeros((n, 1), np.float32)}

    def step_packed(self, x, states):
        s = states['state_x'] + 1.0
        s[~x.reshape(len(x), -1).any(axis=1)] = np.nan
        return np.broadcast_to(s[:, :, None], (len(x), 21, 3)).copy(), {'state_x': s}


def test_a_non_finite_state_starts_again_from_zeros():
    """Else one bad frame would poison the stream until its next gap."""
    x = np.ones((5, 3, 125), np.float32)
    x[1] = 0.0
    stepper = StreamStepper(NanStateModel())
    got = stepper(x, T0 + 10 * MS * np.arange(5))
    np.testing.assert_array_equal(got[:, 0, 0], [1.0, np.nan, 1.0, 2.0, 3.0])
    assert stepper.resets == 2
    rec = run_recordings(NanStateModel(), x, np.zeros(5, int), T0 + 10 * MS * np.arange(5))
    np.testing.assert_array_equal(rec, got)


def interleaved(n_a=9, n_b=6, seed=3):
    """Two recordings interleaved in the sample order, recording A with a 200-ms gap; the
    samples shuffled so the caller's order is not the stamp order."""
    rng = np.random.default_rng(seed)
    stamps_a = T0 + 10 * MS * np.arange(n_a) + 200 * MS * (np.arange(n_a) >= 5)
    stamps_b = T0 + 3 * MS + 10 * MS * np.arange(n_b)
    stamps = np.concatenate([stamps_a, stamps_b])
    rec = np.concatenate([np.zeros(n_a, int), np.ones(n_b, int)])
    perm = rng.permutation(n_a + n_b)
    return frames(n_a + n_b, seed)[perm], rec[perm], stamps[perm]


def per_recording_loop(model, x, rec, stamps):
    """Each recording alone, in stamp order, through a fresh stream stepper."""
    out = np.empty((len(x), 21, 3), np.float32)
    for r in np.unique(rec):
        idx = np.flatnonzero(rec == r)
        idx = idx[np.argsort(stamps[idx], kind='stable')]
        out[idx] = StreamStepper(model)(x[idx], stamps[idx])
    return out


def test_predict_recordings_equals_each_recording_alone_in_the_callers_order(model):
    x, rec, stamps = interleaved()
    got = model.predict_recordings(x, rec, stamps)
    np.testing.assert_allclose(got, per_recording_loop(model, x, rec, stamps), atol=1e-6)
    # the same by hand: recording A restarts after its gap, recording B runs through
    a = np.flatnonzero(rec == 0)[np.argsort(stamps[rec == 0])]
    fresh = np.zeros(len(a), bool)
    fresh[[0, 5]] = True
    np.testing.assert_allclose(got[a], loop(x[a], fresh), atol=1e-6)
    # [N, k] ids: two columns naming the same recordings
    ids = np.stack([rec * 0 + 7, rec], 1)
    np.testing.assert_allclose(model.predict_recordings(x, ids, stamps), got, atol=1e-6)
    with pytest.raises(ValueError, match='recording ids'):
        model.predict_recordings(x, rec[:-1], stamps)


def test_recordings_run_batched_across_recordings(model, monkeypatch):
    """Step t is one call over the t-th frame of every run still going: 20 recordings of up
    to 8 frames take 8 calls, not 100."""
    rng = np.random.default_rng(5)
    lengths = rng.integers(1, 9, 20)
    lengths[0] = 8
    rec = np.repeat(np.arange(20), lengths)
    stamps = np.concatenate([T0 + 10 * MS * np.arange(n) for n in lengths])
    x = frames(len(rec), seed=6)
    calls = []
    step = model.step_packed
    monkeypatch.setattr(model, 'step_packed', lambda s, st: calls.append(len(s)) or step(s, st))
    got = run_recordings(model, x, rec, stamps)
    assert len(calls) == 8 and calls[0] == 20 and sum(calls) == len(rec)
    calls.clear()
    chunked = run_recordings(model, x, rec, stamps, chunk=7)
    assert max(calls) == 7 and sum(calls) == len(rec)
    np.testing.assert_allclose(chunked, got, atol=1e-6)
    monkeypatch.undo()
    for r, n in enumerate(lengths):
        idx = np.flatnonzero(rec == r)
        np.testing.assert_allclose(got[idx], loop(x[idx], np.arange(n) == 0), atol=1e-6)


def test_a_stateless_model_predicts_recordings_as_samples(tmp_path):
    m = ShapeModel(build_dummy_model(tmp_path / 'plain.onnx'))
    assert not m.is_stateful and m.states == [] and m.zero_states(2) == {}
    x, rec, stamps = interleaved()
    np.testing.assert_allclose(m.predict_recordings(x, rec, stamps), dummy_points(x), atol=1e-6)


def test_the_stepper_warms_up_frame_by_frame_and_leaves_no_state(model):
    stepper = StreamStepper(model, resets=3)
    costs = stepper.warmup((1, 4), repeats=1)
    assert set(costs) == {1, 4} and all(t > 0 for t in costs.values())
    assert stepper.resets == 3 and stepper.states is None


def test_the_batch_runner_hands_the_stamps_to_a_stepper(model):
    """The node's path: frames submitted with their stamps, run by the stepper in order; a
    gap between two calls restarts the state."""
    got = []
    stepper = StreamStepper(model)
    runner = BatchRunner(stepper, lambda y, s, v, r: got.append((y.copy(), s.copy())),
                         BatchConfig(max_batch=8))
    x = frames(6, seed=8)
    stamps = T0 + 10 * MS * np.array([0, 1, 2, 3, 30, 31])
    for k in range(4):
        runner.submit(x[k], int(stamps[k]))
    assert runner.step() == 4
    for k in (4, 5):
        runner.submit(x[k], int(stamps[k]))
    assert runner.step() == 2
    y = np.concatenate([g[0] for g in got])
    assert np.concatenate([g[1] for g in got]).tolist() == stamps.tolist()
    np.testing.assert_allclose(y, loop(x, np.array([1, 0, 0, 0, 1, 0], bool)), atol=1e-6)
    assert stepper.resets == 2
