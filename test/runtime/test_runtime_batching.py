import contextlib
import threading
import time

import numpy as np
import pytest

from edgefbg_ros.runtime.batching import MISS_SLACK_S, SINK_PROBE_S, BatchConfig, BatchRunner


class SlowModel:
    """Takes `delay` per call regardless of batch size; output encodes the input's first bin."""

    def __init__(self, delay):
        self.delay = delay
        self.batches = []
        self.gate = threading.Event()
        self.gate.set()
        self.entered = threading.Event()

    def __call__(self, x):
        self.entered.set()
        self.gate.wait()
        self.batches.append(len(x))
        time.sleep(self.delay)
        y = np.zeros((len(x), 21, 3), np.float32)
        y[:, :, 0] = x[:, 0, :1]
        return y


class Sink:
    """Collects what the runner delivers, and on which thread each batch came."""

    def __init__(self):
        self.stamps, self.firsts, self.valid, self.threads = [], [], [], []
        self.cond = threading.Condition()

    def __call__(self, points, stamps, valid, received):
        assert len(received) == len(stamps) and (np.diff(received) >= 0).all()
        with self.cond:
            self.threads.append(threading.get_ident())
            self.stamps += stamps.tolist()
            self.firsts += points[:, 0, 0].tolist()
            self.valid += valid.tolist()
            self.cond.notify_all()

    def wait(self, n, timeout=5.0):
        with self.cond:
            return self.cond.wait_for(lambda: len(self.stamps) >= n, timeout)


@contextlib.contextmanager
def running(model, sink, config=None):
    """A started runner, stopped on the way out whatever the test did."""
    runner = BatchRunner(model, sink, config or BatchConfig()).start()
    try:
        yield runner
    finally:
        runner.stop()


def frame(v):
    return np.full((3, 125), float(v), np.float32)


def burst(runner, model, n):
    model.gate.clear()
    runner.submit(frame(0), 0)
    assert model.entered.wait(5)
    for k in range(1, n):
        runner.submit(frame(k), k)
    model.gate.set()


def test_batch_policy_serves_a_backlog_in_one_call_without_loss():
    model, sink = SlowModel(0.01), Sink()
    with running(model, sink, BatchConfig('batch', max_batch=64)) as runner:
        burst(runner, model, 30)
        assert sink.wait(30)
        assert sink.stamps == list(range(30))
        assert sink.firsts == list(range(30))
        assert runner.dropped == 0 and max(model.batches) == 29 and runner.calls == 2


def test_batch_policy_chunks_by_max_batch():
    model, sink = SlowModel(0.001), Sink()
    with running(model, sink, BatchConfig('batch', max_batch=8)) as runner:
        burst(runner, model, 21)
        assert sink.wait(21)
        assert sink.stamps == list(range(21)) and max(model.batches) == 8


def test_latest_policy_skips_to_the_newest_and_counts_drops():
    model, sink = SlowModel(0.001), Sink()
    with running(model, sink, BatchConfig('latest')) as runner:
        burst(runner, model, 10)
        assert sink.wait(2)
        time.sleep(0.05)
        assert sink.stamps == [0, 9] and runner.dropped == 8


def test_pending_is_bounded():
    model, sink = SlowModel(0.001), Sink()
    with running(model, sink, BatchConfig('batch', max_batch=64, max_pending=5)) as runner:
        burst(runner, model, 20)
        assert sink.wait(6)
        time.sleep(0.05)
        assert sink.stamps == [0, 15, 16, 17, 18, 19] and runner.dropped == 14


def test_nonfinite_predictions_are_flagged_and_errors_survive():
    calls = []

    def predict(x):
        calls.append(len(x))
        if len(calls) == 1:
            raise RuntimeError('boom')
        y = np.zeros((len(x), 21, 3), np.float32)
        y[0, 3, 1] = np.nan
        return y

    sink = Sink()
    with running(predict, sink) as runner:
        runner.submit(frame(1), 1)
        deadline = time.monotonic() + 5
        while runner.errors == 0 and time.monotonic() < deadline:
            time.sleep(0.01)
        runner.submit(frame(2), 2)
        assert sink.wait(1)
        assert runner.errors == 1 and 'boom' in runner.last_error
        assert sink.valid == [False] and runner.nonfinite == 1
        deadline = time.monotonic() + 5
        while not runner.idle and time.monotonic() < deadline:
            time.sleep(0.01)
        assert runner.failed == 1 and runner.processed == 1 and runner.submitted == 2


