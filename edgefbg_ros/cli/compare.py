"""``edgefbg compare``: the paper's whole study on one data set, in one command.

::

    edgefbg compare --data DATA.npz -o DIR [--scale small|full] [--splits random sessions]

For every split (``random`` — the paper's —, ``sessions``, and ``setups`` when the data hold at
least three setups) it trains, on the same train/val parts, the methods of the paper's
Tables 1 and 2 and scores them on the same test part:

- ``1d-M1`` / ``multi-M1``: one-dim vs multi-dim (Eq. 1) input z-scaling (Table 1);
- ``1d-M1`` .. ``1d-M4``: target scalings M1–M4 (Table 2);
- ``siamese-1d-M4``: the Siamese network (Fig. 5, Eq. 2) with 1-D scaling and M4;
- ``1d-M4-cont`` (small scale only): the ``1d-M4`` run continued for as many epochs as the
  Siamese fine-tuning gets, so that the Siamese is compared at equal training time;
- ``classical`` (mode-field dislocation) and ``ridge`` baselines (``edgefbg_ros.baselines``).

It writes, per split, ``DIR/<split>/`` with the tip-error box plot (Fig. A3), Tukey's HSD and
the tables (``edgefbg_ros.evaluate.method_comparison.compare_methods``), and
``DIR/report.md`` with all of it plus the ratio of median tip errors on held-out sessions
(setups) to the random split.
Training runs live in ``DIR/runs/<split>/<method>`` and resume when the command is repeated.

Scales: ``full`` is the paper's CNN (and §3 Siamese settings) with up to 100 epochs
(patience 10) on all samples — GPU-sized. ``small`` (the default, for a 2-core CPU) keeps the
layer pattern but divides every conv width by 4, trains at most ``--max-train`` samples for at
most 8 epochs (patience 3), and fine-tunes the Siamese (with the §3 loss settings and the
CNNs' optimizer, AdamW 1e-3) from the split's ``1d-M4`` run: from scratch, Eq. 2 weights the
regression by (1 - α) / δ ≈ 0.14 of the plain CNN's Huber gradient and the Siamese does not
get anywhere in 8 epochs. ``1d-M4-cont`` is its equal-time control.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from pathlib import Path

import numpy as np

from edgefbg_ros.baselines import fit_baseline
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.errors import ConfigError
from edgefbg_ros.evaluate.method_comparison import compare_methods
from edgefbg_ros.evaluate.metrics import per_sample_errors
from edgefbg_ros.evaluate.predictors import predict
from edgefbg_ros.learn.sequences import predict_dataset
from edgefbg_ros.learn.train_config import PRECISIONS, OptimConfig, preset
from edgefbg_ros.learn.trainer import fit

METHODS = ('1d-M1', 'multi-M1', '1d-M2', '1d-M3', '1d-M4', 'siamese-1d-M4', '1d-M4-cont')
BASELINES = ('classical', 'ridge')
TABLES = {'Table 1: input scaling (target M1)': ['1d-M1', 'multi-M1'],
          'Table 2: target scaling and Siamese (input one-dim)':
              ['1d-M1', '1d-M2', '1d-M3', '1d-M4', 'siamese-1d-M4'],
          'Siamese vs the CNN trained as long (small scale)': ['1d-M4', 'siamese-1d-M4',
                                                               '1d-M4-cont'],
          'All methods and baselines': [*METHODS, *BASELINES]}


def add_parser(subparsers) -> None:
    """Register the ``compare`` verb."""
    p = subparsers.add_parser('compare', help="reproduce the paper's study on a data set",
                              description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, metavar='PATH',
                   help='.npz data set(s), directories of them, or bag directories')
    p.add_argument('-o', '--output', required=True, metavar='DIR')
    p.add_argument('--scale', choices=('small', 'full'), default='small')
    p.add_argument('--splits', nargs='+', choices=('random', 'sessions', 'setups'),
                   help='default: random, sessions, and setups if >= 3 setups')
    p.add_argument('--methods', nargs='+', choices=METHODS + BASELINES,
                   help='subset of methods (default: all)')
    p.add_argument('--seed', type=int, default=0, help='split and training seed')
    p.add_argument('--max-train', type=int, default=4000,
                   help='small scale: training samples per split (random subset)')
    p.add_argument('--max-minutes', type=float, default=None,
                   help='wall-time budget per trained model')
    p.add_argument('--epochs', type=int, default=None, help='override the epochs of the scale')
    p.add_argument('--precision', choices=PRECISIONS, default='auto',
                   help='training precision of the networks; auto: bf16 only where the '
                   'hardware has it natively')
    p.add_argument('--device', default='cpu')
    p.add_argument('--threads', type=int, default=0, help='torch threads (0: default)')
    p.set_defaults(func=run)


def method_config(method: str, scale: str):
    """The ``TrainConfig`` of one compared network at ``scale``."""
    siamese = method.startswith('siamese')
    cfg = preset('paper_siamese' if siamese else 'paper')
    inp, target = method.removeprefix('siamese-').split('-')[:2]
    cfg.input_scaling = {'1d': 'zscore1d', 'multi': 'zscore_multi'}[inp]
    cfg.target_scaling = target
    if scale == 'small':
        for layer in cfg.arch.conv:
            layer.channels = max(8, layer.channels // 4)
        if siamese:
            cfg.arch.head_hidden = cfg.arch.feature_dim()
            cfg.optim = OptimConfig(name='adamw', lr=1e-3, weight_decay=1e-4, momentum=0.0)
        cfg.epochs, cfg.patience = 8, 3
    return cfg.validate()


def _split_kinds(ds, requested):
    if requested:
        return list(requested)
    kinds = ['random', 'sessions']
    if len(np.unique(ds.setup)) >= 3:
        kinds.append('setups')
    return kinds


def _train_parts(ds, kind, seed, scale, max_train):

    parts = split_indices(ds, kind, seed=seed)
    train_idx = parts.train
    if scale == 'small' and len(train_idx) > max_train:
        rng = np.random.default_rng(seed)
        train_idx = np.sort(rng.choice(train_idx, max_train, replace=False))
    return ds.subset(train_idx), ds.subset(parts.val), ds.subset(parts.test)


def _fit_method(method, train, val, run_dir, args):
    """Fit one method; return its predictor and wall time (s)."""
    t0 = time.monotonic()
    if method in BASELINES:
        model = fit_baseline('modefield' if method == 'classical' else 'ridge', train)
        return model, time.monotonic() - t0
    cfg = method_config(method, args.scale)
    if args.epochs:
        cfg.epochs = args.epochs
    cfg.precision = args.precision
    cfg.threads = args.threads or cfg.threads
    base = run_dir.parent / '1d-M4'
    if method == 'siamese-1d-M4' and args.scale == 'small':
        cfg.init_from = str(base)
    elif method == '1d-M4-cont':
        if not (run_dir / 'checkpoint.pt').exists():
            shutil.copytree(base, run_dir, dirs_exist_ok=True)
        cfg.patience += cfg.epochs
        cfg.epochs *= 2
    res = fit(cfg, train, val, run_dir=run_dir,
              device=args.device, max_minutes=args.max_minutes, progress=False)
    print(f'    best val RMSE {res.best_val_rmse_mm:.2f} mm at epoch {res.best_epoch} '
          f'({len(res.history)} epochs, {res.stopped})', flush=True)
    return res.model, time.monotonic() - t0


def _predict(model, ds):
    if hasattr(model, 'regressor'):            # a trained torch network, run as the node would
        return predict_dataset(model, ds)
    return predict(model, ds.spectra, recordings=ds.recording_keys(), stamps=ds.stamp_ns)


def run(args: argparse.Namespace) -> int:
    """Train and score every method on every split; write DIR/report.md."""
    out = Path(args.output)
    out.mkdir(parents=True, exist_ok=True)
    ds = load_dataset(args.data)
    methods = list(args.methods or (*METHODS, *BASELINES))
    if args.scale == 'full' and not args.methods:
        methods.remove('1d-M4-cont')
    needs_base = ['1d-M4-cont'] + (['siamese-1d-M4'] if args.scale == 'small' else [])
    for method in needs_base:
        if method in methods and '1d-M4' not in methods:
            raise ConfigError(f'{method} needs 1d-M4 among --methods')
    results: dict[str, dict] = {}
    for kind in _split_kinds(ds, args.splits):
        train, val, test = _train_parts(ds, kind, args.seed, args.scale, args.max_train)
        print(f'split {kind}: train {len(train)}, val {len(val)}, test {len(test)}', flush=True)
        errors, rmse, timing = {}, {}, {}
        for method in methods:
            cache = out / kind / 'errors' / f'{method}.npz'
            if cache.exists():
                with np.load(cache) as z:
                    errors[method], rmse[method] = z['tip_mm'], z['rmse_mm']
                    timing[method] = float(z['seconds'])
                continue
            print(f'  {method} ...', flush=True)
            model, seconds = _fit_method(method, train, val, out / 'runs' / kind / method, args)
            tip, r = per_sample_errors(_predict(model, test), test.points)
            cache.parent.mkdir(parents=True, exist_ok=True)
            np.savez(cache, tip_mm=tip, rmse_mm=r, seconds=seconds)
            errors[method], rmse[method], timing[method] = tip, r, seconds
            print(f'    test median tip {np.nanmedian(tip):.2f} mm, RMSE '
                  f'{np.nanmedian(r):.2f} mm ({seconds:.0f} s)', flush=True)
        tables = {k: [m for m in v if m in errors] for k, v in TABLES.items()}
        res = compare_methods(errors, out / kind, rmse=rmse,
                              tables={k: v for k, v in tables.items() if v},
                              title=f'{kind} split (test n={len(test)})')
        results[kind] = {'n': {'train': len(train), 'val': len(val), 'test': len(test)},
                         'seconds': timing, **res}
    (out / 'results.json').write_text(json.dumps(results, indent=1, default=float))
    (out / 'report.md').write_text(_report(results, args, ds))
    print(f'report written to {out / "report.md"}')
    return 0


def _report(results: dict, args, ds) -> str:
    meta = ds.meta if isinstance(ds.meta, dict) else {}
    lines = ['# The paper\'s study on this data set (`edgefbg compare`)', '',
             f'Data: {", ".join(args.data)} ({len(ds)} samples, preset '
             f'{meta.get("preset", "?")}, seed {meta.get("seed", "?")}, hash '
             f'{meta.get("hash", "?")}); scale `{args.scale}`'
             + (f' (conv widths / 4, <= {args.max_train} training samples, <= 8 epochs)'
                if args.scale == 'small' else '') + f'; seed {args.seed}.', '']
    if 'random' in results:
        lines += ['## Median tip error on held-out parts relative to the random split', '',
                  '| method | random [mm] | ' + ' | '.join(
                      f'{k} [mm] | {k}/random' for k in results if k != 'random') + ' |',
                  '|---|---:|' + '---:|---:|' * (len(results) - 1)]
        rnd = results['random']['summary']
        for m in rnd:
            r = rnd[m]['tip_mm']['median']
            cells = [f'{r:.2f}' if r is not None else '–']
            for k in results:
                if k == 'random':
                    continue
                v = results[k]['summary'].get(m, {}).get('tip_mm', {}).get('median')
                cells += [f'{v:.2f}' if v is not None else '–',
                          f'{v / r:.1f}x' if v is not None and r else '–']
            lines.append(f'| {m} | ' + ' | '.join(cells) + ' |')
        lines.append('')
    for kind, res in results.items():
        body = (Path(args.output) / kind / 'comparison.md').read_text()
        body = body.replace('](tip_errors.png)', f']({kind}/tip_errors.png)')
        lines += [f'## Split `{kind}` (train {res["n"]["train"]}, val {res["n"]["val"]}, '
                  f'test {res["n"]["test"]})', '', body.split('\n', 2)[-1], '']
    return '\n'.join(lines)
