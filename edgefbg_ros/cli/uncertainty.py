"""``edgefbg uncertainty``: give a model a sigma per shape, fitted on recordings it never saw.

::

    edgefbg uncertainty --model M.onnx --data NEW_SESSIONS.npz|BAG... -o M_sigma.onnx

The recordings need mocap markers and must be new to the model (not its training or
validation data): new sessions and, where there are some, new lab days, like those it will
serve. The recordings are cut into folds (``--holdout`` of them each, whole recordings); each
fold's sigmas come from a map fitted on the others, and those out-of-fold sigmas calibrate the
sigma so that the tip lies within 2.5 sigma (the 90 % radius) for ``--coverage`` of the
samples (`edgefbg_ros.learn.uncertainty`). Each ``--data`` path is one group (a kind of
recording: known lab days, a new setup): each group's out-of-fold samples give a factor and
the largest is written, so the radius holds on each group, not only on their mix.
``--inputs`` says what the map reads: the network's features, the predicted tip's bend, or
both. The output is the same model with a
second output ``points_sigma`` and ``edgefbg.uncertainty`` (docs/design.md §4); ``infer`` publishes
``/fbg/tip`` with the tip's covariance from it and ``edgefbg evaluate`` reports its coverage.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from edgefbg_ros.cli import add_model_io
from edgefbg_ros.contract import SIGMA_90
from edgefbg_ros.data.dataset.arrays import concat_datasets
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.errors import EdgefbgError
from edgefbg_ros.learn.uncertainty import SIGMA_INPUTS, UncertaintyConfig, uncertainty_file


def add_parser(subparsers) -> None:
    """Register the ``uncertainty`` verb."""
    p = subparsers.add_parser('uncertainty', help="fit a model's sigma per shape",
                              description=__doc__.split('\n\n')[0])
    add_model_io(p, '.npz data set(s) or bag directories the model never saw, with mocap')
    p.add_argument('--holdout', type=float, default=None,
                   help='fraction of the recordings in each fold (default 0.3: 3 folds)')
    p.add_argument('--coverage', type=float, default=None,
                   help='out-of-fold tips within 2.5 sigma (default 0.9)')
    p.add_argument('--inputs', choices=SIGMA_INPUTS, default=None,
                   help="what the sigma's map reads (default bend)")
    p.add_argument('--steps', type=int, default=None,
                   help='optimizer steps (default 400; 0: a sigma per marker alone)')
    p.add_argument('--seed', type=int, default=None, help='how recordings are dealt to folds')
    p.add_argument('--threads', type=int, default=0, help='onnxruntime threads (0 = all)')
    p.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Fit and write the model with its sigma; exit 2 on bad input."""
    model = Path(args.model)
    if not model.is_file():
        print(f'edgefbg uncertainty: error: --model {model}: no such file', file=sys.stderr)
        return 2
    given = {k: getattr(args, k) for k in ('holdout', 'coverage', 'steps', 'seed', 'inputs')
             if getattr(args, k) is not None}
    t0 = time.perf_counter()
    try:
        cfg = UncertaintyConfig(**given)
        parts = [load_dataset(path, tolerance_ms=args.tolerance_ms) for path in args.data]
        groups = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
        res = uncertainty_file(model, concat_datasets(parts), args.output,
                               ' '.join(map(str, args.data)), cfg, threads=args.threads,
                               groups=groups)
    except (EdgefbgError, FileNotFoundError) as exc:
        print(f'edgefbg uncertainty: error: {exc}', file=sys.stderr)
        return 2
    per_group = ('' if len(res.group_factors) < 2 else ', the largest of the groups\' '
                 + ', '.join(f'{f:.2f}' for f in res.group_factors))
    print(f'sigma of {model.name} ({res.inputs}) fitted on {res.fit_recordings} recordings '
          f'({res.fit_samples} samples, {res.best_step} steps), calibrated out of fold '
          f'({res.folds} folds): tips within '
          f'{SIGMA_90:.1f} sigma {100 * res.coverage:.1f} % (factor {res.factor:.2f}'
          f'{per_group}), tip sigma '
          f'median {res.tip_sigma_mm:.1f} mm against a tip error median {res.tip_error_mm:.1f} '
          f"mm, rank correlation {'none' if res.spearman is None else f'{res.spearman:.2f}'}; "
          f'{time.perf_counter() - t0:.0f} s -> '
          f'{args.output}')
    return 0
