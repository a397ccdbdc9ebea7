"""``edgefbg train``: train the paper's CNN or Siamese network on a data set (docs/design.md §8).

::

    edgefbg train --data train.npz --val val.npz --config CONFIG.yaml -o RUN_DIR
    edgefbg train --data all.npz --config paper_siamese --split sessions -o RUN_DIR
    edgefbg train --data BAG... --config tiny -o RUN_DIR --max-minutes 5 --device cuda
    edgefbg train --data sim:paper --sim-setups 24 --val val.npz --config paper -o RUN_DIR
    edgefbg train --data sim:FIBER.yaml MY_FIBER/ --sim-new-setups --val val.npz -o RUN_DIR
    edgefbg train --data MY_FIBER/ --init-from models/edgefbg_siamese.onnx -o RUN_DIR

``--config`` is a YAML written by ``edgefbg tune`` / ``save_config`` or a preset name
(``paper``, ``paper_siamese``, ``tiny``, ``tiny_siamese``, ``finetune``). Without it
``--init-from`` supplies the network: an exported model's own (from its metadata) with the
``finetune`` preset's training settings, or a run directory's ``config.yaml``; so
``edgefbg train --data MY_FIBER/ --init-from models/edgefbg_siamese.onnx --init-scaling refit
-o RUN_DIR`` fine-tunes the shipped model on a user's recordings. With a single ``--data`` and no
``--val`` the data are split by ``--split`` (default ``sessions``: whole recordings held out for
validation and test) and the test part is scored into ``RUN_DIR/test_metrics.json``. Running
the same command again on the same RUN_DIR resumes an interrupted run; it is refused when the
data or the ``--init-from`` file's weights changed since (a re-simulated set, a replaced model
file). With ``--val``,
``--test`` names held-out data that the final model is scored on instead.

``--data sim:PRESET`` trains on new twin recordings in every epoch
(``edgefbg_ros.sim.recordings``: ``--sim-sessions`` recordings of ``--sim-seconds`` on each of
``--sim-setups`` setups, session seed ``--sim-seed`` + epoch - 1); it needs ``--val``
recordings simulated with a seed outside those. ``--sim-new-setups`` draws new setups in
every epoch as well (indices from ``--sim-first-setup`` on; held-out setups must lie outside).
``--data sim:FIBER.yaml`` simulates a fitted fiber (``edgefbg twin fit``, docs/design.md §5a)
instead of a preset's; paths after the ``sim:`` source are recordings that join every epoch
(a user's own days beside the twin of their fiber).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys

from edgefbg_ros.cli.simulate import add_sim_set
from edgefbg_ros.contract import INPUT_NORMALIZATIONS
from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import SPLIT_CHOICES
from edgefbg_ros.errors import ConfigError
from edgefbg_ros.learn.experiment import score_test, train_on_split
from edgefbg_ros.learn.init_source import config_from_source
from edgefbg_ros.learn.run_files import epoch_record
from edgefbg_ros.learn.train_config import INIT_SCALINGS, PRECISIONS, SHAPE_PRIORS, load_config
from edgefbg_ros.learn.trainer import fit
from edgefbg_ros.sim.recordings import SETUPS_PER_SENSOR, SIM_PREFIX, EpochRecordings


def add_parser(subparsers) -> None:
    """Register the ``train`` verb."""
    p = subparsers.add_parser('train', help='train a CNN / Siamese model',
                              description=__doc__.split('\n\n')[0])
    p.add_argument('--data', nargs='+', required=True, metavar='PATH',
                   help='.npz data set(s), directories of them, or bag directories; or '
                   'sim:PRESET or sim:FIBER.yaml (a fitted fiber, `edgefbg twin fit`) for new '
                   'twin recordings every epoch (needs --val), optionally followed by '
                   'recordings that join every epoch')
    p.add_argument('--val', nargs='+', metavar='PATH', help='validation data (no split then)')
    p.add_argument('--test', nargs='+', metavar='PATH',
                   help='with --val: held-out test data, scored into RUN_DIR/test_metrics.json '
                   '(which export copies into the model card)')
    p.add_argument('--config', default=None,
                   help='CONFIG.yaml or a preset name; without it, --init-from\'s own: an '
                   "exported model's network with the finetune preset's training settings, or a "
                   "run directory's config.yaml")
    p.add_argument('-o', '--output', required=True, metavar='RUN_DIR')
    p.add_argument('--max-minutes', type=float, default=None, help='wall-time budget')
    p.add_argument('--device', default=None, help='cpu | cuda (default: the config\'s)')
    p.add_argument('--split', choices=SPLIT_CHOICES, default='sessions',
                   help='split of a single --data (default: sessions)')
    p.add_argument('--seed', type=int, default=0, help='split seed (default: 0)')
    p.add_argument('--epochs', type=int, default=None, help='override the config\'s epochs')
    p.add_argument('--init-from', metavar='RUN_DIR|MODEL.onnx', default=None,
                   help='initialise matching weights from another run (e.g. Siamese from CNN) '
                   'or from an exported model such as models/edgefbg_cnn.onnx')
    p.add_argument('--init-scaling', choices=INIT_SCALINGS, default=None,
                   help="with --init-from: keep the source's input scaling (source, the "
                   "default: more data of the same sensor) or refit it on --data (refit: a "
                   'new sensor, e.g. your own fiber)')
    p.add_argument('--input-normalization', choices=INPUT_NORMALIZATIONS, default=None,
                   help="frame: divide each spectrum by its own mean count before the input "
                   "scaling, so a day's source power and connector loss cancel (default: the "
                   "config's, or the --init-from model's)")
    p.add_argument('--input-noise-floor', type=float, default=None, metavar='C',
                   help='zscore_multi: regularize the whitening, a direction of noise alone '
                   "keeps variance 1 / (1 + C) (default: the config's)")
    p.add_argument('--temporal-frames', type=int, default=None, metavar='F',
                   help='a model of the recent past: a causal filter over the last F frames '
                   "(11 = 100 ms before the current one at 100 Hz; 1 = none; default: the "
                   "config's), exported with a state the node resets after a gap "
                   '(docs/design.md §4)')
    p.add_argument('--shape-prior', choices=SHAPE_PRIORS, default=None,
                   help="curvature_bishop target: what the head predicts; pca: a code of the "
                   'station fields the training shapes take (a learned shape prior), spline: '
                   "the stations themselves (default: the config's)")
    p.add_argument('--prior-components', type=int, default=None, metavar='C',
                   help="with --shape-prior pca: the code's length (default: the config's)")
    p.add_argument('--threads', type=int, default=None, help='torch intra-op threads')
    p.add_argument('--precision', choices=PRECISIONS, default=None,
                   help='training precision; auto (the presets\' default): bf16 only where the '
                   'CPU/GPU has it natively (the log says which)')
    p.add_argument('--no-progress', action='store_true', help='no progress bar')
    p.add_argument('--tolerance-ms', type=float, default=None,
                   help='stamp pairing tolerance for bags')
    sim = EpochRecordings()
    p.add_argument('--sim-sessions', type=int, default=sim.sessions,
                   help=f'with sim:PRESET: recordings per setup, epoch (default {sim.sessions})')
    p.add_argument('--sim-setups', type=int, default=sim.setups,
                   help=f'with sim:PRESET: setups (default {sim.setups})')
    p.add_argument('--sim-seconds', type=float, default=sim.seconds,
                   help=f'with sim:PRESET: seconds per recording (default {sim.seconds})')
    p.add_argument('--sim-seed', type=int, default=sim.seed,
                   help=f'with sim:PRESET: session seed of epoch 1 (default {sim.seed})')
    p.add_argument('--sim-first-setup', type=int, default=sim.first_setup,
                   help=f'with sim:PRESET: index of the first setup (default {sim.first_setup})')
    p.add_argument('--sim-new-setups', action='store_true',
                   help='with sim:PRESET: new setups in every epoch (domain randomization of '
                   'the lab day), indices from --sim-first-setup on')
    p.add_argument('--sim-known-setups', type=int, default=sim.known_setups, metavar='K',
                   help='with --sim-new-setups: also new recordings of setups 0..K-1 in every '
                   'epoch, so a continued model keeps the setups it knew (default '
                   f'{sim.known_setups})')
    p.add_argument('--sim-mix', nargs='*', default=list(sim.mix), metavar='PRESET',
                   help='with sim:PRESET: more presets whose recordings of the same setups and '
                   'seeds join every epoch, e.g. smooth beside paper: both shape priors (none '
                   'given: none)')
    add_sim_set(p, 'with sim:PRESET: override a simulator constant (as simulate --set)')
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Train, print the best validation score (and the test metrics of a split or --test)."""
    if args.config is not None:
        config = load_config(args.config)
    elif args.init_from is not None:
        config, where = config_from_source(args.init_from)
        print(f'config: {where}', file=sys.stderr)
    else:
        raise ConfigError('train needs --config (a YAML or a preset name) or --init-from (a '
                          'model or run whose network to continue)')
    for name in ('epochs', 'init_from', 'init_scaling', 'input_normalization',
                 'input_noise_floor', 'threads', 'device', 'precision'):
        value = getattr(args, name)
        if value is not None:
            setattr(config, name, value)
    if args.temporal_frames is not None:
        config.temporal = dataclasses.replace(config.temporal, frames=args.temporal_frames)
    for flag, key in ((args.shape_prior, 'prior'), (args.prior_components, 'components')):
        if flag is not None:
            config.curvature = dataclasses.replace(config.curvature, **{key: flag})
    config.validate()
    kwargs = {} if args.tolerance_ms is None else {'tolerance_ms': args.tolerance_ms}
    common = {'run_dir': args.output, 'device': config.device,
              'max_minutes': args.max_minutes, 'progress': not args.no_progress}
    if args.test and not args.val:
        raise ConfigError('--test needs --val (without --val the test part is a split of --data)')
    test = load_dataset(args.test, **kwargs) if args.test else None
    if args.data[0].startswith(SIM_PREFIX):
        return _run_on_fresh_recordings(args, config, common, kwargs, test)
    ds = load_dataset(args.data, **kwargs)
    if args.val:
        res = fit(config, ds, load_dataset(args.val, **kwargs), **common)
        _print_result(args, res, _score_held_out(args, res, test))
    else:
        exp = train_on_split(config, ds, args.split, seed=args.seed, **common)
        _print_result(args, exp.result, exp.metrics)
    return 0


