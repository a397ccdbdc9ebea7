"""Where a Hyperband search keeps its studies (docs/tuning.md "Many workers, one study").

A storage spec is one of: ``None`` (an embedded SQLite file ``RUN_DIR/study.db``); any RDB URL
(``postgresql+psycopg2://...``, ``mysql://...``, ``sqlite:///...``); or Optuna's journal file
backend with ``journal:PATH`` (or a path ending in ``.journal``/``.log``). Many workers
(processes, on one or many machines) join one study by pointing at the same storage and study
name.

Set-up race: the first process to open a fresh RDB storage creates its tables and stamps the
schema version (``alembic_version``); two processes doing so at the same moment both insert the
version row, and one dies with ``IntegrityError: UNIQUE constraint failed:
alembic_version.version_num``. Creating a study and its attributes races the same way.
:func:`setup_lock` therefore serialises every worker's set-up (opening the storage, creating or
joining a study) on the storage itself: an ``fcntl.flock`` on a sidecar ``DB.lock`` file for
SQLite, a session advisory lock (``pg_advisory_lock``) for PostgreSQL. Other servers get no
lock: start their workers a few seconds apart. The journal backend serialises its writes with
its own file lock and needs none.
"""

from __future__ import annotations

import fcntl
import zlib
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext
from pathlib import Path

import optuna
import sqlalchemy
from optuna.storages.journal import JournalFileBackend, JournalStorage
from sqlalchemy.engine import make_url
from sqlalchemy.pool import NullPool

from edgefbg_ros.errors import ConfigError
from edgefbg_ros.tune.recovery import retry_stale

SQLITE_LOCK_TIMEOUT_S = 60
"""How long an SQLite writer waits for another process's lock before failing."""
ADVISORY_KEY = zlib.crc32(b'edgefbg tune storage set-up')
"""PostgreSQL advisory lock key (a 64-bit integer shared by all workers) of :func:`setup_lock`."""


def journal_path(spec: str | None) -> Path | None:
    """The journal file named by a storage spec, or None if it names an RDB URL."""
    if spec is None:
        return None
    if spec.startswith('journal:'):
        return Path(spec[len('journal:'):].removeprefix('//'))
    if '://' not in spec and Path(spec).suffix in ('.journal', '.log'):
        return Path(spec)
    return None


def rdb_url(spec: str | None, run_dir: Path) -> str:
    """The SQLAlchemy URL of an RDB spec (``None``: ``RUN_DIR/study.db``); ConfigError else."""
    if spec is None:
        return f'sqlite:///{run_dir / "study.db"}'
    if '://' not in spec or journal_path(spec) is not None:
        raise ConfigError(f'--storage {spec!r} is neither an Optuna storage URL '
                          f'(sqlite:///f.db, postgresql://user@host/db) nor journal:PATH')
    return spec


def storage_url(spec: str | None, run_dir: Path) -> str:
    """The storage a spec names, as a string for reports (passwords hidden)."""
    if spec is None:
        return f'sqlite:///{(run_dir / "study.db").resolve()}'
    if journal_path(spec) is not None:
        return f'journal:{journal_path(spec).resolve()}'
    return make_url(rdb_url(spec, run_dir)).render_as_string(hide_password=True)


def open_storage(spec: str | None, run_dir: Path, heartbeat_s: int = 60):
    """An Optuna storage for ``spec`` (see the module docstring).

    RDB storages get a heartbeat (a worker killed mid-trial is failed after 2 heartbeats and its
    parameters re-queued once, ``tune_recovery``). SQLite gets a lock timeout: several processes
    on one file work on a local disk, but Optuna recommends a server database or the journal
    for real parallel work (SQLite locking is unreliable on NFS).
    """
    jpath = journal_path(spec)
    if jpath is not None:
        jpath.parent.mkdir(parents=True, exist_ok=True)
        return JournalStorage(JournalFileBackend(str(jpath)))
    if spec is None:
        run_dir.mkdir(parents=True, exist_ok=True)
    url = rdb_url(spec, run_dir)
    engine_kwargs = ({'connect_args': {'timeout': SQLITE_LOCK_TIMEOUT_S}}
                     if url.startswith('sqlite') else None)
    return optuna.storages.RDBStorage(
        url, engine_kwargs=engine_kwargs, heartbeat_interval=heartbeat_s,
        grace_period=2 * heartbeat_s, heartbeat_stale_trial_callback=retry_stale)


@contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    if not path.parent.is_dir():
        raise FileNotFoundError(f'--storage: no directory {path.parent} for the SQLite file')
    with open(path, 'a') as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


@contextmanager
def _advisory_lock(url: sqlalchemy.engine.URL) -> Iterator[None]:
    engine = sqlalchemy.create_engine(url, poolclass=NullPool)
    try:
        with engine.connect() as conn:
            conn.execute(sqlalchemy.text('SELECT pg_advisory_lock(:k)'), {'k': ADVISORY_KEY})
            try:
                yield
            finally:
                conn.execute(sqlalchemy.text('SELECT pg_advisory_unlock(:k)'),
                             {'k': ADVISORY_KEY})
    finally:
        engine.dispose()


def setup_lock(spec: str | None, run_dir: Path):
    """A context manager that one worker at a time holds while it sets up ``spec``.

    Held around :func:`open_storage` and around creating or joining a study (see the module
    docstring); never while trials run.
    """
    if journal_path(spec) is not None:
        return nullcontext()
    url = make_url(rdb_url(spec, run_dir))
    if url.get_backend_name() == 'sqlite':
        if url.database in (None, '', ':memory:'):
            return nullcontext()
        return _file_lock(Path(f'{url.database}.lock'))
    if url.get_backend_name() == 'postgresql':
        return _advisory_lock(url)
    return nullcontext()