def test_bad_config():
    with pytest.raises(ValueError, match='overload policy'):
        BatchConfig('fifo')


def test_inline_runs_a_lone_frame_on_the_callers_thread():
    model, sink = SlowModel(0.0), Sink()
    with running(model, sink, BatchConfig('batch', inline=True)) as runner:
        for k in range(3):
            runner.submit(frame(k), k)
            assert runner.flush()
        assert sink.stamps == [0, 1, 2] and sink.threads == [threading.get_ident()] * 3
        assert runner.idle and runner.calls == 3 and not runner.flush()


def test_inline_leaves_a_backlog_and_a_busy_model_to_the_worker():
    model, sink = SlowModel(0.0), Sink()
    with running(model, sink, BatchConfig('batch', inline=True)) as runner:
        model.gate.clear()
        runner.submit(frame(0), 0)
        runner.submit(frame(1), 1)
        assert not runner.flush()
        assert model.entered.wait(5)
        runner.submit(frame(2), 2)
        assert not runner.flush()
        model.gate.set()
        assert sink.wait(3)
        assert sink.stamps == [0, 1, 2] and model.batches == [2, 1]
        assert threading.get_ident() not in sink.threads


def test_flush_without_inline_leaves_the_frame_to_the_worker():
    model, sink = SlowModel(0.0), Sink()
    with running(model, sink, BatchConfig('batch')) as runner:
        runner.submit(frame(0), 0)
        assert not runner.flush()
        assert sink.wait(1)
        assert sink.threads[0] != threading.get_ident()


class FakeClock:
    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


class CostedModel:
    """Advances the fake clock by ``a + b n`` per call over n frames (``scale`` multiplies)."""

    def __init__(self, clock, a=0.002, b=0.0005):
        self.clock, self.a, self.b, self.scale = clock, a, b, 1.0

    def __call__(self, x):
        self.clock.t += (self.a + self.b * len(x)) * self.scale
        return np.zeros((len(x), 21, 3), np.float32)


def simulate(rate_hz, seconds, budget_s=0.02, slow_down_at=None, publish_s=None, **config):
    """Frames arriving at ``rate_hz`` into a runner driven on a fake clock; per-frame records.

    ``publish_s(k)``: fake seconds the sink takes for its k-th shape (default free).
    Returns the runner and ``[(arrival, published_at)]`` of every published frame, in order.
    """
    clock = FakeClock()
    model = CostedModel(clock)
    published = []

    def sink(points, stamps, valid, received):
        for r in received:
            if publish_s is not None:
                clock.t += publish_s(len(published))
            published.append((float(r), clock.t))

    runner = BatchRunner(model, sink, BatchConfig(budget_s=budget_s, max_pending=10_000,
                                                  **config), clock=clock)
    runner.cost.seed({n: model.a + model.b * n for n in (1, 2, 4, 8, 16, 64)})
    n, k = int(rate_hz * seconds), 0
    while k < n or runner.pending:
        if slow_down_at is not None and k >= slow_down_at * n:
            model.scale = 3.0
        while k < n and k / rate_hz <= clock.t:
            runner.submit(frame(k), k, received=k / rate_hz)
            k += 1
        if not runner.step() and k < n:
            clock.t = max(clock.t, k / rate_hz)
    return runner, published


def test_budget_keeps_every_shape_within_budget_under_overload():
    runner, published = simulate(3000, 2.0)          # capacity at any batch size < 2000/s
    ages = np.array([done - arrived for arrived, done in published])
    assert ages.max() <= 0.02 + MISS_SLACK_S and runner.budget_misses == 0
    assert runner.dropped_budget == runner.dropped > 0
    assert runner.submitted == runner.processed + runner.dropped
    assert len(published) > 1500 * 2.0      # batched: one frame per call would give 400/s
    assert np.all(np.diff([a for a, _ in published]) > 0)                     # stamp order
    # the same load without a budget queues up latency far beyond it
    _, unbounded = simulate(3000, 2.0, budget_s=0.0)
    assert max(done - arrived for arrived, done in unbounded) > 0.2


