"""Bags say which recording, setup and sensor they hold; data sets carry them (issue 13)."""

import numpy as np
import pytest
import yaml
from helpers_contract import assert_honours_contract
from helpers_data import fake_arrays

from edgefbg_ros.cli import main as edgefbg
from edgefbg_ros.data.bag.format import BagError
from edgefbg_ros.data.bag.record import RecorderConfig, open_bag
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset, validate_arrays
from edgefbg_ros.data.dataset.pairing import dataset_from_bags
from edgefbg_ros.data.dataset.session_bags import (
    bag_ids,
    write_calibration_bag,
    write_calibration_bags,
)
from edgefbg_ros.data.dataset.splits import split_indices


def _with_sensors(n=60):
    arrays = fake_arrays(n, sessions=(0, 1, 2, 3), setups=(0, 5, 6, 6), nan_frac=0.0)
    arrays['sensor'] = np.where(arrays['setup'] > 0, 2, 0).astype(np.int32)
    return arrays


def test_the_sensor_column_is_accepted_kept_and_defaults_to_zero(tmp_path):
    arrays = _with_sensors()
    arrays['sensor'] = arrays['sensor'].astype(np.int64)
    path = save_dataset(tmp_path / 'd.npz', arrays)
    ds = load_dataset(path)
    assert ds.sensor.dtype == np.int32
    np.testing.assert_array_equal(ds.sensor, arrays['sensor'])
    np.testing.assert_array_equal(ds.subset(np.arange(20, 40)).sensor, arrays['sensor'][20:40])
    assert_honours_contract('dataset', path)
    plain = fake_arrays(8)
    assert 'sensor' not in plain
    assert (validate_arrays(plain)['sensor'] == 0).all()
    assert (load_dataset(save_dataset(tmp_path / 'p.npz', plain)).sensor == 0).all()


def test_sensor_ids_must_be_integers_per_sample():
    arrays = _with_sensors()
    arrays['sensor'] = arrays['sensor'][:-1]
    with pytest.raises(ValueError, match='sensor must be int32'):
        validate_arrays(arrays)


def test_simulated_bags_carry_their_ids_and_dataset_build_restores_them(tmp_path, capsys):
    arrays = _with_sensors()
    paths = write_calibration_bags(tmp_path / 'bags', arrays)
    assert sorted(p.name for p in paths) == [
        'sensor0_setup0_session0', 'sensor2_setup5_session1', 'sensor2_setup6_session2',
        'sensor2_setup6_session3']
    custom = yaml.safe_load((tmp_path / 'bags' / 'sensor2_setup6_session3' / 'metadata.yaml')
                            .read_text())['rosbag2_bagfile_information']['custom_data']
    ids = bag_ids(custom)
    assert (ids.session, ids.setup, ids.sensor) == (3, 6, 2)
    out = tmp_path / 'built.npz'
    assert edgefbg(['dataset', 'build', *map(str, paths), '-o', str(out)]) == 0
    assert 'session 3 setup 6 sensor 2' in capsys.readouterr().out
    built = load_dataset(out)
    order = np.argsort(arrays['stamp_ns'])
    back = np.argsort(built.stamp_ns)
    for key in ('session', 'setup', 'sensor'):
        np.testing.assert_array_equal(getattr(built, key)[back], arrays[key][order])
    split = split_indices(built, 'setups', seed=0)
    held = {int(s) for s in built.setup[split.test]} | {int(s) for s in built.setup[split.val]}
    assert held and not held & {int(s) for s in built.setup[split.train]}


def test_a_bag_without_ids_gets_setup_and_sensor_zero(tmp_path):
    arrays = fake_arrays(20, sessions=(7,), setups=(3,), nan_frac=0.0)
    bag = write_calibration_bag(tmp_path / 'b', arrays)
    meta = bag / 'metadata.yaml'
    doc = yaml.safe_load(meta.read_text())
    doc['rosbag2_bagfile_information']['custom_data'] = None
    meta.write_text(yaml.safe_dump(doc))
    built, report = dataset_from_bags([bag])
    assert (built['setup'] == 0).all() and (built['sensor'] == 0).all()
    assert (built['session'] == 0).all() and report.paired == 20


def test_the_recorder_writes_the_ids_it_was_given(tmp_path):
    cfg = RecorderConfig(output=str(tmp_path / 'rec'), setup=4, sensor=1, min_free_mb=0)
    open_bag(cfg).close()
    custom = yaml.safe_load((tmp_path / 'rec' / 'metadata.yaml').read_text())[
        'rosbag2_bagfile_information']['custom_data']
    assert custom == {'edgefbg.setup': '4', 'edgefbg.sensor': '1'}
    assert RecorderConfig().ids() == {}
    with pytest.raises(ValueError, match="parameter 'sensor'"):
        RecorderConfig(sensor=-2)


def test_the_recorder_refuses_an_output_without_its_parent_directory(tmp_path):
    with pytest.raises(BagError, match='does not exist'):
        open_bag(RecorderConfig(output=str(tmp_path / 'missing' / 'bag'), min_free_mb=0))
    assert not (tmp_path / 'missing').exists()


def test_dataset_info_lists_sensors(tmp_path, capsys):
    path = save_dataset(tmp_path / 'd.npz', _with_sensors())
    assert edgefbg(['dataset', 'info', str(path)]) == 0
    out = capsys.readouterr().out
    assert 'sensors      2 (0:15, 2:45)' in out
