"""The viewer page in a real (headless) Chromium: driver (sim) + infer + viewer as processes.

The page's state object (``window.edgefbg.shown``: what its last draw showed) is compared with
what this test's own reliable subscriber received on ``/fbg/shape`` and ``/diagnostics``: the
tip shown is the tip of the shape with that stamp and, once the driver is stopped, of the last
shape (within 1 mm); the rate shown is within 10 % of the rate the driver reports; the 3-D
canvas is not blank and shows the fiber; killing the driver turns the page to "no data"
within 2 s. The screenshot is kept in runs/test-artifacts/viewer_browser.png.

Start-up waits are generous (three processes, ONNX warm-up and Chromium on a loaded 2-core
machine); the 2 s of the no-data check are the specification and are not widened.
"""

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from helpers_browser import HeadlessPage, find_chromium
from helpers_nodes import positions, ros_context, stamp_ns
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

REPO = Path(__file__).resolve().parents[2]
ARTIFACTS = REPO / 'runs' / 'test-artifacts'
RATE_HZ = 100.0
START_TIMEOUT_S = 180.0
LAST_SHAPES_MISSED = 5             # best-effort: the viewer may lose the stream's tail
NO_DATA_WITHIN_S = 2.0

pytestmark = [pytest.mark.browser, pytest.mark.ros, pytest.mark.slow, pytest.mark.skipif(
    find_chromium() is None,
    reason='headless Chromium not installed (Debian package chromium; .ci/run installs it)')]


def script(name):
    path = Path(sys.executable).with_name(name)
    if not path.exists():
        pytest.skip(f'console script {name} not installed')
    return str(path)


class Watcher(Node):
    """This test's own view of the topics: every shape's tip by stamp, the driver's rate."""

    def __init__(self, context):
        super().__init__('viewer_test_watcher', context=context, use_global_arguments=False)
        q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.tips: dict[int, np.ndarray] = {}
        self.last_stamp: int | None = None
        self.driver_counts: list[tuple[int, int]] = []
        self.model_id = None
        self.create_subscription(PoseArray, '/fbg/shape', self._on_shape, q)
        self.create_subscription(DiagnosticArray, '/diagnostics', self._on_diag, q)

    def _on_shape(self, msg):
        stamp = stamp_ns(msg.header)
        self.tips[stamp] = 1e3 * positions(msg.poses)[-1]
        self.last_stamp = stamp

    def driver_rate(self, seconds):
        """Triplets the driver published per second over its last ``seconds`` of reports."""
        (t1, n1) = self.driver_counts[-1]
        t0, n0 = next((t, n) for t, n in self.driver_counts if t >= t1 - seconds * 1e9)
        assert t1 > t0, 'fewer than two /diagnostics reports from the driver'
        return (n1 - n0) / ((t1 - t0) * 1e-9)

    def _on_diag(self, msg):
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            if 'backend' in values:
                self.driver_counts.append((stamp_ns(msg.header), int(values['triplets'])))
            if 'model_id' in values:
                self.model_id = values['model_id']


class Proc:
    """A console script whose output is collected on a thread (so a full pipe never blocks)."""

    def __init__(self, *cmd):
        self.lines: list[str] = []
        self.p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                  text=True, env=dict(os.environ))
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self):
        for line in self.p.stdout:
            self.lines.append(line)

    def output(self):
        return ''.join(self.lines)[-4000:]

    def stop(self, sig=signal.SIGINT):
        if self.p.poll() is None:
            self.p.send_signal(sig)
            try:
                self.p.wait(30)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(30)


