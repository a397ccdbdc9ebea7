"""Hyperband search on Optuna: studies, storages, workers, the objective (seed §2.1).

The paper tunes with Keras Tuner's Hyperband; here Optuna's ``HyperbandPruner`` (reduction
factor 3, resource = epochs from ``min_epochs`` to ``max_epochs``) prunes trials that the
training loop reports on after every epoch, and ``RandomSampler`` draws configurations as the
paper's Hyperband does (TPE by option). Differences from Keras Tuner, accepted here: pruned
trials stop instead of being resumed, and the trial count is set by ``--trials`` rather than by
the bracket sizes (ros2_ml_ecosystem.md §5.2).

Objective: the best validation RMSE in mm after inverse target scaling (``fit`` computes it),
so scores compare across losses and scalings; on the ``sessions`` split by default
(``random`` reproduces the paper's 80/10/10). The test part of the split is never touched.

Storage: an embedded SQLite file ``RUN_DIR/study.db`` by default; any RDB URL
(``postgresql://...``, ``mysql://...``, ``sqlite:///...``); or Optuna's journal file backend
with ``journal:PATH`` (or a path ending in ``.journal``/``.log``). Many workers (processes, on
one or many machines) join one study by pointing at the same storage and study name.

Trial accounting: ``--trials N`` is the study's target of *trained* trials (COMPLETE or pruned
by Hyperband; rejected configurations and failures do not count), shared by all workers: a
worker stops when trained + still-running trials reach N, so N workers overshoot by at most
N - 1 only in a rare race. Sampling is seeded per trial (``TrialSeededRandomSampler``), so
workers and restarts never draw the same configuration twice and trial ``k`` is reproducible.

Resume: a killed worker leaves its trial RUNNING. With an RDB storage, Optuna's heartbeat marks
it FAIL after the grace period and ``RetryHeartbeatStaleTrialCallback`` re-queues its
parameters; on the same host a restarted worker does so at once for trials whose worker process
is gone (the journal backend has no heartbeat). The next worker picks the re-queued trial up.

Inference cost: every trial stores ``macs`` (``search_space.arch_macs``) and, when it completes,
``ort_ms``: the median wall time of one batch-1 ``onnxruntime`` run (CPU, one thread) of the
trial's exported ONNX model (``export_onnx``: scaling, network, inverse scaling), measured on
a validation sample. One thread keeps timings comparable on a shared machine.
"""

from __future__ import annotations

import copy
import os
import socket
import time
import warnings
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from statistics import median

import numpy as np
import optuna
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

from edgefbg_ros.contract import MODEL_INPUT
from edgefbg_ros.learn import search_space
from edgefbg_ros.learn.config import TrainConfig, load_config, preset

STAGE_DEFAULT_BASE = {'layers': 'paper', 'training': 'paper', 'siamese': 'paper_siamese'}
"""Preset that fills what a stage does not search when ``--from-config`` is not given."""
FAILED_IN_A_ROW = 3
"""A worker whose trials fail (exception, non-finite score) this many times in a row stops:
a broken data set or device should not burn the budget."""
REJECTED_IN_A_ROW = 200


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


class TrialSeededRandomSampler(optuna.samplers.RandomSampler):
    """Random sampling whose draws depend only on (seed, trial number, parameter name).

    A plain seeded ``RandomSampler`` gives every worker, and every restart of a worker, the same
    stream, so parallel or resumed searches would evaluate the same configurations again.
    Trial numbers are unique in a study, so keying the stream on them makes every trial's
    configuration distinct across workers and reproducible from the seed.
    """

    def __init__(self, seed: int = 0) -> None:
        super().__init__(seed=seed)
        self._base_seed = int(seed)

    def sample_independent(self, study, trial, param_name, param_distribution):
        """Draw ``param_name`` from a generator seeded by (seed, trial number, name)."""
        key = zlib.crc32(f'{self._base_seed}/{trial.number}/{param_name}'.encode())
        return optuna.samplers.RandomSampler(seed=key).sample_independent(
            study, trial, param_name, param_distribution)


