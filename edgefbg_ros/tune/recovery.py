"""Recovery of trials whose worker died mid-training (docs/tuning.md "Resuming").

A killed worker leaves its trial RUNNING. Two paths fail it and re-queue its parameters once
(``RetryHeartbeatStaleTrialCallback``: the new WAITING trial inherits the dead one's user
attributes, intermediate values and run directory, so training resumes from the last epoch's
checkpoint):

- the heartbeat of an RDB storage (``tune_storage.open_storage``): a trial whose heartbeat is
  older than the grace period is failed by ``optuna.storages.fail_stale_trials``, which Optuna
  runs before every trial of every worker, on any machine;
- :func:`recover_dead_trials`, at a worker's start, for trials of this host whose worker
  process is gone (the journal backend has no heartbeat).
"""

from __future__ import annotations

import os
import socket

import optuna
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

WORKER_ATTR = 'worker'
"""User attribute naming a trial's worker as ``host:pid``."""


def worker_id() -> str:
    """``host:pid`` of this process, recorded with every trial it runs."""
    return f'{socket.gethostname()}:{os.getpid()}'


def process_alive(pid: int) -> bool:
    """Whether a process of this id exists on this host (also one of another user)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def retry_stale(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
    """Re-queue a dead trial's parameters once, with its attributes and intermediate values."""
    RetryHeartbeatStaleTrialCallback(max_retry=1, inherit_intermediate_values=True)(study, trial)


def recover_dead_trials(study: optuna.Study) -> list[int]:
    """Fail and re-queue RUNNING trials whose worker process on this host is gone.

    Remote workers' dead trials are left to the RDB heartbeat. Returns the failed trials'
    numbers.
    """
    host, recovered = socket.gethostname(), []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        w_host, _, pid = str(t.user_attrs.get(WORKER_ATTR, '')).rpartition(':')
        if w_host != host or not pid.isdigit() or process_alive(int(pid)):
            continue
        try:
            study.tell(t.number, state=TrialState.FAIL)
        except (ValueError, RuntimeError):
            continue
        retry_stale(study, study.trials[t.number])
        recovered.append(t.number)
    return recovered
