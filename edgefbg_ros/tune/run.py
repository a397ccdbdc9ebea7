"""Hyperband search on Optuna: the run loop of ``edgefbg tune`` (seed §2.1, docs/tuning.md).

One worker opens the storage and creates or joins the stage's studies (``tune_plan``, on a
``tune_storage``), recovers trials of its host whose worker died (``tune_recovery``), runs
trials (``tune_objective``) until the study target is reached, then writes the reports
(``tune_report``) from the storage.

Trial accounting: ``--trials N`` is the study's target of *trained* trials (COMPLETE or pruned
by Hyperband; rejected configurations and failures do not count, ``trial_state``), shared by
all workers: a worker stops when trained + still-running trials reach N (with an RDB heartbeat
it first waits for the others' running trials, one of which may be a dead worker's), so N
workers overshoot by at most N - 1 only in a rare race. Sampling is seeded per trial
(``tune_sampler.TrialSeededRandomSampler``), so workers and restarts never draw the same
configuration twice and trial ``k`` is reproducible. A trial that fails on its own (a runtime
error, a damaged run directory: ``run_files.RunFileError``) is FAIL with the reason logged, and
the worker goes on; any other error (bad data, bad search space) stops the worker.
"""

from __future__ import annotations

import time
import warnings

import optuna
from optuna.storages import RDBStorage
from optuna.trial import TrialState
from tqdm import tqdm

from edgefbg_ros.data.dataset.load import load_dataset
from edgefbg_ros.data.dataset.splits import split_indices
from edgefbg_ros.errors import ConfigError, DatasetError
from edgefbg_ros.learn.run_files import RunFileError
from edgefbg_ros.tune import space as search_space
from edgefbg_ros.tune.objective import ExportFn, Objective, TrainFn
from edgefbg_ros.tune.plan import TuneOptions, join_studies
from edgefbg_ros.tune.recovery import recover_dead_trials
from edgefbg_ros.tune.report import write_reports
from edgefbg_ros.tune.states import REJECTED_ATTR, trial_counts, trial_line
from edgefbg_ros.tune.storage import storage_url

FAILED_IN_A_ROW = 3
"""A worker whose trials fail (exception, non-finite score) this many times in a row stops:
a broken data set or device should not burn the budget."""
REJECTED_IN_A_ROW = 200
"""A worker stops after this many configurations in a row that cannot be built: the base
configuration or ``--space`` leaves (almost) nothing buildable."""


class Stopper:
    """Optuna callback: progress bar, study-wide trial target, failure guard.

    With a heartbeat (``heartbeat_s``), a worker whose target is reached only by counting other
    workers' RUNNING trials waits for them instead of stopping: one of them may belong to a
    killed worker, and once its heartbeat is stale this worker fails it, picks up its re-queued
    parameters and completes the study (``tune_recovery``). Without a heartbeat (the journal)
    nothing would ever fail such a trial, so the worker stops as before.
    """

    def __init__(self, n_trials: int, bar, *, heartbeat_s: int | None = None,
                 deadline: float | None = None) -> None:
        self.n_trials, self.bar = n_trials, bar
        self.heartbeat_s, self.deadline = heartbeat_s, deadline
        self.failed = self.rejected = 0
        self.error: str | None = None

    def __call__(self, study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        self.failed = self.failed + 1 if trial.state == TrialState.FAIL else 0
        self.rejected = self.rejected + 1 if REJECTED_ATTR in trial.user_attrs else 0
        c = trial_counts(study)
        if self.bar is not None:
            self.bar.write(trial_line(trial))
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
        if self.error is None and self.heartbeat_s:
            c = self._await_others(study, c)
        if self.error or c['trained'] + c['running'] >= self.n_trials:
            study.stop()

    def _await_others(self, study: optuna.Study, c: dict[str, int]) -> dict[str, int]:
        """Wait while only others' running trials make up the target; the counts after."""
        while (c['trained'] < self.n_trials <= c['trained'] + c['running']
               and (self.deadline is None or time.monotonic() < self.deadline)):
            time.sleep(self.heartbeat_s)
            optuna.storages.fail_stale_trials(study)
            c = trial_counts(study)
        return c


def _best_value(study: optuna.Study) -> float | None:
    done = study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,))
    return min((t.value for t in done), default=None)


def run_study(study: optuna.Study, objective: Objective, n_trials: int,
              timeout: float | None, *, heartbeat_s: int | None = None,
              progress: bool = True) -> dict[str, int]:
    """Work on ``study`` until it holds ``n_trials`` trained trials or ``timeout`` passes.

    ``heartbeat_s``: the storage's heartbeat interval (RDB storages), None without one.
    """
    if heartbeat_s:
        optuna.storages.fail_stale_trials(study)
    recover_dead_trials(study)
    c = trial_counts(study)
    if c['trained'] + c['running'] >= n_trials or (timeout is not None and timeout <= 0):
        return c
    bar = None
    if progress:
        bar = tqdm(total=n_trials, initial=c['trained'], desc=study.study_name, unit='trial',
                   dynamic_ncols=True)
    deadline = None if timeout is None else time.monotonic() + timeout
    stopper = Stopper(n_trials, bar, heartbeat_s=heartbeat_s, deadline=deadline)
    try:
        study.optimize(objective, timeout=timeout, callbacks=[stopper],
                       catch=(RuntimeError, FloatingPointError, RunFileError),
                       gc_after_trial=True)
    finally:
        if bar is not None:
            bar.close()
    if stopper.error:
        raise RuntimeError(f'study {study.study_name!r}: {stopper.error}')
    return trial_counts(study)


def load_split(opts: TuneOptions):
    """(train, val, data hash) from ``--data`` and ``--split``; the test part stays unused."""
    ds = load_dataset(opts.data)
    split = split_indices(ds, opts.split, seed=opts.split_seed)
    if len(split.val) == 0:
        raise DatasetError(f'the {opts.split!r} split of {opts.data} leaves no validation data')
    return ds.subset(split.train), ds.subset(split.val), ds.hash


def tune(opts: TuneOptions, *, trainer: TrainFn | None = None,
         exporter: ExportFn | None = None, report: bool = True) -> dict:
    """Run (or join, or resume) the stage's studies, then write the reports.

    Returns ``{'studies': {name: counts}, 'outputs': {...}}``.
    """
    if opts.stage not in search_space.STAGES:
        raise ConfigError(f'unknown stage {opts.stage!r}; choose one of '
                          f'{", ".join(search_space.STAGES)}')
    if opts.trials < 1:
        raise ConfigError(f'--trials must be >= 1, got {opts.trials}')
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings('ignore', category=optuna.exceptions.ExperimentalWarning)
    opts.run_dir.mkdir(parents=True, exist_ok=True)
    deadline = None if opts.timeout is None else time.monotonic() + opts.timeout
    train, val, data_hash = load_split(opts)
    storage, joined = join_studies(opts, data_hash)
    counts, studies = {}, []
    for i, (plan, study) in enumerate(joined):
        studies.append(study)
        left = None if deadline is None else (deadline - time.monotonic()) / (len(joined) - i)
        objective = Objective(opts, plan, train, val, trainer=trainer, exporter=exporter)
        counts[plan.name] = run_study(
            study, objective, opts.trials, left, progress=opts.progress,
            heartbeat_s=opts.heartbeat_s if isinstance(storage, RDBStorage) else None)
    out = {'studies': counts}
    if report:
        out['outputs'] = write_reports(studies, opts, storage_url(opts.storage, opts.run_dir))
    return out
