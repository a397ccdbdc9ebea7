"""Issue 13's target table in one run: the shipped model on a new day and on a new fiber.

1. **Never-seen setup, no calibration**: the model against the classical mode-field method
   fitted on recordings of the known setups, on the same test recordings
   (`bench_transfer.py`, L = 0 and "classical (a)"); target: the model ≤ the classical one.
2. **Never-seen setup after `calibrate` with 30 s** of another recording of it (default
   corrections), against the **known-setup figure** measured the same way here: the model on
   10-s recordings (seed 42, like the new setups' tests) of setups it was trained on; target:
   ≤ 1.2x (goal ≤ 12 mm).
3. **Never-seen sensor**: fine-tuned from the model on the first ``--minutes`` of that
   sensor's recordings against the same training from random weights (`bench_finetune.py`);
   target: fine-tuned clearly better (Tukey HSD).

Tip medians in mm; Tukey HSD on per-sample tip errors (consecutive samples are correlated, so
the p-values are optimistic). Reads no ``truth_`` key.

    .venv/bin/python benchmarks/bench_new_day.py [--model M.onnx] [--new-setups 24 ... 35]
        [--known 0 8 16] [--minutes 5] [--epochs 4] [--stride 4] [--threads 2]

The shipped model's last measured table is in models/README.md (its card) and the history in
docs/experiments/. The known-setup figure depends on which known setups are scored (with
``--known 0 8 16`` it came out lower than over all 24 and the ratio worse, cf05644), hence
the default of all 24.
"""

import argparse
import time

import bench_finetune
import bench_transfer
import numpy as np
import torch
from bench_tables import named_models, tip_errors

from edgefbg_ros.evaluate.method_comparison import tukey_table
from edgefbg_ros.learn.train_config import INIT_SCALINGS
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.sim import simulate_dataset

CAL_S = 30.0


def _tukey(a: np.ndarray, b: np.ndarray) -> dict:
    return tukey_table({'a': a, 'b': b})[0]


def _ci(r: dict) -> str:
    return (f"{r['mean_diff_mm']:+.1f} [{r['ci_low_mm']:+.1f}, {r['ci_high_mm']:+.1f}], "
            f"p = {r['pvalue']:.2g}")


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--model', default=None,
                    help='NAME=MODEL.onnx, or a path (default the shipped model)')
    ap.add_argument('--new-setups', nargs='+', type=int, default=list(range(24, 36)),
                    help='never-seen setups (default 24-35; cards before 3432d3e used 24-26 '
                    'or 24-29: per setup the uncalibrated error varies several-fold)')
    ap.add_argument('--known', nargs='+', type=int, default=list(range(24)),
                    help='setups the model was trained on, for the known-setup figure (default '
                    'all 24 of the shipped model: per setup it varies several-fold)')
    ap.add_argument('--minutes', type=float, default=5.0)
    ap.add_argument('--epochs', type=int, default=4)
    ap.add_argument('--stride', type=int, default=4)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--config', default=None,
                    help="the model's training configuration for the fine-tuning row "
                    "(default bench_finetune's: the model's own network, finetune preset)")
    ap.add_argument('--init-scaling', choices=INIT_SCALINGS, default='source',
                    help='the fine-tuning row\'s input scaling (bench_finetune.py)')
    args = ap.parse_args()
    t0 = time.perf_counter()
    transfer = bench_transfer.parser().parse_args(
        ['--new-setups', *map(str, args.new_setups), '--lengths', '0', f'{CAL_S:g}',
         '--threads', str(args.threads), *(['--models', args.model] if args.model else [])])
    (name, model), = named_models(transfer.models).items()
    errs, rows = bench_transfer.transfer_errors(transfer)
    row = rows[name][0]
    plain, calibrated = (np.concatenate(errs[row][L]) for L in (0.0, CAL_S))
    classical = np.concatenate(errs['classical (a)'][0.0])
    torch.set_num_threads(args.threads)
    shipped = ShapeModel(model, intra_op_threads=args.threads)
    known = []
    for u in args.known:
        rec = simulate_dataset('paper', sessions=1, seconds=transfer.test_seconds, seed=42,
                               first_setup=u)
        known.append(tip_errors(shipped.predict(rec['spectra']), rec['points']))
    known = np.concatenate(known)
    print(f'setups done, {time.perf_counter() - t0:.0f} s', flush=True)
    finetune = bench_finetune.parser().parse_args(
        ['--minutes', f'{args.minutes:g}', '--epochs', str(args.epochs), '--stride',
         str(args.stride), '--threads', str(args.threads), '--model', model,
         *(['--config', args.config] if args.config else []),
         '--init-scaling', args.init_scaling,
         '--out', f'runs/bench_new_day/{name}'])
    ft = bench_finetune.finetune_errors(finetune)
    tuned, scratch = ft['fine-tuned'][args.minutes], ft['from scratch'][args.minutes]

    med = {k: float(np.nanmedian(v)) for k, v in
           dict(plain=plain, calibrated=calibrated, classical=classical, known=known,
                tuned=tuned, scratch=scratch).items()}
    r_plain, r_ft = _tukey(plain, classical), _tukey(tuned, scratch)
    ratio = med['calibrated'] / med['known']
    print(f"\nIssue 13 targets, model {model}; new setups {args.new_setups} (10-s tests, "
          f"seed 42), known setups {args.known}; sensor {finetune.sensor}, {args.minutes:g} "
          f"min, {args.epochs} epochs, input scaling {args.init_scaling}. Tip median [mm]:\n")
    print('| case | model | reference | target | met |')
    print('|---|---:|---:|---|---|')
    met = {True: 'yes', False: 'no'}
    print(f"| never-seen setup, no calibration | {med['plain']:.1f} | classical "
          f"{med['classical']:.1f} | ≤ classical | {met[r_plain['mean_diff_mm'] <= 0]} |")
    print(f"| never-seen setup after `calibrate`, {CAL_S:g} s | {med['calibrated']:.1f} | "
          f"known setups {med['known']:.1f} ({ratio:.2f}x) | ≤ 1.2x (goal ≤ 12 mm) | "
          f"{met[ratio <= 1.2]} |")
    better = r_ft['mean_diff_mm'] < 0 and r_ft['significant']
    print(f"| never-seen sensor, fine-tuned on {args.minutes:g} min | {med['tuned']:.1f} | from "
          f"scratch {med['scratch']:.1f} | clearly better (Tukey) | {met[better]} |")
    print('\nTukey HSD (A - B, mm):')
    print(f'- no calibration - classical: {_ci(r_plain)}')
    print(f'- calibrated - known setups: {_ci(_tukey(calibrated, known))}')
    print(f'- fine-tuned - from scratch: {_ci(r_ft)}')
    print(f'\nwall {time.perf_counter() - t0:.0f} s')


if __name__ == '__main__':
    main()
