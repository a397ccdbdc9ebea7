import numpy as np
import pytest
from helpers_data import fake_arrays

from edgefbg_ros.data import DatasetError, SplitKind, split_indices


def _check_partition(split, n):
    allidx = np.concatenate([split.train, split.val, split.test])
    assert len(allidx) == n and len(np.unique(allidx)) == n


def test_random_split_is_disjoint_and_sized():
    arrays = fake_arrays(200)
    s = split_indices(arrays, 'random', seed=3)
    _check_partition(s, 200)
    assert (len(s.train), len(s.val), len(s.test)) == (160, 20, 20)
    again = split_indices(arrays, SplitKind.RANDOM, seed=3)
    assert all(np.array_equal(a, b) for a, b in zip(s.parts().values(), again.parts().values()))
    other = split_indices(arrays, 'random', seed=4)
    assert not np.array_equal(s.test, other.test)


def test_sessions_split_holds_out_whole_sessions():
    arrays = fake_arrays(300, sessions=range(10), setups=(0, 1))
    for seed in range(5):
        s = split_indices(arrays, 'sessions', seed=seed)
        _check_partition(s, 300)
        keys = {name: {(arrays['setup'][i], arrays['session'][i]) for i in idx}
                for name, idx in s.parts().items()}
        assert keys['train'] and keys['val'] and keys['test']
        assert not (keys['train'] & keys['val'] or keys['train'] & keys['test']
                    or keys['val'] & keys['test'])
        assert len(s.test) >= 30 and len(s.val) >= 30
    a, b = split_indices(arrays, 'sessions', seed=1), split_indices(arrays, 'sessions', seed=1)
    assert np.array_equal(a.test, b.test) and np.array_equal(a.val, b.val)


def test_same_session_id_in_two_setups_is_two_recordings():
    arrays = fake_arrays(40, sessions=(0,), setups=(0, 1, 2, 3))
    s = split_indices(arrays, 'sessions', seed=0)
    _check_partition(s, 40)
    assert len(s.val) and len(s.test)


def test_setups_split_holds_out_whole_setups():
    arrays = fake_arrays(120, sessions=range(12), setups=range(4))
    s = split_indices(arrays, 'setups', seed=2)
    _check_partition(s, 120)
    setups = {k: set(arrays['setup'][v]) for k, v in s.parts().items()}
    assert not (setups['train'] & setups['val'] or setups['train'] & setups['test']
                or setups['val'] & setups['test'])
    assert setups['val'] and setups['test']


def test_split_errors():
    with pytest.raises(DatasetError, match='at least 3 setups'):
        split_indices(fake_arrays(30, sessions=range(6), setups=(0, 1)), 'setups')
    with pytest.raises(DatasetError, match='unknown split kind'):
        split_indices(fake_arrays(10), 'folds')
    with pytest.raises(DatasetError, match='fractions'):
        split_indices(fake_arrays(10), 'random', fractions=(0.5, 0.5, 0.5))
    s = split_indices(fake_arrays(30, sessions=range(3), setups=(0, 1)), 'setups',
                      fractions=(0.8, 0.0, 0.2))
    assert len(s.val) == 0 and len(s.test) > 0
