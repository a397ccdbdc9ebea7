"""`edgefbg check dataset|model|bag`: good files pass, each kind of broken file is named."""

import json
import shutil

import numpy as np
import onnx
import pytest
import yaml
from helpers_data import fake_arrays
from helpers_onnx import build_dummy_model
from helpers_recorder import session, write_bag
from onnx import helper

from edgefbg_ros.checks.dataset import dataset_violations
from edgefbg_ros.checks.files import Kind, check
from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.contract import TOPIC_SPECTRA, TYPE_SPECTRA
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.dataset.load import save_dataset


def _cli(capsys, *argv):
    rc = edgefbg(['check', *map(str, argv)])
    out = capsys.readouterr()
    assert 'Traceback' not in out.err
    return rc, out.out


def _violations(out):
    return [line for line in out.splitlines() if line.startswith('VIOLATION')]


# -- data sets --------------------------------------------------------------------------------

@pytest.fixture
def good_npz(tmp_path):
    return save_dataset(tmp_path / 'good.npz', fake_arrays(20, sessions=(0, 1), setups=(0,)))


def test_good_dataset_passes_via_cli_and_function(good_npz, capsys):
    assert check(Kind.DATASET, good_npz) == []
    rc, out = _cli(capsys, 'dataset', good_npz)
    assert rc == 0 and out.startswith('ok')


def test_every_broken_rule_is_its_own_line(tmp_path, capsys):
    a = fake_arrays(10)
    a['points'] = a['points'] * 1000.0                         # millimeters
    a['wavelengths'] = a['wavelengths'] + 1.0                  # shifted axis
    a['spectra'][0, 0, 0] = np.nan
    del a['stamp_ns']
    path = tmp_path / 'bad.npz'
    np.savez(path, **a)
    rc, out = _cli(capsys, 'dataset', path)
    lines = _violations(out)
    assert rc == 1
    assert len(lines) == 4, out
    text = '\n'.join(lines)
    for what in ('missing key', 'wavelengths are not', 'non-finite', 'meters, not millimeters'):
        assert what in text


def test_unreadable_and_pickled_files_are_named_not_raised(tmp_path, good_npz, capsys):
    truncated = tmp_path / 'trunc.npz'
    truncated.write_bytes(good_npz.read_bytes()[:2000])
    noise = tmp_path / 'noise.npz'
    noise.write_bytes(np.random.default_rng(0).bytes(4096))
    pickled = tmp_path / 'obj.npz'
    np.savez(pickled, spectra=np.array([{'a': 1}], dtype=object))
    for path, what in ((truncated, 'not a .npz'), (noise, 'not a .npz'),
                       (pickled, 'pickled'), (tmp_path / 'missing.npz', 'no such file')):
        rc, out = _cli(capsys, 'dataset', path)
        assert rc == 1 and what in out, out
        assert 'unsafely' not in out


def test_nesting_of_sessions_in_setups_and_setups_in_sensors():
    a = fake_arrays(12, sessions=(0, 1), setups=(0, 1, 2))      # recording 0 spans setups 0, 1
    assert any('span several setups' in v for v in dataset_violations(a))
    b = fake_arrays(12, sessions=(0, 1), setups=(0, 1))
    assert dataset_violations(b) == []
    b['sensor'] = np.array([0] * 3 + [1] * 9, np.int32)       # setup 0 spans sensors 0 and 1
    assert any('span several sensors' in v for v in dataset_violations(b))
    b['sensor'] = np.array([0] * 6 + [1] * 6, np.int32)
    assert dataset_violations(b) == []


def test_directory_of_data_sets_reports_the_bad_file(tmp_path, capsys):
    save_dataset(tmp_path / 'a.npz', fake_arrays(6))
    bad = fake_arrays(6)
    bad['meta'] = np.asarray('{not json')
    np.savez(tmp_path / 'b.npz', **bad)
    rc, out = _cli(capsys, 'dataset', tmp_path)
    assert rc == 1 and len(_violations(out)) == 1 and 'b.npz' in out and 'JSON' in out


# -- models -----------------------------------------------------------------------------------

