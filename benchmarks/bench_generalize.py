"""Generalization table of issues 13 and 15 in one run: never-seen sessions, setups and motion.

For each ONNX model given (and the classical mode-field method fitted on the same training
part), the median tip error on

- ``sessions``: the test part of the ``sessions`` split of ``--data`` (whole recordings of the
  known setups that training and early stopping never saw);
- ``new setups``: recordings of setups the data set does not hold (indices above its
  highest), ``--new-setups`` of them (default 12; 3 before 833efa0, 2026-12-22, when 12
  showed one model's error varying several-fold between setups: three were an easy draw);
  the classical method is
  scored twice there: with its training calibration (the nearest known setup) and
  calibrated on another recording of each new setup (``classical, own day``: the classical
  per-day practice, which the learned models get only through ``edgefbg calibrate``); also
  per setup, with a Wilcoxon test over the setups (``bench_tables.print_by_setup``). For the
  shipped lineage, setups 30-53 are its validation set's (early stopping saw other sessions of
  them); none of 24-29 or 54-59 was used anywhere;
- ``60 s known setup``: one 60-s recording of setup 0 (``--long-seed``; with the data's own
  seed it is its first session continued, the issue's case), also per 10-s stretch;
- ``real shapes``: the same setup driven by the vendored real recording ``1606_3min_first``
  (first 60 s).

and the plane-curvature oracle (``bench_oracle``; reads ``truth_kappa``, which only a
benchmark may). The errors are also binned by the true mean curvature at the planes
(``CURVATURE_BINS``, 1/m), beside the share of ``--data``'s training part in each bin: where
learned models fail is where training saw few shapes (models/README.md; docs/experiments/,
2026-12-17). Tukey
HSD on the per-sample tip errors of each column (consecutive samples are correlated, so
p-values are optimistic). Prints markdown.

``--smooth-ms TAU`` passes every method's predictions (learned and classical; not the oracle)
through the inference node's causal filter (``runtime.smoothing``, ``infer`` parameter
``smoothing_ms``), recording by recording: what the node would publish with it.
``--ensemble NAME=A,B`` adds a row with the mean of the points that models A and B predict
(a probe of what averaging two trained models gives; the node runs one file).

    .venv/bin/python benchmarks/bench_generalize.py --data runs/s6/paper_40x24x055_s7.npz \\
        --models siamese=models/edgefbg_siamese.onnx cnn=models/edgefbg_cnn.onnx
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
from bench_tables import (
    bin_labels,
    binned_medians,
    named_models,
    print_by_setup,
    print_tukey,
    tip_errors,
)

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.data.dataset.load import Dataset, dataset_from_arrays, load_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.evaluate.predictors import smoothed
from edgefbg_ros.runtime.onnx_model import ShapeModel
from edgefbg_ros.runtime.smoothing import SmoothingConfig
from edgefbg_ros.sim import simulate_dataset
from edgefbg_ros.sim.presets import preset_of

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_oracle import oracle_points  # noqa: E402

CLASSICAL = 'classical'
OWN_DAY = 'classical, own day'
ORACLE = 'plane oracle'
STRETCH_S = 10.0
CURVATURE_BINS = (0.0, 5.0, 10.0, 15.0, 20.0, 25.0, np.inf)
"""Bins of the mean Bishop curvature magnitude over the 5 planes (1/m)."""


def curvature_bin(d: Dataset) -> np.ndarray:
    """Index into ``CURVATURE_BINS`` of each sample's true mean plane curvature."""
    mean = np.linalg.norm(d.truth['kappa'], axis=-1).mean(axis=1)
    return np.digitize(mean, CURVATURE_BINS[1:-1])


def print_by_curvature(train: Dataset, columns: dict, sets: dict, rows: list[str]) -> None:
    """Tip median per curvature bin of each column with truth, and the training share."""
    names = bin_labels(CURVATURE_BINS)
    share = np.bincount(curvature_bin(train), minlength=len(names)) / len(train)
    print('\nTip median [mm] by the true mean curvature at the planes [1/m] (n per bin below):\n')
    print('| column | method | ' + ' | '.join(names) + ' |')
    print('|---|---|' + '---:|' * len(names))
    print('| training part | share of samples | '
          + ' | '.join(f'{100 * v:.1f} %' for v in share) + ' |')
    for col, d in sets.items():
        idx = curvature_bin(d)
        counts = np.bincount(idx, minlength=len(names))
        print(f'| {col} | n | ' + ' | '.join(str(c) for c in counts) + ' |')
        for r in rows:
            if r in columns[col]:
                cells = binned_medians(columns[col][r], idx, len(names))
                print(f'| {col} | {r} | ' + ' | '.join(cells) + ' |')


