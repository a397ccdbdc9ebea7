"""``edgefbg bag info`` and ``edgefbg bag repair`` on bags cut the way crashes cut them (no ROS).

A recorder killed mid-file leaves complete chunks, a torn tail and no ``metadata.yaml``; a
split bag also has earlier files that were closed properly. Repair must keep every message of
every complete chunk, skip a chunk whose CRC fails without losing the ones after it, and
write a bag that ``rosbags`` and the contract check accept.
"""

import json
import shutil

import pytest
from helpers_contract import assert_honours_contract
from helpers_recorder import session, write_bag, write_bare_mcap
from mcap.data_stream import ReadDataStream
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import breakup_chunk

from edgefbg_ros.cli import main as cli
from edgefbg_ros.contract import TOPIC_SPECTRA
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.reader import read_messages
from edgefbg_ros.data.bag.repair import mcap_files, repair_bag, scan_mcap

N = 60


@pytest.fixture
def split_bag(tmp_path):
    """A 3-file bag of small chunks, as a recorder with max_bag_size writes it."""
    msgs = session(n=N)
    bag = write_bag(tmp_path / 'rec', msgs, max_bag_bytes=40_000, chunk_bytes=6_000)
    assert len(mcap_files(bag)) >= 3
    return bag, msgs


def _chunks(path):
    """``(start, length, first log time, messages)`` per chunk, read with mcap's own reader."""
    out = []
    with open(path, 'rb') as f:
        for c in make_reader(f).get_summary().chunk_indexes:
            f.seek(c.chunk_start_offset + 9)               # opcode (1) + record length (8)
            records = breakup_chunk(Chunk.read(ReadDataStream(f)))
            out.append((c.chunk_start_offset, c.chunk_length, c.message_start_time,
                        sum(isinstance(r, Message) for r in records)))
    return out


def _stamps(bag):
    return [m.cdr_to_spectra(r.rawdata)[1] for r in read_messages(bag, [TOPIC_SPECTRA])]


def _messages(path):
    with open(path, 'rb') as f:
        return make_reader(f).get_summary().statistics.message_count


