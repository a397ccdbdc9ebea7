"""Several ``edgefbg tune`` processes on one study; killing one and starting it again."""

import json
import subprocess
import time

import optuna
import pytest
import sqlalchemy
from helpers_tune import (
    assert_joined_once,
    join_at_once,
    kill_inside_a_trial,
    popen,
    run_all,
    tiny_inputs,
    tune_cmd,
)
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.storages.journal import JournalFileBackend, JournalStorage
from optuna.trial import TrialState

from edgefbg_ros.tune.states import is_trained

pytestmark = pytest.mark.slow


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    return tiny_inputs(tmp_path_factory.mktemp('workers'), batch_size=8)


def _params_key(t):
    return json.dumps(t.params, sort_keys=True)


def test_two_workers_share_one_journal_study_without_running_a_trial_twice(inputs, tmp_path):
    journal = tmp_path / 'study.journal'
    procs = [popen(tune_cmd(inputs, tmp_path / f'w{i}', '--storage', f'journal:{journal}',
                            '--study', 'shared', '--trials', '6'), tmp_path / f'w{i}.log')
             for i in range(2)]
    for i, p in enumerate(procs):
        assert p.wait(timeout=280) == 0, (tmp_path / f'w{i}.log').read_text()[-3000:]
    study = optuna.load_study(study_name='shared',
                              storage=JournalStorage(JournalFileBackend(str(journal))))
    trials = study.trials
    trained = [t for t in trials if is_trained(t)]
    assert 6 <= len(trained) <= 7                       # N + (workers - 1) in a rare race
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING,
                                                 TrialState.FAIL)]
    assert len({_params_key(t) for t in trials}) == len(trials)   # no configuration twice
    run_dirs = [t.user_attrs['run_dir'] for t in trained]
    assert len(set(run_dirs)) == len(run_dirs)
    workers = {t.user_attrs['worker'] for t in trained}
    assert len(workers) == 2                            # both processes did work
    for t in trained:                                   # each trial trained exactly once
        assert sorted(t.intermediate_values) == list(range(1, t.user_attrs['epochs'] + 1))


def test_workers_set_up_at_the_same_instant_on_one_fresh_sqlite_file(tmp_path):
    db, n = tmp_path / 'fresh.db', 6
    run_all([join_at_once(f'sqlite:///{db}', tmp_path / f'w{i}', tmp_path / 'ready', n)
             for i in range(n)], tmp_path)
    assert_joined_once(_sqlite(db))


def _sqlite(db, timeout: float = 60):
    return optuna.storages.RDBStorage(f'sqlite:///{db}',
                                      engine_kwargs={'connect_args': {'timeout': timeout}})


def _running_after_a_trained_one(db, study_name, timeout: float = 60) -> bool:
    """Whether a trial that has reported an epoch is RUNNING, after one trained trial."""
    try:
        study = optuna.load_study(study_name=study_name, storage=_sqlite(db, timeout))
        trials = study.get_trials(deepcopy=False)
    except (KeyError, ValueError, optuna.exceptions.StorageInternalError,
            sqlalchemy.exc.OperationalError):
        return False                    # not created yet, or the worker holds the write lock
    return (any(is_trained(t) for t in trials)
            and any(t.state == TrialState.RUNNING and t.intermediate_values for t in trials))


def _kill_mid_trial(db, study_name, proc, timeout=200) -> None:
    """SIGKILL the worker in the middle of a trial after a trained one
    (`helpers_tune.kill_inside_a_trial`; the frozen worker may hold the write lock, so that
    look gives up after 2 s and lets it go on)."""
    def wait_mid_trial():
        end = time.monotonic() + timeout
        while not _running_after_a_trained_one(db, study_name):
            if time.monotonic() > end or proc.poll() is not None:
                raise AssertionError('the worker never got to the middle of a second trial')
            time.sleep(0.05)

    kill_inside_a_trial(proc, wait_mid_trial,
                        lambda: _running_after_a_trained_one(db, study_name, timeout=2))


def test_killed_tune_resumes_and_reaches_the_trial_count(inputs, tmp_path):
    out = tmp_path / 'run'
    cmd = tune_cmd(inputs, out, '--study', 'resume', '--trials', '5', '--max-epochs', '5')
    proc = popen(cmd, tmp_path / 'first.log')
    try:
        _kill_mid_trial(out / 'study.db', 'resume', proc)
    finally:
        proc.kill()
        proc.wait(timeout=30)
    before = optuna.load_study(study_name='resume', storage=_sqlite(out / 'study.db')).trials
    running = [t.number for t in before if t.state == TrialState.RUNNING]
    assert len(running) == 1, [t.state for t in before]
    killed = running[0]
    second = subprocess.run(cmd, capture_output=True, text=True, timeout=280)
    assert second.returncode == 0, second.stdout[-2000:] + second.stderr[-3000:]
    study = optuna.load_study(study_name='resume', storage=_sqlite(out / 'study.db'))
    trials = study.trials
    assert sum(is_trained(t) for t in trials) == 5
    assert trials[killed].state == TrialState.FAIL
    retries = [t for t in trials
               if RetryHeartbeatStaleTrialCallback.retried_trial_number(t) == killed]
    assert len(retries) == 1 and is_trained(retries[0])
    retry = retries[0]
    assert retry.params == trials[killed].params
    assert retry.user_attrs['run_dir'] == trials[killed].user_attrs['run_dir']
    assert set(trials[killed].intermediate_values) <= set(retry.intermediate_values)
    others = [_params_key(t) for t in trials if t.number not in (killed, retry.number)]
    assert len(set(others)) == len(others)
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
