"""`edgefbg twin fit`: a fiber the twin draws and the fit never saw, recovered from its bags.

The fit starts from the design (nominal comb, azimuths, planes) and sees only the recordings
(spectra and mocap markers); the truth it is compared with is the twin's drawn fiber. The
tolerances are what the fit resolves with 21 markers 15 mm apart (docs/physics.md §5 "A twin
of your fiber"): the Bragg comb to 0.01 nm line to line, and as a whole to 0.1 nm (the days'
temperature and wavelength calibration, which the recordings cannot tell from the comb);
grating strengths up to one common factor (the days' mean connector loss and polarization,
which no recording separates from the fiber) to 15 %; azimuths to 10° in the median up to
one common turn (the days' mean twist), closer than the design's; bend sensitivities to 30 %
in the median; plane positions to 12.5 mm (the twin reads curvature per 5-mm segment).
"""

from __future__ import annotations

import json

import numpy as np
import pytest
import yaml

from edgefbg_ros.cli import main
from edgefbg_ros.data.dataset.load import load_dataset, save_dataset
from edgefbg_ros.errors import ConfigError
from edgefbg_ros.sim import get_preset, simulate_dataset
from edgefbg_ros.sim.fitted_fiber import FittedFiberError, fiber_digest, load_fitted_fiber
from edgefbg_ros.sim.recordings import EpochRecordings
from edgefbg_ros.sim.twin import Twin
from edgefbg_ros.sim.twin_fit import _windows, design_gratings

SENSOR = 5


@pytest.fixture(scope='module')
def fitted(tmp_path_factory):
    """Two lab days x two 5-s recordings of sensor 5 as bags, and the fit of them."""
    work = tmp_path_factory.mktemp('twin_fit')
    bags = work / 'bags'
    assert main(['simulate', '--preset', 'paper', '--sessions', '2', '--seconds', '5',
                 '--setups', '2', '--first-sensor', str(SENSOR), '--seed', '4',
                 '-o', str(bags)]) == 0
    fiber = work / 'fiber.yaml'
    assert main(['twin', 'fit', '--data', str(bags), '-o', str(fiber), '--frames', '40',
                 '--quiet']) == 0
    return work, bags, fiber


@pytest.mark.slow
def test_a_never_seen_fiber_is_recovered_from_its_bags(fitted):
    _, _, path = fitted
    fiber = load_fitted_fiber(path)
    true = Twin(get_preset('paper'), SENSOR).gratings
    design = design_gratings(get_preset('paper').fiber)
    got = fiber.gratings
    assert fiber.sensor == SENSOR and fiber.preset == 'paper'
    report = fiber.fit
    assert report['chi2_per_n'] <= 2.0 and report['chi2_per_n_start'] >= 20 * report['chi2_per_n']
    assert len(report['recordings']) == 4 and report['frames'] == 4 * 40
    assert np.abs(design.bragg_nm - true.bragg_nm).max() > 0.3     # the design is far off
    off = got.bragg_nm - true.bragg_nm
    assert abs(off.mean()) <= 0.1 and np.abs(off - off.mean()).max() <= 0.01
    ratio = got.reflectivity / true.reflectivity
    assert np.abs(ratio / np.exp(np.log(ratio).mean()) - 1).max() <= 0.15
    def turn(a, common=False):
        err = np.exp(1j * (a - true.azimuth))
        if common:                       # the days' mean twist: no recording separates it
            err = err * np.exp(-1j * np.angle(err.sum()))
        return np.median(np.rad2deg(np.abs(np.angle(err))))

    assert turn(got.azimuth, common=True) <= 10.0
    assert turn(got.azimuth, common=True) < turn(design.azimuth, common=True)
    assert abs(np.median(got.sensitivity / true.sensitivity) - 1) <= 0.3
    assert np.abs(got.plane_s - true.plane_s).max() <= 0.0125
    assert np.array_equal(got.plane_segment,
                          np.minimum((got.plane_s / 0.005).astype(int), 59))