def test_repair_after_kill_keeps_every_complete_chunk_of_every_file(split_bag, capsys):
    bag, msgs = split_bag
    (bag / 'metadata.yaml').unlink()
    *closed, last = mcap_files(bag)
    chunks = _chunks(last)
    start, length, _, _ = chunks[len(chunks) // 2]
    cut = start + int(length * 0.6)                      # kill -9 while writing this chunk
    expected = (sum(_messages(p) for p in closed)
                + sum(c[3] for c in chunks if c[0] + c[1] <= cut))
    last.write_bytes(last.read_bytes()[:cut])

    assert cli(['bag', 'info', str(bag)]) == 2
    assert 'edgefbg bag repair' in capsys.readouterr().err
    assert cli(['bag', 'repair', str(bag)]) == 0
    report = capsys.readouterr().out
    assert 'unfinished' in report and 'closed' in report
    assert f'recovered {expected} messages' in report
    assert sum(1 for _ in read_messages(bag)) == expected
    stamps = _stamps(bag)
    all_spectra = [t for topic, _, t, _ in msgs if topic == TOPIC_SPECTRA]
    assert 0 < len(stamps) < len(all_spectra)
    assert stamps == all_spectra[:len(stamps)]          # a prefix: nothing in between lost
    assert_honours_contract('bag', bag)
    assert cli(['bag', 'info', str(bag), '--verify']) == 0
    assert {p.name for p in (bag / 'damaged').glob('*.mcap')} == {p.name for p in closed + [last]}


def test_scan_counts_messages_in_complete_chunks_exactly(tmp_path):
    bag = write_bag(tmp_path / 'one', session(n=N), chunk_bytes=6_000)
    path = mcap_files(bag)[0]
    chunks = _chunks(path)
    assert len(chunks) > 4
    raw = path.read_bytes()
    for k in (1, 3, len(chunks) - 1):
        start, length, _, _ = chunks[k]
        for cut in (start + length - 1, start + 5, start):   # chunk k torn, header torn, none
            path.write_bytes(raw[:cut])
            got = list(scan_mcap(path))
            assert len(got) == sum(c[3] for c in chunks[:k]), (k, cut)
            assert [x.log_time_ns for x in got] == sorted(x.log_time_ns for x in got)


def test_a_corrupt_chunk_in_the_middle_is_skipped_not_the_rest(tmp_path, capsys):
    msgs = session(n=N)
    bag = write_bag(tmp_path / 'rot', msgs, chunk_bytes=6_000)
    path = mcap_files(bag)[0]
    chunks = _chunks(path)
    raw = bytearray(path.read_bytes())
    start, length, _, _ = chunks[2]
    raw[start + length - 20] ^= 0xFF                     # inside chunk 2's compressed data
    path.write_bytes(bytes(raw))
    out = tmp_path / 'fixed'
    report = repair_bag(bag, out)
    assert report.files[0].bad_chunks == 1 and report.files[0].complete
    assert report.messages == sum(c[3] for c in chunks) - chunks[2][3]
    assert sum(1 for _ in read_messages(out)) == report.messages
    assert path.read_bytes() == bytes(raw) and (bag / 'metadata.yaml').exists()  # untouched


def test_repair_of_an_intact_bag_changes_nothing(tmp_path, capsys):
    bag = write_bag(tmp_path / 'ok', session(n=10))
    before = {p.name: p.read_bytes() for p in bag.iterdir()}
    assert cli(['bag', 'repair', str(bag)]) == 0
    assert 'nothing to repair' in capsys.readouterr().out
    assert {p.name: p.read_bytes() for p in bag.iterdir()} == before


def test_repair_errors_are_clear(tmp_path, capsys):
    assert cli(['bag', 'repair', str(tmp_path / 'missing')]) == 2
    assert 'not a bag directory' in capsys.readouterr().err
    (tmp_path / 'empty').mkdir()
    assert cli(['bag', 'repair', str(tmp_path / 'empty')]) == 2
    assert 'no .mcap' in capsys.readouterr().err
    junk = tmp_path / 'junk'
    junk.mkdir()
    (junk / 'junk_0.mcap').write_bytes(b'not an mcap file at all')
    assert cli(['bag', 'repair', str(junk)]) == 2
    assert 'no complete message' in capsys.readouterr().err
    assert not (tmp_path / '.junk.repairing').exists()


def test_info_json_and_bare_mcap(tmp_path, capsys):
    bare = tmp_path / 'bare.mcap'
    stamps = write_bare_mcap(bare, n=12)
    assert cli(['bag', 'info', str(bare), '--json', '--verify']) == 0
    info = json.loads(capsys.readouterr().out)
    counts = {t['name']: t['count'] for t in info['topics']}
    assert counts == {t: len(s) for t, s in stamps.items()}
    assert info['message_count'] == info['verified_messages'] == 25
    assert info['duration_ns'] == 11 * 10_000_000 and info['storage_identifier'] == 'mcap'
    bag = write_bag(tmp_path / 'bag', session(n=10))
    assert cli(['bag', 'info', str(bag), '--json']) == 0
    info = json.loads(capsys.readouterr().out)
    assert info['files'][0]['path'] == 'bag_0.mcap' and info['size_bytes'] > 0
    assert info['ros_distro'] == 'jazzy' and not info['warnings']
    assert cli(['bag', 'info', str(tmp_path / 'nothing')]) == 2
    assert 'no such bag' in capsys.readouterr().err


def test_info_notices_files_that_disagree_with_metadata(tmp_path, capsys):
    bag = write_bag(tmp_path / 'a', session(n=10))
    other = write_bag(tmp_path / 'b', session(n=20))
    shutil.copy(other / 'b_0.mcap', bag / 'a_0.mcap')
    assert cli(['bag', 'info', str(bag), '--verify']) == 1
    assert 'metadata.yaml counts 21 messages, the files hold 41' in capsys.readouterr().out
