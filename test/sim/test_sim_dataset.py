"""Simulated data sets: contract, ids, timing, determinism, presets, CLI, live twin."""

import json
from dataclasses import replace

import numpy as np
import pytest
from helpers_contract import assert_honours_contract

from edgefbg_ros.contract import DATASET_KEYS, POINTS, wavelength_grid
from edgefbg_ros.sim import get_preset, simulate_dataset
from edgefbg_ros.sim.live import LiveTwin
from edgefbg_ros.sim.presets import preset_of
from edgefbg_ros.sim.shapes import REAL_LIKE, SMOOTH


@pytest.fixture(scope='module')
def small():
    return simulate_dataset('paper', sessions=2, seconds=1.0, seed=3, setups=2)


def test_keys_dtypes_and_ids(small):
    d = small
    assert list(d)[:len(DATASET_KEYS)] == list(DATASET_KEYS)
    n = len(d['spectra'])
    assert n == 2 * 2 * 100
    assert d['spectra'].dtype == np.float32 and d['spectra'].shape == (n, 3, 125)
    assert d['points'].dtype == np.float32 and d['points'].shape == (n, POINTS, 3)
    np.testing.assert_array_equal(d['wavelengths'], wavelength_grid())
    assert d['stamp_ns'].dtype == np.int64
    assert d['session'].dtype == np.int32 and d['setup'].dtype == np.int32
    pairs = set(zip(d['setup'].tolist(), d['session'].tolist()))
    assert len(pairs) == 4 and len({s for _, s in pairs}) == 4
    assert {s for s, _ in pairs} == {0, 1}
    meta = json.loads(d['meta'])
    assert meta['preset'] == 'paper' and meta['seed'] == 3
    assert d['truth_points'].shape == (n, POINTS, 3) and d['truth_kappa'].shape == (n, 5, 2)
    # raw counts: positive continuum, 16-bit range, dark subtracted
    assert d['spectra'].min() > 0 and d['spectra'].max() < 65535


def test_samples_are_sliding_triplets_at_the_frame_rate(small):
    d = small
    sel = np.flatnonzero(d['session'] == d['session'][0])
    s = d['spectra'][sel]
    np.testing.assert_array_equal(s[1:, :2], s[:-1, 1:])
    assert np.all(np.diff(d['stamp_ns'][sel]) == 10_000_000)
    assert not np.array_equal(s[0, 0], s[0, 2])
    # markers: base at the origin, noise ~0.2 mm, rare NaN
    truth = d['truth_points']
    ok = np.isfinite(d['points'])
    assert ok.mean() > 0.99
    np.testing.assert_allclose(truth[:, 0], 0.0, atol=1e-12)
    err = (d['points'] - truth)[ok]
    assert 0.15e-3 < err.std() < 0.25e-3


def test_same_seed_same_output_other_seed_other_sessions():
    a = simulate_dataset('paper', sessions=1, seconds=0.3, seed=5)
    b = simulate_dataset('paper', sessions=1, seconds=0.3, seed=5)
    c = simulate_dataset('paper', sessions=1, seconds=0.3, seed=6)
    for k in a:
        if isinstance(a[k], np.ndarray):
            np.testing.assert_array_equal(a[k], b[k])
    assert a['meta'] == b['meta']
    assert not np.allclose(a['spectra'], c['spectra'])
    assert a['session'][0] != c['session'][0] and a['setup'][0] == c['setup'][0]


def test_presets_and_overrides():
    ideal, paper, harsh = (get_preset(n) for n in ('ideal', 'paper', 'harsh'))
    assert ideal.nuisance.base_twist_deg == 0 and ideal.source.degree_of_polarization == 0
    assert harsh.nuisance.session_polarization_deg > paper.nuisance.session_polarization_deg
    # the default is the realistic prior; `smooth` is the former default, `real_shapes` an alias
    smooth, real = get_preset('smooth'), get_preset('real_shapes')
    assert paper.shape == REAL_LIKE == real.shape != smooth.shape == SMOOTH
    assert (smooth.shape.n_control, smooth.shape.control_width) == (6, 0.035)
    assert replace(real, name='paper') == paper == replace(smooth, name='paper', shape=REAL_LIKE)
    cfg = get_preset('paper', optics__sensitivity_scale=5.0, **{'mocap.noise': 1e-4})
    assert cfg.optics.sensitivity_scale == 5.0 and cfg.mocap.noise == 1e-4
    with pytest.raises(ValueError, match='unknown simulator preset'):
        get_preset('nope')
    with pytest.raises(ValueError, match='optics has'):
        get_preset('paper', optics__nope=1)


