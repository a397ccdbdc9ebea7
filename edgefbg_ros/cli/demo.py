"""``edgefbg demo``: the sim driver and the inference node live in one process.

The digital twin (``sim`` backend) publishes spectra triplets and its ground-truth markers;
the inference node turns each triplet into a shape with the shipped model; a monitor node in
the same process prints rate, latency (stamp -> shape received), the tip
position and the tip error against the twin's ``/mocap/markers`` (paired by stamp, which the
driver gives both). At the end it writes ``OUT/bag`` (a rosbag2 MCAP bag of every topic of the
session, through DATA's BagWriter), ``OUT/last_shape.png`` (the last shape against the ground
truth, in mm) and ``OUT/summary.json``.

Each node spins its own SingleThreadedExecutor on its own thread: rclpy's
MultiThreadedExecutor rebuilds one wait set for all entities and dispatches through futures,
which costs more than the work here (the measurement is in benchmarks/README.md).

Without a shipped model (``models/edgefbg_siamese.onnx``) the demo warns and uses the
untrained linear stand-in of :mod:`edgefbg_ros.runtime.dummy`; its shapes are not predictions.
"""

from __future__ import annotations

import json
import shutil
import sys
import threading
import time
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import (
    SHIPPED_MODEL,
    TOPIC_MOCAP,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_TYPES,
    TOPIC_WAVELENGTHS,
)
from edgefbg_ros.data.bag.messages import posearray_cdr_to_points
from edgefbg_ros.data.bag.qos import QOS_RELIABLE, QOS_TRANSIENT_LOCAL
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.nodes.common import WAVELENGTHS_QOS, find_share_file
from edgefbg_ros.nodes.driver import DriverConfig, DriverNode
from edgefbg_ros.nodes.infer import InferConfig, InferNode
from edgefbg_ros.runtime.dummy import build_dummy_model
from edgefbg_ros.runtime.health import InferHealth
from edgefbg_ros.runtime.stats import LatencyStats, RateMeter
from edgefbg_ros.viewer.process import ViewerProcess


def add_parser(subparsers) -> None:
    """Register ``edgefbg demo``."""
    p = subparsers.add_parser('demo', help='live demo: sim driver -> inference node',
                              description=__doc__.splitlines()[0])
    p.add_argument('--seconds', type=float, default=10.0, help='how long to run (default 10)')
    p.add_argument('-o', '--out', default='runs/demo', help='output directory (bag, PNG)')
    p.add_argument('--model', default='', help='ONNX model (default: the shipped one)')
    p.add_argument('--preset', default='paper', help='twin preset: ideal, paper, harsh')
    p.add_argument('--seed', type=int, default=0, help='twin seed')
    p.add_argument('--rate', type=float, default=100.0, help='spectra per second')
    p.add_argument('--policy', default='batch', choices=('batch', 'latest'),
                   help='overload policy of the inference node')
    p.add_argument('--view', action='store_true',
                   help='also run the viewer (its own process) and print the URL of the page')
    p.add_argument('--port', type=int, default=8765, help='--view: port of the page (0 = any)')
    p.set_defaults(func=run)


def resolve_model(requested: str, out: Path) -> tuple[Path, bool]:
    """The model to run and whether it is the untrained stand-in."""
    if requested:
        return Path(requested), False
    shipped = find_share_file(SHIPPED_MODEL)
    if shipped.is_file():
        return shipped, False
    print(f'edgefbg demo: WARNING: no trained model at {SHIPPED_MODEL}; using an UNTRAINED '
          'linear stand-in (shapes are not predictions, tip errors are meaningless)',
          file=sys.stderr)
    return build_dummy_model(out / 'dummy_model.onnx'), True


def _message_classes() -> dict:
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from nav_msgs.msg import Path as PathMsg
    from sensor_msgs.msg import Image
    from std_msgs.msg import Float32MultiArray
    classes = {c.__module__.split('.')[0] + '/msg/' + c.__name__: c
               for c in (DiagnosticArray, PoseArray, PathMsg, Image, Float32MultiArray)}
    return {topic: classes[msgtype] for topic, msgtype in TOPIC_TYPES.items()}


