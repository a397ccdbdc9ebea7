"""What a Hyperband search runs: its options, its studies and how a worker joins one.

A stage (``search_space.STAGES``) is one study for ``layers``/``siamese`` and, for
``training``, one study per preprocessing choice and repeat (Table A2 caption). A study records
how it was set up (stage, epoch range, split, data hash, search space) and a worker refuses to
join a study set up differently: Hyperband's brackets depend on the epoch range, scores on the
data and split, and Optuna needs one distribution per parameter name (docs/tuning.md).
A worker sets up the storage and its studies under ``tune_storage.setup_lock``, so that any
number of workers may start at the same moment on a fresh storage.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
from pathlib import Path

import optuna
import sqlalchemy

from edgefbg_ros.errors import ConfigError
from edgefbg_ros.learn.train_config import TrainConfig, load_config, preset
from edgefbg_ros.tune import space as search_space
from edgefbg_ros.tune.sampler import make_pruner, make_sampler
from edgefbg_ros.tune.storage import open_storage, setup_lock, storage_url

STAGE_DEFAULT_BASE = {'layers': 'paper', 'training': 'paper', 'siamese': 'paper_siamese'}
"""Preset that fills what a stage does not search when ``--from-config`` is not given."""
CHECKED_ATTRS = ('edgefbg.stage', 'edgefbg.max_epochs', 'edgefbg.min_epochs', 'edgefbg.split',
                 'edgefbg.split_seed', 'edgefbg.data_hash', 'edgefbg.space')
"""Study attributes a joining worker must match."""


@dataclass
class TuneOptions:
    """Everything ``edgefbg tune`` needs; the CLI flags map one to one."""

    stage: str
    data: list[str]
    run_dir: Path
    storage: str | None = None
    """Optuna storage URL or ``journal:PATH``; default ``sqlite:///RUN_DIR/study.db``."""
    study: str | None = None
    """Study name (prefix for stage ``training``); default ``edgefbg-<stage>``."""
    trials: int = 50
    """Target of trained trials per study, shared by all workers."""
    timeout: float | None = None
    """Wall seconds for this worker; no trial starts after it (a running one finishes)."""
    max_epochs: int = 27
    min_epochs: int = 1
    split: str = 'sessions'
    split_seed: int = 0
    sampler: str = 'random'
    seed: int = 0
    device: str = 'cpu'
    threads: int = 0
    from_config: str | None = None
    """Base configuration (YAML or preset); stage 2 takes its layers, stage 3 everything."""
    space: str | None = None
    """YAML narrowing the search space (``search_space.SearchSpace`` keys); default Tables
    A1–A3."""
    preprocessing: list[tuple[str, str]] = field(
        default_factory=lambda: list(search_space.PREPROCESSING))
    repeats: int = search_space.REPEATS
    reference: bool = True
    """Stage 1: enqueue the paper's architecture as a trial (never pruned) as the accuracy and
    latency reference of the Pareto table."""
    heartbeat_s: int = 60
    keep_checkpoints: bool = False
    progress: bool = True


@dataclass(frozen=True)
class StudyPlan:
    """One Optuna study of a stage: its name, base configuration and seed."""

    name: str
    base: TrainConfig
    seed: int
    label: dict = field(default_factory=dict)


def base_config(opts: TuneOptions) -> TrainConfig:
    """The configuration a stage samples into: ``--from-config`` or the stage's preset.

    Stage 1 without ``--from-config`` uses the paper preset with absolute-coordinate targets
    (M1) and one-dim z-scaling, as the paper's stage-1 network was trained (Fig. 3 caption).
    """
    if opts.from_config is None:
        cfg = preset(STAGE_DEFAULT_BASE[opts.stage])
        if opts.stage == 'layers':
            cfg.input_scaling, cfg.target_scaling = 'zscore1d', 'M1'
    else:
        cfg = load_config(opts.from_config)
    cfg = copy.deepcopy(cfg)
    cfg.epochs = opts.max_epochs
    cfg.device = opts.device
    cfg.threads = opts.threads
    cfg.max_minutes = None
    return cfg


