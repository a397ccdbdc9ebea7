import json

import numpy as np
import pytest
from helpers_contract import assert_honours_contract
from helpers_data import fake_arrays

from edgefbg_ros.data import DatasetError, load_dataset, save_dataset, validate_arrays
from edgefbg_ros.data.dataset.load import dataset_hash


def test_round_trip(tmp_path):
    arrays = fake_arrays(20, truth=True)
    path = save_dataset(tmp_path / 'd.npz', arrays)
    ds = load_dataset(path)
    assert len(ds) == 20
    np.testing.assert_array_equal(ds.spectra, arrays['spectra'])
    np.testing.assert_array_equal(ds.points, arrays['points'])  # NaN equal
    np.testing.assert_array_equal(ds.stamp_ns, arrays['stamp_ns'])
    assert ds.spectra.dtype == np.float32 and ds.stamp_ns.dtype == np.int64
    assert ds.session.dtype == np.int32 and ds.setup.dtype == np.int32
    assert ds.meta['source'] == 'helpers_data.fake_arrays'
    assert ds.meta['hash'] == dataset_hash(arrays)
    assert ds.truth == {}
    assert load_dataset(path, with_truth=True).truth['curvature'].shape == (20, 5, 2)


def test_saved_file_passes_contract(tmp_path):
    path = save_dataset(tmp_path / 'd.npz', fake_arrays(8))
    assert_honours_contract('dataset', path)


def test_subset_and_directory(tmp_path):
    save_dataset(tmp_path / 'a.npz', fake_arrays(6, sessions=(0,), seed=1))
    save_dataset(tmp_path / 'b.npz', fake_arrays(4, sessions=(1,), seed=2))
    ds = load_dataset(tmp_path)
    assert len(ds) == 10 and list(np.unique(ds.session)) == [0, 1]
    assert len(ds.meta['parts']) == 2
    sub = ds.subset(np.array([1, 7]))
    assert len(sub) == 2 and list(sub.session) == [0, 1]
    np.testing.assert_array_equal(sub.spectra[1], ds.spectra[7])


def test_conversions_and_default_setup():
    arrays = fake_arrays(5)
    arrays['spectra'] = arrays['spectra'].astype(np.float64)
    arrays['session'] = arrays['session'].astype(np.int64)
    del arrays['setup']
    arrays['meta'] = {'k': 1}
    clean = validate_arrays(arrays)
    assert clean['spectra'].dtype == np.float32 and clean['session'].dtype == np.int32
    assert (clean['setup'] == 0).all()
    assert json.loads(clean['meta']) == {'k': 1}


@pytest.mark.parametrize('mutate, message', [
    (lambda a: a.pop('spectra'), 'missing key'),
    (lambda a: a.update(extra=np.zeros(3)), 'unknown key'),
    (lambda a: a.update(spectra=a['spectra'][:, :2]), 'spectra must be'),
    (lambda a: a['spectra'].__setitem__((0, 0, 0), np.nan), 'non-finite'),
    (lambda a: a.update(wavelengths=a['wavelengths'] + 0.5), 'wavelengths are not'),
    (lambda a: a.update(points=a['points'] * 1000), 'meters'),
    (lambda a: a.update(points=a['points'][:, :20]), 'points must be'),
    (lambda a: a.update(stamp_ns=a['stamp_ns'].astype(np.float64)), 'stamp_ns must be int64'),
    (lambda a: a.update(session=a['session'][:-1]), 'session must be'),
    (lambda a: a.update(meta='{not json'), 'not valid JSON'),
    (lambda a: a['points'].__setitem__((slice(None), slice(1, None)), np.nan), 'finite'),
    (lambda a: a['points'].__setitem__((0, 3, 0), np.inf), 'inf'),
])
def test_validation_errors(mutate, message):
    arrays = fake_arrays(6, nan_frac=0.0)
    mutate(arrays)
    with pytest.raises(DatasetError, match=message):
        validate_arrays(arrays)


def test_load_errors_name_the_file(tmp_path):
    with pytest.raises(DatasetError, match='no such file'):
        load_dataset(tmp_path / 'missing.npz')
    bad = tmp_path / 'bad.npz'
    bad.write_bytes(b'not a zip')
    with pytest.raises(DatasetError, match='bad.npz'):
        load_dataset(bad)
    arrays = fake_arrays(4)
    arrays['points'] = arrays['points'] * 1000
    np.savez(tmp_path / 'mm.npz', **arrays)
    with pytest.raises(DatasetError, match='mm.npz.*millimeters'):
        load_dataset(tmp_path / 'mm.npz')
    (tmp_path / 'empty').mkdir()
    with pytest.raises(DatasetError, match='no .npz'):
        load_dataset(tmp_path / 'empty')
