"""Soak benchmark: driver (replay) -> infer -> subscriber for minutes; memory, latency, counts.

    .venv/bin/python benchmarks/bench_soak.py                      # 10 min at 200 Hz
    .venv/bin/python benchmarks/bench_soak.py --seconds 60 --window 10   # a short check

The ``driver`` console script replays exactly ``rate x seconds`` triplets (``loop:=false``,
so what it sent is known exactly; it also reports ``sent`` on /diagnostics) into the ``infer``
console script with its shipped parameters, and this script subscribes to /fbg/shape
(reliable) and /diagnostics. Every ``--window`` seconds it records the resident memory of
both processes (``/proc/PID/status`` VmRSS) and the p50/p99/max latency (receive time -
header stamp) of the shapes received in that window; the first window starts with the first
shape. At the end, once the driver is done and
infer has nothing pending, the counters are reconciled (issue 14):

- ``sent = received + lost_in_transport`` (infer's estimate from stamp gaps; exact when the
  driver's pacer skipped nothing, ``skipped`` says how many periods it gave up);
- ``received = published + rejected + dropped + model_failed``;
- ``published`` = shapes this script received (reliable, so none lost after infer).

Both processes then get SIGINT; their exit codes and whether stderr holds a traceback are
reported. Numbers depend on the machine and its load: the output says both.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from bench_pipeline import Subscriber, bench_session, exe, fixed_set
from diagnostic_msgs.msg import DiagnosticArray

from edgefbg_ros.data.dataset.load import save_dataset
from edgefbg_ros.nodes.diagnostics import status_values


class SoakSubscriber(Subscriber):
    """The pipeline benchmark's subscriber, keeping the driver's diagnostics too."""

    def __init__(self, context) -> None:
        super().__init__(context)
        self.driver_diag: dict[str, str] = {}

    def _on_diag(self, msg: DiagnosticArray) -> None:
        super()._on_diag(msg)
        for st in msg.status:
            if 'spectrometer' in st.name:
                self.driver_diag = status_values(st)


def rss_mb(pid: int) -> float:
    """Resident set size of a process (MB)."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1]) / 1024.0
    return float('nan')


def _percentiles(lat_ns: list[int]) -> dict[str, float]:
    if not lat_ns:
        return {'p50_ms': float('nan'), 'p99_ms': float('nan'), 'max_ms': float('nan')}
    v = np.asarray(lat_ns, np.float64) * 1e-6
    p50, p99 = np.percentile(v, (50, 99))
    return {'p50_ms': float(p50), 'p99_ms': float(p99), 'max_ms': float(v.max())}


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.1)
    return bool(cond())


def _settled(sub: SoakSubscriber) -> bool:
    d, dd = sub.diag, sub.driver_diag
    if not d or dd.get('state') != 'done':
        return False
    accounted = sum(int(d[k]) for k in ('published', 'rejected', 'dropped', 'model_failed'))
    return d['pending'] == '0' and int(d['received']) == accounted and (
        len(sub.lat) >= int(d['published']))


def _stop(proc: subprocess.Popen, log: Path) -> dict:
    proc.send_signal(signal.SIGINT)
    try:
        rc = proc.wait(30)
    except subprocess.TimeoutExpired:
        proc.kill()
        rc = proc.wait()
    text = log.read_text(errors='replace')
    return {'rc': rc, 'traceback': 'Traceback' in text}


