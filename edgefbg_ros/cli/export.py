"""``edgefbg export``: write a training run as the self-contained ONNX model (docs/design.md §4).

::

    edgefbg export RUN_DIR -o model.onnx [--check DATA.npz] [--weights best|last]
                   [--training-data TRAIN.npz]
    edgefbg export MODEL.onnx --training-data TRAIN.npz -o stamped.onnx

The graph holds input scaling, the regression arm and inverse target scaling (with M4's
cumulative sum); ``--check`` compares onnxruntime with torch on the data and prints the
largest deviation in mm. ``--weights last`` exports the last finished epoch's weights (their
average where the run kept one) instead of the best validation epoch's. ``--training-data``
(the data the model was trained on) adds the keys learned from it (docs/design.md §4): the
shape limits of ``infer``'s plausibility gate (``edgefbg.shape_limits``) and the
input-distribution score (``edgefbg.input_score``); given a model file instead of a run
directory, it writes a copy of that file with those keys (graph and predictions unchanged).
"""

from __future__ import annotations

import argparse

from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.errors import ConfigError, ModelContractError
from edgefbg_ros.learn.export import (
    export_onnx,
    frame_reference_of,
    parity,
    stamp_onnx,
    training_metadata,
)
from edgefbg_ros.learn.run_predictor import WEIGHTS, load_shape_model


def add_parser(subparsers) -> None:
    """Register the ``export`` verb."""
    p = subparsers.add_parser('export', help='export a trained run to ONNX',
                              description=__doc__.split('\n\n')[0])
    p.add_argument('run_dir', metavar='RUN_DIR', help='training run directory, or a .onnx '
                   'model file to stamp with --training-data')
    p.add_argument('-o', '--output', required=True, metavar='MODEL_ONNX')
    p.add_argument('--check', nargs='+', metavar='DATA', help='parity check on these data')
    p.add_argument('--weights', choices=WEIGHTS, default='best',
                   help='the best validation epoch\'s weights (default) or the last epoch\'s')
    p.add_argument('--training-data', nargs='+', metavar='DATA',
                   help="the model's training data: write edgefbg.shape_limits and "
                        'edgefbg.input_score learned from it')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Export (or stamp a model file); optionally check parity; print the file and its size."""
    from pathlib import Path

    model_file = Path(args.run_dir).suffix.lower() == '.onnx'
    if model_file:
        if not args.training_data or args.check:
            raise ConfigError(f'{args.run_dir} is a model file: it takes --training-data '
                              '(to add the keys learned from it) and no --check')
        if not Path(args.run_dir).is_file():
            raise FileNotFoundError(f'model file not found: {args.run_dir}')
    extra = (training_metadata(load_dataset(args.training_data),
                               frame_reference=frame_reference_of(args.run_dir))
             if args.training_data else None)
    if model_file:
        out = stamp_onnx(args.run_dir, args.output, extra)
        print(f'wrote {out}: {args.run_dir} with {", ".join(sorted(extra))}')
        return 0
    out = export_onnx(args.run_dir, args.output, metadata_extra=extra, weights=args.weights)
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
