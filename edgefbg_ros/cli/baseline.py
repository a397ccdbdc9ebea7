"""``edgefbg baseline fit``: fit the mode-field or the ridge baseline (docs/design.md §8).

::

    edgefbg baseline fit --method modefield|ridge --data train.npz|BAG... -o baseline.json
    edgefbg baseline fit --method ridge --data all.npz --split sessions --part train -o r.json

``--set KEY=VALUE`` overrides a field of the method's config dataclass
(:class:`~edgefbg_ros.baselines.ModeFieldConfig`, :class:`~edgefbg_ros.baselines.RidgeConfig`);
values are parsed as JSON, e.g. ``--set calibration='"forward"'`` or
``--set planes_s_m=[0.03,0.09,0.15,0.21,0.27]``.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

from edgefbg_ros.baselines import METHODS, fit_baseline, save_predictor
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import SPLIT_CHOICES, split_indices
from edgefbg_ros.errors import ConfigError


def add_parser(subparsers) -> None:
    """Register the ``baseline`` verb and its ``fit`` action."""
    p = subparsers.add_parser('baseline', help='fit a classical or ridge baseline',
                              description=__doc__.split('\n\n')[0])
    sub = p.add_subparsers(dest='action', metavar='ACTION', required=True)
    f = sub.add_parser('fit', help='fit a baseline on a training set and save it as JSON')
    f.add_argument('--method', required=True, choices=('modefield', 'ridge'))
    f.add_argument('--data', nargs='+', required=True, metavar='PATH',
                   help='.npz data set(s), directories of them, or bag directories')
    f.add_argument('-o', '--output', required=True, metavar='BASELINE_JSON')
    f.add_argument('--split', choices=SPLIT_CHOICES, help='fit on one part of a split')
    f.add_argument('--part', choices=('train', 'val', 'test'), default='train')
    f.add_argument('--seed', type=int, default=0, help='split seed (default: 0)')
    f.add_argument('--set', action='append', default=[], metavar='KEY=VALUE',
                   help='override a config field (JSON value); repeatable')
    f.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags')
    f.set_defaults(func=run)


def parse_overrides(items: list[str], config_cls) -> dict:
    """``KEY=JSON`` strings → config overrides, checked against the dataclass's fields."""
    names = {f.name for f in dataclasses.fields(config_cls)}
    out = {}
    for item in items:
        key, sep, value = item.partition('=')
        if not sep or key not in names:
            raise ConfigError(f'--set {item!r}: expected KEY=VALUE with KEY one of '
                              f'{sorted(names)}')
        try:
            parsed = json.loads(value)
        except json.JSONDecodeError:
            parsed = value
        out[key] = tuple(parsed) if isinstance(parsed, list) else parsed
    return out


def run(args: argparse.Namespace) -> int:
    """Fit and save; print a one-line summary."""
    overrides = parse_overrides(args.set, METHODS[args.method][1])
    ds = load_dataset(args.data, tolerance_ms=args.tolerance_ms)
    source = {'data': [str(p) for p in args.data], 'data_hash': ds.hash}
    if args.split:

        ds = ds.subset(getattr(split_indices(ds, args.split, seed=args.seed), args.part))
        source.update(split=args.split, part=args.part, seed=args.seed)
    t0 = time.perf_counter()
    model = fit_baseline(args.method, ds, **overrides)
    source['fit_seconds'] = round(time.perf_counter() - t0, 3)
    source['samples'] = len(ds)
    path = save_predictor(model, args.output, **source)
    print(f'{args.method} baseline fitted on {len(ds)} samples in {source["fit_seconds"]} s '
          f'-> {path}; {json.dumps(model.fit_info)}')
    return 0
