"""The distributed search on a real PostgreSQL server (docs/tuning.md "Many workers").

A throwaway cluster (Debian's ``postgresql``: ``initdb`` + ``pg_ctl``, a Unix socket in a
temporary directory, no TCP) serves workers that set up one fresh database at the same instant,
and two ``edgefbg tune`` workers started at the same instant, of which one is killed with
SIGKILL in the middle of a trial: the other must finish the study's trial count with the dead
trial failed and re-queued by the RDB heartbeat.
"""

import datetime
import getpass
import glob
import os
import pwd
import shutil
import signal
import subprocess
import tempfile
import time
from pathlib import Path

import optuna
import pytest
import sqlalchemy
from helpers_tune import (
    assert_joined_once,
    at_once,
    join_at_once,
    kill_inside_a_trial,
    popen,
    run_all,
    tiny_inputs,
    tune_cmd,
)
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState
from sqlalchemy.pool import NullPool

from edgefbg_ros.tune.recovery import WORKER_ATTR
from edgefbg_ros.tune.states import is_trained

pytestmark = pytest.mark.slow

HEARTBEAT_S = 1
TRIALS = 6


def _pg_bindir() -> Path | None:
    """The newest Debian ``/usr/lib/postgresql/N/bin``, else the directory of ``initdb``."""
    for d in sorted(glob.glob('/usr/lib/postgresql/*/bin'), reverse=True):
        if (Path(d) / 'initdb').is_file() and (Path(d) / 'pg_ctl').is_file():
            return Path(d)
    initdb = shutil.which('initdb')
    return Path(initdb).resolve().parent if initdb else None


def _as_server_user() -> list[str]:
    """PostgreSQL refuses to run as root: as root, run its programs as ``postgres``."""
    if os.geteuid() != 0:
        return []
    try:
        pwd.getpwnam('postgres')
    except KeyError:
        pytest.skip('running as root and there is no postgres user to run the server as')
    if shutil.which('runuser') is None:
        pytest.skip('running as root and runuser(1) is missing')
    return ['runuser', '-u', 'postgres', '--']


@pytest.fixture(scope='module')
def postgres():
    """``database(name) -> URL``: a fresh database on a throwaway cluster, removed after."""
    pytest.importorskip('psycopg2', reason='the PostgreSQL driver psycopg2 is not installed '
                                           '(psycopg2-binary, extra "train")')
    bindir = _pg_bindir()
    if bindir is None:
        pytest.skip('PostgreSQL server binaries (initdb, pg_ctl) not found: '
                    'apt-get install postgresql')
    sudo = _as_server_user()
    root = Path(tempfile.mkdtemp(prefix='edgefbg-pg-'))
    if sudo:
        shutil.chown(root, 'postgres')
    user = 'edgefbg' if sudo else getpass.getuser()
    data, log = root / 'data', root / 'server.log'
    run = subprocess.run([*sudo, bindir / 'initdb', '-D', data, '-U', user, '--auth=trust',
                          '-E', 'UTF8', '--no-sync'], capture_output=True, text=True)
    if run.returncode != 0:
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f'initdb failed: {run.stderr.strip()[-300:]}')
    opts = f"-k {root} -c listen_addresses='' -c fsync=off -c max_connections=50"
    run = subprocess.run([*sudo, bindir / 'pg_ctl', '-D', data, '-l', log, '-w', '-t', '60',
                          '-o', opts, 'start'], capture_output=True, text=True)
    if run.returncode != 0:
        text = log.read_text() if log.exists() else run.stderr
        shutil.rmtree(root, ignore_errors=True)
        pytest.skip(f'the PostgreSQL server did not start: {text.strip()[-300:]}')
    admin = sqlalchemy.create_engine(f'postgresql+psycopg2://{user}@/postgres?host={root}',
                                     isolation_level='AUTOCOMMIT', poolclass=NullPool)

    def database(name: str) -> str:
        with admin.connect() as conn:
            conn.execute(sqlalchemy.text(f'CREATE DATABASE {name}'))
        return f'postgresql+psycopg2://{user}@/{name}?host={root}'

    try:
        yield database
    finally:
        admin.dispose()
        subprocess.run([*sudo, bindir / 'pg_ctl', '-D', data, '-m', 'immediate', 'stop'],
                       capture_output=True)
        shutil.rmtree(root, ignore_errors=True)


@pytest.fixture(scope='module')
def inputs(tmp_path_factory):
    return tiny_inputs(tmp_path_factory.mktemp('pg'), batch_size=8)


def _storage_once_set_up(url, study_name, proc, timeout=200):
    """An RDBStorage on ``url`` once a worker has created ``study_name``.

    Constructing an ``RDBStorage`` writes the schema version, so the test opens its own only
    after the workers' set-up, which it must not race.
    """
    engine = sqlalchemy.create_engine(url, poolclass=NullPool)
    query = sqlalchemy.text('SELECT 1 FROM studies WHERE study_name = :n')
    end = time.monotonic() + timeout
    try:
        while time.monotonic() < end and proc.poll() is None:
            try:
                with engine.connect() as conn:
                    if conn.execute(query, {'n': study_name}).first():
                        return optuna.storages.RDBStorage(url)
            except sqlalchemy.exc.ProgrammingError:
                pass                                    # no tables yet
            time.sleep(0.1)
    finally:
        engine.dispose()
    raise AssertionError(f'no worker created study {study_name!r}')


