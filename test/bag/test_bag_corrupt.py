"""Truncated and corrupted bags: ``bag info``, ``bag repair``, ``evaluate`` and ``player``.

Hypothesis cuts, overwrites and flips bytes of a small bag's ``.mcap`` or ``metadata.yaml``.
Every tool must either work or fail with a clear ``error:`` line and exit code 1 (the player:
2 when nothing in the bag is readable, refused at start): never a traceback (an exception
escaping ``main`` fails the test) and never a hang (an alarm fails it after a deadline).
"""

import contextlib
import shutil
import signal
import tempfile
from pathlib import Path

import pytest
from helpers_onnx import build_dummy_model
from helpers_recorder import session, write_bag
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from edgefbg_ros.cli import main as cli
from edgefbg_ros.data.bag.repair import repair_bag
from edgefbg_ros.nodes import player

DEADLINE_S = 30


@pytest.fixture(scope='module')
def pristine(tmp_path_factory):
    root = tmp_path_factory.mktemp('corrupt')
    bag = write_bag(root / 'bag', session(n=40), chunk_bytes=8000)
    model = root / 'dummy.onnx'
    build_dummy_model(model)
    return bag, model


damage = st.fixed_dictionaries({
    'target': st.sampled_from(['mcap', 'mcap', 'mcap', 'metadata']),
    'kind': st.sampled_from(['truncate', 'overwrite', 'flip']),
    'where': st.floats(0.0, 1.0),
    'data': st.binary(min_size=1, max_size=64),
})


@contextlib.contextmanager
def damaged_copy(pristine_bag: Path, d: dict):
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / 'bag'
        shutil.copytree(pristine_bag, bag)
        path = bag / ('bag_0.mcap' if d['target'] == 'mcap' else 'metadata.yaml')
        raw = bytearray(path.read_bytes())
        pos = int(d['where'] * (len(raw) - 1))
        if d['kind'] == 'truncate':
            raw = raw[:pos]
        elif d['kind'] == 'overwrite':
            raw[pos:pos + len(d['data'])] = d['data']
        else:
            for k, b in enumerate(d['data']):
                raw[(pos + 97 * k) % len(raw)] ^= b or 0xFF
        path.write_bytes(bytes(raw))
        yield bag


@contextlib.contextmanager
def deadline(what: str):
    def hang(*_):
        raise AssertionError(f'{what} still running after {DEADLINE_S} s (hang)')
    old = signal.signal(signal.SIGALRM, hang)
    signal.alarm(DEADLINE_S)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.signal(signal.SIGALRM, old)


def check_outcome(rc, captured, tool):
    text = captured.out + captured.err
    assert 'Traceback' not in text, text
    if tool == 'player':
        # A bag with nothing readable is refused at start (2); damage met while playing is 1.
        assert rc in (0, 1, 2), (rc, text)
        if rc:
            assert 'cannot start' in captured.err or 'error' in captured.err, captured.err
        return
    assert rc in (0, 1, 2), (rc, text)          # 2: refused as bad input; 1: failed later
    if rc:
        assert 'error' in captured.err, captured.err


SETTINGS = dict(deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.mark.slow
@settings(max_examples=60, **SETTINGS)
@given(d=damage)
def test_bag_info_and_repair_on_damaged_bags(pristine, capsys, d):
    with damaged_copy(pristine[0], d) as bag:
        with deadline('bag info'):
            rc = cli(['bag', 'info', str(bag), '--verify'])
        check_outcome(rc, capsys.readouterr(), 'bag info')
        if d['target'] == 'mcap':
            with deadline('bag repair'):
                try:
                    report = repair_bag(bag, bag.with_name('fixed'))
                except ValueError as exc:
                    assert 'no complete message' in str(exc) or 'not a bag' in str(exc)
                else:
                    assert 0 < report.messages <= 81
                    assert cli(['bag', 'info', str(report.output), '--verify']) == 0
            capsys.readouterr()


@pytest.mark.slow
@settings(max_examples=12, **SETTINGS)
@given(d=damage)
def test_evaluate_on_damaged_bags(pristine, capsys, d):
    with damaged_copy(pristine[0], d) as bag:
        with deadline('evaluate'):
            rc = cli(['evaluate', '--model', str(pristine[1]), '--data', str(bag), '-o',
                      str(bag.parent / 'report')])
        check_outcome(rc, capsys.readouterr(), 'evaluate')


@pytest.mark.ros
@settings(max_examples=20, **SETTINGS)
@given(d=damage)
def test_player_on_damaged_bags(pristine, capsys, d):
    with damaged_copy(pristine[0], d) as bag:
        with deadline('player'):
            rc = player.main(['player', '--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=100.0'])
        check_outcome(rc, capsys.readouterr(), 'player')


def test_pristine_bag_is_fine_for_every_tool(pristine, capsys):
    bag, model = pristine
    assert cli(['bag', 'info', str(bag), '--verify']) == 0
    assert 'Verified:          81 messages read' in capsys.readouterr().out
    assert player.main(['player', '--ros-args', '-p', f'bag:={bag}', '-p', 'rate:=100.0']) == 0
    assert 'played 81 messages' in capsys.readouterr().err