def test_ideal_is_cleaner_than_paper():
    kw = dict(sessions=1, seconds=0.5, seed=1)
    noise = []
    for name in ('ideal', 'paper'):
        d = simulate_dataset(name, **kw)
        # frame-to-frame change within a triplet is motion plus noise
        noise.append(np.median(np.abs(np.diff(d['spectra'], axis=1)) / (d['spectra'][:, 1:] + 1)))
    assert noise[0] < noise[1]


def test_saved_set_passes_the_contract(tmp_path):
    from edgefbg_ros.data.dataset.load import load_dataset, save_dataset

    path = save_dataset(tmp_path / 'sim.npz', simulate_dataset(sessions=1, seconds=0.5))
    assert_honours_contract('dataset', path)
    ds = load_dataset(path)
    assert len(ds) == 50


def test_cli_simulate_npz(tmp_path):
    from edgefbg_ros.cli import main

    out = tmp_path / 'x.npz'
    assert main(['simulate', '--preset', 'ideal', '--sessions', '2', '--seconds', '0.2',
                 '--setups', '2', '--seed', '4', '--set', 'mocap.dropout=0', '-o',
                 str(out)]) == 0
    d = np.load(out)
    assert d['spectra'].shape == (80, 3, 125)
    assert len(np.unique(d['session'])) == 4 and np.isfinite(d['points']).all()


def test_bad_arguments_raise():
    with pytest.raises(ValueError, match='at least one'):
        simulate_dataset(sessions=0)
    with pytest.raises(ValueError, match='positive'):
        simulate_dataset(seconds=-1)


def test_live_twin_streams_a_smooth_session():
    live = LiveTwin('paper', seed=2, block=7)
    assert live.wavelengths.dtype == np.float32 and live.wavelengths.shape == (125,)
    frames = [live.step() for _ in range(30)]
    spectra = np.stack([f[0] for f in frames])
    markers = np.stack([f[1] for f in frames])
    assert spectra.dtype == np.float32 and spectra.shape == (30, 125)
    assert markers.dtype == np.float32 and markers.shape == (30, 21, 3)
    tip = np.nan_to_num(markers[:, -1])
    step = np.linalg.norm(np.diff(tip, axis=0), axis=-1)
    assert np.all(step < 0.02) and np.any(step > 0)
    # the block boundary (7 frames) does not break the motion
    steps = np.linalg.norm(np.diff(np.stack([live.step()[1][-1] for _ in range(15)]), axis=0),
                           axis=-1)
    assert np.nanmax(steps) < 5 * np.nanmedian(steps) + 1e-3
    # same as a data set of the same session: one code path
    again = LiveTwin('paper', seed=2, block=30)
    np.testing.assert_array_equal(again.step()[0], frames[0][0])


def test_a_data_set_names_the_preset_that_simulates_more_of_it():
    """`preset_of` reads a data set's meta: a `paper` set of the smooth prior (simulated before
    the realistic prior became the default) is today's `smooth`; others keep their name."""
    for name in ('paper', 'smooth', 'harsh'):
        meta = json.loads(simulate_dataset(name, sessions=1, seconds=0.05, seed=2)['meta'])
        assert preset_of(meta) == name
    before = json.loads(simulate_dataset('smooth', sessions=1, seconds=0.05, seed=2)['meta'])
    before['preset'] = 'paper'
    del before['config']['shape']['session_scale_sd']    # a field added since
    assert preset_of(before) == 'smooth' and preset_of({}) == 'paper'