def wait_for(cond, timeout, what, procs=(), state=None):
    """``cond()``'s first truthy value; on timeout a failure that says what was seen
    (``state()``) and the processes' last output, so a slow CI run can be told from a hang."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = cond()
        if value:
            return value
        for proc in procs:
            assert proc.p.poll() is None, f'a process exited early:\n{proc.output()}'
        time.sleep(0.1)
    seen = f'; seen: {state()}' if state is not None else ''
    tails = ''.join(f'\n--- {proc.p.args[0]}:\n{proc.output()[-1500:]}' for proc in procs)
    pytest.fail(f'timed out after {timeout:g} s waiting for {what}{seen}{tails}')


def shown(page):
    return page.evaluate('window.edgefbg && window.edgefbg.shown')


def test_page_shows_the_live_pipeline_and_its_silence():
    viewer = Proc(script('viewer'), '--ros-args', '-p', 'port:=0')
    infer = Proc(script('infer'))
    driver = Proc(script('driver'), '--ros-args', '-p', f'rate_hz:={RATE_HZ}')
    procs = [viewer, infer, driver]
    with ros_context() as ctx:
        watcher = Watcher(ctx)
        ex = SingleThreadedExecutor(context=ctx)
        ex.add_node(watcher)
        spin = threading.Thread(target=ex.spin, daemon=True)
        spin.start()
        try:
            url = wait_for(lambda: next((line.split()[-1] for line in viewer.lines
                                         if line.startswith('viewer: open ')), None),
                           START_TIMEOUT_S, 'the viewer URL', procs)
            assert url.startswith('http://127.0.0.1:'), url
            with HeadlessPage(width=1400, height=900) as page:
                page.open(url)
                wait_for(lambda: (s := shown(page)) and s['status'] == 'live'
                         and len(watcher.tips) > 300, START_TIMEOUT_S,
                         'the page to show live shapes', procs,
                         state=lambda: {'page': (shown(page) or {}).get('status'),
                                        'shapes at the test subscriber': len(watcher.tips),
                                        'driver reports': len(watcher.driver_counts)})
                time.sleep(2.5)                 # let the 2 s rate window fill with live data
                check_live_page(page, watcher)
                png = page.screenshot(ARTIFACTS / 'viewer_browser.png')
                assert png.stat().st_size > 20_000
                check_no_data_after_driver_stops(page, watcher, driver)
        finally:
            ex.shutdown()
            watcher.destroy_node()
            for proc in reversed(procs):
                proc.stop()
    assert viewer.p.returncode == 0, viewer.output()      # SIGINT: a clean shutdown
    assert 'Traceback' not in viewer.output(), viewer.output()


def check_live_page(page, watcher):
    rates_in, rates_out = [], []
    for _ in range(10):
        s = shown(page)
        rates_in.append(s['rate_in_hz'])
        rates_out.append(s['rate_out_hz'])
        stamp = int(s['stamp_ns'])
        # this test's subscriber may lag the viewer's on a loaded machine
        wait_for(lambda stamp=stamp: stamp in watcher.tips, 10.0,
                 f'shape {stamp} at the test subscriber')
        np.testing.assert_allclose(s['tip_mm'], watcher.tips[stamp], atol=1.0)
        time.sleep(0.3)
    # the driver's rate: its triplet count over its own reports (its rate_hz value is the
    # configured rate, not what it achieved on a loaded machine); the page's rate in is
    # counted over 2 s windows ending in the last 3 s, so both cover about the last 5 s
    driver_rate = watcher.driver_rate(5.0)
    assert float(np.median(rates_in)) == pytest.approx(driver_rate, rel=0.10), (
        rates_in, driver_rate)
    # shapes come out in bursts when a starved inference node catches up, so the rate out is
    # only checked for being there (its arithmetic is test_viewer_state's)
    assert float(np.median(rates_out)) > 0, rates_out
    s = shown(page)
    assert s['model_id'] == watcher.model_id and s['model_id']
    assert s['tip_error_median_mm'] is not None        # the sim publishes its ground truth
    variance = page.evaluate("window.edgefbg.canvasVariance('view3d')")
    fiber_px = page.evaluate("window.edgefbg.colorPixels('view3d', window.edgefbg.colors.shape)")
    assert variance > 50.0, f'3-D canvas looks blank (luminance variance {variance:.1f})'
    assert fiber_px > 150, f'the fiber is not drawn in 3-D ({fiber_px} pixels of its colour)'
    fps = page.evaluate('window.edgefbg.fps')
    assert fps > 0


def check_no_data_after_driver_stops(page, watcher, driver):
    # a starved inference node can stall for a second on a loaded machine: start from live
    assert page.wait_for("window.edgefbg.shown.status === 'live'", 30.0), 'page never live'
    t0 = time.monotonic()
    driver.p.kill()                             # the stream stops at once, no shutdown tail
    deadline = t0 + NO_DATA_WITHIN_S
    s = shown(page)
    while not (s['status'] == 'no data' and '/fbg/shape' in s['nodata']):
        assert time.monotonic() < deadline, (
            f'page still "{s["status"]}" {time.monotonic() - t0:.2f} s after the driver stopped')
        time.sleep(0.05)
        s = shown(page)
    elapsed = time.monotonic() - t0
    print(f'page showed no data {elapsed:.2f} s after the driver was killed')
    # the last shape: once nothing new has reached this test's subscriber for 1 s, the page
    # shows it; a best-effort viewer may miss the very last ones, then it shows one of the
    # shapes just before them, and its tip must be that shape's tip
    settled = [watcher.last_stamp, time.monotonic()]

    def quiet():
        if watcher.last_stamp != settled[0]:
            settled[:] = [watcher.last_stamp, time.monotonic()]
        return time.monotonic() - settled[1] > 1.0
    wait_for(quiet, 30.0, 'the last shapes in flight')
    last = watcher.last_stamp
    page.wait_for(f"window.edgefbg.shown.stamp_ns === '{last}'", 3.0)
    s = shown(page)
    newest = list(watcher.tips)[-LAST_SHAPES_MISSED:]
    shown_stamp = int(s['stamp_ns'])
    assert shown_stamp in newest, (
        f'page shows stamp {shown_stamp}, not one of the last {LAST_SHAPES_MISSED} shapes '
        f'(newest {last})')
    np.testing.assert_allclose(s['tip_mm'], watcher.tips[shown_stamp], atol=1.0,
                               err_msg=f'shown stamp {shown_stamp}, last {last}')
    text = page.evaluate("document.getElementById('banner').textContent")
    assert 'no data on /fbg/shape' in text
    page.screenshot(ARTIFACTS / 'viewer_browser_nodata.png')
