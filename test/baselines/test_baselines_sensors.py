"""The mode-field baseline fits any simulated fiber from its own recordings (issue 13 item 4).

The twin draws other fibers (`sim` sensor level: another Bragg comb, here in a shuffled
wavelength order, other azimuths, strengths, sensitivities, plane positions) and two setups
of each; the baselines see spectra and markers only, never the twin's constants.
"""

import numpy as np
import pytest

from edgefbg_ros.baselines import fit_baseline, load_predictor, save_predictor
from edgefbg_ros.data.dataset.load import Dataset
from edgefbg_ros.evaluate.metrics import shape_metrics
from edgefbg_ros.sim import get_preset, simulate_dataset
from edgefbg_ros.sim.twin import Twin

OVERRIDES = {'sensor__bragg_order': 'shuffled'}
PRESET = 'smooth'
"""Smooth motion: the 5 planes determine the shape, so the tip error measures the fit of the
fiber and its setups, not the between-plane structure no plane reading recovers."""


def _dataset(d):
    return Dataset(spectra=d['spectra'], wavelengths=d['wavelengths'], points=d['points'],
                   stamp_ns=d['stamp_ns'], session=d['session'], setup=d['setup'],
                   meta={'source': 'twin'})


@pytest.fixture(scope='module', params=[1, 2])
def fiber(request):
    kw = dict(setups=2, first_sensor=request.param, seconds=6.0, **OVERRIDES)
    train = simulate_dataset(PRESET, sessions=3, seed=21, **kw)
    test = simulate_dataset(PRESET, sessions=1, seed=22, **kw)
    return request.param, _dataset(train), test


@pytest.mark.slow
def test_modefield_finds_the_fiber_and_its_setups(fiber, tmp_path):
    sensor, train, test = fiber
    model = fit_baseline('modefield', train)
    gr = Twin(get_preset(PRESET, **OVERRIDES), sensor).gratings
    # the grating-to-plane assignment found in the data (the comb is shuffled)
    found = model.plane_of_grating[np.argsort(np.argsort(gr.bragg_nm))]
    assert (found == gr.plane).mean() >= 0.8
    assert (model.setup_index(test['spectra']) == (test['setup'] % 1000)).mean() > 0.95
    tip = shape_metrics(model.predict(test['spectra']), test['points'])['tip_mm']['median']
    mean = np.broadcast_to(np.nanmean(train.points, axis=0), test['points'].shape)
    tip0 = shape_metrics(mean, test['points'])['tip_mm']['median']
    pooled = fit_baseline('modefield', train, reference='pooled')
    tip_pooled = shape_metrics(pooled.predict(test['spectra']),
                               test['points'])['tip_mm']['median']
    assert tip < 0.4 * tip0 and tip < 0.9 * tip_pooled
    again = load_predictor(save_predictor(model, tmp_path / 'mf.json'))
    np.testing.assert_array_equal(again.predict(test['spectra'][:50]),
                                  model.predict(test['spectra'][:50]))


def test_ridge_with_a_reference_per_setup_round_trips(fiber, tmp_path):
    _, train, test = fiber
    ridge = fit_baseline('ridge', train, reference='setup')
    assert ridge.fit_info['setups'] == 2
    assert (ridge.classifier.predict_index(test['spectra'].mean(axis=1))
            == (test['setup'] % 1000)).mean() > 0.95
    again = load_predictor(save_predictor(ridge, tmp_path / 'r.json'))
    np.testing.assert_array_equal(again.predict(test['spectra'][:50]),
                                  ridge.predict(test['spectra'][:50]))
    with pytest.raises(ValueError, match='reference'):
        fit_baseline('ridge', train, reference='daily')
