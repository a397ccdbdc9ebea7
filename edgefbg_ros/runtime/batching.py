"""Overload-safe model scheduling: pending frames run as one batch, or only the newest.

The subscription callback only checks a frame (:class:`~edgefbg_ros.runtime.gate.FrameGate`)
and calls :meth:`BatchRunner.submit`; one worker thread runs the model. While a call is in
flight, new frames pile up in a bounded queue; the next call takes them all (policy ``batch``:
a call over many frames costs less per frame than one call each,
:class:`~edgefbg_ros.runtime.cost.CallCost`, so a backlog shrinks instead of growing;
``benchmarks/bench_pipeline.py`` measures it under load) or only the newest (policy
``latest``: the others are counted as dropped). Either way latency
cannot queue up without bound (issue "Under overload it must not queue up latency").
onnxruntime releases the GIL while it runs, so the executor keeps taking messages meanwhile.

With ``inline``, a lone frame that finds the model idle runs on the submitting thread (the
executor's) in :meth:`BatchRunner.flush`: at a normal rate it then skips the hand-over to the
worker (a futex wake plus a GIL hand-off while the executor rebuilds its wait set), which
lowers the node's own p99 overhead over the model call (measured with
``benchmarks/bench_pipeline.py --param inline:=false``; numbers in benchmarks/README.md).
A backlog still goes to the worker. Calls never overlap, so shapes leave in stamp order.

Latency budget (``budget_s`` > 0; without it, overload grows batches and with them the age
of every shape, benchmarks/README.md): every frame carries a deadline, its arrival
plus the budget less the time it had already spent in transport. Before each call the frames
whose deadline has passed are dropped, and the batch is the newest ``n`` frames such that the
call, predicted by :class:`~edgefbg_ros.runtime.cost.CallCost` from measured calls, ends
before the deadline of the oldest of them; older frames are dropped (newest wins, stamp order
kept). At least the newest frame always runs. Drops are counted in ``dropped_budget`` (also in
``dropped``). A call can still end after a frame's deadline (its cost has a tail the estimate
does not foresee: preemption on a busy CPU); such a frame is a budget miss (``budget_misses``).
With ``late='drop'`` (the default) the runner hands the shapes of a call to the sink one at a
time and checks the clock before each: a shape that would leave after its deadline (the
sink's measured time for one shape counts) is not published but counted in ``dropped_late``
(also in ``dropped``), so every shape that leaves the node is within its budget, whatever the
call or the publishing before it cost. One exception keeps that estimate honest: only published
shapes measure the sink, so one slow publish (a first log line, a pause) could predict every
later shape late and silence the node for good; while no shape has been published for
:data:`SINK_PROBE_S`, the next shape whose deadline has not passed is published anyway and
measured (a probe that leaves late counts in ``budget_misses``). With ``late='publish'`` it
is published anyway.
``headroom_s`` is kept free at the end of every budget for delivery to the subscribers: the
node plans and judges against ``budget_s - headroom_s``.
"""

from __future__ import annotations

import collections
import contextlib
import logging
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np

from edgefbg_ros.contract import BINS, SPECTRA_PER_SAMPLE
from edgefbg_ros.runtime.cost import CallCost
from edgefbg_ros.runtime.stats import LatencyStats

log = logging.getLogger(__name__)

POLICIES = ('batch', 'latest')
LATE_POLICIES = ('drop', 'publish')