def test_sets(ds: Dataset, args) -> tuple[dict[str, Dataset], Dataset]:
    """The never-seen recordings of the columns after ``sessions`` (with their truth), and
    the own-day calibration recordings of the new setups."""
    preset = preset_of(ds.meta)
    first_new = int(ds.setup.max()) + 1

    def sim(**kw) -> Dataset:
        return dataset_from_arrays(simulate_dataset(preset, **kw), with_truth=True,
                                   source='bench_generalize')
    sets = {
        'new setups': sim(sessions=args.new_sessions, seconds=args.seconds, seed=args.new_seed,
                          setups=args.new_setups, first_setup=first_new),
        '60 s known setup': sim(sessions=1, seconds=60.0, seed=args.long_seed),
        'real shapes': sim(sessions=1, seconds=60.0, seed=args.long_seed,
                           real_shapes='1606_3min_first'),
    }
    own_day = sim(sessions=2, seconds=30.0, seed=args.new_seed + 1, setups=args.new_setups,
                  first_setup=first_new)
    return sets, own_day


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--data', nargs='+', required=True, help='the data set the models saw')
    ap.add_argument('--models', nargs='+', required=True, metavar='NAME=MODEL.onnx')
    ap.add_argument('--seed', type=int, default=0, help='split seed (as training)')
    ap.add_argument('--new-setups', type=int, default=12,
                    help='never-seen setups simulated (cards before 833efa0 used 3)')
    ap.add_argument('--new-sessions', type=int, default=4, help='test recordings per new setup')
    ap.add_argument('--seconds', type=float, default=5.0, help='seconds per new-setup recording')
    ap.add_argument('--new-seed', type=int, default=4242)
    ap.add_argument('--long-seed', type=int, default=7)
    ap.add_argument('--ensemble', nargs='+', default=[], metavar='NAME=A,B',
                    help='a row with the mean of the points that the named --models predict')
    ap.add_argument('--smooth-ms', type=float, default=0.0,
                    help="the node's smoothing_ms applied to every method (0 = off)")
    args = ap.parse_args()
    smoothing = SmoothingConfig(tau_ms=args.smooth_ms)
    t0 = time.perf_counter()
    models = {name: ShapeModel(path) for name, path in named_models(args.models).items()}
    ensembles = {name: members.split(',') for name, members in
                 (e.split('=', 1) for e in args.ensemble)}
    unknown = {m for members in ensembles.values() for m in members} - set(models)
    if unknown:
        raise SystemExit(f'--ensemble names models not in --models: {sorted(unknown)}')
    learned = list(models) + list(ensembles)
    ds = load_dataset(args.data, with_truth=True)
    split = split_indices(ds, 'sessions', seed=args.seed)
    train, test = ds.subset(split.train), ds.subset(split.test)
    classical = fit_baseline('modefield', train)
    sets, own_day = test_sets(ds, args)
    own_day_fit = fit_baseline('modefield', own_day)
    columns: dict[str, dict[str, np.ndarray]] = {}
    for col, d in {'sessions': test, **sets}.items():
        preds = {name: m.predict(d.spectra) for name, m in models.items()}
        preds |= {name: np.mean([preds[m] for m in members], axis=0)
                  for name, members in ensembles.items()}
        preds[CLASSICAL] = classical.predict(d.spectra)
        if col == 'new setups':
            preds[OWN_DAY] = own_day_fit.predict(d.spectra)
        errs = {name: tip_errors(smoothed(d, p, smoothing), d.points)
                for name, p in preds.items()}
        if 'kappa' in d.truth:
            errs[ORACLE] = tip_errors(oracle_points(d), d.points)
        columns[col] = errs
    rows = learned + [CLASSICAL, OWN_DAY, ORACLE]
    n = {col: len(next(iter(e.values()))) for col, e in columns.items()}
    print(f'\n{ds.meta.get("id", args.data)}: {len(train)} training samples, '
          f'{len(set(ds.setup.tolist()))} setups; new setups {args.new_setups} x '
          f'{args.new_sessions} x {args.seconds:g} s (seed {args.new_seed}), long and real-shape '
          f'recordings seed {args.long_seed}; smoothing_ms {args.smooth_ms:g}. '
          'Tip median [mm] (mean):\n')
    print('| method | ' + ' | '.join(f'{c} (n={n[c]})' for c in columns) + ' |')
    print('|---|' + '---:|' * len(columns))
    for r in rows:
        cells = [f'{np.nanmedian(e[r]):.1f} ({np.nanmean(e[r]):.1f})' if r in e else '–'
                 for e in columns.values()]
        print(f'| {r} | ' + ' | '.join(cells) + ' |')
    long = columns['60 s known setup']
    k = int(STRETCH_S * 100)
    print(f'\n60 s known setup, tip median per {STRETCH_S:g} s [mm]:\n')
    for r in learned + [CLASSICAL, ORACLE]:
        parts = [np.nanmedian(long[r][i:i + k]) for i in range(0, len(long[r]), k)]
        print(f'- {r}: ' + ', '.join(f'{p:.1f}' for p in parts))
    new = sets['new setups']
    setups = np.unique(new.setup)
    print_by_setup(setups, {r: [columns['new setups'][r][new.setup == s] for s in setups]
                            for r in learned + [CLASSICAL, OWN_DAY]}, 'New setups')
    with_kappa = {c: d for c, d in {'sessions': test, **sets}.items() if 'kappa' in d.truth}
    if 'kappa' in train.truth and with_kappa:
        print_by_curvature(train, columns, with_kappa, learned + [CLASSICAL, ORACLE])
    print('\nTukey HSD on the tip error (A - B, mean mm [95 % CI], p):')
    for col, errs in columns.items():
        print_tukey({r: errs[r] for r in rows if r in errs and r != ORACLE}, col, learned)
    print(f'\nwall {time.perf_counter() - t0:.0f} s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
