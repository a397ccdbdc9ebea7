"""Record a live session: ``player`` (a calibration bag) → ``infer`` (a model) → ``recorder``.

This is how the ``live_*`` bags beside this file were made (bags/README.md has the exact
commands). The three console scripts run as separate processes, as they would on a robot;
this script only waits on the ROS graph (the recorder subscribed to the shapes, the player's
subscribers matched) and on counts (a shape for every spectrum, then the recorder's
diagnostics saying it wrote them), and stops the recorder with SIGINT so it closes the bag.

    .venv/bin/python bags/record_live.py CALIB_BAG -o OUT_BAG [--model models/edgefbg_siamese.onnx]
"""

from __future__ import annotations

import argparse
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from edgefbg_ros.contract import SHIPPED_MODEL

BIN = Path(sys.prefix) / 'bin'


def _wait(cond, timeout: float, what: str, spin=None, procs=()) -> None:
    deadline = time.monotonic() + timeout
    while not cond():
        for p in procs:
            if p.poll() is not None:
                sys.exit(f'{Path(p.args[0]).name} exited ({p.returncode}) while waiting for '
                         f'{what}')
        if time.monotonic() > deadline:
            sys.exit(f'timed out after {timeout} s waiting for {what}')
        if spin:
            spin()
        else:
            time.sleep(0.02)


def main(argv=None) -> int:
    """Run the pipeline once over ``CALIB_BAG`` and leave the recorded bag in ``-o``."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('calib', help='calibration bag with /fbg/spectra, /fbg/wavelengths, '
                    '/mocap/markers')
    ap.add_argument('-o', '--output', required=True, help='bag directory to record')
    ap.add_argument('--model', default=SHIPPED_MODEL)
    ap.add_argument('--rate', type=float, default=1.0, help='player rate factor')
    args = ap.parse_args(argv)
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(101 + os.getpid() % 100))

    import rclpy
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray
    from rclpy.node import Node
    from rclpy.qos import QoSProfile

    from edgefbg_ros.data.bag.reader import bag_topics
    from edgefbg_ros.runtime.onnx_model import ShapeModel

    n = bag_topics(args.calib)['/fbg/spectra'].message_count
    live = ['/fbg/shape', '/fbg/path'] + (['/fbg/tip'] if ShapeModel(args.model).has_sigma
                                          else [])
    rclpy.init()
    node = Node('live_monitor')
    shapes, written = [], {}

    def on_diag(msg) -> None:
        for s in msg.status:
            if s.name == 'recorder':
                written.update({kv.key: kv.value for kv in s.values})

    node.create_subscription(PoseArray, '/fbg/shape', shapes.append, QoSProfile(depth=1000),
                             raw=True)
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)

    def spin() -> None:
        rclpy.spin_once(node, timeout_sec=0.02)

    def ros(script: str, *params: str) -> subprocess.Popen:
        cmd = [str(BIN / script), '--ros-args']
        for p in params:
            cmd += ['-p', p]
        return subprocess.Popen(cmd)

    def recording(topic: str) -> bool:
        return any(i.node_name == 'recorder' for i in node.get_subscriptions_info_by_topic(topic))

    recorder = ros('recorder', f'output:={args.output}', 'diagnostics_period:=0.2')
    infer = ros('infer', f'model_path:={args.model}', 'max_pending:=2000', 'latency_budget_ms:=0',
                'qos_overrides./fbg/spectra.subscription.reliability:=reliable',
                'qos_overrides./fbg/spectra.subscription.depth:=100')
    try:
        _wait(lambda: all(recording(t) for t in live), 60,
              f'the recorder to subscribe to {", ".join(live)}', spin, (recorder, infer))
        player = ros('player', f'bag:={args.calib}', f'rate:={args.rate}',
                     "topics:=['/fbg/spectra', '/fbg/wavelengths', '/mocap/markers']",
                     "wait_for_topics:=['/fbg/spectra:=2', '/fbg/wavelengths:=2', "
                     "'/mocap/markers:=1']")
        _wait(lambda: player.poll() is not None, 600, 'the player to finish', spin)
        if player.returncode:
            sys.exit(f'player failed ({player.returncode})')
        _wait(lambda: len(shapes) >= n, 60, f'{n} shapes', spin, (infer,))
        _wait(lambda: all(written.get(f'{t} messages') == str(n) for t in live), 60,
              f'the recorder to write {n} messages of {", ".join(live)}', spin, (recorder,))
    finally:
        for proc in (recorder, infer):
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
        rc = recorder.wait(60)
        infer.wait(60)
        node.destroy_node()
        rclpy.try_shutdown()
    print(f'recorded {n} spectra and {len(shapes)} shapes into {args.output}')
    return rc


if __name__ == '__main__':
    sys.exit(main())