def soak(rate: float, seconds: float, window: float, model: Path, tmp: Path,
         sub: SoakSubscriber, params: tuple[str, ...]) -> dict:
    n = int(round(rate * seconds))
    data = save_dataset(tmp / 'soak.npz', fixed_set(n))
    logs = {name: tmp / f'{name}.log' for name in ('infer', 'driver')}
    infer = subprocess.Popen([exe('infer'), '--ros-args', '-p', f'model_path:={model}',
                              *(a for p in params for a in ('-p', p)), '--log-level', 'warn'],
                             stdout=logs['infer'].open('w'), stderr=subprocess.STDOUT)
    driver = None
    windows = []
    try:
        if not _wait(lambda: sub.sub.get_publisher_count() >= 1, 60):
            raise RuntimeError(f'infer did not come up: {logs["infer"].read_text()}')
        driver = subprocess.Popen([exe('driver'), '--ros-args', '-p', 'backend:=replay',
                                   '-p', f'source:={data}', '-p', f'replay_rate_hz:={rate}',
                                   '-p', 'loop:=false', '-p', 'publish_mocap:=false',
                                   '-p', 'wait_for_subscribers:=1',
                                   '-p', 'diagnostics_period:=0.5', '--log-level', 'warn'],
                                  stdout=logs['driver'].open('w'), stderr=subprocess.STDOUT)
        if not _wait(lambda: sub.lat, 120):
            raise RuntimeError(f'no shape came: {logs["driver"].read_text()}')
        t0, start = time.monotonic(), 0
        for k in range(1, int(np.ceil(seconds / window)) + 1):
            time.sleep(max(0.0, t0 + k * window - time.monotonic()))
            end = len(sub.lat)
            windows.append({'t_s': round(time.monotonic() - t0, 1), 'shapes': end - start,
                            'rss_infer_mb': rss_mb(infer.pid),
                            'rss_driver_mb': rss_mb(driver.pid),
                            **_percentiles(sub.lat[start:end])})
            start = end
            print(json.dumps(windows[-1]), flush=True)
        settled = _wait(lambda: _settled(sub), 60)
        d, dd = dict(sub.diag), dict(sub.driver_diag)
    finally:
        exits = {}
        for name, proc in (('driver', driver), ('infer', infer)):
            if proc is not None:
                exits[name] = _stop(proc, logs[name])
    received, lost = int(d['received']), int(d['lost_in_transport'])
    sent = int(dd['sent'])
    return {
        'rate_hz': rate, 'seconds': seconds, 'triplets': n, 'settled': settled,
        'windows': windows,
        'rss_growth_infer_mb': windows[-1]['rss_infer_mb'] - windows[0]['rss_infer_mb'],
        'rss_growth_driver_mb': windows[-1]['rss_driver_mb'] - windows[0]['rss_driver_mb'],
        'driver_sent': sent, 'driver_skipped': int(dd.get('skipped', 0)),
        'infer': {k: d[k] for k in ('received', 'lost_in_transport', 'published', 'rejected',
                                    'dropped', 'dropped_budget', 'budget_misses',
                                    'model_failed', 'latency_budget_ms', 'frame_period_ms')},
        'shapes_received': len(sub.lat),
        'sent_minus_received_minus_lost': sent - received - lost,
        'received_minus_accounted': received - sum(
            int(d[k]) for k in ('published', 'rejected', 'dropped', 'model_failed')),
        'overall': _percentiles(sub.lat), 'exits': exits,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--rate', type=float, default=200.0)
    ap.add_argument('--seconds', type=float, default=600.0)
    ap.add_argument('--window', type=float, default=60.0, help='seconds per reported window')
    ap.add_argument('--model', default='', help="ONNX model; 'dummy' = the linear stand-in")
    ap.add_argument('--param', action='append', default=[], metavar='NAME:=VALUE',
                    help='infer parameter, repeatable')
    ap.add_argument('-o', '--out', default='runs/bench_soak.json')
    args = ap.parse_args(argv)
    with bench_session(args.model, 'bench_soak', SoakSubscriber) as (model, tmp, _, sub):
        result = soak(args.rate, args.seconds, args.window, model, tmp, sub, tuple(args.param))
    result.update({'model': str(model), 'params': args.param, 'cpus': os.cpu_count(),
                   'load_average': os.getloadavg()})
    print(f'\nmodel {model}, {args.rate:g} Hz for {args.seconds:g} s, '
          f'{os.cpu_count()} CPUs, load average {os.getloadavg()[0]:.1f}')
    print('| t s | shapes | p50 ms | p99 ms | max ms | RSS infer MB | RSS driver MB |')
    print('|---|---|---|---|---|---|---|')
    for w in result['windows']:
        print(f"| {w['t_s']:g} | {w['shapes']} | {w['p50_ms']:.2f} | {w['p99_ms']:.2f} | "
              f"{w['max_ms']:.2f} | {w['rss_infer_mb']:.1f} | {w['rss_driver_mb']:.1f} |")
    i = result['infer']
    print(f"sent {result['driver_sent']} (pacer skipped {result['driver_skipped']}) = received "
          f"{i['received']} + lost {i['lost_in_transport']} "
          f"(off by {result['sent_minus_received_minus_lost']}); received = published "
          f"{i['published']} + rejected {i['rejected']} + dropped {i['dropped']} (budget "
          f"{i['dropped_budget']}) + failed {i['model_failed']} "
          f"(off by {result['received_minus_accounted']}); shapes received "
          f"{result['shapes_received']}; over budget {i['budget_misses']}; "
          f"RSS growth infer {result['rss_growth_infer_mb']:+.1f} MB, "
          f"driver {result['rss_growth_driver_mb']:+.1f} MB; exits {result['exits']}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    return 0


if __name__ == '__main__':
    sys.exit(main())
