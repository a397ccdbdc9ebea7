"""Fault injection for the live path (driver, infer, demo, evaluate): issue 14's probe, replayed.

Each fault asserts the exit code, that stderr holds no Python traceback, and the counters the
node reports. Processes are the installed console scripts; in-process nodes use their own
rclpy context (helpers_nodes).
"""

import os
import random
import re
import signal
import subprocess
import time

import numpy as np
import pytest
from helpers_data import fake_arrays
from helpers_drivers import FakeTwin
from helpers_nodes import (
    Feeder,
    image_msg,
    make_executor,
    ros_context,
    running_infer,
    script,
    spectra,
    spin_until,
    stamp_ns,
)
from helpers_onnx import build_dummy_model
from rclpy.parameter import Parameter

from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.drivers.acquisition import Acquisition
from edgefbg_ros.drivers.base import Backend, Sample
from edgefbg_ros.drivers.sim import SimBackend
from edgefbg_ros.nodes.common import ParameterError
from edgefbg_ros.nodes.driver import DriverNode
from edgefbg_ros.nodes.infer import InferNode
from edgefbg_ros.runtime.onnx_model import ModelContractError

pytestmark = pytest.mark.ros

T0 = 1_700_000_000_000_000_000


def run(args, timeout=60, **kw):
    r = subprocess.run(args, capture_output=True, text=True, timeout=timeout, **kw)
    assert 'Traceback' not in r.stderr + r.stdout, r.stderr
    return r


def start(args, tmp_path, ready: str | None = None, timeout=30):
    """Start a console script with its output in a file; wait for the line ``ready``."""
    log = tmp_path / f'{os.path.basename(args[0])}_{time.monotonic_ns()}.log'
    proc = subprocess.Popen(args, stdout=log.open('w'), stderr=subprocess.STDOUT,
                            env=dict(os.environ))
    proc.log = log
    deadline = time.monotonic() + timeout
    while ready and ready not in log.read_text():
        assert proc.poll() is None and time.monotonic() < deadline, log.read_text()
        time.sleep(0.05)
    return proc


def stop(proc, sig=signal.SIGINT, timeout=20):
    proc.send_signal(sig)
    proc.wait(timeout)
    out = proc.log.read_text()
    assert 'Traceback' not in out, out
    return proc.returncode, out


@pytest.fixture(scope='module')
def models(tmp_path_factory):
    d = tmp_path_factory.mktemp('faults')
    return {'ok': build_dummy_model(d / 'ok.onnx'),
            'hidden_batch': build_dummy_model(d / 'hidden_batch.onnx', flat_batch=1),
            'bright_fails': build_dummy_model(d / 'bright_fails.onnx', fail_above=50000.0)}


def knock(ex, feeder, msg, seen, timeout=20.0):
    """Publish ``msg`` until ``seen()`` (best effort: a frame sent during discovery is lost).

    ``msg`` may be a callable making the message anew each time (a fresh stamp).
    """
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        feeder.pub.publish(msg() if callable(msg) else msg)
        if spin_until(ex, seen, 0.5):
            return
    raise AssertionError('the node never saw the frame')


# --- bad models and parameters: one line, exit 2 ------------------------------------------

def test_infer_refuses_a_model_that_fails_when_run(models):
    r = run([script('infer'), '--ros-args', '-p', f"model_path:={models['hidden_batch']}"])
    assert r.returncode == 2
    assert 'hidden_batch.onnx: fails when run on a batch of 2' in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.mark.parametrize('param, named', [
    (Parameter('diagnostics_period', value=0.0), "'diagnostics_period' must be > 0.0"),
    (Parameter('diagnostics_period', value=-1.0), "'diagnostics_period' must be > 0.0"),
    (Parameter('max_batch', value='abc'), "'max_batch' must be an integer, got 'abc'"),
    (Parameter('max_pending', value=0), "'max_pending' must be >= 1"),
    (Parameter('overload_policy', value='fifo'), "'overload_policy' must be one of batch"),
    (Parameter('warmup', value='maybe'), "'warmup' must be true or false"),
    (Parameter('latency_budget_ms', value=-5.0), "'latency_budget_ms' must be >= 0.0"),
    (Parameter('latency_headroom_ms', value=50.0),
     "'latency_headroom_ms' must be below latency_budget_ms (50), got 50"),
])
def test_infer_names_a_bad_parameter(models, param, named):
    with ros_context() as ctx, pytest.raises(ParameterError, match=re.escape(named)):
        InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(models['ok'])), param])


