"""``edgefbg tune``: the paper's Hyperband search in three stages on Optuna (docs/tuning.md).

Several processes given the same ``--storage`` and ``--study`` work on one study together;
killing one and starting it again continues where the study stands.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from edgefbg_ros.tune import space as search_space
from edgefbg_ros.tune.plan import TuneOptions
from edgefbg_ros.tune.run import tune
from edgefbg_ros.tune.sampler import SAMPLERS


def _preprocessing(text: str) -> list[tuple[str, str]]:
    """``zscore1d:M4,zscore_multi:M1`` -> [('zscore1d', 'M4'), ('zscore_multi', 'M1')]."""
    out = []
    for item in filter(None, text.split(',')):
        inp, sep, tgt = item.partition(':')
        if not sep:
            raise argparse.ArgumentTypeError(f'{item!r}: expected INPUT:TARGET, e.g. zscore1d:M4')
        out.append((inp, tgt))
    return out


def add_parser(subparsers) -> None:
    """Register ``edgefbg tune``."""
    p = subparsers.add_parser(
        'tune', help='Hyperband search on Optuna',
        description='Hyperband search (seed §2.1, Tables A1-A3) on Optuna: stage layers '
                    '(Table A1), training (Table A2, one search per preprocessing choice and '
                    'repeat), siamese (Table A3).')
    p.add_argument('--stage', choices=tuple(search_space.STAGES), required=True)
    p.add_argument('--data', nargs='+', required=True, help='.npz data set(s) or bag dirs')
    p.add_argument('-o', '--out', type=Path, required=True, help='run directory')
    p.add_argument('--storage', default=None,
                   help='Optuna storage URL (sqlite:///f.db, postgresql://u:p@host/db) or '
                        'journal:PATH for the journal file backend; default '
                        'sqlite:///RUN_DIR/study.db')
    p.add_argument('--study', default=None, help='study name (default edgefbg-STAGE)')
    p.add_argument('--trials', type=int, default=50,
                   help='trained trials per study, shared by all workers (default 50)')
    p.add_argument('--timeout', type=float, default=None,
                   help='wall seconds for this worker; no trial starts after it')
    p.add_argument('--max-epochs', type=int, default=27, help='Hyperband max resource')
    p.add_argument('--min-epochs', type=int, default=1, help='Hyperband min resource')
    p.add_argument('--split', choices=('sessions', 'random', 'setups'), default='sessions',
                   help='validation split (random reproduces the paper; default sessions)')
    p.add_argument('--split-seed', type=int, default=0)
    p.add_argument('--sampler', choices=SAMPLERS, default='random')
    p.add_argument('--seed', type=int, default=0, help='sampler seed')
    p.add_argument('--device', default='cpu', help='cpu, cuda, cuda:1, ...')
    p.add_argument('--threads', type=int, default=0, help='torch threads per worker (0: default)')
    p.add_argument('--from-config', default=None,
                   help='base config YAML or preset; stage training takes its layers (the '
                        'stage-1 best_config.yaml), stage siamese everything')
    p.add_argument('--space', default=None,
                   help='YAML narrowing the search space (keys of search_space.SearchSpace)')
    p.add_argument('--preprocessing', type=_preprocessing, default=None,
                   help='stage training: INPUT:TARGET list (default all 8 combinations)')
    p.add_argument('--repeats', type=int, default=search_space.REPEATS,
                   help='stage training: searches per choice (default 3)')
    p.add_argument('--no-reference', action='store_true',
                   help='stage layers: do not enqueue the paper CNN as the reference trial')
    p.add_argument('--heartbeat', type=int, default=60,
                   help='RDB heartbeat seconds (a dead worker\'s trial is re-queued after 2)')
    p.add_argument('--keep-checkpoints', action='store_true',
                   help='keep each trial\'s .pt files (ONNX and history are always kept)')
    p.add_argument('--report-only', action='store_true',
                   help='write the reports from the storage without running trials')
    p.add_argument('--no-progress', action='store_true')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Run or join the search, then print where the reports are.

    The run loop imports torch; ``edgefbg --help`` imports no verb module, so that costs only
    ``edgefbg tune`` itself (``cli/__init__``).
    """
    opts = TuneOptions(
        stage=args.stage, data=list(args.data), run_dir=args.out, storage=args.storage,
        study=args.study, trials=args.trials, timeout=args.timeout, max_epochs=args.max_epochs,
        min_epochs=args.min_epochs, split=args.split, split_seed=args.split_seed,
        sampler=args.sampler, seed=args.seed, device=args.device, threads=args.threads,
        from_config=args.from_config, space=args.space,
        preprocessing=args.preprocessing or list(search_space.PREPROCESSING),
        repeats=args.repeats, reference=not args.no_reference, heartbeat_s=args.heartbeat,
        keep_checkpoints=args.keep_checkpoints, progress=not args.no_progress)
    if args.report_only:
        opts.trials, opts.timeout = 1, 0.0
    result = tune(opts)
    print(json.dumps(result, indent=2, default=str))
    return 0
