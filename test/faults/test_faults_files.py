"""Damaged files and full disks: one clear line naming the file, never a traceback (issue 14).

Data sets truncated, byte-flipped or replaced by random bytes go to every loader that users
reach (``dataset info``, ``evaluate``, ``baseline fit``, the replay driver); a bag with 64
bytes flipped mid-file to ``bag info``; a truncated bag to the player, which plays what is
readable; ``simulate`` and the recorder with outputs they cannot use; and the recorder on a
2 MiB tmpfs that fills up while it records.
"""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import time

import numpy as np
import pytest
from helpers_data import fake_arrays
from helpers_nodes import make_executor, ros_context
from helpers_onnx import build_dummy_model
from helpers_recorder import (
    T0,
    TYPES,
    Collector,
    RecorderFeeder,
    session,
    start,
    stop,
    wait_for,
    write_bag,
)

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import TOPIC_SPECTRA
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import read_messages
from edgefbg_ros.data.bag.repair import scan_mcap
from edgefbg_ros.data.dataset.load import save_dataset

CLI_BAD_INPUT_RC = 2
"""What ``edgefbg`` returns for a DatasetError/BagError (the dispatcher's ValueError code)."""
NODE_BAD_INPUT_RC = 2
"""What a node's console script returns when it refuses its configuration at start."""
START_S = 120.0
"""How long a console script may take to start and refuse (a loaded 2-core CI machine)."""


def _one_clear_line(err: str, name: str) -> None:
    assert 'Traceback' not in err, err
    assert name in err, err
    assert 'unsafe' not in err and 'allow_pickle' not in err, err


def _damage(path, kind: str):
    data = bytearray(path.read_bytes())
    if kind == 'truncated':
        data = data[:len(data) // 2]
    elif kind == 'flipped':
        mid = len(data) // 2
        data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])
    else:
        data = bytearray(np.random.default_rng(0).integers(0, 256, len(data), np.uint8))
    path.write_bytes(bytes(data))
    return path


@pytest.fixture(params=['truncated', 'flipped', 'random'])
def bad_npz(request, tmp_path):
    path = save_dataset(tmp_path / f'{request.param}.npz', fake_arrays(200))
    return _damage(path, request.param)


def test_damaged_npz_is_one_line_naming_it_in_every_tool(bad_npz, tmp_path, capsys):
    model = build_dummy_model(tmp_path / 'dummy.onnx')
    runs = {
        'dataset info': ['dataset', 'info', str(bad_npz)],
        'evaluate': ['evaluate', '--model', str(model), '--data', str(bad_npz), '-o',
                     str(tmp_path / 'report')],
        'baseline fit': ['baseline', 'fit', '--method', 'ridge', '--data', str(bad_npz), '-o',
                         str(tmp_path / 'b.json')],
    }
    for what, argv in runs.items():
        assert cli(argv) == CLI_BAD_INPUT_RC, what
        err = capsys.readouterr().err
        _one_clear_line(err, bad_npz.name)
        assert len(err.strip().splitlines()) == 1, (what, err)


@pytest.mark.slow
@pytest.mark.ros
def test_replay_driver_refuses_a_damaged_npz_at_start(bad_npz):
    rc, err = stop(start('driver', 'backend:=replay', f'source:={bad_npz}'), sig=None,
                   timeout=START_S)
    assert rc == NODE_BAD_INPUT_RC, err
    _one_clear_line(err, bad_npz.name)


def test_bag_info_finds_64_flipped_bytes_unless_told_to_be_quick(tmp_path, capsys):
    bag = write_bag(tmp_path / 'bag', session(n=200), chunk_bytes=4000, compression='none')
    _damage(bag / 'bag_0.mcap', 'flipped')
    assert cli(['bag', 'info', str(bag)]) == CLI_BAD_INPUT_RC
    _one_clear_line(capsys.readouterr().err, 'bag_0.mcap')
    assert cli(['bag', 'info', str(bag), '--quick']) == 0
    assert 'Verified:          no' in capsys.readouterr().out


