"""Fine-tuning the shipped model on a never-seen sensor vs training from scratch (issue 13 item 3).

A user's fiber is not the twin's: its gratings differ (the twin's *sensor* level,
``simulate --sensors`` / ``--first-sensor``). The shipped model
(``models/edgefbg_siamese.onnx``, the paper CNN trained on sensor 0) is fine-tuned on the first L
minutes of recordings of another sensor
(``edgefbg train --init-from models/edgefbg_siamese.onnx``: by default the configuration that
command takes without ``--config``, the file's own network with the ``finetune`` preset's
training settings, which for both shipped files is ``models/configs/cnn24_multi_silu.yaml``;
cards before f3374f0 (2026-12-22) passed that YAML; ``cnn24_multi.yaml`` for the sigmoid net
``edgefbg_cnn@1b25f2e22586``,
``cnn24_stage1.yaml`` for the z-scored models before it), the regressor's weights taken from
the file's initializers, its
folded decoder parameters recovered (``learn.init_source``; before fa73119, 2026-12-18, they
started from zero), and its input scaling kept or, ``--init-scaling refit``, refitted on the new
sensor's recordings), and
the same configuration is trained from random weights on the same recordings for the same
epochs. Both are scored on held-out sessions of that sensor (other seeds, the same setups), by
tip error per sample; Tukey HSD compares the two at each length (consecutive samples are
correlated, so the p-values are optimistic). The benchmark reads no ``truth_`` key.

    .venv/bin/python benchmarks/bench_finetune.py [--sensor 3] [--minutes 1 2 5] [--epochs 4]
        [--stride 2] [--threads 2] [--config CONFIG.yaml] [--model models/edgefbg_siamese.onnx]

``--stride`` keeps every k-th frame of the recordings for training (100 Hz frames overlap by
two spectra; this bounds the CPU time). The last 15 % of each training recording (in time) is
the validation part that picks the best epoch. Prints a markdown table and the Tukey rows.
"""

import argparse
import time
from pathlib import Path

import numpy as np
from bench_tables import as_dataset, print_error_table

from edgefbg_ros.contract import SHIPPED_MODEL
from edgefbg_ros.data.dataset.load import Dataset
from edgefbg_ros.evaluate.method_comparison import tukey_table
from edgefbg_ros.evaluate.metrics import per_sample_errors
from edgefbg_ros.learn import fit
from edgefbg_ros.learn.init_source import config_from_source
from edgefbg_ros.learn.network import predict_points
from edgefbg_ros.learn.train_config import INIT_SCALINGS, TrainConfig, load_config
from edgefbg_ros.sim import simulate_dataset

REPO = Path(__file__).resolve().parents[1]
SESSION_S = 60.0
"""Each training recording is one minute: L minutes = L sessions."""


def time_split(ds: Dataset, val_fraction: float, stride: int) -> tuple[Dataset, Dataset]:
    """Per session: the first part (every ``stride``-th frame) trains, the last validates."""
    train, val = [], []
    for s in np.unique(ds.session):
        idx = np.flatnonzero(ds.session == s)
        cut = int(round(len(idx) * (1.0 - val_fraction)))
        train.append(idx[:cut:stride])
        val.append(idx[cut::stride])
    return ds.subset(np.concatenate(train)), ds.subset(np.concatenate(val))


