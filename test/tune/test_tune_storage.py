"""Storage specs a worker cannot open fail with one line naming ``--storage``."""

import pytest

from edgefbg_ros.tune.plan import TuneOptions, join_studies


def _opts(tmp_path, storage):
    return TuneOptions(stage='layers', data=[], run_dir=tmp_path, storage=storage)


def test_a_sqlite_file_in_a_missing_directory_is_refused_not_created(tmp_path):
    missing = tmp_path / 'no' / 'such'
    with pytest.raises(FileNotFoundError, match=f'--storage: no directory {missing}'):
        join_studies(_opts(tmp_path, f'sqlite:///{missing / "study.db"}'), 'h')
    assert not (tmp_path / 'no').exists()


def test_an_unreachable_postgresql_server_is_a_connection_error_naming_the_storage(tmp_path):
    pytest.importorskip('psycopg2', reason='the PostgreSQL driver psycopg2 is not installed')
    url = f'postgresql+psycopg2://edgefbg:secret@/db?host={tmp_path}'
    with pytest.raises(ConnectionError, match=r'--storage postgresql\+psycopg2://edgefbg:\*\*\*@'
                                              r'.*cannot open the database: connection to '
                                              r'server on socket'):
        join_studies(_opts(tmp_path, url), 'h')


def test_a_spec_that_is_neither_url_nor_journal_is_refused(tmp_path):
    with pytest.raises(ValueError, match="--storage 'study.db' is neither"):
        join_studies(_opts(tmp_path, 'study.db'), 'h')