@pytest.mark.slow
def test_the_fitted_fiber_simulates_new_days_and_joins_training_with_the_recordings(fitted):
    work, bags, path = fitted
    sim = simulate_dataset(str(path), sessions=1, seconds=1.0, seed=9, first_setup=100)
    assert set(sim['setup'].tolist()) == {SENSOR * 1000 + 100}
    assert 'fitted_fiber' in sim['meta']
    recorded = load_dataset(bags)
    # the simulated spectra are the recorded fiber's, unlike the reference fiber's
    reference = simulate_dataset('paper', sessions=1, seconds=1.0, seed=9, first_setup=100)

    def likeness(d):
        return np.corrcoef(d['spectra'][:, -1].mean(axis=0),
                           recorded.spectra[:, -1].mean(axis=0))[0, 1]

    assert likeness(sim) >= 0.95 > likeness(reference) + 0.2
    with pytest.raises(ConfigError, match='one fitted fiber'):
        simulate_dataset(str(path), sessions=1, seconds=0.1, sensors=2)
    source = EpochRecordings(str(path), sessions=1, setups=2, seconds=0.2, first_setup=100,
                             new_setups=True, with_data=recorded)
    epoch = source(1)
    assert len(epoch) == 2 * 20 + len(recorded)
    assert source.describe(1)['with_data'] == {'samples': len(recorded), 'hash': recorded.hash}
    with pytest.raises(ValueError, match='recordings beside it'):
        EpochRecordings.described(source.describe(1))
    assert main(['simulate', '--preset', str(path), '--seconds', '0.1', '--sessions', '1',
                 '-o', str(work / 'sim.npz')]) == 0
    # train: new days of the fitted fiber, the recordings beside them in every epoch
    mine = save_dataset(work / 'mine.npz', recorded.subset(np.arange(0, len(recorded), 10)))
    val = save_dataset(work / 'val.npz', simulate_dataset(str(path), sessions=1, seconds=0.3,
                                                          seed=50, first_setup=300))
    common = ['train', '--sim-new-setups', '--sim-first-setup', '100', '--sim-setups', '1',
              '--sim-sessions', '1', '--sim-seconds', '0.3', '--config', 'tiny', '--epochs', '1',
              '--no-progress', '--val', str(val)]
    assert main(common + ['--data', f'sim:{path}', str(mine), '-o', str(work / 'run')]) == 0
    described = json.loads((work / 'run' / 'result.json').read_text())['train_source']
    assert described['source'] == f'sim:{path}' and described['with_data']['samples'] == len(
        load_dataset(mine))
    assert described['fitted_fiber_sha256'] == fiber_digest(path)
    assert main(common + ['--data', f'sim:{path}', f'sim:{path}', '-o', str(work / 'x')]) == 2


def test_a_bad_fiber_file_is_one_line_naming_it(tmp_path, capsys):
    missing = tmp_path / 'none.yaml'
    with pytest.raises(FittedFiberError, match='not found'):
        load_fitted_fiber(missing)
    bad = tmp_path / 'bad.yaml'
    bad.write_text('format: [unclosed\n')
    with pytest.raises(FittedFiberError, match='not a YAML file'):
        load_fitted_fiber(bad)
    bad.write_text(yaml.safe_dump({'format': 'something else'}))
    with pytest.raises(FittedFiberError, match='not a fitted-fiber file'):
        load_fitted_fiber(bad)
    g = design_gratings(get_preset('paper').fiber)
    doc = {'format': 'edgefbg_fitted_fiber', 'version': 1, 'preset': 'paper', 'sensor': 2,
           'gratings': {'plane': g.plane.tolist(), 'azimuth_deg': [0.0] * 15,
                        'bragg_nm': g.bragg_nm.tolist(), 'reflectivity': [0.1] * 15,
                        'sensitivity': [1.0] * 15},
           'plane_s_m': g.plane_s.tolist()}
    bad.write_text(yaml.safe_dump(doc))
    assert load_fitted_fiber(bad).gratings.plane_segment.tolist() == g.plane_segment.tolist()
    for key, value, message in (('bragg_nm', [840.0] * 14, 'must each hold 15'),
                                ('reflectivity', [1.5] * 15, r'reflectivity must lie in \(0, 1\)'),
                                ('sensitivity', ['x'] * 15, 'must be numbers')):
        broken = dict(doc, gratings=dict(doc['gratings'], **{key: value}))
        bad.write_text(yaml.safe_dump(broken))
        with pytest.raises(FittedFiberError, match=message):
            load_fitted_fiber(bad)
    bad.write_text(yaml.safe_dump(dict(doc, plane_s_m=[0.2, 0.1, 0.15, 0.21, 0.27])))
    with pytest.raises(FittedFiberError, match='increasing positions'):
        load_fitted_fiber(bad)
    bad.write_text(yaml.safe_dump(dict(doc, version=7)))
    assert main(['simulate', '--preset', str(bad), '--seconds', '0.1', '-o',
                 str(tmp_path / 's.npz')]) == 2
    assert 'version 7' in capsys.readouterr().err
    assert main(['twin', 'fit', '--data', str(missing), '-o', str(tmp_path / 'f.txt')]) == 2
    assert 'FIBER.yaml' in capsys.readouterr().err


def test_averaged_frames_are_consecutive_and_fully_tracked():
    """A window of the fit never spans a gap in the stamps or a frame with a lost marker."""
    stamps = np.r_[np.arange(10), np.arange(20, 30)] * 10_000_000
    tracked = np.ones(20, bool)
    tracked[3] = False
    starts = _windows(stamps, tracked, 5)
    assert starts.tolist() == [4, 5, 10, 11, 12, 13, 14, 15]
    assert _windows(stamps[:4], tracked[:4], 5).size == 0
