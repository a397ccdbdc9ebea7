"""The references of `evaluate.references`: what they read, and that they behave as references.

The prior-aware plane oracle is fitted on training truth and nothing else, and knowing the
prior beats the spline between the planes; the Cramér–Rao noise of a window shrinks with its
length; the window model's motion term is zero where the motion model is exact; a
between-plane bump is invisible at the planes.
"""

import functools

import numpy as np
import pytest

from edgefbg_ros.evaluate import references as ref
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.shapes import markers_from_kappa
from edgefbg_ros.sim.twin import SessionStream, State, Twin


@functools.cache
def twin() -> Twin:
    return Twin(get_preset('smooth'))     # the prior where the maps' differences are large


@functools.cache
def fields(first_setup: int):
    return ref.training_fields(twin(), recordings=2, seconds=4.0, every=20,
                               setups=range(first_setup, first_setup + 6))


def linear_map(first_setup: int):
    maps, _ = ref.fit_plane_maps(twin(), *fields(first_setup), candidates=())
    return maps['prior-aware linear']


cached_map = functools.cache(linear_map)


def test_the_prior_aware_linear_oracle_beats_the_spline_between_the_planes():
    t = twin()
    test, _ = fields(90)                    # recordings the map fitted on setups 60-65 never saw
    truth = markers_from_kappa(test, t.cfg.fiber, t.cfg.mocap)[0]
    planes = t.planes_of(test)
    spline = np.median(ref.tip_errors(t, ref.spline_map(t)(planes), truth))
    linear = np.median(ref.tip_errors(t, cached_map(60)(planes), truth))
    assert linear < 0.8 * spline


def test_the_fit_reads_the_training_truth_it_is_given_and_nothing_else():
    a, again, b = cached_map(60), linear_map(60), cached_map(90)
    np.testing.assert_array_equal(a.ridge.coef_, again.ridge.coef_)
    assert not np.allclose(a.ridge.coef_, b.ridge.coef_)
    f, rec = fields(60)
    assert set(np.unique(rec)) == set(range(12))          # 6 setups x 2 recordings
    assert len(f) == len(rec)


class _NoNoise:
    """An rng whose draws are zero: `window_estimates` returns its motion term alone."""

    def standard_normal(self, shape):
        return np.zeros(shape)


def _ramp_state(frames: int, rate: float) -> tuple[Twin, object, State]:
    """A recording whose plane curvatures move at constant velocity (drifts held)."""
    t = twin()
    stream = SessionStream(t, t.setup_id(0), 7, 0, ref.RATE_HZ)
    s = stream.advance(1)
    fields, _ = ref.plane_basis(t)
    k = s.kappa[0] + rate * np.arange(frames)[:, None, None] * fields[3]
    return t, stream.session, State(k, np.repeat(s.drift, frames, 0),
                                    np.zeros(frames))


def test_window_noise_shrinks_with_its_length_and_the_motion_term_is_the_models():
    t, session, state = _ramp_state(32, 0.05)
    plan = ref.WindowPlan.make(len(state.kappa), np.array([31]), 30, 10)
    info = ref.Fisher(t, session, state, ref.plane_basis(t), plan)
    rng = np.random.default_rng(0)
    sd = {(w, o): info.window_estimates(w, o, rng)[1][0] for w in (3, 30) for o in (0, 1)}
    assert sd[30, 0] < 0.5 * sd[3, 0] and sd[30, 1] < 0.5 * sd[3, 1]
    assert sd[3, 0] < sd[3, 1]                     # a rate to estimate costs information
    static = info.window_estimates(30, 0, rng, static=True)[1][0]
    assert static == pytest.approx(sd[30, 0], rel=0.2)
    truth = t.planes_of(state.kappa[[31]])
    held = info.window_estimates(30, 0, _NoNoise())[0]
    velocity = info.window_estimates(30, 1, _NoNoise())[0]
    np.testing.assert_allclose(velocity, truth, atol=1e-6)   # exact model: no motion term
    assert np.abs(held - truth).max() > 0.1                  # holding the shape lags the ramp


def test_a_between_plane_bump_is_zero_where_the_planes_are_read():
    t = twin()
    bumps, labels = ref.between_plane_bumps(t)
    assert len(bumps) == len(labels) == 2 * (len(t.gratings.plane_s) - 1)
    np.testing.assert_array_equal(t.planes_of(bumps), 0.0)
    assert np.all(bumps.max(axis=(1, 2)) > 0.9)


def test_gaussian_draws_have_their_covariance_and_follow_it_continuously():
    rng = np.random.default_rng(1)
    a = rng.standard_normal((2, 4, 4))
    cov = a @ np.swapaxes(a, 1, 2)
    cov[1] = np.diag([1.0, 1.0, 1e-12, 0.0])        # near-singular: draws along what it allows
    draws = np.stack([ref.draw_gaussian(cov, rng) for _ in range(20000)])
    emp = np.einsum('kni,knj->nij', draws, draws) / len(draws)
    np.testing.assert_allclose(emp, cov, atol=0.05 * np.abs(cov).max())
    # a nearly equal covariance (eigenvectors of arbitrary sign and order) draws nearly the
    # same noise from the same generator: common random numbers for comparing twins
    near = cov * (1 + 1e-3 * rng.standard_normal(cov.shape))
    near = 0.5 * (near + np.swapaxes(near, 1, 2))
    one = ref.draw_gaussian(cov, np.random.default_rng(2))
    two = ref.draw_gaussian(near, np.random.default_rng(2))
    assert np.abs(one - two).max() < 0.02 * np.abs(one).max()
