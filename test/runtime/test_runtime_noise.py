"""The read-out noise monitor of ``infer`` (runtime.noise): the live estimate against the
noise the model was trained at."""

import math

import numpy as np
import pytest

from edgefbg_ros.runtime.noise import (
    MIN_FRAMES,
    NoiseMonitor,
    frame_noise_variance,
    noise_fano,
    training_noise,
    typical_noise,
)


def frames(n, sd, seed=0):
    """``n`` frames [3,125]: a fixed spectrum plus white noise of standard deviation ``sd``."""
    rng = np.random.default_rng(seed)
    base = 1000 + 20000 * np.exp(-((np.arange(125) - 60) / 12.0) ** 2)
    out = np.repeat(base[None, None], n, 0).repeat(3, 1)
    return out + rng.normal(0, sd, out.shape)


def test_estimate_is_the_noise_variance_and_the_ratio_its_standard_deviation():
    monitor = NoiseMonitor(reference=noise_fano(frames(200, 30.0, seed=5)))
    for f in frames(200, 60.0):
        monitor.add(f)
    assert monitor.ratio() == pytest.approx(2.0, rel=0.06)
    assert monitor.estimate() == pytest.approx(noise_fano(frames(200, 60.0)), rel=1e-9)


def test_nothing_before_enough_frames_and_old_frames_are_forgotten():
    monitor = NoiseMonitor(reference=noise_fano(frames(50, 30.0, seed=6)), frames=50)
    for f in frames(MIN_FRAMES - 1, 30.0):
        monitor.add(f)
    assert math.isnan(monitor.estimate()) and math.isnan(monitor.ratio())
    for f in frames(200, 30.0, seed=1):
        monitor.add(f)
    assert monitor.ratio() == pytest.approx(1.0, rel=0.1)
    for f in frames(50, 90.0, seed=2):           # the window holds only the noisier ones now
        monitor.add(f)
    assert monitor.ratio() == pytest.approx(3.0, rel=0.1)


def test_unknown_training_noise_gives_no_ratio_but_an_estimate():
    monitor = NoiseMonitor(reference=None)
    for f in frames(40, 30.0):
        monitor.add(f)
    assert math.isnan(monitor.ratio()) and monitor.estimate() > 0
    assert training_noise({}) is None
    for bad in ('', 'nan', '-3', 'loud'):
        assert training_noise({'input_noise_fano': bad}) is None
    assert training_noise({'input_noise_fano': '0.845'}) == 0.845
    with pytest.raises(ValueError, match='frames must be'):
        NoiseMonitor(900.0, frames=MIN_FRAMES - 1)


def test_the_statistic_follows_the_noise_not_the_light():
    """Shot noise (variance = counts / gain): twice the light leaves `noise_fano` where it was
    (the variance doubles: `frame_noise_variance`); a quarter of the gain doubles its s.d.
    The typical recording of a mixture is the median one, not the noisiest's weight."""
    rng = np.random.default_rng(3)
    light = 2000 + 30000 * np.exp(-((np.arange(125) - 60) / 15.0) ** 2)

    def shot(scale, gain, n=300):
        mean = np.broadcast_to(scale * light, (n, 3, 125))
        return rng.poisson(mean * gain) / gain

    dim, bright, noisy = shot(1, 2.0), shot(2, 2.0), shot(1, 0.5)
    assert noise_fano(bright) == pytest.approx(noise_fano(dim), rel=0.05)
    assert frame_noise_variance(bright) == pytest.approx(2 * frame_noise_variance(dim), rel=0.1)
    assert np.sqrt(noise_fano(noisy) / noise_fano(dim)) == pytest.approx(2.0, rel=0.05)
    mixed = np.concatenate([dim, shot(1, 2.0), noisy])
    ids = np.repeat([0, 1, 2], 300)
    assert typical_noise(mixed, ids) == pytest.approx(noise_fano(dim), rel=0.05)
    assert noise_fano(mixed) > 1.5 * noise_fano(dim)


def test_frame_noise_variance_refuses_what_holds_no_noise():
    with pytest.raises(ValueError, match='consecutive spectra'):
        frame_noise_variance(np.ones((4, 1, 125)))
    with pytest.raises(ValueError, match='identical'):
        frame_noise_variance(np.ones((4, 3, 125)))