def parser() -> argparse.ArgumentParser:
    """This benchmark's options (bench_new_day.py reuses them)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument('--model', default=str(REPO / SHIPPED_MODEL))
    ap.add_argument('--config', default=None,
                    help="training configuration, YAML or preset name (default: --model's own "
                    "network with the finetune preset's settings, as train --init-from without "
                    '--config; another one re-initializes what does not fit, e.g. the head)')
    ap.add_argument('--init-scaling', choices=INIT_SCALINGS, default='source',
                    help="the fine-tuned run's input scaling: the model's own or refitted on "
                    "the new sensor's recordings (train --init-scaling)")
    ap.add_argument('--sensor', type=int, default=3, help='the never-seen sensor')
    ap.add_argument('--setups', type=int, default=1, help='setups of that sensor recorded')
    ap.add_argument('--minutes', nargs='+', type=float, default=[1, 2, 5])
    ap.add_argument('--epochs', type=int, default=4)
    ap.add_argument('--stride', type=int, default=2)
    ap.add_argument('--test-sessions', type=int, default=2)
    ap.add_argument('--test-seconds', type=float, default=30.0)
    ap.add_argument('--threads', type=int, default=2)
    ap.add_argument('--out', default='runs/bench_finetune')
    return ap


def finetune_errors(args: argparse.Namespace) -> dict[str, dict[float, np.ndarray]]:
    """Per-sample test tip errors: ``{'fine-tuned'|'from scratch': {minutes: errors}}``."""
    t0 = time.perf_counter()
    sessions = int(np.ceil(max(args.minutes)))
    record = as_dataset(simulate_dataset('paper', sessions=sessions, seconds=SESSION_S, seed=51,
                                         setups=args.setups, first_sensor=args.sensor),
                        'bench_finetune')
    test = simulate_dataset('paper', sessions=args.test_sessions, seconds=args.test_seconds,
                            seed=52, setups=args.setups, first_sensor=args.sensor)
    print(f'sensor {args.sensor}: {sessions} x {SESSION_S:g} s recorded per setup, test '
          f'{args.test_sessions} x {args.test_seconds:g} s (other seed), '
          f'{time.perf_counter() - t0:.0f} s', flush=True)
    order = np.unique(record.session)
    base = load_config(args.config) if args.config else config_from_source(args.model)[0]
    errs: dict[str, dict[float, np.ndarray]] = {'fine-tuned': {}, 'from scratch': {}}
    for minutes in args.minutes:
        per_setup = int(round(minutes * 60.0 / SESSION_S))
        keep = np.isin(record.session, [s for s in order
                                        if list(order).index(s) % sessions < per_setup])
        train, val = time_split(record.subset(np.flatnonzero(keep)), 0.15, args.stride)
        for name, init in (('fine-tuned', args.model), ('from scratch', None)):
            cfg = TrainConfig.from_dict(base.to_dict())
            cfg.epochs, cfg.init_from, cfg.threads = args.epochs, init, args.threads
            cfg.init_scaling = args.init_scaling
            # resume=False: a run directory left by an earlier invocation (of another model
            # file at the same path, say) must not stand in for this one's training
            res = fit(cfg, train, val, run_dir=Path(args.out) / f'{name[:4]}_{minutes:g}min',
                      progress=False, resume=False)
            pred = predict_points(res.model, test['spectra'])
            errs[name][minutes] = per_sample_errors(pred, test['points'])[0]
            print(f'{minutes:g} min, {name}: {len(train)} training samples, best epoch '
                  f'{res.best_epoch}/{args.epochs}, val {res.best_val_rmse_mm:.1f} mm RMSE, '
                  f'test tip median {np.nanmedian(errs[name][minutes]):.1f} mm, '
                  f'{time.perf_counter() - t0:.0f} s', flush=True)
    return errs


def main():
    args = parser().parse_args()
    t0 = time.perf_counter()
    errs = finetune_errors(args)
    config = args.config or "the model's own network, finetune preset"
    print(f'\nNever-seen sensor {args.sensor} of the `paper` twin ({args.setups} setup(s)); '
          f'{config}, {args.epochs} epochs, stride {args.stride}, input scaling '
          f'{args.init_scaling}; base model '
          f'{Path(args.model).name}. Test tip error median [mm] (mean):\n')
    print_error_table({k: {m: [e] for m, e in per.items()} for k, per in errs.items()},
                      args.minutes, 'min')
    print('\nTukey HSD on the tip error (fine-tuned - from scratch, mm; alpha 0.05):')
    for m in args.minutes:
        for r in tukey_table({'fine-tuned': errs['fine-tuned'][m],
                              'from scratch': errs['from scratch'][m]}):
            print(f"- {m:g} min: {r['mean_diff_mm']:+.1f} [{r['ci_low_mm']:+.1f}, "
                  f"{r['ci_high_mm']:+.1f}], p = {r['pvalue']:.2g}"
                  f"{' (significant)' if r['significant'] else ''}")
    print(f'\nwall {time.perf_counter() - t0:.0f} s')


if __name__ == '__main__':
    main()