def test_infer_process_exits_2_with_one_line_for_a_bad_parameter(models):
    r = run([script('infer'), '--ros-args', '-p', f"model_path:={models['ok']}",
             '-p', 'max_batch:=abc'])
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == [
        "infer: cannot start: parameter 'max_batch' must be an integer, got 'abc'"]


@pytest.mark.parametrize('param, named', [
    (Parameter('rate_hz', value=0.0), "'rate_hz' must be > 0.0"),
    (Parameter('backend', value='usb'), "'backend' must be one of sim, replay, seabreeze"),
    (Parameter('reconnect_max_s', value=0.1),
     "'reconnect_max_s' (0.1) must be >= 'reconnect_min_s'"),
])
def test_driver_names_a_bad_parameter(param, named):
    with ros_context() as ctx, pytest.raises(ParameterError, match=re.escape(named)):
        DriverNode(context=ctx, parameter_overrides=[param])


@pytest.mark.slow
def test_driver_process_refuses_a_bogus_preset_at_start():
    r = run([script('driver'), '--ros-args', '-p', 'preset:=bogus'])
    assert r.returncode == 2 and "unknown simulator preset 'bogus'" in r.stderr, r.stderr


@pytest.mark.slow
def test_evaluate_and_the_node_refuse_a_model_that_fails_when_run(models, tmp_path):
    arrays = fake_arrays(n=8)
    data = save_dataset(tmp_path / 'set.npz', arrays)
    r = run([script('edgefbg'), 'evaluate', '--model', str(models['hidden_batch']),
             '--data', str(data), '-o', str(tmp_path / 'report')])
    assert r.returncode == 2 and 'fails when run on a batch of 2' in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    with ros_context() as ctx, pytest.raises(ModelContractError, match='batch of 2'):
        InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(models['hidden_batch']))])


@pytest.mark.slow
def test_demo_with_a_bogus_preset_fails_fast(models, tmp_path):
    t0 = time.monotonic()
    r = run([script('edgefbg'), 'demo', '--model', str(models['ok']), '--preset', 'bogus',
             '--seconds', '30', '-o', str(tmp_path / 'demo')])
    assert r.returncode == 2 and "unknown simulator preset 'bogus'" in r.stderr
    assert time.monotonic() - t0 < 25


# --- signals: clean shutdown, exit 0 ------------------------------------------------------

@pytest.mark.slow
@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM])
def test_driver_stops_cleanly_on_a_signal_at_a_random_moment(sig, tmp_path):
    proc = start([script('driver'), '--ros-args', '-p', 'rate_hz:=500.0'], tmp_path,
                 'connected')
    time.sleep(random.uniform(0.0, 1.0))
    rc, out = stop(proc, sig)
    assert rc == 0, out


@pytest.mark.parametrize('sig', [signal.SIGTERM])
def test_infer_stops_cleanly_on_a_signal_at_a_random_moment(models, sig, tmp_path):
    proc = start([script('infer'), '--ros-args', '-p', f"model_path:={models['ok']}",
                  '-p', 'diagnostics_period:=0.05'], tmp_path, 'policy')
    time.sleep(random.uniform(0.0, 1.0))
    rc, out = stop(proc, sig)
    assert rc == 0, out


# --- failures at run time: counted, logged throttled, diagnostics recover ---------------

class DyingBackend(Backend):
    """Serves two samples, then raises what no backend should (a bug)."""

    name = 'dying'

    def __init__(self):
        self.wavelengths = FakeTwin().wavelengths
        self.k = 0

    def acquire(self):
        self.k += 1
        if self.k > 2:
            raise ValueError('bug in the backend')
        time.sleep(0.005)
        return Sample(np.full(125, 1000.0, np.float32), self.k)


def test_a_dying_acquisition_thread_is_an_error_with_its_cause():
    acq = Acquisition(DyingBackend(), lambda *a: None).start()
    deadline = time.monotonic() + 5
    while acq.running and time.monotonic() < deadline:
        time.sleep(0.01)
    assert acq.state == 'failed' and acq.last_error == 'ValueError: bug in the backend'
    with ros_context() as ctx:
        driver = DriverNode(context=ctx, backend=DyingBackend())
        try:
            assert spin_until(make_executor(ctx, driver),
                              lambda: driver.acquisition.state == 'failed', 5)
            level, text = driver.diagnostics_level(driver.diagnostics_values())
            assert level == 'error' and 'bug in the backend' in text
            assert driver.diagnostics_values()['last_error'] == 'ValueError: bug in the backend'
        finally:
            driver.destroy_node()


