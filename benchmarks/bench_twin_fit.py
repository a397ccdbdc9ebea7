"""How well ``edgefbg twin fit`` recovers fibers it never saw, and how long it takes.

For each twin sensor of ``--sensors`` (fibers the twin draws, `SensorConfig`): ``--recordings``
recordings of ``--seconds`` on each of ``--days`` lab days, fitted from the design with
`sim.twin_fit.fit_twin` (the recordings' spectra and mocap markers only), then compared with
the twin's drawn fiber. Per sensor: the residual against the noise (chi2/n, at the design
and fitted), the Bragg comb's error line to line and as a whole, the strengths' spread around
their common factor, the azimuths' median error up to one common turn (and the design's, for
reference), the sensitivities' median ratio and spread, the plane positions' largest error,
and the fit's wall time. The common terms are what no recording separates from the fiber
(docs/physics.md §5 "A twin of your fiber").

    .venv/bin/python benchmarks/bench_twin_fit.py [--sensors 3,4,5,6] [--days 2]
        [--recordings 2] [--seconds 10] [--frames 150]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from edgefbg_ros.data.dataset.arrays import dataset_from_arrays
from edgefbg_ros.sim import get_preset, simulate_dataset
from edgefbg_ros.sim.twin import Twin
from edgefbg_ros.sim.twin_fit import TwinFitConfig, design_gratings, fit_twin


def _turn_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Median angle between azimuths ``a`` and ``b`` after removing their common turn."""
    err = np.exp(1j * (a - b))
    err = err * np.exp(-1j * np.angle(err.sum()))
    return float(np.median(np.rad2deg(np.abs(np.angle(err)))))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--sensors', default='3,4,5,6')
    ap.add_argument('--days', type=int, default=2)
    ap.add_argument('--recordings', type=int, default=2, help='recordings per day')
    ap.add_argument('--seconds', type=float, default=10.0)
    ap.add_argument('--frames', type=int, default=150, help='fitted frames per recording')
    ap.add_argument('--preset', default='paper')
    ap.add_argument('--seed', type=int, default=11)
    args = ap.parse_args()
    cfg = get_preset(args.preset)
    design = design_gratings(cfg.fiber)
    print(f'\n*{time.strftime("%Y-%m-%d")}, {args.preset} twin, {args.days} days x '
          f'{args.recordings} recordings x {args.seconds:g} s per sensor, {args.frames} fitted '
          'frames per recording*\n')
    print('| sensor | chi2/n design -> fitted | Bragg line to line / whole [nm] | strength '
          'spread | azimuth, fitted (design) [deg] | sensitivity ratio median [IQR] | plane '
          'max error [mm] | wall [s] |')
    print('|---|---|---|---|---|---|---|---|')
    for sensor in (int(s) for s in args.sensors.split(',')):
        data = simulate_dataset(args.preset, sessions=args.recordings, seconds=args.seconds,
                                seed=args.seed, setups=args.days, first_sensor=sensor)
        ds = dataset_from_arrays(data, source='bench_twin_fit')
        t0 = time.perf_counter()
        fiber = fit_twin(ds, args.preset, TwinFitConfig(frames_per_recording=args.frames))
        wall = time.perf_counter() - t0
        true, got = Twin(cfg, sensor).gratings, fiber.gratings
        off = got.bragg_nm - true.bragg_nm
        ratio = got.reflectivity / true.reflectivity
        spread = np.abs(ratio / np.exp(np.log(ratio).mean()) - 1).max()
        sens = got.sensitivity / true.sensitivity
        q1, q3 = np.percentile(sens, [25, 75])
        print(f'| {sensor} | {fiber.fit["chi2_per_n_start"]:.0f} -> {fiber.fit["chi2_per_n"]:.2f} '
              f'| {np.abs(off - off.mean()).max():.3f} / {off.mean():+.3f} | {100 * spread:.0f} % '
              f'| {_turn_deg(got.azimuth, true.azimuth):.1f} '
              f'({_turn_deg(design.azimuth, true.azimuth):.1f}) '
              f'| {np.median(sens):.2f} [{q1:.2f}, {q3:.2f}] '
              f'| {1e3 * np.abs(got.plane_s - true.plane_s).max():.1f} | {wall:.0f} |',
              flush=True)
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