def _monitor_class():
    from rclpy.node import Node
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    class Monitor(Node):
        """Records every topic raw and pairs shapes with mocap frames by stamp."""

        def __init__(self, context) -> None:
            super().__init__('demo_monitor', context=context, use_global_arguments=False)
            self.messages: list[tuple[str, bytes, int]] = []
            self.latency = LatencyStats(size=5000)
            self.rate = RateMeter()
            self.mocap: dict[int, np.ndarray] = {}
            self.tip_errors_mm: list[float] = []
            self.last: tuple[np.ndarray, np.ndarray] | None = None
            self.last_tip = np.full(3, np.nan)
            self.shapes = 0
            reliable = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
            self.subs = {}
            for topic, cls in _message_classes().items():
                qos = WAVELENGTHS_QOS if topic == TOPIC_WAVELENGTHS else reliable
                self.subs[topic] = self.create_subscription(
                    cls, topic, lambda raw, t=topic: self._on(t, raw), qos,
                    raw=True)

        def _on(self, topic: str, raw: bytes) -> None:
            now = time.time_ns()
            self.messages.append((topic, raw, now))
            if topic == TOPIC_MOCAP:
                pts, stamp = posearray_cdr_to_points(raw)
                self.mocap[stamp] = pts
                if len(self.mocap) > 2000:
                    self.mocap.pop(next(iter(self.mocap)))
            elif topic == TOPIC_SHAPE:
                pts, stamp = posearray_cdr_to_points(raw)
                self.shapes += 1
                self.rate.tick()
                self.latency.add((now - stamp) * 1e-9)
                self.last_tip = pts[-1]
                truth = self.mocap.get(stamp)
                if truth is not None:
                    self.last = (pts, truth)
                    if np.isfinite(truth[-1]).all():
                        self.tip_errors_mm.append(1e3 * float(np.linalg.norm(pts[-1] - truth[-1])))

        def connected(self) -> bool:
            return all(s.get_publisher_count() > 0
                       for t, s in self.subs.items() if t in (TOPIC_SHAPE, TOPIC_PATH))

    return Monitor


def write_bag(path: Path, messages: list[tuple[str, bytes, int]]) -> Path:
    """The session as a rosbag2 MCAP bag (DATA's BagWriter), in log-time order.

    A previous demo bag at ``path`` (only ``*.mcap`` and ``metadata.yaml``) is replaced.
    """
    if path.is_dir() and all(p.suffix == '.mcap' or p.name == 'metadata.yaml'
                             for p in path.iterdir()):
        shutil.rmtree(path)
    with BagWriter(path, custom_data={'source': 'edgefbg demo'}) as bag:
        for topic in TOPIC_TYPES:
            if any(t == topic for t, _, _ in messages):
                bag.add_topic(topic, TOPIC_TYPES[topic], QOS_TRANSIENT_LOCAL
                              if topic == TOPIC_WAVELENGTHS else QOS_RELIABLE)
        for topic, raw, t in sorted(messages, key=lambda m: m[2]):
            bag.write(topic, raw, t)
    return path