def make_sampler(kind: str, seed: int) -> optuna.samplers.BaseSampler:
    """``random`` (the paper's Hyperband) or ``tpe``.

    TPE is seeded with (seed, process id) so that parallel workers do not propose identical
    start-up configurations; with several workers a TPE search is not bit-reproducible anyway.
    ``constant_liar`` keeps concurrent workers from piling onto one point.
    """
    if kind == 'random':
        return TrialSeededRandomSampler(seed)
    if kind == 'tpe':
        return optuna.samplers.TPESampler(seed=(seed * 100_003 + os.getpid()) % 2**31,
                                          constant_liar=True)
    raise ValueError(f"unknown sampler {kind!r}; choose 'random' or 'tpe'")


def make_pruner(min_epochs: int, max_epochs: int) -> optuna.pruners.HyperbandPruner:
    """Optuna's Hyperband with reduction factor 3 over epochs (Keras Tuner's ``factor=3``)."""
    if not 1 <= min_epochs <= max_epochs:
        raise ValueError(f'need 1 <= --min-epochs <= --max-epochs, got {min_epochs}, '
                         f'{max_epochs}')
    return optuna.pruners.HyperbandPruner(min_resource=min_epochs, max_resource=max_epochs,
                                          reduction_factor=3)


def journal_path(spec: str | None) -> Path | None:
    """The journal file named by a storage spec, or None if it names an RDB URL."""
    if spec is None:
        return None
    if spec.startswith('journal:'):
        return Path(spec[len('journal:'):].removeprefix('//'))
    if '://' not in spec and Path(spec).suffix in ('.journal', '.log'):
        return Path(spec)
    return None


def storage_url(spec: str | None, run_dir: Path) -> str:
    """The storage a spec names, as a string for reports (passwords hidden)."""
    if spec is None:
        return f'sqlite:///{(run_dir / "study.db").resolve()}'
    if journal_path(spec) is not None:
        return f'journal:{journal_path(spec).resolve()}'
    if '://' not in spec:
        raise ValueError(f'--storage {spec!r} is neither an Optuna storage URL '
                         f'(sqlite:///f.db, postgresql://user@host/db) nor journal:PATH')
    from sqlalchemy.engine import make_url

    return make_url(spec).render_as_string(hide_password=True)


def open_storage(spec: str | None, run_dir: Path, heartbeat_s: int = 60):
    """An Optuna storage for ``spec`` (see the module docstring).

    RDB storages get a heartbeat (a worker killed mid-trial is failed after 2 heartbeats and its
    parameters re-queued once). SQLite gets a 60 s lock timeout: several processes on one file
    work on a local disk, but Optuna recommends a server database or the journal for real
    parallel work (SQLite locking is unreliable on NFS).
    """
    jpath = journal_path(spec)
    if jpath is not None:
        from optuna.storages.journal import JournalFileBackend, JournalStorage

        jpath.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(jpath)))
    if spec is None:
        run_dir.mkdir(parents=True, exist_ok=True)
        spec = f'sqlite:///{run_dir / "study.db"}'
    storage_url(spec, run_dir)
    engine_kwargs = {'connect_args': {'timeout': 60}} if spec.startswith('sqlite') else None
    return optuna.storages.RDBStorage(
        spec, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat_s,
        grace_period=2 * heartbeat_s,
        heartbeat_stale_trial_callback=_retry)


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
    """Create or join a study; refuse to join one that was set up differently.

    Hyperband's brackets depend on the epoch range, scores on the data and split, and Optuna
    needs one distribution per parameter name, hence one search space per study.
    """
    study = optuna.create_study(storage=storage, study_name=plan.name, direction='minimize',
                                sampler=make_sampler(opts.sampler, plan.seed),
                                pruner=make_pruner(opts.min_epochs, opts.max_epochs),
                                load_if_exists=True)
    wanted = _study_attrs(opts, plan, data_hash)
    have = study.user_attrs
    for key in ('edgefbg.stage', 'edgefbg.max_epochs', 'edgefbg.min_epochs', 'edgefbg.split',
                'edgefbg.split_seed', 'edgefbg.data_hash', 'edgefbg.space'):
        if key in have and have[key] != wanted[key]:
            raise ValueError(f'study {plan.name!r} was created with {key[8:]}={have[key]!r}, '
                             f'this run asks {wanted[key]!r}: use another --study or storage')
    for key, value in wanted.items():
        if key not in have:
            study.set_user_attr(key, value)
    if opts.stage == 'layers' and opts.reference:
        params = search_space.paper_layer_params(plan.base.optim, plan.base.arch.dropout)
        study.enqueue_trial(params, user_attrs={'reference': 'paper CNN'}, skip_if_exists=True)
    return study


