"""The recorder after kill -9, on a full disk, and with an output it cannot write.

``kill -9`` leaves an ``.mcap`` without footer and no ``metadata.yaml``; ``edgefbg bag repair``
must recover at least every message the recorder had acknowledged as flushed (its
``/diagnostics`` ``flushed`` value just before the kill), as a contiguous prefix of what was
published. A file-size limit (``RLIMIT_FSIZE``; Python ignores SIGXFSZ, so writes fail with
EFBIG as they would with ENOSPC) makes the disk "full" mid-recording.
"""

import os
import resource
import signal

import pytest
from helpers_contract import assert_honours_contract
from helpers_nodes import make_executor, ros_context
from helpers_recorder import T0, RecorderFeeder, start, stop, wait_for

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import TOPIC_SPECTRA
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import read_messages

pytestmark = pytest.mark.ros


def _recover(out):
    assert cli(['bag', 'repair', str(out)]) == 0
    stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(out, [TOPIC_SPECTRA])]
    total = sum(1 for _ in read_messages(out))
    return stamps, total


@pytest.mark.slow
def test_kill_9_then_repair_recovers_everything_acknowledged(tmp_path, capsys):
    out = tmp_path / 'killed'
    with ros_context() as ctx:
        feeder = RecorderFeeder(ctx)
        ex = make_executor(ctx, feeder)
        proc = start('recorder', f'output:={out}', 'flush_period:=0.2',
                     'diagnostics_period:=0.3')
        try:
            wait_for(lambda: feeder.connected() or proc.poll() is not None,
                     what='recorder subscriptions', executor=ex)
            feeder.running = True
            wait_for(lambda: int(feeder.diag.get('flushed', 0)) >= 400
                     or proc.poll() is not None, what='400 flushed messages', executor=ex)
            acked, sent = int(feeder.diag['flushed']), feeder.sent
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        feeder.destroy_node()
    assert proc.returncode == -signal.SIGKILL
    assert not (out / 'metadata.yaml').exists()
    assert cli(['bag', 'info', str(out)]) == 2
    assert 'edgefbg bag repair' in capsys.readouterr().err
    stamps, total = _recover(out)
    print(f'acknowledged {acked}, recovered {total} messages ({len(stamps)} spectra), '
          f'published {sent} spectra before the kill')
    assert acked <= total
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]
    assert len(stamps) <= sent
    assert (out / 'damaged' / 'killed_0.mcap').exists()
    assert_honours_contract('bag', out)


def _limit_file_size():
    resource.setrlimit(resource.RLIMIT_FSIZE, (2_000_000, 2_000_000))


@pytest.mark.slow
def test_full_disk_mid_recording_stops_with_a_clear_error_and_keeps_the_data(tmp_path):
    out = tmp_path / 'full'
    with ros_context() as ctx:
        feeder = RecorderFeeder(ctx)
        ex = make_executor(ctx, feeder)
        proc = start('recorder', f'output:={out}', 'compression:=none',
                     'diagnostics_period:=0.2', preexec_fn=_limit_file_size)
        try:
            wait_for(lambda: feeder.connected() or proc.poll() is not None,
                     what='recorder subscriptions', executor=ex)
            feeder.running = True
            wait_for(lambda: proc.poll() is not None, 120, 'recorder to stop', ex)
            acked = int(feeder.diag.get('flushed', 0))
            rc, err = stop(proc, sig=None)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        feeder.destroy_node()
    print(err.splitlines()[-1])
    assert rc == 1, err
    assert 'recorder: stopped by an error:' in err and 'File too large' in err, err
    assert 'Traceback' not in err
    assert 'edgefbg bag repair' in err, err
    stamps, total = _recover(out)
    assert 0 < acked <= total
    assert len(stamps) > 100
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]


def test_too_little_disk_space_is_refused_at_start(tmp_path):
    out = tmp_path / 'low'
    proc = start('recorder', f'output:={out}', 'min_free_mb:=1e12')
    rc, err = stop(proc, sig=None)
    assert rc == 2 and 'recorder: cannot start:' in err and 'min_free_mb' in err, err
    assert 'Traceback' not in err
    assert not out.exists()


@pytest.mark.parametrize('case', ['parent_is_a_file', 'not_empty', 'read_only'])
def test_unwritable_output_is_a_clear_error(tmp_path, case):
    if case == 'parent_is_a_file':
        (tmp_path / 'file').write_text('x')
        out = tmp_path / 'file' / 'bag'
    elif case == 'not_empty':
        out = tmp_path / 'used'
        out.mkdir()
        (out / 'keep.txt').write_text('x')
    else:
        if os.geteuid() == 0:
            pytest.skip('root writes into read-only directories')
        ro = tmp_path / 'ro'
        ro.mkdir()
        ro.chmod(0o500)
        out = ro / 'bag'
    proc = start('recorder', f'output:={out}')
    rc, err = stop(proc, sig=None)
    assert rc == 2, err
    assert 'recorder: cannot start:' in err and str(out) in err and 'Traceback' not in err


def test_bad_parameter_is_named(tmp_path):
    proc = start('recorder', f'output:={tmp_path / "x"}', 'compression:=gzip')
    rc, err = stop(proc, sig=None)
    assert rc == 2 and "parameter 'compression'" in err and 'Traceback' not in err, err
