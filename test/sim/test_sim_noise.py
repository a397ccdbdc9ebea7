"""Noise and instrument statistics of the twin match their configured parameters."""

import numpy as np
import pytest

from edgefbg_ros.runtime.noise import frame_noise_variance
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.sessions import draw_session, draw_setup
from edgefbg_ros.sim.shapes import mocap_observe
from edgefbg_ros.sim.twin import SessionStream, Twin
from edgefbg_ros.sim.twin_config import MocapConfig, with_overrides


@pytest.fixture(scope='module')
def twin():
    return Twin(get_preset('paper'))


def test_shot_and_read_noise(twin):
    spec = twin.spectrometer
    cfg = twin.cfg.spectrometer
    rng = np.random.default_rng(0)
    level = 5000.0
    expected = np.full((4000, 125), level)
    dark_ref = spec.dark.copy()
    out = spec.read_out(expected, rng, dark_ref)
    e = cfg.electrons_per_count
    var = level / e + (cfg.read_noise_e / e) ** 2 + 1 / 12
    np.testing.assert_allclose(out.var(axis=0).mean() / var, 1.0, rtol=0.03)
    np.testing.assert_allclose(out.mean(axis=0), level, atol=5 * np.sqrt(var / 4000))
    # variance scales with the signal (shot noise), not constant
    low = spec.read_out(np.full((4000, 125), 500.0), rng, dark_ref)
    assert low.var() < 0.2 * out.var()


def test_saturation_and_dark_subtraction(twin):
    spec = twin.spectrometer
    rng = np.random.default_rng(1)
    dark_ref = spec.dark_reference(rng)
    out = spec.read_out(np.full((3, 125), 1e6), rng, dark_ref)
    np.testing.assert_allclose(out, np.broadcast_to(65535 - dark_ref, out.shape), atol=1e-2)
    zero = spec.read_out(np.zeros((2000, 125)), rng, dark_ref)
    # the residual of the averaged dark frame is small, the dark pattern itself is gone
    cfg = twin.cfg.spectrometer
    resid = zero.mean(axis=0)
    assert np.std(resid) < 3 * cfg.read_noise_e / cfg.electrons_per_count / np.sqrt(
        cfg.dark_reference_frames)
    assert np.std(spec.dark) > 0.5 * cfg.dark_pattern


def test_fixed_pattern_gain_and_ripple(twin):
    spec = twin.spectrometer
    assert abs(np.std(spec.prnu - 1) / twin.cfg.spectrometer.prnu - 1) < 0.25
    lam = np.linspace(812, 871, 4000)
    src = spec.source(lam, np.zeros(1))
    env = spec.source(lam, np.zeros(1), blur=0.0)
    ripple_db = 10 * np.log10((src / env).max() / (src / env).min())
    np.testing.assert_allclose(ripple_db, twin.cfg.source.ripple_db, rtol=0.05)


def test_mocap_noise_and_dropout():
    mc = MocapConfig(noise=0.3e-3, dropout=0.05)
    rng = np.random.default_rng(3)
    truth = np.zeros((5000, 21, 3))
    obs = mocap_observe(truth, mc, rng, np.random.default_rng(4))
    lost = np.isnan(obs[..., 0])
    assert not lost[:, 0].any()
    np.testing.assert_allclose(lost[:, 1:].mean(), 0.05, atol=0.005)
    np.testing.assert_allclose(np.nanstd(obs), 0.3e-3, rtol=0.02)


def test_session_drifts_follow_their_scales():
    from edgefbg_ros.sim.sessions import Drifts

    cfg = get_preset('paper')
    ends = np.array([Drifts(cfg, 100.0, np.random.default_rng(i)).next(6000)[-1]
                     - Drifts(cfg, 100.0, np.random.default_rng(i)).state for i in range(300)])
    # random walks: s.d. after 60 s equals the configured value
    sd = ends.std(axis=0)
    nz, src = cfg.nuisance, cfg.source
    want = [nz.temperature_drift_k, np.deg2rad(
        nz.twist_drift_deg), src.power_drift, src.center_drift_nm, nz.wavelength_drift_nm]
    np.testing.assert_allclose(sd, want, rtol=0.2)


def test_session_noise_factor_scales_the_read_out_and_nothing_else():
    base = get_preset('paper')
    noisy_cfg = with_overrides(base, nuisance__session_noise_log_sd=0.5)
    twin = Twin(base)
    setup = draw_setup(base, 3)
    plain = [draw_session(base, setup, twin.gratings, 5, i) for i in range(400)]
    varied = [draw_session(noisy_cfg, setup, twin.gratings, 5, i) for i in range(400)]
    assert all(s.noise_scale == 1.0 for s in plain)
    # the factor is drawn last: every other session constant is the default's
    for a, b in zip(plain, varied):
        assert (a.gain, a.twist_offset, a.wavelength_offset) == (
            b.gain, b.twist_offset, b.wavelength_offset)
    log_k = np.log([s.noise_scale for s in varied])
    np.testing.assert_allclose(log_k.std(), 0.5, rtol=0.1)
    assert abs(log_k.mean()) < 0.1
    # a recording's noise (the training's estimate from consecutive frames, above the
    # signal's change) follows its factor; the noise-free counts are the default's
    noisy_twin = Twin(noisy_cfg)
    ratios = []
    for index in range(6):
        a = SessionStream(twin, setup.setup_id, 5, index, 100.0).next(400).spectra
        stream = SessionStream(noisy_twin, setup.setup_id, 5, index, 100.0)
        b = stream.next(400).spectra
        noise_a, noise_b = frame_noise_variance(a[None]), frame_noise_variance(b[None])
        ratios.append(noise_b / noise_a / stream.session.noise_scale ** 2)
    np.testing.assert_allclose(ratios, 1.0, rtol=0.15)