def onnx_latency_ms(path: Path, sample: np.ndarray, *, repeats: int = 200,
                    budget_s: float = 2.0) -> float:
    """Median ms of one batch-1 onnxruntime run (CPU, one intra-op thread) after warm-up."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = 1
    so.inter_op_num_threads = 1
    sess = ort.InferenceSession(str(path), so, providers=['CPUExecutionProvider'])
    feed = {MODEL_INPUT: np.ascontiguousarray(sample[:1], dtype=np.float32)}
    for _ in range(10):
        sess.run(None, feed)
    times, stop = [], time.perf_counter() + budget_s
    while len(times) < repeats and (len(times) < 20 or time.perf_counter() < stop):
        t0 = time.perf_counter()
        sess.run(None, feed)
        times.append(time.perf_counter() - t0)
    return 1e3 * median(times)


def _worker_id() -> str:
    return f'{socket.gethostname()}:{os.getpid()}'


def _process_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def recover_dead_trials(study: optuna.Study) -> list[int]:
    """Fail and re-queue RUNNING trials whose worker process on this host is gone.

    Remote workers' dead trials are left to the RDB heartbeat (``open_storage``).
    """
    host, recovered = socket.gethostname(), []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        who = str(t.user_attrs.get('worker', ''))
        w_host, _, pid = who.rpartition(':')
        if w_host != host or not pid.isdigit() or _process_alive(int(pid)):
            continue
        try:
            study.tell(t.number, state=TrialState.FAIL)
        except (ValueError, RuntimeError):
            continue
        _retry(study, study.trials[t.number])
        recovered.append(t.number)
    return recovered


def _retry(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    RetryHeartbeatStaleTrialCallback(max_retry=1, inherit_intermediate_values=True)(study, trial)


def is_trained(t: optuna.trial.FrozenTrial) -> bool:
    """COMPLETE, or pruned by Hyperband after training (not rejected before it)."""
    return t.state == TrialState.COMPLETE or (
        t.state == TrialState.PRUNED and 'rejected' not in t.user_attrs)


def trial_counts(study: optuna.Study) -> dict[str, int]:
    """Trained / complete / pruned / rejected / failed / running / waiting trials."""
    trials = study.get_trials(deepcopy=False)
    c = {'trained': sum(is_trained(t) for t in trials)}
    c['complete'] = sum(t.state == TrialState.COMPLETE for t in trials)
    c['rejected'] = sum('rejected' in t.user_attrs for t in trials)
    c['pruned'] = sum(t.state == TrialState.PRUNED for t in trials) - c['rejected']
    for state in (TrialState.FAIL, TrialState.RUNNING, TrialState.WAITING):
        c[state.name.lower()] = sum(t.state == state for t in trials)
    return c


Trainer = Callable[..., object]
"""``fit(config, train, val, *, run_dir, device, on_epoch, max_minutes) -> FitResult``."""
Exporter = Callable[[object, Path], object]


class Objective:
    """One trial: sample, train with per-epoch Hyperband reports, measure inference cost.

    ``trainer``/``exporter`` are injectable (``learn.trainer.fit`` and
    ``learn.export.export_onnx`` by default).

    A trial re-queued after its worker died inherits the dead trial's user attributes, its
    intermediate values and its run directory, so ``fit`` resumes from the last epoch's
    checkpoint instead of starting over. A run that diverges before its first finite score
    ends PRUNED (``diverged`` attribute): a bad configuration, not a broken worker. Optuna's
    Hyperband also prunes at the last rung (= ``max_epochs``) a trial that trained the whole
    budget but ranks below its bracket's top third; such a trial keeps its full-budget score
    (``full_budget_mm``) and gets its inference cost measured too, for the Pareto table.
    """

    def __init__(self, opts: TuneOptions, plan: StudyPlan, train, val, *,
                 trainer: Trainer | None = None, exporter: Exporter | None = None) -> None:
        if trainer is None:
            from edgefbg_ros.learn.trainer import fit as trainer
        if exporter is None:
            from edgefbg_ros.learn.export import export_onnx as exporter
        self.opts, self.plan, self.train, self.val = opts, plan, train, val
        self.trainer, self.exporter = trainer, exporter
        self.trial_root = opts.run_dir / 'trials' / plan.name
        self.space = search_space.load_space(opts.space)

    def __call__(self, trial: optuna.Trial) -> float:
        """Train one sampled configuration; return its best validation RMSE (mm)."""
        trial.set_user_attr('worker', _worker_id())
        cfg = search_space.suggest(self.opts.stage, trial, self.plan.base, self.space)
        trial.set_user_attr('config', cfg.to_dict())
        trial.set_user_attr('macs', search_space.arch_macs(cfg.arch, cfg.input_scaling))
        run_dir = Path(trial.user_attrs.get('run_dir')
                       or self.trial_root / f'{trial.number:05d}')
        trial.set_user_attr('run_dir', str(run_dir))
        reference = 'reference' in trial.user_attrs
        t0 = time.monotonic()

        scores: list[float] = []

        def on_epoch(epoch: int, val_rmse_mm: float) -> bool:
            trial.report(float(val_rmse_mm), epoch)
            trial.set_user_attr('epochs', epoch)
            scores.append(float(val_rmse_mm))
            if not reference and trial.should_prune():
                if epoch >= cfg.epochs:
                    self._measure(trial, run_dir, run_dir)
                    trial.set_user_attr('full_budget_mm', min(scores))
                raise optuna.TrialPruned(f'pruned by Hyperband after epoch {epoch}')
            return False

        try:
            result = self.trainer(cfg, self.train, self.val, run_dir=run_dir,
                                  device=self.opts.device, on_epoch=on_epoch, max_minutes=None,
                                  progress=False)
        except optuna.TrialPruned:
            self._drop_checkpoints(run_dir)
            raise
        finally:
            trial.set_user_attr('train_s', round(time.monotonic() - t0, 2))
        value = float(result.best_val_rmse_mm)
        trial.set_user_attr('epochs', len(result.history))
        if not np.isfinite(value):
            trial.set_user_attr('diverged', f'validation RMSE {value} ({result.stopped})')
            raise optuna.TrialPruned(f'trial {trial.number} diverged')
        trial.set_user_attr('best_epoch', int(result.best_epoch))
        self._measure(trial, result, run_dir)
        self._drop_checkpoints(run_dir)
        return value

    def _measure(self, trial: optuna.Trial, source, run_dir: Path) -> None:
        """Export ``source`` (a FitResult or run directory) to ONNX and time it."""
        onnx_path = run_dir / 'model.onnx'
        self.exporter(source, onnx_path)
        trial.set_user_attr('onnx', str(onnx_path))
        trial.set_user_attr('ort_ms', round(onnx_latency_ms(onnx_path, self.val.spectra), 4))

    def _drop_checkpoints(self, run_dir: Path) -> None:
        if not self.opts.keep_checkpoints:
            for f in run_dir.glob('*.pt'):
                f.unlink()


class _Stopper:
    """Optuna callback: progress bar, study-wide trial target, failure guard."""

    def __init__(self, n_trials: int, bar) -> None:
        self.n_trials, self.bar = n_trials, bar
        self.failed = self.rejected = 0
        self.error: str | None = None

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        self.failed = self.failed + 1 if trial.state == TrialState.FAIL else 0
        self.rejected = self.rejected + 1 if 'rejected' in trial.user_attrs else 0
        c = trial_counts(study)
        if self.bar is not None:
            self.bar.write(_trial_line(trial))
            self.bar.n = min(c['trained'], self.n_trials)
            best = _best_value(study)
            self.bar.set_postfix(best_mm=f'{best:.3f}' if best is not None else '-',
                                 pruned=c['pruned'], failed=c['fail'], refresh=False)
            self.bar.refresh()
        if self.failed >= FAILED_IN_A_ROW:
            self.error = (f'{self.failed} trials in a row failed (last: #{trial.number}); '
                          'stopping this worker')
        elif self.rejected >= REJECTED_IN_A_ROW:
            self.error = f'{self.rejected} configurations in a row could not be built'
        if self.error or c['trained'] + c['running'] >= self.n_trials:
            study.stop()


def _trial_line(t: optuna.trial.FrozenTrial) -> str:
    ua = t.user_attrs
    state = ('rejected' if 'rejected' in ua else 'diverged' if 'diverged' in ua
             else t.state.name.lower())
    value = f' {t.value:.3f} mm' if t.value is not None else ''
    cost = f", {ua['macs'] / 1e6:.1f} MMACs" if 'macs' in ua else ''
    ms = f", {ua['ort_ms']:.3f} ms" if 'ort_ms' in ua else ''
    return (f"trial {t.number}: {state}{value} after {ua.get('epochs', 0)} epochs "
            f"({ua.get('train_s', 0):.0f} s{cost}{ms})")


def _best_value(study: optuna.Study) -> float | None:
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return min((t.value for t in done), default=None)


def run_study(study: optuna.Study, objective: Objective, n_trials: int,
              timeout: float | None, *, heartbeat: bool = False,
              progress: bool = True) -> dict[str, int]:
    """Work on ``study`` until it holds ``n_trials`` trained trials or ``timeout`` passes."""
    if heartbeat:
        optuna.storages.fail_stale_trials(study)
    recover_dead_trials(study)
    c = trial_counts(study)
    if c['trained'] + c['running'] >= n_trials or (timeout is not None and timeout <= 0):
        return c
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n_trials, initial=c['trained'], desc=study.study_name, unit='trial',
                   dynamic_ncols=True)
    stopper = _Stopper(n_trials, bar)
    try:
        study.optimize(objective, timeout=timeout, callbacks=[stopper],
                       catch=(RuntimeError, FloatingPointError), gc_after_trial=True)
    finally:
        if bar is not None:
            bar.close()
    if stopper.error:
        raise RuntimeError(f'study {study.study_name!r}: {stopper.error}')
    return trial_counts(study)


def load_split(opts: TuneOptions):
    """(train, val, data hash) from ``--data`` and ``--split``; the test part stays unused."""
    from edgefbg_ros.data.dataset import load_dataset
    from edgefbg_ros.data.splits import split_indices

    ds = load_dataset(opts.data)
    split = split_indices(ds, opts.split, seed=opts.split_seed)
    if len(split.val) == 0:
        raise ValueError(f'the {opts.split!r} split of {opts.data} leaves no validation data')
    return ds.subset(split.train), ds.subset(split.val), ds.hash


def tune(opts: TuneOptions, *, trainer: Trainer | None = None,
         exporter: Exporter | None = None, report: bool = True) -> dict:
    """Run (or join, or resume) the stage's studies, then write the reports.

    Returns ``{'studies': {name: counts}, 'outputs': {...}}``.
    """
    if opts.stage not in search_space.STAGES:
        raise ValueError(f'unknown stage {opts.stage!r}; choose one of '
                         f'{", ".join(search_space.STAGES)}')
    if opts.trials < 1:
        raise ValueError(f'--trials must be >= 1, got {opts.trials}')
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings('ignore', category=optuna.exceptions.ExperimentalWarning)
    opts.run_dir.mkdir(parents=True, exist_ok=True)
    deadline = None if opts.timeout is None else time.monotonic() + opts.timeout
    train, val, data_hash = load_split(opts)
    storage = open_storage(opts.storage, opts.run_dir, opts.heartbeat_s)
    plans = study_plans(opts)
    counts, studies = {}, []
    for i, plan in enumerate(plans):
        study = open_study(storage, plan, opts, data_hash)
        studies.append(study)
        left = None if deadline is None else (deadline - time.monotonic()) / (len(plans) - i)
        objective = Objective(opts, plan, train, val, trainer=trainer, exporter=exporter)
        counts[plan.name] = run_study(
            study, objective, opts.trials, left, progress=opts.progress,
            heartbeat=isinstance(storage, optuna.storages.RDBStorage))
    out = {'studies': counts}
    if report:
        from edgefbg_ros.learn.tune_report import write_reports

        out['outputs'] = write_reports(studies, opts, storage_url(opts.storage, opts.run_dir))
    return out


def trial_config(t: optuna.trial.FrozenTrial) -> TrainConfig:
    """The full configuration a trial trained (stored with the trial)."""
    return TrainConfig.from_dict(copy.deepcopy(t.user_attrs['config']))

