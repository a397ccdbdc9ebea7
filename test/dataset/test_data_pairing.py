"""Pairing spectra with mocap from bags, and the `edgefbg dataset` verbs."""


import numpy as np
import pytest
from helpers_contract import assert_honours_contract
from helpers_data import fake_arrays

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.contract import (
    TOPIC_MOCAP,
    TOPIC_SPECTRA,
    TOPIC_WAVELENGTHS,
    TYPE_MOCAP,
    TYPE_SPECTRA,
    TYPE_WAVELENGTHS,
    wavelength_grid,
)
from edgefbg_ros.data import DatasetError, load_dataset, save_dataset
from edgefbg_ros.data.bag import messages as m
from edgefbg_ros.data.bag.writer import BagWriter
from edgefbg_ros.data.dataset.pairing import dataset_from_bags, nearest_by_stamp
from edgefbg_ros.data.dataset.session_bags import write_calibration_bag

MS = 1_000_000
T0 = 1_700_000_000_000_000_000


def _markers(k):
    pts = np.zeros((21, 3))
    pts[:, 0] = np.linspace(0, 0.3, 21)
    pts[1:, 2] = k * 1e-4          # identifies the frame
    return pts


def _messy_bag(path, custom=None):
    """50 spectra at 100 Hz; mocap 1 ms later, with gaps, a lost frame and bad messages."""
    with BagWriter(path, custom_data=custom) as w:
        w.add_topic(TOPIC_WAVELENGTHS, TYPE_WAVELENGTHS)
        w.add_topic(TOPIC_SPECTRA, TYPE_SPECTRA)
        w.add_topic(TOPIC_MOCAP, TYPE_MOCAP)
        w.write(TOPIC_WAVELENGTHS, m.wavelengths_to_cdr(wavelength_grid()), T0)
        for k in range(50):
            t = T0 + k * 10 * MS
            w.write(TOPIC_SPECTRA, m.spectra_to_cdr(np.full((3, 125), k, np.float32), t), t)
            if k in (10, 11):
                continue
            pts = np.full((21, 3), np.nan) if k == 30 else _markers(k)
            w.write(TOPIC_MOCAP, m.points_to_posearray_cdr(pts, t + MS), t + 2 * MS)
        bad = m.deserialize(m.spectra_to_cdr(np.zeros((3, 125)), T0 + 3 * MS), TYPE_SPECTRA)
        bad.width, bad.step = 124, 496
        bad.data = bad.data[:3 * 496]
        w.write(TOPIC_SPECTRA, m.serialize(bad, TYPE_SPECTRA), T0 + 3 * MS)
        nan = np.zeros((3, 125))
        nan[1, 7] = np.nan
        w.write(TOPIC_SPECTRA, m.spectra_to_cdr(nan, T0 + 4 * MS), T0 + 4 * MS)
        dup = T0 + 5 * 10 * MS
        w.write(TOPIC_SPECTRA, m.spectra_to_cdr(np.zeros((3, 125)), dup), dup + 3 * MS)
        w.write(TOPIC_MOCAP, m.points_to_posearray_cdr(np.zeros((20, 3)), T0 + 6 * MS),
                T0 + 6 * MS)
    return path


def test_nearest_by_stamp():
    idx, dt = nearest_by_stamp(np.array([0, 4, 5, 6, 100]), np.array([0, 10, 20]))
    assert list(idx) == [0, 0, 0, 1, 2] and list(dt) == [0, -4, -5, 4, -80]
    idx, _ = nearest_by_stamp(np.array([1, 2]), np.array([], np.int64))
    assert list(idx) == [-1, -1]


