"""Accuracy targets of issue 3: the shipped model vs the classical method on never-seen sessions.

Scores, on the test part of the ``sessions`` split (whole recordings never seen by training or
early stopping) of the data the model was trained on, the shipped ONNX model, the classical
mode-field method and ridge (both fitted on the same training part), and prints the ratio
classical / model of the median tip error (target >= 10x). With ``--random-model`` (a model of
the same configuration trained on the ``random`` split) it also prints every method's ratio of
median tip error sessions / random (the peer's real data: 8-13x). On simulated data with
``truth_kappa`` it adds the plane-curvature oracle row of issue 15 (``bench_oracle.py``; the
benchmark reads the simulator's truth, nothing else may). Prints numbers only.

    .venv/bin/python benchmarks/bench_accuracy.py --data runs/data/paper_16x2_s7.npz \
        --model models/edgefbg_siamese.onnx [--random-model RANDOM.onnx] [--seed 0]
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.evaluate.metrics import per_sample_errors
from edgefbg_ros.evaluate.predictors import load_model, predict

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_oracle import oracle_points  # noqa: E402


def score(model, test):
    tip, rmse = per_sample_errors(predict(model, test.spectra), test.points)
    return np.nanmedian(tip), np.nanmedian(rmse), tip


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument('--data', nargs='+', required=True)
    ap.add_argument('--model', required=True)
    ap.add_argument('--random-model', default=None)
    ap.add_argument('--seed', type=int, default=0)
    args = ap.parse_args()
    ds = load_dataset(args.data, with_truth=True)
    oracle = oracle_points(ds) if 'kappa' in ds.truth else None
    rows = {}
    for kind in ('sessions', 'random'):
        s = split_indices(ds, kind, seed=args.seed)
        train, test = ds.subset(s.train), ds.subset(s.test)
        models = {'classical': fit_baseline('modefield', train),
                  'ridge': fit_baseline('ridge', train)}
        shipped = args.model if kind == 'sessions' else args.random_model
        if shipped:
            models['model'] = load_model(shipped)
        for name, m in models.items():
            tip, rmse, _ = score(m, test)
            rows.setdefault(name, {})[kind] = (tip, rmse, len(test))
        if oracle is not None:
            tip, rmse = per_sample_errors(oracle[s.test], test.points)
            rows.setdefault('oracle', {})[kind] = (np.nanmedian(tip), np.nanmedian(rmse),
                                                   len(test))
    print(f'data {args.data} ({len(ds)} samples), split seed {args.seed}')
    print(f'{"method":10s} {"sessions tip":>13s} {"RMSE":>7s} {"random tip":>11s} {"RMSE":>7s}'
          f' {"sessions/random":>16s}')
    for name, r in rows.items():
        s_tip, s_rmse, n_s = r['sessions']
        line = f'{name:10s} {s_tip:10.2f} mm {s_rmse:7.2f}'
        if 'random' in r:
            r_tip, r_rmse, _ = r['random']
            line += f' {r_tip:8.2f} mm {r_rmse:7.2f} {s_tip / r_tip:15.1f}x'
        print(line)
    if 'model' in rows:
        ratio = rows['classical']['sessions'][0] / rows['model']['sessions'][0]
        print(f'classical / model median tip error on never-seen sessions: {ratio:.1f}x '
              f'(target >= 10x) on {rows["model"]["sessions"][2]} test samples')


if __name__ == '__main__':
    main()
