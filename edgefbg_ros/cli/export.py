"""``edgefbg export``: write a training run as the self-contained ONNX model (docs/design.md §4).

::

    edgefbg export RUN_DIR -o model.onnx [--check DATA.npz] [--weights best|last]

The graph holds input scaling, the regression arm and inverse target scaling (with M4's
cumulative sum); ``--check`` compares onnxruntime with torch on the data and prints the
largest deviation in mm. ``--weights last`` exports the last finished epoch's weights (their
average where the run kept one) instead of the best validation epoch's.
"""

from __future__ import annotations

import argparse

from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.errors import ModelContractError
from edgefbg_ros.learn.export import export_onnx, parity
from edgefbg_ros.learn.run_predictor import WEIGHTS, load_shape_model


def add_parser(subparsers) -> None:
    """Register the ``export`` verb."""
    p = subparsers.add_parser('export', help='export a trained run to ONNX',
                              description=__doc__.split('\n\n')[0])
    p.add_argument('run_dir', metavar='RUN_DIR')
    p.add_argument('-o', '--output', required=True, metavar='MODEL_ONNX')
    p.add_argument('--check', nargs='+', metavar='DATA', help='parity check on these data')
    p.add_argument('--weights', choices=WEIGHTS, default='best',
                   help='the best validation epoch\'s weights (default) or the last epoch\'s')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export; optionally check parity; print the file and its size."""
    from pathlib import Path

    out = export_onnx(args.run_dir, args.output, weights=args.weights)
    print(f'wrote {out} ({Path(out).stat().st_size / 1e6:.2f} MB)')
    if args.check:

        ds = load_dataset(args.check)
        model, _ = load_shape_model(args.run_dir, args.weights)
        result = parity(model, out, ds.spectra[:2048])
        print(result.line(min(len(ds), 2048)))
        if not result.ok:
            raise ModelContractError(f'{out}: ONNX parity {result.ort_mm:.2e} mm exceeds its '
                                     f'bound {result.bound_mm:.2e} mm')
    return 0