def plot_last_shape(path: Path, pred: np.ndarray, truth: np.ndarray, title: str) -> Path:
    """XY, XZ and YZ projections of the last shape against the ground truth, in mm."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    p, t = 1e3 * pred, 1e3 * truth
    fig, axes = plt.subplots(1, 3, figsize=(13, 4.2))
    for ax, (i, j, name) in zip(axes, [(0, 1, 'XY'), (0, 2, 'XZ'), (1, 2, 'YZ')]):
        ax.plot(t[:, i], t[:, j], 'o-', color='0.3', ms=4, label='mocap (twin truth)')
        ax.plot(p[:, i], p[:, j], 's--', color='C3', ms=3, label='inferred')
        ax.set_xlabel(f'{"xyz"[i]} (mm)')
        ax.set_ylabel(f'{"xyz"[j]} (mm)')
        ax.set_title(name)
        ax.set_aspect('equal', adjustable='datalim')
        ax.grid(alpha=0.3)
    axes[0].legend(loc='best', fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _line(elapsed: float, driver, health: InferHealth, mon) -> str:
    lat = mon.latency.summary_ms()
    counts = health.counts()
    err = mon.tip_errors_mm
    tip = 1e3 * mon.last_tip
    err_text = (f'tip error {err[-1]:5.1f} mm (median {np.median(err):5.1f})' if err
                else 'tip error  n/a')
    return (f'{elapsed:5.1f} s | {driver.acquisition.rate.rate():5.0f} Hz in '
            f'{mon.rate.rate():5.0f} Hz out | latency p50 {lat["p50"]:5.2f} ms '
            f'p99 {lat["p99"]:5.2f} ms | tip [{tip[0]:6.1f} {tip[1]:6.1f} {tip[2]:6.1f}] mm | '
            f'{err_text} | rejected {counts.rejected} dropped {counts.dropped}')


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.02)
    return cond()


def _drain(executors: list, health: InferHealth, mon, sent: int, *, timeout_s: float = 30.0,
           quiet_s: float = 2.0) -> None:
    """Stop the executors of (monitor, inference, driver) once what was sent has gone through.

    Spectra travel best effort (sensor-data QoS), so on a loaded machine some never reach
    the inference node: it is done once every triplet is accounted for, or once it has
    handled all it received and nothing new has come for ``quiet_s``. Each executor stops
    only after the one upstream, so no shape is left half-way.
    """
    mon_ex, infer_ex, driver_ex = executors
    deadline = time.monotonic() + timeout_s
    last, moved = -1, time.monotonic()
    while time.monotonic() < deadline:
        counts = health.counts()
        if counts.received != last:
            last, moved = counts.received, time.monotonic()
        if counts.idle and mon.shapes >= counts.published and (
                counts.received >= sent or time.monotonic() - moved > quiet_s):
            break
        time.sleep(0.02)
    driver_ex.shutdown()
    infer_ex.shutdown()
    _wait(lambda: health.counts().idle, max(1.0, deadline - time.monotonic()))
    _wait(lambda: mon.shapes >= health.counts().published,
          max(1.0, deadline - time.monotonic()))
    mon_ex.shutdown()


def run(args) -> int:
    """Run the demo; 0 when shapes came out for the session."""
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    model_path, dummy = resolve_model(args.model, out)
    viewer = None
    ctx = rclpy.Context()
    rclpy.init(args=[], context=ctx)
    nodes = []
    try:
        nodes.append(mon := _monitor_class()(ctx))
        try:
            nodes.append(infer := InferNode(context=ctx, use_global_arguments=False,
                                            config=InferConfig(model_path=str(model_path),
                                                               overload_policy=args.policy)))
            nodes.append(driver := DriverNode(
                context=ctx, use_global_arguments=False,
                config=DriverConfig(backend='sim', preset=args.preset, seed=args.seed,
                                    rate_hz=args.rate, autostart=False)))
            driver.bring_up(activate=False)     # activated once the subscribers have matched
        except ValueError as exc:  # a refused model, preset or rate: bad input, exit 2
            print(f'edgefbg demo: error: {exc}', file=sys.stderr)
            return 2
        executors = []
        for n in nodes:
            ex = SingleThreadedExecutor(context=ctx)
            ex.add_node(n)
            executors.append(ex)
            threading.Thread(target=ex.spin, name=f'spin-{n.get_name()}', daemon=True).start()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and not (
                mon.connected() and driver.pub_spectra.get_subscription_count() >= 2):
            time.sleep(0.02)
        print(f'edgefbg demo: model {infer.model.model_id}{" (DUMMY)" if dummy else ""}, '
              f'twin preset {args.preset}, {args.rate:g} Hz, {args.seconds:g} s')
        if args.view:
            viewer = ViewerProcess(f'port:={args.port}')
            try:
                url = viewer.start()
            except RuntimeError as exc:  # e.g. the port is taken: a bad --port
                print(f'edgefbg demo: error: {exc}', file=sys.stderr)
                return 2
            print(f'edgefbg demo: live view on {url} (open it in a browser)', flush=True)
        driver.trigger_activate()
        t0 = time.monotonic()
        for k in range(1, int(np.ceil(args.seconds)) + 1):
            time.sleep(max(0.0, t0 + min(k, args.seconds) - time.monotonic()))
            print(_line(time.monotonic() - t0, driver, infer.health, mon), flush=True)
        driver.trigger_deactivate()
        sent = driver.counts()['triplets']
        _drain(executors, infer.health, mon, sent)
        summary = _finish(out, args, mon, infer, driver, sent, model_path, dummy)
    finally:
        if viewer is not None:
            viewer.stop()
        for n in reversed(nodes):
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
    print(json.dumps(summary, indent=1))
    return 0 if summary['shapes'] > 0 else 1


def _finish(out: Path, args, mon, infer, driver, sent: int, model_path: Path,
            dummy: bool) -> dict:
    bag = write_bag(out / 'bag', mon.messages)
    png = None
    if mon.last is not None:
        label = 'UNTRAINED DUMMY MODEL' if dummy else infer.model.model_id
        png = plot_last_shape(out / 'last_shape.png', *mon.last,
                              f'edgefbg demo: last shape vs twin ground truth ({label})')
    err = np.asarray(mon.tip_errors_mm)
    lat = mon.latency.summary_ms()
    counts = infer.health.counts()
    summary = {
        'seconds': args.seconds, 'preset': args.preset, 'rate_hz': args.rate,
        'model': str(model_path), 'model_id': infer.model.model_id, 'dummy_model': dummy,
        'triplets_sent': sent, 'received': counts.received,
        'lost_in_transport': sent - counts.received, 'published': counts.published,
        'shapes': mon.shapes, 'rejected': counts.rejected,
        'dropped': counts.dropped, 'model_call_failed': counts.model_failed,
        'latency_ms': lat,
        'tip_error_mm': ({'median': float(np.median(err)), 'p95': float(np.percentile(err, 95)),
                          'n': int(err.size)} if err.size else None),
        'bag': str(bag), 'png': str(png) if png else None,
    }
    (out / 'summary.json').write_text(json.dumps(summary, indent=1))
    return summary