def test_pairing_counts_every_drop(tmp_path):
    bag = _messy_bag(tmp_path / 'messy', {'edgefbg.session': '7', 'edgefbg.setup': '2'})
    arrays, report = dataset_from_bags([bag], tolerance_ms=5.0)
    rep = report.bags[0]
    assert rep.spectra == 53 and rep.mocap == 49
    assert rep.dropped == {'bad_spectra': 1, 'nonfinite_spectra': 1, 'duplicate_spectra': 1,
                           'bad_mocap': 1, 'outside_tolerance': 2, 'all_markers_lost': 1}
    assert report.paired == rep.paired == 47 == len(arrays['spectra'])
    assert rep.dt_ms_median == pytest.approx(1.0) and rep.dt_ms_max == pytest.approx(1.0)
    k = arrays['spectra'][:, 0, 0].astype(int)           # sample number written into spectra
    assert 10 not in k and 11 not in k and 30 not in k
    np.testing.assert_allclose(arrays['points'][:, -1, 2], k * 1e-4, atol=1e-7)  # right frame
    assert (arrays['stamp_ns'] == T0 + k * 10 * MS).all()
    assert set(arrays['session']) == {7} and set(arrays['setup']) == {2}
    text = report.summary()
    assert 'outside_tolerance' in text and 'dropped      2' in text
    save_dataset(tmp_path / 'd.npz', arrays)


def test_tolerance_changes_what_pairs(tmp_path):
    bag = _messy_bag(tmp_path / 'messy')
    arrays, report = dataset_from_bags([bag], tolerance_ms=12.0)
    assert report.paired == 49 and report.bags[0].mocap_reused == 2
    with pytest.raises(DatasetError, match='no spectra sample could be paired'):
        dataset_from_bags([bag], tolerance_ms=0.5)


def test_session_ids_from_bags(tmp_path):
    a = write_calibration_bag(tmp_path / 'a', fake_arrays(10, sessions=(4,), setups=(1,)))
    b = _messy_bag(tmp_path / 'b')
    arrays, _ = dataset_from_bags([a, b])
    assert set(zip(arrays['setup'], arrays['session'])) == {(1, 4), (0, 5)}
    ds = load_dataset([a, b])
    assert len(ds) == len(arrays['spectra'])


def test_calibration_bag_round_trips_to_the_same_data_set(tmp_path):
    arrays = fake_arrays(25, sessions=(2,), setups=(1,))
    bag = write_calibration_bag(tmp_path / 'cal', arrays)
    ds = load_dataset(bag)
    np.testing.assert_array_equal(ds.spectra, arrays['spectra'])
    np.testing.assert_array_equal(ds.points, arrays['points'])
    np.testing.assert_array_equal(ds.stamp_ns, arrays['stamp_ns'])
    assert set(ds.session) == {2} and set(ds.setup) == {1}


def test_cli_build_reports_drops_and_passes_contract(tmp_path, capsys):
    bag = _messy_bag(tmp_path / 'messy')
    out = tmp_path / 'data.npz'
    assert edgefbg(['dataset', 'build', str(bag), '-o', str(out), '--tolerance-ms', '5']) == 0
    text = capsys.readouterr().out
    assert '47 paired' in text and 'outside_tolerance' in text and 'bad_mocap' in text
    assert_honours_contract('dataset', out)
    assert load_dataset(out).meta['pairing']['dropped']['all_markers_lost'] == 1
    assert edgefbg(['dataset', 'build', str(tmp_path / 'none'), '-o', str(out)]) == 2
    assert 'no such bag' in capsys.readouterr().err


def test_cli_split_and_info(tmp_path, capsys):
    data = save_dataset(tmp_path / 'all.npz', fake_arrays(60, sessions=range(6), truth=True))
    out = tmp_path / 'split'
    assert edgefbg(['dataset', 'split', str(data), '--kind', 'sessions', '--seed', '3',
                    '-o', str(out)]) == 0
    parts = {n: load_dataset(out / f'{n}.npz', with_truth=True) for n in ('train', 'val', 'test')}
    assert sum(len(p) for p in parts.values()) == 60
    sessions = {n: set(p.session) for n, p in parts.items()}
    assert not (sessions['train'] & sessions['val'] or sessions['train'] & sessions['test']
                or sessions['val'] & sessions['test'])
    assert parts['test'].meta['split']['kind'] == 'sessions'
    assert 'curvature' in parts['train'].truth
    capsys.readouterr()
    assert edgefbg(['dataset', 'info', str(out / 'train.npz')]) == 0
    text = capsys.readouterr().out
    assert f'samples      {len(parts["train"])}' in text and 'sessions' in text