@dataclass(frozen=True)
class BatchConfig:
    """Scheduling parameters.

    ``policy``: ``batch`` (run every pending frame, oldest first, in one call) or ``latest``
    (run only the newest pending frame, drop the rest). ``max_batch``: most frames per model
    call; a larger backlog is served in several calls. ``max_pending``: frames held at most;
    beyond it the oldest are dropped (counted), which bounds latency under any overload.
    ``inline``: :meth:`BatchRunner.flush` runs a lone frame on the caller's thread when the
    model is idle; the caller must call ``flush`` after its ``submit`` calls.
    ``budget_s``: latency budget per frame (module docstring); 0 = none. ``late``: what
    becomes of a shape that is ready after its deadline (``drop`` or ``publish``).
    ``headroom_s``: the end of the budget kept for delivery (module docstring), < ``budget_s``;
    unused without a budget.
    """

    policy: str = 'batch'
    max_batch: int = 64
    max_pending: int = 256
    inline: bool = False
    budget_s: float = 0.0
    late: str = 'drop'
    headroom_s: float = 0.0

    def __post_init__(self) -> None:
        if self.late not in LATE_POLICIES:
            raise ValueError(f"late policy '{self.late}' is not one of {LATE_POLICIES}")
        if self.policy not in POLICIES:
            raise ValueError(f"overload policy '{self.policy}' is not one of {POLICIES}")
        if self.max_batch < 1 or self.max_pending < 1:
            raise ValueError('max_batch and max_pending must be >= 1')
        if not self.budget_s >= 0:
            raise ValueError(f'budget_s must be >= 0, got {self.budget_s}')
        if self.headroom_s < 0 or (self.budget_s > 0 and self.headroom_s >= self.budget_s):
            raise ValueError(f'headroom_s must be >= 0 and below budget_s ({self.budget_s}), '
                             f'got {self.headroom_s}')


MISS_SLACK_S = 1e-6
"""A frame counts as a budget miss when published more than this after its deadline (above
float rounding of summed clock readings, far below any latency that matters)."""
SINK_PROBE_S = 0.1
"""While no shape has left for this long, the next one still within its deadline is published
whatever the sink's estimate says, and measured (module docstring, ``late='drop'``)."""
CALL_WAIT_S = 5.0
"""How long :meth:`BatchRunner.between_calls` and :meth:`BatchRunner.drain` wait for the
worker at most (a model call is far shorter; a hung one must not hang the executor)."""
ERROR_LOG_INTERVAL_S = 2.0
"""Without an ``on_error`` callback, a failing model is logged at most once per this."""

ResultSink = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], None]
"""``sink(points [n,21,3] m, stamps_ns int64 [n], valid bool [n], received [n])`` called from
the worker; ``received`` are the clock values given to ``submit``. A sink with a ``check(points)
-> codes | None`` method (`sink.ShapeSink`) and a ``codes=`` keyword is handed, shape by shape
under ``late='drop'``, its whole call's codes computed once (a check of a batch costs little
more than a check of one shape)."""