@pytest.mark.slow
def test_model_call_errors_are_counted_logged_throttled_and_diagnostics_recover(models,
                                                                                  tmp_path):
    proc = start([script('infer'), '--ros-args', '-p', f"model_path:={models['bright_fails']}",
                  '-p', 'diagnostics_period:=0.2', '-p', 'log_throttle_s:=5.0',
                  '-p', 'qos_overrides./fbg/spectra.subscription.reliability:=reliable',
                  '-p', 'qos_overrides./fbg/spectra.subscription.depth:=100'], tmp_path)
    try:
        with ros_context() as ctx:
            feeder = Feeder(ctx)
            ex = make_executor(ctx, feeder)
            assert spin_until(ex, feeder.connected, 30)
            bright = spectra(5)
            bright[1, 40] = 55000.0            # below saturation: the frame passes the checks
            for k in range(100):
                feeder.pub.publish(image_msg(bright, T0 + k * 5_000_000))
                ex.spin_once(timeout_sec=0.002)
            def settled():
                d = feeder.last_diag()
                return d and int(d['received']) >= 20 and int(d['pending']) == 0 and (
                    int(d['model_failed']) + int(d['dropped']) == int(d['received']))
            assert spin_until(ex, settled, 30), feeder.last_diag()
            d = feeder.last_diag()
            assert int(d['model_errors']) >= 1 and feeder.diags[-1].status[0].level == b'\x02'
            assert d['published'] == '0' and int(d['model_failed']) >= 1
            for k in range(100, 110):                  # good frames again: back to OK
                feeder.pub.publish(image_msg(spectra(k), T0 + k * 5_000_000))
                ex.spin_once(timeout_sec=0.01)
            assert spin_until(ex, lambda: feeder.diags[-1].status[0].level == b'\x00', 10)
            assert int(feeder.last_diag()['published']) >= 1
            ex.shutdown()
            feeder.destroy_node()
    finally:
        rc, out = stop(proc)
    assert rc == 0
    assert 1 <= out.count('model call failed') <= 3, out


def test_diagnostics_return_to_ok_once_rejections_stop(models):
    with ros_context() as ctx:
        node = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(models['ok'])),
            Parameter('diagnostics_period', value=0.1)])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        try:
            assert spin_until(ex, feeder.connected)
            knock(ex, feeder, image_msg(spectra(1), T0, encoding='mono16'),
                  lambda: node.gate.rejected['encoding'])
            assert spin_until(ex, lambda: feeder.diags and
                              feeder.diags[-1].status[0].level == b'\x01')
            knock(ex, feeder, image_msg(spectra(2), T0 + 10_000_000), lambda: feeder.shapes)
            assert spin_until(ex, lambda: feeder.diags[-1].status[0].level == b'\x00')
            d = feeder.last_diag()
            assert d['rejected_encoding'] != '0' and d['published'] != '0'
            assert [stamp_ns(s.header) for s in feeder.shapes] == [T0 + 10_000_000]
        finally:
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()


def test_sim_backend_refuses_a_bad_preset_when_built():
    with pytest.raises(ValueError, match="unknown simulator preset 'bogus'"):
        SimBackend(preset='bogus')


# --- stamps, loss, oversized frames, latency budget ---------------------------------------

@pytest.fixture
def infer_node(models):
    """An in-process inference node on the dummy model (diagnostics every 0.1 s)."""
    with running_infer(models['ok'], diagnostics_period=0.1) as parts:
        yield parts


def fresh(seed):
    return lambda: image_msg(spectra(seed), time.time_ns())


def test_zero_duplicate_and_backward_stamps_are_rejected_and_counted(infer_node):
    node, feeder, ex = infer_node
    knock(ex, feeder, fresh(0), lambda: feeder.shapes)
    first = stamp_ns(feeder.shapes[0].header)
    for stamp, reason in ((0, 'zero_stamp'), (first, 'duplicate_stamp'),
                          (first - 1_000_000, 'stamp_backwards')):
        knock(ex, feeder, image_msg(spectra(1), stamp), lambda r=reason: node.gate.rejected[r])
    knock(ex, feeder, fresh(2), lambda: len(feeder.shapes) == 2)
    stamps = [stamp_ns(s.header) for s in feeder.shapes]
    assert stamps[0] == first < stamps[1]
    assert spin_until(ex, lambda: feeder.last_diag().get('published') == '2')
    d = feeder.last_diag()
    assert all(d[f'rejected_{r}'] != '0'
               for r in ('zero_stamp', 'duplicate_stamp', 'stamp_backwards'))