def _score_held_out(args, res, test) -> dict | None:
    """Metrics of the final model on the ``--test`` data (None without them)."""
    if test is None:
        return None
    label = {'split': 'held-out', 'data': list(args.test), 'hash': test.meta.get('hash')}
    return score_test(res, test, args.output, label).metrics


def _print_result(args, res, metrics: dict | None) -> None:
    tip = epoch_record(res.history, res.best_epoch).get('val_tip_median_mm', float('nan'))
    print(f'best epoch {res.best_epoch} (on the validation {res.config.select_on}): RMSE '
          f'{res.best_val_rmse_mm:.3f} mm, tip median {tip:.3f} mm ({len(res.history)} epochs, '
          f'stopped: {res.stopped}, '
          f'{res.info["wall_s"] / 60:.1f} min) -> {args.output}')
    if metrics is not None:
        print(f'test ({metrics["split"]}): tip {json.dumps(metrics["tip_mm"])}; '
              f'RMSE {json.dumps(metrics["rmse_mm"])}')


def epoch_recordings(args: argparse.Namespace, with_data=None) -> EpochRecordings:
    """The ``--data sim:PRESET`` source that the ``--sim-*`` options describe.

    ``with_data``: recorded samples that join every epoch (``--data sim:FIBER.yaml DATA...``).
    """
    return EpochRecordings(args.data[0][len(SIM_PREFIX):], sessions=args.sim_sessions,
                           setups=args.sim_setups, seconds=args.sim_seconds,
                           seed=args.sim_seed, first_setup=args.sim_first_setup,
                           new_setups=args.sim_new_setups, known_setups=args.sim_known_setups,
                           mix=tuple(args.sim_mix), overrides=tuple(args.sim_overrides),
                           with_data=with_data)


