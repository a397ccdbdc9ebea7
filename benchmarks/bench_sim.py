"""Simulator throughput: samples/s of simulate_dataset and per-call cost of LiveTwin.step.

    taskset -c 0 .venv/bin/python benchmarks/bench_sim.py [--preset paper] [--seconds 120]
"""
import argparse
import os
import time

import numpy as np

from edgefbg_ros.sim import simulate_dataset
from edgefbg_ros.sim.live import LiveTwin


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--seconds', type=float, default=120.0)
    ap.add_argument('--sessions', type=int, default=2)
    args = ap.parse_args()
    simulate_dataset(args.preset, sessions=1, seconds=1.0)
    t = time.perf_counter()
    d = simulate_dataset(args.preset, sessions=args.sessions, seconds=args.seconds, seed=1)
    dt = time.perf_counter() - t
    n = len(d['spectra'])
    cores = len(os.sched_getaffinity(0))
    print(f'simulate_dataset[{args.preset}]: {n} samples in {dt:.2f} s = {n / dt:,.0f} samples/s '
          f'({cores} core(s) allowed)')
    live = LiveTwin(args.preset)
    live.step()
    times = []
    for _ in range(3000):
        t = time.perf_counter()
        live.step()
        times.append(time.perf_counter() - t)
    times = np.array(times) * 1e3
    print(f'LiveTwin.step: mean {times.mean():.3f} ms, p99 {np.percentile(times, 99):.3f} ms, '
          f'max {times.max():.3f} ms')


if __name__ == '__main__':
    main()