def test_budget_drops_nothing_when_batching_keeps_up():
    runner, published = simulate(1000, 2.0)
    assert runner.dropped == 0 and len(published) == 2000
    assert max(done - arrived for arrived, done in published) <= 0.02 + MISS_SLACK_S


def test_a_shape_ready_after_its_budget_is_dropped_and_counted_not_published():
    runner, published = simulate(1000, 4.0, slow_down_at=0.5)     # late='drop', the default
    ages = np.array([done - arrived for arrived, done in published])
    assert ages.max() <= 0.02 + MISS_SLACK_S
    assert runner.budget_misses == runner.dropped_late > 0
    assert runner.submitted == len(published) + runner.dropped
    assert runner.dropped == runner.dropped_budget + runner.dropped_late


def test_a_publish_hiccup_makes_only_its_own_shape_late():
    # every 50th publish stalls 10 ms (a preempted worker): the shapes behind it in the same
    # batch would leave after their deadline; the clock read before each shape drops them,
    # so at most the stalled shape itself (which no estimate foresees) is late
    stall = 0.010
    runner, published = simulate(3000, 1.0, publish_s=lambda k: stall if k % 50 == 49 else 0)
    ages = np.array([done - arrived for arrived, done in published])
    stalls = len(published) // 50
    assert ages.max() <= 0.02 + stall + MISS_SLACK_S
    late = int((ages > 0.02 + MISS_SLACK_S).sum())
    assert late <= stalls
    # a budget miss is a shape dropped for lateness or one that left late (the stalled one)
    assert runner.dropped_late > stalls and runner.budget_misses == runner.dropped_late + late
    assert runner.submitted == len(published) + runner.dropped


def test_one_slow_first_publish_does_not_silence_the_node():
    # the first publish takes 30 ms (rclpy's first log line costs about that): alone it would
    # predict every later shape past its 20 ms budget, and only published shapes measure the
    # sink; the probe publishes one within its deadline after SINK_PROBE_S and the estimate
    # recovers
    runner, published = simulate(100, 2.0, publish_s=lambda k: 0.030 if k == 0 else 0.0)
    arrived = np.array([a for a, _ in published])
    ages = np.array([done - a for a, done in published])
    assert runner.dropped_late > 0                         # the estimate did lock, at first
    recovered = 5 * SINK_PROBE_S
    assert (arrived >= recovered).sum() == 200 - int(recovered * 100)   # then every frame
    assert int((ages > 0.02 + MISS_SLACK_S).sum()) <= 1              # the slow one alone late


def test_headroom_makes_shapes_leave_that_much_before_the_budget():
    runner, published = simulate(3000, 1.0, headroom_s=0.005)
    ages = np.array([done - arrived for arrived, done in published])
    assert ages.max() <= 0.015 + MISS_SLACK_S and runner.dropped_budget > 0
    with pytest.raises(ValueError, match='headroom_s'):
        BatchConfig(budget_s=0.02, headroom_s=0.02)


def test_cost_model_follows_a_model_that_slows_down():
    runner, published = simulate(1000, 4.0, slow_down_at=0.5, late='publish')
    assert runner.dropped_late == 0
    late = np.array([done > arrived + 0.02 + MISS_SLACK_S for arrived, done in published])
    assert runner.budget_misses == int(late.sum())
    arrived = np.array([a for a, _ in published])
    # one second after the slow-down, and before the drain at the end (where the newest
    # frame runs even when it cannot make it), no frame is late any more
    assert not late[(arrived > 3.0) & (arrived < 3.9)].any()
    assert runner.dropped_budget > 0 and late.sum() < 0.05 * len(published)


def test_a_failing_sink_is_counted_and_the_worker_survives():
    calls = []

    def sink(points, stamps, valid, received):
        calls.append(stamps.tolist())
        if len(calls) == 1:
            raise RuntimeError('publisher gone')

    with running(SlowModel(0.0), sink) as runner:
        runner.submit(frame(1), 1)
        deadline = time.monotonic() + 5
        while not runner.idle and time.monotonic() < deadline:
            time.sleep(0.01)
        runner.submit(frame(2), 2)
        while len(calls) < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert calls == [[1], [2]] and runner.errors == 1 and runner.failed == 1
        assert 'publisher gone' in runner.last_error
