"""``edgefbg evaluate``: score a model, a baseline or a recorded live session (docs/design.md §8).

::

    edgefbg evaluate --model model.onnx|baseline.json|RUN_DIR --data test.npz|BAG... -o REPORT
    edgefbg evaluate --model M --data all.npz --split sessions --part test -o REPORT
    edgefbg evaluate --data BAG --recorded -o REPORT        # score /fbg/shape as recorded live
    edgefbg evaluate --data test.npz --compare cnn=model.onnx classical=modefield.json -o REPORT
    edgefbg evaluate --model M --data BAG... --smooth-ms 30 -o REPORT  # as infer smoothing_ms:=30

With ``--model`` the report (metrics.json, report.md, figures) goes to REPORT itself; every
``--compare NAME=MODEL`` gets its own report in ``REPORT/NAME`` and the comparison (Fig. A3,
Tukey HSD, Tables 1/2) is written to REPORT. ``NAME=DIR`` may also name an earlier report
directory, whose saved per-sample errors are reused (they must be on the same data).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import SPLIT_CHOICES, split_indices
from edgefbg_ros.errors import ConfigError, DatasetError, FileContentError
from edgefbg_ros.evaluate.method_comparison import compare_methods
from edgefbg_ros.evaluate.output_checks import checks_line, output_checks
from edgefbg_ros.evaluate.predictors import (
    load_model,
    model_kind,
    predict,
    smoothed,
)
from edgefbg_ros.evaluate.recorded import recorded_shapes
from edgefbg_ros.evaluate.report import load_errors, write_report
from edgefbg_ros.runtime.onnx_model import ModelContractError
from edgefbg_ros.runtime.smoothing import SmoothingConfig

PARTS = ('train', 'val', 'test')


def add_parser(subparsers) -> None:
    """Register the ``evaluate`` verb."""
    p = subparsers.add_parser('evaluate', help='evaluate a model or baseline on a data set or '
                              'bags', description=__doc__.split('\n\n')[0])
    p.add_argument('--model', help='.onnx model, baseline .json or training run directory')
    p.add_argument('--data', nargs='+', required=True, metavar='PATH',
                   help='.npz data set(s), directories of them, or bag directories')
    p.add_argument('-o', '--output', required=True, metavar='REPORT_DIR')
    p.add_argument('--name', help='method name in the report (default: the model file name)')
    p.add_argument('--recorded', action='store_true',
                   help='score the /fbg/shape messages recorded in the bag(s) instead of a model')
    p.add_argument('--split', choices=SPLIT_CHOICES,
                   help='evaluate on one part of a split of the data '
                        '(edgefbg_ros.data.dataset.splits)')
    p.add_argument('--part', choices=PARTS, default='test', help='split part (default: test)')
    p.add_argument('--seed', type=int, default=0, help='split seed (default: 0)')
    p.add_argument('--compare', nargs='+', default=[], metavar='NAME=MODEL',
                   help='more models (or earlier report directories) to compare on the same data')
    p.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags (default: the pairing module\'s)')
    p.add_argument('--batch', type=int, default=2048, help='samples per predict call')
    p.add_argument('--smooth-ms', type=float, default=0.0, metavar='TAU',
                   help="score the shapes as infer publishes them with smoothing_ms TAU "
                        '(each recording filtered on its own; default 0: off)')
    p.set_defaults(func=run)


def _parse_compare(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        name, sep, path = item.partition('=')
        if not sep or not name or not path:
            raise ConfigError(f'--compare expects NAME=MODEL, got {item!r}')
        if name in out:
            raise ConfigError(f'--compare name {name!r} given twice')
        out[name] = path
    return out


def _load_data(args):

    ds = load_dataset(args.data, tolerance_ms=args.tolerance_ms)
    desc = ', '.join(args.data)
    if args.split:

        idx = getattr(split_indices(ds, args.split, seed=args.seed), args.part)
        if len(idx) == 0:
            raise DatasetError(f'the {args.split} split leaves no samples in part {args.part!r}')
        ds = ds.subset(idx)
        desc += f' (split {args.split}, seed {args.seed}, part {args.part})'
    return ds, desc


def _evaluate_model(path: str, name: str, ds, desc: str, out: Path, batch: int,
                    smoothing: SmoothingConfig) -> dict:

    model = load_model(path)
    out_all = predict(model, ds.spectra, batch=batch, packed=True,
                      recordings=ds.recording_keys(), stamps=ds.stamp_ns)
    pred, sigma = out_all[..., :3], (out_all[..., 3:] if out_all.shape[-1] > 3 else None)
    info = {'model': f'{path} ({model_kind(path)})', 'data': desc}
    if smoothing.enabled:
        pred = smoothed(ds, pred, smoothing)
        info['smoothing_ms'] = smoothing.tau_ms
    checks = output_checks(pred, ds.spectra, getattr(model, 'metadata', None), sigma=sigma,
                           truth=ds.points, recording=ds.recording_keys())
    write_report(out, name, pred, ds.points, info=info, checks=checks)
    print(f'{name}: {checks_line(checks)}')
    return _errors_of(out)


def _errors_of(report_dir: Path) -> dict:

    return load_errors(report_dir)


def _run_recorded(args, out: Path) -> int:

    if args.model or args.compare or args.split:
        raise ConfigError('--recorded scores the shapes recorded in the bag; it takes no '
                          '--model, --compare or --split')
    kwargs = {} if args.tolerance_ms is None else {'tolerance_ms': args.tolerance_ms}
    pred, truth, summary = recorded_shapes(args.data, **kwargs)
    info = {'model': 'recorded /fbg/shape messages', 'data': ', '.join(args.data),
            'pairing': summary}
    m = write_report(out, args.name or 'recorded', pred, truth, info=info,
                     checks=output_checks(pred, None, None))
    print(json.dumps(m['tip_mm']))
    return 0


def run(args: argparse.Namespace) -> int:
    """Evaluate and write the report(s); print the tip statistics; 2 for a refused model."""
    try:
        return _run(args)
    except ModelContractError as exc:
        print(f'edgefbg evaluate: error: {exc}', file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:
    out = Path(args.output)
    if args.recorded:
        return _run_recorded(args, out)
    others = _parse_compare(args.compare)
    if not args.model and not others:
        raise ConfigError('give --model, --compare NAME=MODEL ... or --recorded')
    smoothing = SmoothingConfig(tau_ms=args.smooth_ms)
    ds, desc = _load_data(args)
    errors: dict[str, dict] = {}
    if args.model:
        name = args.name or Path(args.model.rstrip('/')).name
        errors[name] = _evaluate_model(args.model, name, ds, desc, out, args.batch, smoothing)
    for name, path in others.items():
        if name in errors:
            raise ConfigError(f'--compare name {name!r} is already the --model name')
        p = Path(path)
        if p.is_dir() and (p / 'errors.npz').is_file():
            errors[name] = _errors_of(p)
            if len(errors[name]['tip_mm']) != len(ds):
                raise FileContentError(f'report {p} holds {len(errors[name]["tip_mm"])} samples, '
                                       f'the data {len(ds)}: not the same test set')
        else:
            errors[name] = _evaluate_model(path, name, ds, desc, out / name, args.batch,
                                           smoothing)
    for name, e in errors.items():
        tip = e['tip_mm']
        print(f'{name}: median tip {np.nanmedian(tip):.2f} mm, median RMSE '
              f'{np.nanmedian(e["rmse_mm"]):.2f} mm (n={len(tip)})')
    if len(errors) > 1:

        compare_methods({k: e['tip_mm'] for k, e in errors.items()}, out,
                        rmse={k: e['rmse_mm'] for k, e in errors.items()},
                        title=f'Comparison on {desc}')
        print(f'comparison written to {out / "comparison.md"}')
    return 0
