"""Tip error against the fiber's temperature offset: where the models' trained range ends.

Temperature shifts every grating's Bragg wavelength by ≈ 6.0 pm/K at 830 nm (physics note
§1e), common to the three gratings of a plane; 5 K (30 pm) is the shift of a 5-cm bend radius.
The ``paper`` twin draws each session's offset with s.d. ``nuisance.session_temperature_k``
= 1.5 K (training's 1st–99th percentile −3.4 to +3.5 K, plus a 0.3-K drift per minute); a lab
that is 5 K warmer than the calibration day, or a fiber nearer a body, is outside it.

This benchmark simulates ``--sessions`` recordings of ``--seconds`` of each known setup
(``--setups``, seed ``--seed``) with that s.d. widened to ``--sd`` K, and bins the tip error by
the true temperature offset (``truth_temperature``: **benchmark only**, nothing downstream of
the simulator may read it) for each model, the classical mode-field method fitted on
recordings of the same setups at the training temperature spread, and the plane oracle
(``bench_oracle``: blind to temperature by construction). Why it exists: setup 18's 10-s
seed-42 recording (−4.65 K, outside the trained range) scored several times the other 23
setups' median (found on 2026-12-22, 60a2727; models/README.md).

    .venv/bin/python benchmarks/bench_temperature.py \\
        [--models default=models/edgefbg_siamese.onnx ...] [--setups 12] [--sd 5] [--seed 42]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from bench_tables import bin_labels, binned_medians, named_models, tip_errors

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.data.dataset.load import dataset_from_arrays
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_oracle import oracle_points  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
TEMPERATURE_BINS = (-np.inf, -9.0, -6.0, -4.5, -3.0, -1.5, 1.5, 3.0, 4.5, 6.0, 9.0, np.inf)
"""Bins of the true temperature offset (K); ±1.5 K is one s.d. of the training's sessions."""
CLASSICAL = 'classical'
ORACLE = 'plane oracle'


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--models', nargs='+', default=[f'default={REPO / SHIPPED_MODEL}'],
                    metavar='NAME=MODEL.onnx')
    ap.add_argument('--setups', type=int, default=12, help='known setups 0..N-1')
    ap.add_argument('--sessions', type=int, default=4, help='recordings per setup')
    ap.add_argument('--seconds', type=float, default=5.0)
    ap.add_argument('--sd', type=float, default=5.0,
                    help="s.d. of the sessions' temperature offset (K; training's 1.5)")
    ap.add_argument('--seed', type=int, default=42)
    args = ap.parse_args()
    t0 = time.perf_counter()
    test = dataset_from_arrays(simulate_dataset(
        'paper', sessions=args.sessions, seconds=args.seconds, seed=args.seed,
        setups=args.setups, nuisance__session_temperature_k=args.sd), with_truth=True,
        source='bench_temperature')
    fit = dataset_from_arrays(simulate_dataset(
        'paper', sessions=2, seconds=30.0, seed=args.seed + 1, setups=args.setups),
        source='bench_temperature')
    errs = {name: tip_errors(ShapeModel(path).predict(test.spectra), test.points)
            for name, path in named_models(args.models).items()}
    errs[CLASSICAL] = tip_errors(fit_baseline('modefield', fit).predict(test.spectra),
                                 test.points)
    errs[ORACLE] = tip_errors(oracle_points(test), test.points)
    offset = test.truth['temperature'].reshape(len(test), -1).mean(axis=1)
    idx = np.digitize(offset, TEMPERATURE_BINS[1:-1])
    names = bin_labels(TEMPERATURE_BINS, '..')
    counts = np.bincount(idx, minlength=len(names))
    print(f'\nKnown setups 0-{args.setups - 1} x {args.sessions} x {args.seconds:g} s (seed '
          f'{args.seed}), session temperature s.d. {args.sd:g} K (training 1.5 K); the '
          f'classical method fitted on 2 x 30 s of each at 1.5 K. Tip median [mm] by the true '
          'temperature offset [K]:\n')
    print('| method | all | ' + ' | '.join(names) + ' |')
    print('|---|---:|' + '---:|' * len(names))
    print(f'| n | {len(test)} | ' + ' | '.join(str(c) for c in counts) + ' |')
    for name, e in errs.items():
        cells = binned_medians(e, idx, len(names))
        print(f'| {name} | {np.nanmedian(e):.1f} | ' + ' | '.join(cells) + ' |')
    print(f'\nwall {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