def test_a_frame_older_than_the_budget_is_dropped_not_published(infer_node):
    node, feeder, ex = infer_node
    knock(ex, feeder, fresh(0), lambda: feeder.shapes)
    first = stamp_ns(feeder.shapes[0].header)
    spin_until(ex, lambda: False, 0.6)
    stale = first + 50_000_000              # in order, but >= 0.55 s old when it arrives
    knock(ex, feeder, image_msg(spectra(1), stale), lambda: node.runner.dropped_budget)
    knock(ex, feeder, fresh(2), lambda: len(feeder.shapes) == 2)
    assert stamp_ns(feeder.shapes[1].header) > stale
    assert node.runner.dropped_budget == 1 and node.sink.published == 2


@pytest.mark.slow
def test_burst_with_oversized_frames_reconciles(models, tmp_path):
    """2,000 frames in a burst on a 1 ms stamp grid, three 10-MB frames among them, into a
    best-effort depth-5 reader: what is not received is counted lost, nothing is counted
    twice, and only frames before the first one received (nothing before it shows them
    missing; at most those before the first shape) go unaccounted."""
    proc = start([script('infer'), '--ros-args', '-p', f"model_path:={models['ok']}",
                  '-p', 'diagnostics_period:=0.2'], tmp_path, 'policy')
    big = np.zeros((3, 125 * 7000), np.float32)
    n, period = 2000, 1_000_000
    try:
        with ros_context() as ctx:
            feeder = Feeder(ctx)
            ex = make_executor(ctx, feeder)
            assert spin_until(ex, feeder.connected, 30)
            t0 = time.time_ns()
            for k in range(n):
                if k in (500, 1000, 1500):
                    msg = image_msg(big, t0 + k * period, width=big.shape[1],
                                    step=big.shape[1] * 4)
                else:
                    msg = image_msg(spectra(k % 50), t0 + k * period)
                if k >= n - 5:                  # the tail on time, so the last gap is seen
                    time.sleep(max(0.0, (t0 + k * period - time.time_ns()) * 1e-9))
                feeder.pub.publish(msg)

            def settled():
                d = feeder.last_diag()
                return d and d['pending'] == '0' and int(d['received']) == int(d['published']) + (
                    int(d['rejected']) + int(d['dropped']) + int(d['model_failed']))
            spin_until(ex, lambda: False, 1.0)
            assert spin_until(ex, settled, 20), feeder.last_diag()
            d = feeder.last_diag()
            first = round((min((stamp_ns(s.header) for s in feeder.shapes), default=t0) - t0)
                          / period)
            ex.shutdown()
            feeder.destroy_node()
    finally:
        rc, out = stop(proc)
    assert rc == 0
    received, lost = int(d['received']), int(d['lost_in_transport'])
    unaccounted = n - (received + lost)
    assert received < n and first < n // 4, (first, d)
    assert -n // 100 <= unaccounted <= first + n // 100, (first, d)   # an estimate (stamps.py)
    assert int(d['rejected']) == int(d['rejected_width']) <= 3
    assert int(d['published']) > 0


def test_a_slow_model_under_a_burst_drops_to_the_budget(models, tmp_path):
    slow = build_dummy_model(tmp_path / 'slow.onnx', work=40)
    with ros_context() as ctx:
        node = InferNode(context=ctx, parameter_overrides=[
            Parameter('model_path', value=str(slow)), Parameter('latency_budget_ms', value=20.0),
            Parameter('qos_overrides./fbg/spectra.subscription.reliability', value='reliable'),
            Parameter('qos_overrides./fbg/spectra.subscription.depth', value=1000)])
        feeder = Feeder(ctx)
        ex = make_executor(ctx, node, feeder)
        try:
            assert spin_until(ex, feeder.connected)
            per_sample = node.runner.cost.b
            assert per_sample > 0
            # more frames than one budget can hold, fewer than the subscription's depth
            n = min(900, max(100, int(0.1 / per_sample)))
            assert n * per_sample > 0.02, f'the slow model is not slow here ({per_sample:.2e} s)'

            def settled():
                counts = node.health.counts()
                return counts.idle and counts.received == n

            for k in range(n):
                feeder.pub.publish(image_msg(spectra(k % 50), time.time_ns()))
            assert spin_until(ex, settled, 60)
            for k in range(5):                          # then a calm stream again
                feeder.pub.publish(image_msg(spectra(k), time.time_ns()))
                spin_until(ex, lambda: False, 0.05)
            n += 5
            assert spin_until(ex, settled, 60)
            r = node.runner
            assert r.dropped_budget > 0
            assert node.sink.published + r.dropped == n and node.sink.published >= 1
            stamps = [stamp_ns(s.header) for s in feeder.shapes]
            assert stamps == sorted(stamps) and len(set(stamps)) == len(stamps)
            assert max(r.cost.predict(k) for k in range(1, r.config.max_batch + 1)) > 0
        finally:
            ex.shutdown()
            node.destroy_node()
            feeder.destroy_node()