def study_plans(opts: TuneOptions) -> list[StudyPlan]:
    """The studies of a stage.

    One for ``layers``/``siamese``; for ``training`` one per preprocessing choice and repeat
    (Table A2 caption), with seeds ``seed + repeat``.
    """
    base = base_config(opts)
    name = opts.study or f'edgefbg-{opts.stage}'
    if opts.stage != 'training':
        return [StudyPlan(name, base, opts.seed)]
    plans = []
    for inp, tgt in opts.preprocessing:
        for r in range(opts.repeats):
            cfg = copy.deepcopy(base)
            cfg.input_scaling, cfg.target_scaling, cfg.seed = inp, tgt, opts.seed + r
            plans.append(StudyPlan(f'{name}-{inp}-{tgt}-r{r}', cfg, opts.seed + r,
                                   {'input_scaling': inp, 'target_scaling': tgt, 'repeat': r}))
    return plans


def _study_attrs(opts: TuneOptions, plan: StudyPlan, data_hash: str) -> dict:
    return {'edgefbg.stage': opts.stage, 'edgefbg.max_epochs': opts.max_epochs,
            'edgefbg.min_epochs': opts.min_epochs, 'edgefbg.split': opts.split,
            'edgefbg.split_seed': opts.split_seed, 'edgefbg.data_hash': data_hash,
            'edgefbg.space': search_space.load_space(opts.space).to_dict(),
            'edgefbg.label': plan.label, 'edgefbg.base_config': plan.base.to_dict()}


def open_study(storage, plan: StudyPlan, opts: TuneOptions, data_hash: str) -> optuna.Study:
    """Create or join a study; refuse (ConfigError) to join one that was set up differently."""
    study = optuna.create_study(storage=storage, study_name=plan.name, direction='minimize',
                                sampler=make_sampler(opts.sampler, plan.seed),
                                pruner=make_pruner(opts.min_epochs, opts.max_epochs),
                                load_if_exists=True)
    wanted = _study_attrs(opts, plan, data_hash)
    have = study.user_attrs
    for key in CHECKED_ATTRS:
        if key in have and have[key] != wanted[key]:
            raise ConfigError(f'study {plan.name!r} was created with {key[8:]}={have[key]!r}, '
                              f'this run asks {wanted[key]!r}: use another --study or storage')
    for key, value in wanted.items():
        if key not in have:
            study.set_user_attr(key, value)
    if opts.stage == 'layers' and opts.reference:
        params = search_space.paper_layer_params(plan.base.optim, plan.base.arch.dropout)
        study.enqueue_trial(params, user_attrs={'reference': 'paper CNN'}, skip_if_exists=True)
    return study


def join_studies(opts: TuneOptions, data_hash: str
                 ) -> tuple[optuna.storages.BaseStorage, list[tuple[StudyPlan, optuna.Study]]]:
    """Open the storage and create or join every study of the stage, one worker at a time.

    Returns the storage and ``(plan, study)`` per study, in ``study_plans`` order; a database
    that cannot be reached or opened is a ``ConnectionError`` naming ``--storage``.
    """
    plans = study_plans(opts)
    try:
        with setup_lock(opts.storage, opts.run_dir):
            storage = open_storage(opts.storage, opts.run_dir, opts.heartbeat_s)
            studies = [open_study(storage, plan, opts, data_hash) for plan in plans]
    except sqlalchemy.exc.OperationalError as exc:
        reason = str(exc.orig).strip().splitlines()[0] if exc.orig else str(exc)
        raise ConnectionError(f'--storage {storage_url(opts.storage, opts.run_dir)}: cannot '
                              f'open the database: {reason}') from None
    return storage, list(zip(plans, studies))