def test_simulate_refuses_a_file_name_for_bags(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli(['simulate', '--seconds', '0.1', '-o', str(tmp_path / 'p3' / 'sim.txt')])
    assert exit_.value.code == 2
    err = capsys.readouterr().err
    assert 'sim.txt' in err and '.npz' in err and 'Traceback' not in err
    assert not (tmp_path / 'p3').exists()


@pytest.mark.slow
@pytest.mark.ros
def test_player_plays_the_readable_half_of_a_truncated_bag(tmp_path):
    bag = write_bag(tmp_path / 'bag', session(n=60), chunk_bytes=4000)
    _damage(bag / 'bag_0.mcap', 'truncated')
    readable = [m.cdr_to_spectra(r.data)[1] for r in scan_mcap(bag / 'bag_0.mcap')
                if r.topic == TOPIC_SPECTRA]
    assert 0 < len(readable) < 60
    with ros_context() as ctx:
        col = Collector(ctx, TYPES, name='truncated_collector')
        ex = make_executor(ctx, col)
        player = start('player', f'bag:={bag}', "wait_for_topics:=['/fbg/spectra:=1']")
        wait_for(lambda: player.poll() is not None, START_S, 'the player to finish', ex)
        wait_for(lambda: col.count(TOPIC_SPECTRA) >= len(readable), 10,
                 lambda: f'{len(readable)} spectra, got {col.count(TOPIC_SPECTRA)}', ex)
        rc, err = stop(player, sig=None)
        got = [m.cdr_to_spectra(raw)[1] for raw in col.got[TOPIC_SPECTRA]]
        col.destroy_node()
    assert rc == 0, err
    assert 'bag_0.mcap' in err and 'complete chunks' in err and 'Traceback' not in err, err
    assert got == readable == [T0 + i * 10_000_000 for i in range(len(readable))]


@pytest.mark.ros
def test_recorder_refuses_an_output_whose_parent_is_missing(tmp_path):
    out = tmp_path / 'no' / 'such' / 'bag'
    rc, err = stop(start('recorder', f'output:={out}'), sig=None, timeout=START_S)
    assert rc == NODE_BAD_INPUT_RC, err
    assert 'does not exist' in err and str(out.parent) in err and 'Traceback' not in err
    assert not (tmp_path / 'no').exists()


@pytest.fixture
def small_disk(tmp_path):
    """A 2 MiB tmpfs (needs root and mount)."""
    disk = tmp_path / 'disk'
    disk.mkdir()
    mount = shutil.which('mount')
    if os.geteuid() != 0 or mount is None:
        pytest.skip('a tmpfs needs root and mount(8)')
    r = subprocess.run([mount, '-t', 'tmpfs', '-o', 'size=2m', 'tmpfs', str(disk)],
                       capture_output=True, text=True)
    if r.returncode:
        pytest.skip(f'cannot mount a tmpfs here: {r.stderr.strip()}')
    try:
        yield disk
    finally:
        subprocess.run(['umount', '-l', str(disk)], check=False)


def _record_until_stopped(out, *params):
    with ros_context() as ctx:
        feeder = RecorderFeeder(ctx)
        ex = make_executor(ctx, feeder)
        proc = start('recorder', f'output:={out}', 'compression:=none', 'flush_period:=0.1',
                     'diagnostics_period:=0.2', *params)
        try:
            wait_for(lambda: feeder.connected() or proc.poll() is not None, START_S,
                     'recorder subscriptions', ex)
            feeder.running = True
            wait_for(lambda: proc.poll() is not None, START_S, 'the recorder to stop', ex)
            rc, err = stop(proc, sig=None)
        finally:
            if proc.poll() is None:
                stop(proc, signal.SIGKILL)
        feeder.destroy_node()
    return rc, err


def _closed_counts(err: str) -> tuple[int, int]:
    """``written`` and ``in complete chunks`` from the recorder's closing line."""
    line = next(x for x in err.splitlines() if x.startswith('recorder: closed'))
    words = line.split()
    return (int(words[words.index('of') - 1]),
            int(words[words.index('complete') - 2].rstrip(',')))


@pytest.mark.slow
@pytest.mark.ros
def test_full_disk_stops_the_recorder_with_the_bag_closed_and_readable(small_disk, capsys):
    out = small_disk / 'bag'
    rc, err = _record_until_stopped(out, 'min_free_mb:=0.5')
    assert rc == 1, err
    assert 'disk almost full' in err and 'Traceback' not in err, err
    written, safe = _closed_counts(err)
    assert written == safe > 100
    assert (out / 'metadata.yaml').exists()
    assert cli(['bag', 'info', str(out)]) == 0
    capsys.readouterr()
    stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(out, [TOPIC_SPECTRA])]
    assert sum(1 for _ in read_messages(out)) == written
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]


@pytest.mark.slow
@pytest.mark.ros
def test_disk_full_without_reserve_loses_nothing_acknowledged(small_disk, tmp_path):
    out = small_disk / 'bag'
    rc, err = _record_until_stopped(out, 'min_free_mb:=0.0')
    assert rc == 1, err
    assert 'No space left on device' in err and 'edgefbg bag repair' in err, err
    assert 'Traceback' not in err
    _, safe = _closed_counts(err)
    assert cli(['bag', 'repair', str(out), '-o', str(tmp_path / 'repaired')]) == 0
    recovered = list(read_messages(tmp_path / 'repaired'))
    stamps = [m.cdr_to_spectra(r.rawdata)[1] for r in recovered if r.topic == TOPIC_SPECTRA]
    assert 0 < safe <= len(recovered)
    assert stamps == [T0 + i * 2_000_000 for i in range(len(stamps))]


@pytest.mark.slow
@pytest.mark.ros
@pytest.mark.parametrize('delay_s', [0.0, 0.05, 0.3, 1.0])
def test_recorder_sigterm_at_any_moment_closes_the_bag(tmp_path, delay_s):
    """SIGTERM while the node starts, scans or writes: exit 0, no RCLError, a closed bag."""
    out = tmp_path / 'bag'
    proc = start('recorder', f'output:={out}', 'rescan_period:=0.05',
                 'diagnostics_period:=0.05', 'flush_period:=0.05')
    try:
        wait_for(lambda: out.exists() or proc.poll() is not None, START_S, 'the bag directory')
        time.sleep(delay_s)
        rc, err = stop(proc, signal.SIGTERM, timeout=START_S)
    finally:
        if proc.poll() is None:
            stop(proc, signal.SIGKILL)
    assert rc == 0, err
    assert 'Traceback' not in err and 'RCLError' not in err, err
    assert (out / 'metadata.yaml').exists()
    assert cli(['bag', 'info', str(out)]) == 0
