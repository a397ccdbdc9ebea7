"""Recorder no-loss check: 1 kHz of /fbg/spectra for 60 s through the real recorder process.

Starts the ``recorder`` console script, publishes ``/fbg/wavelengths`` once and ``/fbg/spectra``
(3x125 float32, reliable keep-last-10 as the driver offers it) at ``--rate`` for ``--seconds``,
waits until DDS acknowledged every message, stops the recorder with SIGINT and reads the bag
back. Prints published / received by the recorder / written to the bag, and which stamps are
missing, if any.

With ``--kill`` the recorder gets SIGKILL instead at the end of publishing; the script then
runs ``edgefbg bag repair`` and prints recovered vs acknowledged (the recorder's last
``/diagnostics`` ``flushed`` count before the kill) vs published.

    .venv/bin/python benchmarks/bench_recorder.py [--seconds 60] [--rate 1000] [--compression zstd]
    .venv/bin/python benchmarks/bench_recorder.py --seconds 20 --kill
"""

import argparse
import os
import re
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.node import Node
from sensor_msgs.msg import Image
from std_msgs.msg import Float32MultiArray

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import TOPIC_SPECTRA, TOPIC_WAVELENGTHS, wavelength_grid
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import read_messages
from edgefbg_ros.nodes.common import SPECTRA_PUB_QOS, WAVELENGTHS_QOS


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=60.0)
    ap.add_argument('--rate', type=float, default=1000.0, help='spectra per second')
    ap.add_argument('--compression', default='zstd', choices=('zstd', 'lz4', 'none'))
    ap.add_argument('--out', help='bag directory (default: a temporary one)')
    ap.add_argument('--kill', action='store_true', help='kill -9 the recorder, then repair')
    args = ap.parse_args()
    os.environ.setdefault('ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST')
    os.environ.setdefault('ROS_DOMAIN_ID', str(1 + os.getpid() % 100))
    tmp = tempfile.TemporaryDirectory()
    out = Path(args.out or Path(tmp.name) / 'bench')
    n = int(args.seconds * args.rate)
    rng = np.random.default_rng(0)
    frames = rng.uniform(500, 6e4, (64, 3, 125)).astype(np.float32)
    t0_ns = 1_700_000_000_000_000_000

    rclpy.init()
    node = Node('bench_publisher')
    pub_wl = node.create_publisher(Float32MultiArray, TOPIC_WAVELENGTHS, WAVELENGTHS_QOS)
    pub = node.create_publisher(Image, TOPIC_SPECTRA, SPECTRA_PUB_QOS)
    pub_wl.publish(m.wavelengths_to_cdr(wavelength_grid()))
    flushed = []

    def on_diag(msg):
        for st in msg.status:
            if st.name == 'recorder':
                flushed.extend(int(kv.value) for kv in st.values if kv.key == 'flushed')
    node.create_subscription(DiagnosticArray, '/diagnostics', on_diag, 100)
    rec = subprocess.Popen(
        [str(Path(sys.prefix) / 'bin' / 'recorder'), '--ros-args', '-p', f'output:={out}',
         '-p', f'compression:={args.compression}', '-p', "topics:=['/fbg/spectra', "
         "'/fbg/wavelengths']"], stderr=subprocess.PIPE, text=True)
    while pub.get_subscription_count() == 0:
        if rec.poll() is not None:
            sys.exit(f'recorder exited: {rec.stderr.read()}')
        time.sleep(0.01)
    payloads = [m.spectra_to_cdr(frames[i % 64], t0_ns + i * 1_000_000) for i in range(n)]
    late = 0
    start = time.monotonic()
    for i, raw in enumerate(payloads):
        wait = start + i / args.rate - time.monotonic()
        if i % 50 == 0:
            rclpy.spin_once(node, timeout_sec=0)
        if wait > 0:
            time.sleep(wait)
        elif wait < -0.01:
            late += 1
        pub.publish(raw)
    took = time.monotonic() - start
    if args.kill:
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0)
        acked = flushed[-1] if flushed else 0
        rec.kill()
        rec.communicate(timeout=30)
        cli(['bag', 'repair', str(out)])
        recovered = list(read_messages(out))
        stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in recovered if r.topic == TOPIC_SPECTRA]
        total = len(recovered)
        prefix = stamps == [t0_ns + i * 1_000_000 for i in range(len(stamps))]
        print(f'published {n} spectra in {took:.2f} s, then kill -9 of the recorder')
        print(f'acknowledged (last diagnostics "flushed") {acked} messages; recovered by repair '
              f'{total} messages = {len(stamps)} spectra, a gap-free prefix: {prefix}; lost '
              f'{n - len(stamps)} spectra that were not flushed yet')
        node.destroy_node()
        rclpy.try_shutdown()
        return 0 if total >= acked and prefix else 1
    acked = pub.wait_for_all_acked(Duration(seconds=30))
    rec.send_signal(signal.SIGINT)
    _, err = rec.communicate(timeout=120)
    match = re.search(r'(\d+) of (\d+) received messages written', err)
    stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(out, [TOPIC_SPECTRA])]
    missing = sorted(set(range(n)) - {(s - t0_ns) // 1_000_000 for s in stamps})
    size = sum(p.stat().st_size for p in out.glob('*.mcap'))
    print(f'published {n} spectra in {took:.2f} s ({n / took:.0f} Hz, {late} more than 10 ms '
          f'late), all acked: {acked}')
    print(f'recorder exit code {rec.returncode}; its count: '
          f'{match.group(0) if match else "no summary line"}')
    print(f'written to the bag: {len(stamps)} /fbg/spectra ({len(set(stamps))} distinct stamps), '
          f'{size / 2**20:.1f} MiB of .mcap ({args.compression}); missing: {len(missing)}'
          + (f' e.g. {missing[:10]}' if missing else ''))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0 if not missing and len(stamps) == n else 1


if __name__ == '__main__':
    sys.exit(main())