def _failing_at_run(path, good):
    """The dummy model with a Reshape that cannot succeed for a batch of 4 (4*63 % 10 != 0)."""
    model = onnx.load(good)
    graph = model.graph
    for node in graph.node:
        node.output[:] = ['p0' if o == 'points' else o for o in node.output]
    graph.initializer.extend([onnx.numpy_helper.from_array(np.array([-1, 10], np.int64), 's10'),
                              onnx.numpy_helper.from_array(np.array([-1, 21, 3], np.int64),
                                                           's21')])
    graph.node.extend([helper.make_node('Reshape', ['p0', 's10'], ['p1']),
                       helper.make_node('Reshape', ['p1', 's21'], ['points'])])
    onnx.save(model, path)
    return path


def test_models_good_and_broken(tmp_path, capsys):
    good = build_dummy_model(tmp_path / 'good.onnx')
    assert check('model', good) == []
    cases = {
        build_dummy_model(tmp_path / 'nometa.onnx', metrics=None): "lack 'edgefbg.metrics'",
        build_dummy_model(tmp_path / 'bins.onnx', bins=124): '[N, 3, 125]',
        build_dummy_model(tmp_path / 'anon.onnx', trained_on=json.dumps(
            {'train': None, 'val': None})): 'names no training data',
        build_dummy_model(tmp_path / 'fixed.onnx', batch=1): 'dynamic batch',
        _failing_at_run(tmp_path / 'fails.onnx', good): 'fails when run',
        tmp_path / 'missing.onnx': 'no such model file',
    }
    junk = tmp_path / 'junk.onnx'
    junk.write_bytes(b'\x00' * 64)
    cases[junk] = 'not a loadable ONNX model'
    for path, what in cases.items():
        rc, out = _cli(capsys, 'model', path)
        assert rc == 1 and what in out, (path.name, out)


def test_a_calibrated_model_needs_both_keys(tmp_path):
    path = build_dummy_model(tmp_path / 'cal.onnx', calibrated_on=json.dumps({'seconds': 5}))
    assert any('base_model' in v for v in check('model', path))


# -- bags -------------------------------------------------------------------------------------

@pytest.fixture
def good_bag(tmp_path):
    return write_bag(tmp_path / 'good', session(20))


def test_good_bag_passes(good_bag, capsys):
    rc, out = _cli(capsys, 'bag', good_bag)
    assert rc == 0, out


def test_bag_without_metadata_or_mocap(tmp_path, good_bag, capsys):
    bare = tmp_path / 'bare'
    shutil.copytree(good_bag, bare)
    (bare / 'metadata.yaml').unlink()
    rc, out = _cli(capsys, 'bag', bare)
    assert rc == 1 and 'no metadata.yaml' in out
    only = [msg for msg in session(10) if msg[0] == TOPIC_SPECTRA]
    rc, out = _cli(capsys, 'bag', write_bag(tmp_path / 'nomocap', only))
    assert rc == 1 and '/mocap/markers has no messages' in out


def test_bag_with_malformed_spectra_and_wrong_counts(tmp_path, capsys):
    msgs = session(12)
    bad = m.spectra_to_cdr(np.zeros((3, 125), np.float32), msgs[1][2], frame_id='world')
    msgs[1] = (TOPIC_SPECTRA, TYPE_SPECTRA, msgs[1][2], bad)
    bag = write_bag(tmp_path / 'bad', msgs)
    meta_path = bag / 'metadata.yaml'
    doc = yaml.safe_load(meta_path.read_text())
    for entry in doc['rosbag2_bagfile_information']['topics_with_message_count']:
        if entry['topic_metadata']['name'] == TOPIC_SPECTRA:
            entry['message_count'] += 5
    meta_path.write_text(yaml.safe_dump(doc))
    rc, out = _cli(capsys, 'bag', bag)
    lines = _violations(out)
    assert rc == 1 and len(lines) == 2, out
    assert "frame_id 'world'" in out and 'says 17 messages' in out


def test_bag_with_flipped_bytes_is_refused(tmp_path, good_bag, capsys):
    mcap = next(good_bag.glob('*.mcap'))
    data = bytearray(mcap.read_bytes())
    mid = len(data) // 2
    data[mid:mid + 64] = bytes(b ^ 0xFF for b in data[mid:mid + 64])
    mcap.write_bytes(bytes(data))
    rc, out = _cli(capsys, 'bag', good_bag)
    assert rc == 1 and len(_violations(out)) >= 1, out
