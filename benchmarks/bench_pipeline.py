"""Pipeline latency benchmark: driver (replay) -> infer -> a separate subscriber process.

    .venv/bin/python benchmarks/bench_pipeline.py                 # 100/200/500/1000 Hz, 30 s
    .venv/bin/python benchmarks/bench_pipeline.py --seconds 5     # shorter
    .venv/bin/python benchmarks/bench_pipeline.py --policy latest --rates 1000
    .venv/bin/python benchmarks/bench_pipeline.py --rates 200 --param inline:=false  # A/B
    .venv/bin/python benchmarks/bench_pipeline.py --rates 1000 --model dummy         # plumbing
    .venv/bin/python benchmarks/bench_pipeline.py --rates 100 200 --viewer  # + viewer, a browser
    .venv/bin/python benchmarks/bench_pipeline.py --rates 500 1000 --param latency_budget_ms:=0

Three processes per rate: the ``driver`` console script replaying a fixed set (``loop:=false``,
exactly rate x seconds triplets, started once infer and this script subscribe), the ``infer``
console script (fresh per rate so its statistics cover only that rate), and this script as
the subscriber. Latency = subscriber receive time - header.stamp (the driver stamps at send
time; one clock, one machine). The raw model call p50/p99 and the node's own processing time
(message received -> shape published) come from the infer node's /diagnostics in the same
run. ``cores infer/driver/sub`` is each process's CPU time over the run's wall time: with a
near-free model (``edgefbg_ros.runtime.dummy``) it is what the ROS plumbing alone costs.
``lost`` (frames missing from the stamps infer received), ``dropped (budget)`` and ``over
budget`` come from infer's /diagnostics; the node's ``latency_budget_ms`` (default 50 ms;
``--param latency_budget_ms:=0`` turns it off) bounds latency under overload by dropping.
Prints a table and writes JSON.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import struct
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from edgefbg_ros.contract import (
    POINTS,
    SHIPPED_MODEL,
    TOPIC_DIAGNOSTICS,
    TOPIC_SHAPE,
    wavelength_grid,
)
from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.nodes.common import take_pending
from edgefbg_ros.nodes.diagnostics import status_values
from edgefbg_ros.runtime.dummy import build_dummy_model
from edgefbg_ros.sim.simulate import simulate_dataset
from edgefbg_ros.viewer.process import ViewerProcess

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / 'test'))   # the headless-Chromium driver lives with the tests
from helpers_browser import HeadlessPage  # noqa: E402

SHIPPED = REPO / SHIPPED_MODEL
RELIABILITY = {'reliable': ReliabilityPolicy.RELIABLE,
               'best_effort': ReliabilityPolicy.BEST_EFFORT}


def fixed_set(n: int, distinct: int = 200, seed: int = 0) -> dict:
    """``n`` triplets tiled from ``distinct`` consecutive ones of a twin recording (``paper``).

    The sensor's own spectra, so that the shipped model's shapes pass the node's plausibility
    gate (docs/design.md §4) and the run times the path a real fiber's frames take.
    """
    twin = simulate_dataset('paper', sessions=1, seconds=distinct / 100.0, seed=seed)
    spectra = np.asarray(twin['spectra'][:distinct], np.float32)
    spectra = spectra[np.arange(n) % len(spectra)]
    points = np.zeros((n, POINTS, 3), np.float32)
    points[..., 0] = np.linspace(0.0, 0.3, POINTS)
    return {'spectra': spectra, 'wavelengths': wavelength_grid(), 'points': points,
            'stamp_ns': (np.arange(n) * 1_000_000).astype(np.int64),
            'session': np.zeros(n, np.int32), 'setup': np.zeros(n, np.int32),
            'meta': json.dumps({'source': 'benchmarks/bench_pipeline.fixed_set', 'seed': seed})}


class Subscriber(Node):
    """Receives shapes raw (stamp read from the CDR header) and the infer diagnostics."""

    def __init__(self, context, reliability: str = 'reliable') -> None:
        super().__init__('bench_subscriber', context=context, use_global_arguments=False)
        q = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        shape_q = QoSProfile(depth=1000, reliability=RELIABILITY[reliability])
        self.lat: list[int] = []
        self.diag: dict[str, str] = {}
        self.sub = self.create_subscription(PoseArray, TOPIC_SHAPE, self._on_shape, shape_q,
                                            raw=True)
        self.create_subscription(DiagnosticArray, TOPIC_DIAGNOSTICS, self._on_diag, q)

    def _on_shape(self, raw: bytes) -> None:
        self._record(raw)
        for pending in take_pending(self.sub, 256):
            self._record(pending)

    def _record(self, raw: bytes) -> None:
        now = time.time_ns()
        sec, nsec = struct.unpack_from('<iI', raw, 4)
        self.lat.append(now - (sec * 1_000_000_000 + nsec))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            if 'shape inference' in st.name:
                self.diag = status_values(st)


class ViewerAttachment:
    """``--viewer``: the viewer process and one headless Chromium on its page, for all rates.

    A thread samples the page (``window.edgefbg``: draws and updates per second) while it
    shows live data; ``stats()`` after each rate gives their medians and the CPU (cores) the
    viewer and the browser's process tree used since the previous call.
    """

    def __init__(self, viewer_nice: int = 10, browser_nice: int = 0,
                 params: tuple[str, ...] = ()) -> None:
        self.viewer = ViewerProcess('port:=0', f'nice:={viewer_nice}', *params)
        self.url = self.viewer.start()
        self.page = HeadlessPage(nice=browser_nice).__enter__()
        self.page.open(self.url)
        self.page.wait_for('window.edgefbg && window.edgefbg.connected', 60.0)
        self.samples: list[tuple[float, float, float]] = []
        self.statuses: dict[str, int] = {}
        self.errors: list[str] = []
        self._stop = threading.Event()
        self._mark = self._cpu()
        self._thread = threading.Thread(target=self._sample, daemon=True)
        self._thread.start()

    def _sample(self) -> None:
        while not self._stop.wait(0.5):
            try:
                s = self.page.evaluate('[window.edgefbg.status, window.edgefbg.fps, '
                                       'window.edgefbg.msg_hz, window.edgefbg.draw_ms]')
            except Exception as exc:  # noqa: BLE001 - reported in stats(), sampling goes on
                self.errors.append(f'{type(exc).__name__}: {exc}')
                continue
            self.statuses[s[0]] = self.statuses.get(s[0], 0) + 1
            if s[0] in ('live', 'rejecting'):
                self.samples.append((s[1], s[2], s[3]))

    def _cpu(self) -> tuple[float, float, float]:
        browser = 0.0
        for stat in Path('/proc').glob('[0-9]*/stat'):
            try:
                fields = stat.read_text().rsplit(')', 1)[1].split()
            except OSError:
                continue
            if int(fields[3]) == self.page.pid:         # session id: the browser's tree
                browser += (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')
        return time.monotonic(), cpu_seconds(self.viewer.proc.pid), browser

    def stats(self) -> dict:
        now = self._cpu()
        wall = now[0] - self._mark[0]
        fps, hz, draw_ms = (np.median(np.asarray(self.samples), axis=0) if self.samples
                            else (float('nan'),) * 3)
        row = {'page_fps': float(fps), 'page_updates_hz': float(hz),
               'page_draw_ms': float(draw_ms),
               'page_samples': len(self.samples), 'page_statuses': self.statuses,
               'page_errors': self.errors[-3:],
               'viewer_cores': round((now[1] - self._mark[1]) / wall, 3),
               'browser_cores': round((now[2] - self._mark[2]) / wall, 3)}
        self._mark, self.samples, self.statuses, self.errors = now, [], {}, []
        return row

    def close(self) -> None:
        self._stop.set()
        self._thread.join(5)
        self.page.close()
        self.viewer.stop()


def cpu_seconds(pid: int | None = None) -> float:
    """User + system CPU time of a process so far (Linux ``/proc``; this process by default)."""
    if pid is None:
        t = os.times()
        return t.user + t.system
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def exe(name: str) -> str:
    return str(Path(sys.executable).with_name(name))


def run_rate(rate: float, seconds: float, model: Path, policy: str, tmp: Path,
             ctx, sub: Subscriber, depth: int = 0, params: tuple[str, ...] = ()) -> dict:
    n = int(round(rate * seconds))
    data = save_dataset(tmp / f'set_{int(rate)}.npz', fixed_set(n))
    sub.lat.clear()
    sub.diag = {}
    env = dict(os.environ)
    extra = (['-p', f'qos_overrides./fbg/spectra.subscription.depth:={depth}'] if depth else [])
    infer = subprocess.Popen([exe('infer'), '--ros-args', '-p', f'model_path:={model}',
                              '-p', f'overload_policy:={policy}', '-p', 'diagnostics_period:=0.5',
                              *extra, *(a for p in params for a in ('-p', p)),
                              '--log-level', 'warn'], env=env)
    driver = None
    try:
        deadline = time.monotonic() + 60
        while sub.sub.get_publisher_count() < 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        driver = subprocess.Popen([exe('driver'), '--ros-args', '-p', 'backend:=replay',
                                   '-p', f'source:={data}', '-p', f'replay_rate_hz:={rate}',
                                   '-p', 'loop:=false', '-p', 'publish_mocap:=false',
                                   '-p', 'wait_for_subscribers:=1', '--log-level', 'warn'],
                                  env=env)
        def cpu() -> dict[str, float]:
            return {'infer': cpu_seconds(infer.pid), 'driver': cpu_seconds(driver.pid),
                    'subscriber': cpu_seconds()}

        cpu0, wall0 = cpu(), time.monotonic()
        deadline = time.monotonic() + seconds + 30
        last_n, last_change = 0, time.monotonic()
        while time.monotonic() < deadline:
            time.sleep(0.1)
            if len(sub.lat) != last_n:
                last_n, last_change = len(sub.lat), time.monotonic()
            if last_n >= n or (last_n and time.monotonic() - last_change > 3.0):
                break
        wall = time.monotonic() - wall0
        cores = {k: (v - cpu0[k]) / wall for k, v in cpu().items()}
        time.sleep(1.2)
        diag = dict(sub.diag)
    finally:
        for p in (driver, infer):
            if p is not None:
                p.terminate()
        for p in (driver, infer):
            if p is not None:
                p.wait(20)
    lat = np.asarray(sub.lat, np.float64) * 1e-6
    model_p50 = float(diag.get('model_call_p50_ms', 'nan'))
    model_p99 = float(diag.get('model_call_p99_ms', 'nan'))
    proc_p99 = float(diag.get('processing_p99_ms', 'nan'))
    p50, p99 = np.percentile(lat, (50, 99)) if lat.size else (np.nan, np.nan)
    return {'rate_hz': rate, 'seconds': seconds, 'sent': n, 'received': int(lat.size),
            'p50_ms': float(p50), 'p99_ms': float(p99),
            'max_ms': float(lat.max()) if lat.size else float('nan'),
            'model_p50_ms': model_p50, 'model_p99_ms': model_p99,
            'node_processing_p50_ms': float(diag.get('processing_p50_ms', 'nan')),
            'node_processing_p99_ms': proc_p99,
            'node_latency_p50_ms': float(diag.get('latency_p50_ms', 'nan')),
            'node_latency_p99_ms': float(diag.get('latency_p99_ms', 'nan')),
            'ratio_e2e_p99_model_p99': float(p99) / model_p99,
            'ratio_node_p99_model_p99': proc_p99 / model_p99,
            'infer_received': int(diag.get('received', -1)),
            'infer_published': int(diag.get('published', -1)),
            'infer_dropped': int(diag.get('dropped', -1)),
            'infer_dropped_budget': int(diag.get('dropped_budget', -1)),
            'infer_budget_misses': int(diag.get('budget_misses', -1)),
            'infer_lost_in_transport': int(diag.get('lost_in_transport', -1)),
            'latency_budget_ms': float(diag.get('latency_budget_ms', 'nan')),
            'infer_rejected': int(diag.get('rejected', -1)),
            'mean_batch': float(diag.get('mean_batch', 'nan')),
            'model_id': diag.get('model_id', ''),
            'cores_used': {k: round(v, 3) for k, v in cores.items()}}


@contextlib.contextmanager
def bench_session(model_arg: str, name: str, subscriber_class):
    """``(model, tmp, context, subscriber)`` of one benchmark run, its subscriber spinning.

    Sets the environment the console scripts need (share directory, localhost discovery, a
    domain of its own), resolves ``model_arg`` ('' = the shipped model, ``dummy`` = the
    untrained linear stand-in), and joins the spinning thread before rclpy shuts down (a
    spinning thread at interpreter exit aborts with std::terminate).
    """
    os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(150 + os.getpid() % 50))
    tmp = Path(tempfile.mkdtemp(prefix=f'{name}_'))
    if model_arg == 'dummy' or not (model_arg or SHIPPED.is_file()):
        model = build_dummy_model(tmp / 'dummy.onnx')
        print(f'WARNING: {name} runs the untrained linear stand-in, not the shipped model',
              file=sys.stderr)
    else:
        model = Path(model_arg or SHIPPED)
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    sub = subscriber_class(ctx)
    ex = SingleThreadedExecutor(context=ctx)
    ex.add_node(sub)
    spinner = threading.Thread(target=ex.spin, daemon=True)
    spinner.start()
    try:
        yield model, tmp, ctx, sub
    finally:
        ex.shutdown()
        spinner.join(5.0)
        sub.destroy_node()
        rclpy.try_shutdown(context=ctx)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rates', type=float, nargs='+', default=[100, 200, 500, 1000])
    ap.add_argument('--seconds', type=float, default=30.0)
    ap.add_argument('--policy', default='batch', choices=('batch', 'latest'))
    ap.add_argument('--model', default='',
                    help="ONNX model; 'dummy' = the near-free linear stand-in (default: shipped)")
    ap.add_argument('--depth', type=int, default=0,
                    help='override the depth of infer\'s /fbg/spectra subscription (0 = default)')
    ap.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                    help='infer parameter, repeatable (e.g. inline:=false, intra_op_threads:=2)')
    ap.add_argument('--viewer', action='store_true',
                    help='attach the viewer and one headless Chromium on its page')
    ap.add_argument('--viewer-nice', type=int, default=10,
                    help="the viewer's niceness (its parameter nice; default 10, as shipped)")
    ap.add_argument('--browser-nice', type=int, default=0,
                    help='niceness of the headless browser (default 0: a user\'s browser)')
    ap.add_argument('--viewer-param', action='append', default=[], metavar='NAME:=VALUE',
                    help='viewer parameter, repeatable (e.g. send_hz:=32)')
    ap.add_argument('--sub-qos', default='reliable', choices=tuple(RELIABILITY),
                    help="this script's /fbg/shape subscription (default reliable)")
    ap.add_argument('-o', '--out', default='runs/bench_pipeline.json')
    args = ap.parse_args(argv)
    rows = []
    subscriber = functools.partial(Subscriber, reliability=args.sub_qos)
    with bench_session(args.model, 'bench_pipeline', subscriber) as (model, tmp, ctx, sub):
        # inside the session: the viewer must share its ROS domain (set by bench_session)
        viewer = (ViewerAttachment(args.viewer_nice, args.browser_nice,
                                   tuple(args.viewer_param)) if args.viewer else None)
        try:
            for rate in args.rates:
                row = run_rate(rate, args.seconds, model, args.policy, tmp, ctx, sub,
                               args.depth, tuple(args.param))
                if viewer is not None:
                    row['viewer'] = viewer.stats()
                rows.append(row)
                print(json.dumps(row), flush=True)
        finally:
            if viewer is not None:
                viewer.close()
    print(f'\nmodel {model} ({rows[0]["model_id"] if rows else "?"}), policy {args.policy}, '
          f'spectra depth {args.depth or "default"}, '
          f'infer parameters {" ".join(args.param) or "default"}, '
          f'latency budget {rows[0]["latency_budget_ms"] if rows else "?"} ms, '
          f'{args.seconds:g} s per rate, subscriber {args.sub_qos}, '
          f'{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}')
    head = ('| rate Hz | received/sent | p50 ms | p99 ms | max ms | published p99 ms '
            '| model p50 ms | model p99 ms '
            '| node p99 ms | node p99/model p99 | e2e p99/model p99 | infer got | lost '
            '| dropped (budget) | over budget | mean batch | cores infer/driver/sub |')
    print(head)
    print('|' + '---|' * (head.count('|') - 1))
    for r in rows:
        print(f"| {r['rate_hz']:g} | {r['received']}/{r['sent']} | {r['p50_ms']:.2f} | "
              f"{r['p99_ms']:.2f} | {r['max_ms']:.2f} | {r['node_latency_p99_ms']:.2f} | "
              f"{r['model_p50_ms']:.3f} | "
              f"{r['model_p99_ms']:.3f} | {r['node_processing_p99_ms']:.3f} | "
              f"{r['ratio_node_p99_model_p99']:.2f} | {r['ratio_e2e_p99_model_p99']:.2f} | "
              f"{r['infer_received']} | {r['infer_lost_in_transport']} | "
              f"{r['infer_dropped']} ({r['infer_dropped_budget']}) | "
              f"{r['infer_budget_misses']} | {r['mean_batch']:.2f} | "
              + '/'.join(f'{v:.2f}' for v in r['cores_used'].values()) + ' |')
    for r in rows if viewer is not None else ():
        v = r['viewer']
        print(f"viewer at {r['rate_hz']:g} Hz: page {v['page_fps']:.0f} draws/s "
              f"({v['page_draw_ms']:.1f} ms each), "
              f"{v['page_updates_hz']:.0f} updates/s ({v['page_samples']} samples), "
              f"cores viewer {v['viewer_cores']:.2f}, browser {v['browser_cores']:.2f}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({'model': str(model), 'policy': args.policy, 'rows': rows},
                              indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