def _run_on_fresh_recordings(args, config, common: dict, kwargs: dict, test) -> int:
    """``--data sim:PRESET``: new recordings every epoch, early stopping on ``--val``."""
    if not args.val:
        raise ConfigError(f'--data {SIM_PREFIX}PRESET needs --val (held-out recordings, e.g. '
                          'simulated with another seed)')
    if any(d.startswith(SIM_PREFIX) for d in args.data[1:]):
        raise ConfigError(f'--data takes one {SIM_PREFIX} source, first')
    extra = load_dataset(args.data[1:], **kwargs) if len(args.data) > 1 else None
    source = epoch_recordings(args, extra)
    most = source.max_epochs()
    if most is not None and config.epochs > most:
        end = source.first_setup + most * source.setups
        wider = end + source.setups
        print(f'edgefbg train: {SIM_PREFIX}{source.preset} has never-drawn setups for {most} '
              f'epochs of {source.setups} (indices {source.first_setup}..{end - 1}): epochs '
              f'capped at {most} (more: --sim-set {SETUPS_PER_SENSOR}=N, N >= {wider}; '
              "sensor 0's setups keep their recordings)", file=sys.stderr)
        config.epochs = most
    val = load_dataset(args.val, **kwargs)
    source.check_held_out(val, config.epochs)
    if test is not None:
        source.check_held_out(test, config.epochs, what='test')
    res = fit(config, source(1), val, train_source=source, **common)
    _print_result(args, res, _score_held_out(args, res, test))
    return 0
