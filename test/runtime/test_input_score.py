"""The input-distribution score (docs/design.md §4): its arithmetic, the model file's copy of
it, the node's monitor and warning, and on the twin: quiet on new recordings of known days,
firing on a new day."""

import json
import math

import numpy as np
import pytest

from edgefbg_ros.errors import DatasetError, ModelContractError
from edgefbg_ros.runtime.input_score import (
    METADATA_KEY,
    InputScore,
    InputScoreMonitor,
    fit_input_score,
)
from edgefbg_ros.sim import simulate_dataset


def recordings(days=2, per_day=10, frames=40, seed=0, offset=0.0):
    """Synthetic samples ``[N, 3, 125]``: a day's spectrum, a few shared modes, noise."""
    rng = np.random.default_rng(seed)
    x = np.linspace(0, 1, 125)
    base = 2000 + 8000 * np.exp(-((x - 0.5) / 0.2) ** 2)
    modes = np.stack([np.sin((k + 1) * np.pi * x) * 300 for k in range(6)])
    out, day, rec = [], [], []
    for d in range(days):
        spectrum = base * (1 + 0.2 * d) + offset
        for r in range(per_day):
            coef = rng.normal(0, 1, (frames, 6)) + rng.normal(0, 0.3, 6)
            frame = spectrum + coef @ modes
            out.append(frame[:, None] + rng.normal(0, 20, (frames, 3, 125)))
            day += [d] * frames
            rec += [r] * frames
    return np.concatenate(out).astype(np.float32), np.array(day), np.array(rec)


@pytest.fixture(scope='module')
def fitted():
    spectra, day, rec = recordings()
    return fit_input_score(spectra, day, rec, components=10)


def test_scores_are_one_mahalanobis_distance_per_day(fitted):
    spectra, _, _ = recordings(seed=1)
    batch = fitted.score(spectra)
    assert batch == pytest.approx([fitted.frame(s) for s in spectra[:50]] + list(batch[50:]),
                                  rel=1e-6)
    x = spectra.astype(np.float64).mean(axis=1)
    d = x[:, None] - fitted.means[None]
    z = d @ fitted.components.T
    t2 = (z * z / fitted.variances).sum(-1)
    q = (d * d).sum(-1) - (z * z).sum(-1)
    np.testing.assert_allclose(batch, (t2 + q / fitted.residual_variance).min(1), rtol=1e-6)
    p = fitted.percentiles
    assert p['50'] < p['99'] < p['99.9'] == fitted.threshold
    assert fitted.provenance == {'samples': 800, 'days': 2, 'recordings': 10, 'folds': 5}
    assert (batch <= fitted.threshold).mean() >= 0.99                 # new recordings, known days
    shifted, _, _ = recordings(days=1, seed=2, offset=300.0)          # a brighter, unknown day
    assert (fitted.score(shifted) > fitted.threshold).all()


def test_round_trip_through_metadata_and_refusals(fitted):
    text = fitted.to_json()
    back = InputScore.from_metadata({METADATA_KEY: text})
    spectra, _, _ = recordings(seed=3)
    np.testing.assert_allclose(back.score(spectra), fitted.score(spectra), rtol=1e-5)
    assert back.percentiles == pytest.approx(fitted.percentiles, rel=1e-5)
    assert InputScore.from_metadata({}) is None
    body = json.loads(text)
    for bad, what in (('{', 'not JSON'), (json.dumps({**body, 'version': 2}), 'version 1'),
                      (json.dumps({k: v for k, v in body.items() if k != 'means'}),
                       'lacks means'),
                      (json.dumps({**body, 'percentiles': {'50': 1}}), 'percentiles must'),
                      (json.dumps({**body, 'variances': [-1.0] * 10}), 'unusable')):
        with pytest.raises(ModelContractError, match=what):
            InputScore.from_metadata({METADATA_KEY: bad})
    small = fit_input_score(*recordings(per_day=5, frames=12), components=10)
    assert len(small.variances) == 2                               # 120 samples, 5 folds
    with pytest.raises(DatasetError, match='too few'):
        fit_input_score(*recordings(days=1, per_day=2, frames=10))


def test_a_calibrated_day_becomes_known(fitted):
    today, _, _ = recordings(days=1, seed=4, offset=300.0)
    assert fitted.summary(today)['above_threshold'] == 1.0
    known = fitted.with_day(today[:200])
    summary = known.summary(today[200:])
    assert summary['above_threshold'] <= 0.01 and summary['threshold'] == fitted.threshold
    assert summary['n'] == len(today) - 200 and known.provenance['days_added'] == 1


def test_the_monitor_counts_frames_above_its_threshold(fitted):
    spectra, _, _ = recordings(days=1, per_day=2, seed=5)
    far, _, _ = recordings(days=1, per_day=1, seed=6, offset=300.0)
    mon = InputScoreMonitor(fitted, frames=50)
    assert mon.threshold == fitted.threshold and math.isnan(mon.recent()['p50'])
    for s in spectra:
        mon.add(s)
    assert mon.scored == len(spectra) and mon.high <= 1
    for s in far[:30]:
        mon.add(s)
    recent = mon.recent()
    assert mon.high >= 30 and recent['high_fraction'] >= 0.6 and recent['p99'] > mon.threshold
    mon.set_threshold(1e12)
    assert mon.threshold == 1e12
    mon.set_threshold(0.0)
    assert mon.threshold == fitted.threshold
    mon.reset()
    assert mon.scored == mon.high == 0 and math.isnan(mon.recent()['p50'])
    off = InputScoreMonitor(None)
    assert math.isnan(off.add(spectra[0])) and off.scored == 0 and not off.enabled


def test_infer_warns_while_most_frames_score_high(fitted):
    from test_runtime_health import Parts, good

    parts = Parts()
    far = good()
    score = InputScore(far.mean(0, keepdims=True) * 0.5, fitted.components,
                       fitted.variances, fitted.residual_variance, fitted.percentiles)
    parts.gate.input_score = InputScoreMonitor(score)
    for _ in range(4):
        parts.send()
    values = parts.health.values()
    assert values['input_scored'] == values['input_score_high'] == 4
    assert values['input_score_threshold'] == fitted.threshold
    assert values['input_score_high_fraction'] == 1.0 and values['input_score_p50'] > 0
    level, text = parts.health.level(values, 0.0)
    assert level == 'warn' and text.startswith('input unlike the training data: 4 of 4 frames')
    parts.config.input_score_warn_fraction = 1.0                       # off
    assert parts.health.level(parts.health.values(), 0.5)[0] == 'ok'


def test_twin_quiet_on_known_days_and_firing_on_a_new_day():
    """Fitted on two twin days (setups), as a model trained on them would be: new recordings
    of those days stay below the training 99.9th percentile; a third day (a new setup: its
    own connector loss and lead-fiber polarization) with the source 10 % brighter is above."""
    train = simulate_dataset('paper', sessions=24, seconds=0.4, setups=2, seed=0,
                             shape__curvature_rms=7.0, shape__session_scale_sd=0.6)
    score = InputScore.from_json(fit_input_score(train['spectra'], train['setup'],
                                                 train['session']).to_json())
    known = simulate_dataset('paper', sessions=5, seconds=1.0, setups=2, seed=1)
    third = simulate_dataset('paper', sessions=2, seconds=1.0, setups=1, first_setup=2, seed=1,
                             spectrometer__peak_counts=1.1 * 30000.0)
    assert (score.score(known['spectra']) <= score.threshold).mean() >= 0.99
    assert score.summary(third['spectra'])['above_threshold'] >= 0.95