def _running_trial_of(storage, study_name, dead):
    """The number of the trial that the dead worker left RUNNING.

    Read after the kill, not before: the trial seen mid-epoch may have been pruned by the
    victim itself in the moment before the signal landed, and the victim then runs the next.
    """
    mine = f':{dead.pid}'
    running = [t.number for t in optuna.load_study(study_name=study_name, storage=storage)
               .get_trials(deepcopy=False, states=(TrialState.RUNNING,))
               if str(t.user_attrs.get(WORKER_ATTR, '')).endswith(mine)]
    assert len(running) == 1, f'the killed worker left trials {running} RUNNING, not one'
    return running[0]


def _wait_mid_trial(storage, study_name, victim, timeout=200):
    """The number of the victim's RUNNING trial just after it reported an epoch, once the
    study holds a trained trial.

    Right after a report the epoch's checkpoint is on disk and the next is an epoch away: a
    kill then does not tear the checkpoint the re-queued trial resumes from (the trainer does
    not write it atomically).
    """
    end = time.monotonic() + timeout
    mine, seen = f':{victim.pid}', {}
    while time.monotonic() < end and victim.poll() is None:
        trials = optuna.load_study(study_name=study_name, storage=storage).get_trials(
            deepcopy=False)
        trained = any(is_trained(t) for t in trials)
        for t in trials:
            if (t.state == TrialState.RUNNING
                    and str(t.user_attrs.get(WORKER_ATTR, '')).endswith(mine)):
                reported = len(t.intermediate_values)
                if trained and reported > seen.get(t.number, reported):
                    return t.number
                seen[t.number] = reported
        time.sleep(0.02)
    raise AssertionError('the victim never got to the middle of a trial after a trained one')


def _kill_mid_trial(storage, study_name, victim):
    """SIGKILL the victim while it holds a RUNNING trial (`helpers_tune.kill_inside_a_trial`)."""
    mine = f':{victim.pid}'

    def holds_a_trial():
        return any(str(t.user_attrs.get(WORKER_ATTR, '')).endswith(mine)
                   for t in optuna.load_study(study_name=study_name, storage=storage)
                   .get_trials(deepcopy=False, states=(TrialState.RUNNING,)))

    kill_inside_a_trial(victim, lambda: _wait_mid_trial(storage, study_name, victim),
                        holds_a_trial)


def test_workers_set_up_at_the_same_instant_on_one_fresh_database(postgres, tmp_path):
    url, n = postgres('setup'), 4
    run_all([join_at_once(url, tmp_path / f'w{i}', tmp_path / 'ready', n) for i in range(n)],
            tmp_path)
    assert_joined_once(optuna.storages.RDBStorage(url))


def test_killed_worker_trial_is_requeued_by_the_heartbeat_and_the_study_completes(
        postgres, inputs, tmp_path):
    url = postgres('search')
    cmds = [at_once(tune_cmd(inputs, tmp_path / f'w{i}', '--storage', url, '--study', 'pg',
                             '--trials', TRIALS, '--max-epochs', '4',
                             '--heartbeat', HEARTBEAT_S), tmp_path / 'ready', 2)
            for i in range(2)]
    victim, survivor = (popen(cmd, tmp_path / f'w{i}.log') for i, cmd in enumerate(cmds))
    try:
        storage = _storage_once_set_up(url, 'pg', victim)
        _kill_mid_trial(storage, 'pg', victim)
        killed_at = datetime.datetime.now()
        assert victim.wait(timeout=30) == -signal.SIGKILL
        killed = _running_trial_of(storage, 'pg', victim)
        assert survivor.wait(timeout=280) == 0, (tmp_path / 'w1.log').read_text()[-3000:]
    finally:
        for p in (victim, survivor):
            p.kill()
            p.wait(timeout=30)
    trials = optuna.load_study(study_name='pg', storage=storage).trials
    assert TRIALS <= sum(is_trained(t) for t in trials) <= TRIALS + 1   # + 1 in a rare race
    assert not [t for t in trials if t.state in (TrialState.RUNNING, TrialState.WAITING)]
    dead = trials[killed]
    assert dead.state == TrialState.FAIL
    # Failed by the survivor's heartbeat check, a grace period after the kill: the survivor
    # started before the kill, and its start-up recovery saw the victim alive.
    assert dead.datetime_complete - killed_at >= datetime.timedelta(seconds=HEARTBEAT_S)
    retries = [t for t in trials
               if RetryHeartbeatStaleTrialCallback.retried_trial_number(t) == killed]
    assert len(retries) == 1 and is_trained(retries[0])
    retry = retries[0]
    assert retry.user_attrs[WORKER_ATTR].endswith(f':{survivor.pid}')
    assert retry.params == dead.params
    assert retry.user_attrs['run_dir'] == dead.user_attrs['run_dir']
    assert set(dead.intermediate_values) <= set(retry.intermediate_values)
    log = (tmp_path / 'w1.log').read_text()
    assert 'IntegrityError' not in log and 'Traceback' not in log
