"""Bag-write throughput: 1 kHz of 3x125 spectra plus mocap, shapes and paths.

Serialises one message per topic up front (the recorder writes raw bytes it received), then
times BagWriter.write + close for each compression and prints messages/s and the margin over
the 1 kHz spectra workload (spectra + markers + shape + path = 4 kmsg/s).

    .venv/bin/python benchmarks/bench_bag_write.py [--seconds 20] [--rate 1000]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_PATH,
    TOPIC_SHAPE,
    TOPIC_SPECTRA,
    TYPE_MOCAP,
    TYPE_PATH,
    TYPE_SHAPE,
    TYPE_SPECTRA,
)
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import read_messages
from edgefbg_ros.data.bag.writer import BagWriter


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--seconds', type=float, default=20.0, help='simulated recording length')
    ap.add_argument('--rate', type=float, default=1000.0, help='spectra rate (Hz)')
    args = ap.parse_args()
    rng = np.random.default_rng(0)
    n = int(args.seconds * args.rate)
    spectra = [m.spectra_to_cdr(rng.uniform(0, 6e4, (3, 125)), i) for i in range(64)]
    pts = rng.normal(0, 0.1, (21, 3))
    pose, path = m.points_to_posearray_cdr(pts, 0), m.points_to_path_cdr(pts, 0)
    topics = [(TOPIC_SPECTRA, TYPE_SPECTRA), (TOPIC_MOCAP, TYPE_MOCAP),
              (TOPIC_SHAPE, TYPE_SHAPE), (TOPIC_PATH, TYPE_PATH)]
    step = int(1e9 / args.rate)
    print(f'{n} samples at {args.rate:g} Hz = {4 * n} messages '
          f'({len(spectra[0])} B spectra, {len(pose)} B poses, {len(path)} B path)')
    for comp in ('none', 'lz4', 'zstd'):
        with tempfile.TemporaryDirectory() as tmp:
            bag = Path(tmp) / 'bench'
            t0 = time.perf_counter()
            with BagWriter(bag, compression=comp, max_bag_bytes=64 * 2**20) as w:
                for name, ty in topics:
                    w.add_topic(name, ty)
                for i in range(n):
                    t = 1_700_000_000_000_000_000 + i * step
                    w.write(TOPIC_SPECTRA, spectra[i % 64], t)
                    w.write(TOPIC_MOCAP, pose, t)
                    w.write(TOPIC_SHAPE, pose, t + 1000)
                    w.write(TOPIC_PATH, path, t + 1000)
            dt = time.perf_counter() - t0
            size = sum(p.stat().st_size for p in bag.glob('*.mcap'))
            t1 = time.perf_counter()
            count = sum(1 for _ in read_messages(bag))
            dr = time.perf_counter() - t1
            assert count == 4 * n, (count, 4 * n)
            rate = 4 * n / dt
            print(f'{comp:>5}: write {rate:9.0f} msg/s ({rate / (4 * args.rate):5.1f}x the '
                  f'{args.rate:g} Hz workload), {size / 2**20:6.1f} MiB in '
                  f'{len(list(bag.glob("*.mcap")))} file(s); read {count / dr:9.0f} msg/s')


if __name__ == '__main__':
    main()