class BatchRunner:
    """Runs ``predict`` over submitted frames on a worker thread and hands results to a sink.

    ``predict``: ``[n,3,125] float32 -> [n,21,3(+c)] float32`` (e.g. ``ShapeModel.predict``,
    or ``ShapeModel.predict_packed`` for points with their sigmas, `sink.ShapeSink`). A
    predictor whose ``takes_stamps`` is true is called ``predict(spectra, stamps_ns)`` with the
    frames' stamps (int64 ``[n]``, in stamp order): a model with a recurrent state, run frame
    by frame by :class:`~edgefbg_ros.runtime.recurrent.StreamStepper` (docs/design.md §4),
    whose warm-up timings are of such calls.
    A sample whose prediction is not finite is passed with ``valid=False`` and counted in
    ``nonfinite``; the sink must not publish it. A call (or a sink) that raises loses its
    frames (counted in ``failed``, the call in ``errors``) and is reported to
    ``on_error(text)`` (the node logs it throttled), or without one to this module's logger
    at most once per
    :data:`ERROR_LOG_INTERVAL_S`. ``clock``: seconds, monotonic (tests pass a fake one);
    ``cost``: the call-cost model (seed it with the warm-up timings).
    """

    def __init__(self, predict: Callable[[np.ndarray], np.ndarray], sink: ResultSink,
                 config: BatchConfig = BatchConfig(),
                 on_error: Callable[[str], None] | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 cost: CallCost | None = None) -> None:
        self.predict = predict
        self.sink = sink
        self.config = config
        self.on_error = on_error
        self.clock = clock
        self.cost = cost or CallCost()
        self.sink_cost = CallCost()
        """Seconds the sink takes to publish one shape (measured), for ``late='drop'``."""
        self._sink_measured = -np.inf
        """When (``clock``) the sink was last measured, for the probe (:data:`SINK_PROBE_S`)."""
        self._last_log = -np.inf
        self._pending: collections.deque = collections.deque()
        self._cond = threading.Condition()
        self._stop = False
        self._busy = False
        self._thread: threading.Thread | None = None
        self._batch = np.empty((config.max_batch, SPECTRA_PER_SAMPLE, BINS), np.float32)
        self.model_latency = LatencyStats()
        self.submitted = 0
        self.processed = 0
        self.dropped = 0
        self.dropped_budget = 0
        self.budget_misses = 0
        self.dropped_late = 0
        self.nonfinite = 0
        self.failed = 0
        self.calls = 0
        self.errors = 0
        self.last_error = ''

    def start(self) -> BatchRunner:
        """Start the worker thread (idempotent)."""
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name='edgefbg-infer',
                                            daemon=True)
            self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        """Stop the worker after the call in flight; pending frames are discarded."""
        with self._cond:
            self._stop = True
            self._cond.notify_all()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def configure(self, config: BatchConfig) -> None:
        """Schedule with ``config`` from the next call on (any thread).

        Policy, ``max_pending``, budget, headroom and ``late`` may change; ``max_batch`` and
        ``inline`` may not (the batch buffer is allocated for ``max_batch``; ``inline``
        decides who wakes the worker). The swap is made under the runner's lock, so a call is
        selected with one configuration; frames already pending keep the deadline they got
        on arrival.
        """
        if (config.max_batch, config.inline) != (self.config.max_batch, self.config.inline):
            raise ValueError('max_batch and inline cannot change while the runner runs')
        with self._cond:
            self.config = config
            while len(self._pending) > config.max_pending:
                self._pending.popleft()
                self.dropped += 1
            self._cond.notify()

    @contextlib.contextmanager
    def between_calls(self, timeout: float = CALL_WAIT_S) -> Iterator[None]:
        """Hold the runner between two model calls for the ``with`` block (any thread).

        Waits for the call in flight to end; no call starts until the block is left. What the
        worker uses (the model, the sink, the counts) may change in the block as one step
        (:meth:`swap_model`, :meth:`reset`; the node's ``~/reset`` resets the sink and gate
        in it too). A call still running after ``timeout`` raises :class:`TimeoutError`.
        """
        with self._cond:
            if not self._wait(lambda: not self._busy, timeout):
                raise TimeoutError(f'a model call has not ended in {timeout:g} s')
            yield

    def swap_model(self, predict: Callable[[np.ndarray], np.ndarray],
                   costs: dict[int, float] | None = None) -> None:
        """Run the calls from the next on with ``predict`` (a model switch; any thread).

        The call in flight ends on the old model first (:meth:`between_calls`), so once this
        returns the old one is no longer used; the cost model starts again from ``costs``
        (the new model's warm-up timings).
        """
        cost = CallCost()
        if costs:
            cost.seed(costs)
        with self.between_calls():
            self.predict, self.cost = predict, cost

    def reset(self) -> None:
        """Zero every count and the call latencies; frames still pending are discarded.

        For the node's ``~/reset`` (docs/design.md §3). Made between two calls, so no count of
        the worker is lost or left half-counted, and with nothing pending or in flight the
        accounting (``idle``) starts again from zero.
        """
        with self.between_calls():
            self._pending.clear()
            self.model_latency.reset()
            self.submitted = self.processed = self.dropped = self.dropped_budget = 0
            self.budget_misses = self.dropped_late = self.nonfinite = self.failed = 0
            self.calls = self.errors = 0
            self.last_error = ''

    def drain(self, timeout: float = CALL_WAIT_S) -> bool:
        """Wait until every frame submitted so far has been run or dropped; True if so.

        The node deactivating (docs/design.md §3): it has stopped submitting, and the
        frames it had taken still leave as shapes before its publishers close.
        """
        with self._cond:
            self._cond.notify_all()
            return self._wait(lambda: not (self._pending or self._busy) or self._stop,
                              timeout)

    def _wait(self, done: Callable[[], bool], timeout: float) -> bool:
        """Wait (holding the lock) until ``done()``, at most ``timeout`` s; ``done()``."""
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            self._cond.wait(min(left, 0.01))
        return True

    def submit(self, spectra: np.ndarray, stamp_ns: int, received: float | None = None,
               age: float = 0.0) -> None:
        """Queue one validated frame ``[3, 125]`` float32 with its header stamp (ns).

        ``received``: when the message arrived (``clock``; default now), so the sink can
        measure the node's own processing time. ``age``: seconds the frame had already been
        under way when it arrived; it shortens the frame's budget.
        """
        t = self.clock() if received is None else received
        with self._cond:
            cfg = self.config
            deadline = t + cfg.budget_s - cfg.headroom_s - age if cfg.budget_s > 0 else np.inf
            self._pending.append((spectra, int(stamp_ns), t, deadline))
            self.submitted += 1
            while len(self._pending) > cfg.max_pending:
                self._pending.popleft()
                self.dropped += 1
            if self._busy or not cfg.inline:
                self._cond.notify()

    @property
    def pending(self) -> int:
        """Frames waiting for the worker."""
        return len(self._pending)

    @property
    def idle(self) -> bool:
        """Every frame submitted so far was dropped, lost to a failed call or sunk."""
        return self.submitted == self.processed + self.dropped + self.failed

    def flush(self) -> bool:
        """After ``submit`` calls: with ``inline``, run a lone frame here if the model is idle.

        Returns True if it ran here. A backlog, or a call in flight, is left to the worker,
        which batches it (``submit`` did not wake an idle worker under ``inline``; this does).
        """
        if not self.config.inline:
            return False
        with self._cond:
            if self._busy or self._stop or not self._pending:
                return False
            if len(self._pending) > 1:
                self._cond.notify()
                return False
            frames = self._select()
            if not frames:
                return False
            self._busy = True
        self._run_and_release(frames)
        return True

    def step(self) -> int:
        """Run one call over what is pending now on the caller's thread; frames run (0: none).

        For callers without the worker (tests driving a fake clock); never while it runs.
        """
        with self._cond:
            if self._busy or not self._pending:
                return 0
            frames = self._select()
            if not frames:
                return 0
            self._busy = True
        self._run_and_release(frames)
        return len(frames)

    def _run_and_release(self, frames: list) -> None:
        try:
            self.run_once(frames)
        finally:
            with self._cond:
                self._busy = False
                self._cond.notify()

    def _take(self) -> list | None:
        with self._cond:
            while (not self._pending or self._busy) and not self._stop:
                self._cond.wait(0.5)
            if self._stop:
                return None
            frames = self._select()
            if frames:
                self._busy = True
            return frames

    def _select(self) -> list:
        """The frames of the next call (under the lock); the ones given up are counted."""
        pending, cfg = self._pending, self.config
        if cfg.budget_s > 0:
            now = self.clock()
            live = [f for f in pending if f[3] > now]
            late = len(pending) - len(live)
            if late:
                self.dropped += late
                self.dropped_budget += late
                pending.clear()
                pending.extend(live)
            if not pending:
                return []
        if cfg.policy == 'latest':
            newest = pending.pop()
            self.dropped += len(pending)
            pending.clear()
            return [newest]
        n = min(len(pending), cfg.max_batch)
        if cfg.budget_s > 0:
            n = self._fitting(now, n)
            older = len(pending) - n
            for _ in range(older):
                pending.popleft()
            self.dropped += older
            self.dropped_budget += older
        return [pending.popleft() for _ in range(n)]

    def _fitting(self, now: float, most: int) -> int:
        """Largest ``n <= most`` whose newest ``n`` frames all meet their deadline (>= 1)."""
        deadlines = np.fromiter((f[3] for f in self._pending), np.float64)[-most:]
        tightest = np.minimum.accumulate(deadlines[::-1])
        sizes = np.arange(1, most + 1)
        fits = np.flatnonzero(now + self.cost.predict(sizes) <= tightest)
        return int(sizes[fits[-1]]) if fits.size else 1

    def run_once(self, frames: list) -> None:
        """Run one model call over ``frames`` (``(spectra, stamp_ns, received)``) and sink it."""
        cfg = self.config
        n = len(frames)
        x = self._batch[:n]
        for k, frame in enumerate(frames):
            x[k] = frame[0]
        stamps = np.fromiter((f[1] for f in frames), dtype=np.int64, count=n)
        received = np.fromiter((f[2] for f in frames), dtype=np.float64, count=n)
        t0 = self.clock()
        try:
            y = (self.predict(x, stamps) if getattr(self.predict, 'takes_stamps', False)
                 else self.predict(x))
        except Exception as exc:  # a failing call must not kill the worker
            self._failed(n, 'model call', exc)
            return
        ready = self.clock()
        self.model_latency.add(ready - t0)
        self.calls += 1
        valid = np.isfinite(y).all(axis=(1, 2))
        self.nonfinite += int(n - valid.sum())
        budgeted = cfg.budget_s > 0
        if budgeted and cfg.late == 'drop':
            self._sink_on_time(frames, y, stamps, valid, received, t0)
            return
        try:
            self.sink(y, stamps, valid, received)
        except Exception as exc:  # nor a failing publish
            self._failed(n, 'publishing', exc)
            return
        done = self.clock()
        self.cost.add(n, done - t0)
        if budgeted:
            deadlines = np.fromiter((f[3] for f in frames), dtype=np.float64, count=n)
            self.budget_misses += int((done > deadlines + MISS_SLACK_S).sum())
        self.processed += n

    def _sink_on_time(self, frames: list, y: np.ndarray, stamps: np.ndarray, valid: np.ndarray,
                      received: np.ndarray, t0: float) -> None:
        """Publish shape by shape, each only if it leaves before its deadline (``late='drop'``).

        The clock is read before every shape, so a slow publish or a preempted worker drops
        the shapes it made late instead of publishing them. A sink that checks shapes is
        asked once for the whole call's codes (`ResultSink`).
        """
        check = getattr(self.sink, 'check', None)
        codes = check(y) if check is not None else None
        for k, frame in enumerate(frames):
            now = self.clock()
            deadline = frame[3] + MISS_SLACK_S
            if now + self.sink_cost.predict(1) > deadline and (
                    now > deadline or now - self._sink_measured < SINK_PROBE_S):
                self.budget_misses += 1
                self.dropped_late += 1
                self.dropped += 1
                continue
            try:
                if codes is None:
                    self.sink(y[k:k + 1], stamps[k:k + 1], valid[k:k + 1], received[k:k + 1])
                else:
                    self.sink(y[k:k + 1], stamps[k:k + 1], valid[k:k + 1], received[k:k + 1],
                              codes=codes[k:k + 1])
            except Exception as exc:  # nor a failing publish
                self._failed(len(frames) - k, 'publishing', exc)
                return
            self._sink_measured = done = self.clock()
            self.sink_cost.add(1, done - now)
            self.budget_misses += int(done > deadline)
            self.processed += 1
        self.cost.add(len(frames), self.clock() - t0)

    def _failed(self, n: int, what: str, exc: Exception) -> None:
        self.errors += 1
        self.failed += n
        self.last_error = f"{type(exc).__name__}: {' '.join(str(exc).split())}"
        self._report(f'{what} failed on a batch of {n} ({self.errors} failed calls so far): '
                     f'{self.last_error}')

    def _report(self, text: str) -> None:
        if self.on_error is not None:
            self.on_error(text)
            return
        now = time.monotonic()
        if now - self._last_log >= ERROR_LOG_INTERVAL_S:
            self._last_log = now
            log.error('%s', text)

    def _run(self) -> None:
        while True:
            frames = self._take()
            if frames is None:
                return
            if frames:
                self._run_and_release(frames)
