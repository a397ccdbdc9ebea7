"""A worker whose trial target is reached only by other workers' running trials, one of them a
dead worker's: with a heartbeat it waits, fails the stale trial and goes on; without one, or
past its deadline, it stops at once."""

import time

import optuna
import pytest
from optuna.distributions import FloatDistribution
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

from edgefbg_ros.tune.run import Stopper
from edgefbg_ros.tune.storage import open_storage

HEARTBEAT_S = 1


@pytest.fixture
def study_with_a_dead_peer(tmp_path):
    """One trained trial of this worker, and one RUNNING trial whose worker stopped beating."""
    storage = open_storage(f'sqlite:///{tmp_path / "study.db"}', tmp_path, HEARTBEAT_S)
    study = optuna.create_study(storage=storage, study_name='s')
    dead = study.ask({'x': FloatDistribution(0.0, 1.0)})
    storage.record_heartbeat(dead._trial_id)
    mine = study.ask({'x': FloatDistribution(0.0, 1.0)})
    study.tell(mine, 1.0)
    stops = []
    study.stop = lambda: stops.append(time.monotonic())
    return study, dead.number, study.trials[mine.number], stops


@pytest.mark.slow
def test_with_a_heartbeat_the_worker_waits_and_takes_over_the_dead_trial(
        study_with_a_dead_peer):
    study, dead, mine, stops = study_with_a_dead_peer
    t0 = time.monotonic()
    Stopper(2, None, heartbeat_s=HEARTBEAT_S, deadline=t0 + 60)(study, mine)
    assert not stops                                # the study is one trial short: go on
    assert time.monotonic() - t0 >= 2 * HEARTBEAT_S  # it waited out the grace period
    trials = study.trials
    assert trials[dead].state == TrialState.FAIL
    waiting = [t for t in trials if t.state == TrialState.WAITING]
    assert len(waiting) == 1
    assert RetryHeartbeatStaleTrialCallback.retried_trial_number(waiting[0]) == dead
    assert waiting[0].params == trials[dead].params


@pytest.mark.parametrize('heartbeat_s, deadline_s', [(None, 60), (HEARTBEAT_S, 0)])
def test_without_a_heartbeat_or_past_the_deadline_the_worker_stops_at_once(
        study_with_a_dead_peer, heartbeat_s, deadline_s):
    study, dead, mine, stops = study_with_a_dead_peer
    t0 = time.monotonic()
    Stopper(2, None, heartbeat_s=heartbeat_s, deadline=t0 + deadline_s)(study, mine)
    assert len(stops) == 1 and stops[0] - t0 < HEARTBEAT_S
    assert study.trials[dead].state == TrialState.RUNNING


def test_a_worker_stops_once_the_target_is_trained(study_with_a_dead_peer):
    study, _, mine, stops = study_with_a_dead_peer
    Stopper(1, None, heartbeat_s=HEARTBEAT_S, deadline=time.monotonic() + 60)(study, mine)
    assert len(stops) == 1


def test_a_damaged_run_directory_fails_its_trial_and_the_worker_goes_on(tmp_path):
    """A re-queued trial resuming from a corrupt checkpoint must not take its worker down."""
    from edgefbg_ros.learn.run_files import RunFileError
    from edgefbg_ros.tune.run import run_study
    study = optuna.create_study(storage=open_storage(f"sqlite:///{tmp_path / 's.db'}", tmp_path),
                                study_name='damaged')

    def objective(trial):
        x = trial.suggest_float('x', 0.0, 1.0)
        if trial.number == 0:
            raise RunFileError(f'{tmp_path}/checkpoint.pt: not a readable torch file')
        return x

    counts = run_study(study, objective, 3, None, progress=False)
    states = [t.state for t in study.trials]
    assert states == [TrialState.FAIL] + [TrialState.COMPLETE] * 3
    assert counts['trained'] == 3


def test_an_error_of_the_set_up_still_stops_the_worker(tmp_path):
    from edgefbg_ros.tune.run import run_study
    study = optuna.create_study(storage=open_storage(f"sqlite:///{tmp_path / 's.db'}", tmp_path),
                                study_name='bad')

    def objective(trial):
        raise ValueError('data set has no validation part')

    with pytest.raises(ValueError, match='no validation part'):
        run_study(study, objective, 3, None, progress=False)
