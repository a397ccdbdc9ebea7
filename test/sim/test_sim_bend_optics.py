"""The between-plane optics knob, ``OpticsConfig.bend_optics_scale`` (docs/physics.md §5).

One multiplier on the bend loss (Marcuse term and extra loss, §1c) and the bend birefringence
(§1d): the default twin does not change, a straight fiber does not see the knob, a bent one
does, and a larger knob tells more about the shape between the planes (its Cramér–Rao s.d.
shrinks).
"""

import dataclasses

import numpy as np
import pytest

from edgefbg_ros.cli.simulate import sim_override
from edgefbg_ros.errors import ConfigError
from edgefbg_ros.evaluate import references as ref
from edgefbg_ros.sim.optics import BendLossTable, bend_alpha, fiber_jones, round_trip_loss
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.twin import SessionStream, State, Twin
from edgefbg_ros.sim.twin_config import OpticsConfig, SimConfig, to_dict, with_overrides


def _twin(scale=None, preset='paper', **overrides):
    if scale is not None:
        overrides['optics__bend_optics_scale'] = scale
    return Twin(get_preset(preset, **overrides))


def _fields(m):
    """Straight; a constant bend; a bend between planes 2 and 3 only; a sharp S-bend."""
    k = np.zeros((4, m, 2))
    k[1, :, 0] = 20.0
    k[2, 20:28, 1] = 40.0
    k[3, 10:20, 0], k[3, 30:40, 1] = 90.0, -60.0
    return k


def test_old_configs_load_and_the_default_twin_does_not_see_the_knob():
    # a data set's meta.config from before the knob: today's, less the key
    old = to_dict(SimConfig())['optics']
    del old['bend_optics_scale']
    assert dataclasses.asdict(OpticsConfig(**old)) == old | {'bend_optics_scale': 1.0}
    loaded = with_overrides(SimConfig(), **{f'optics__{k}': v for k, v in old.items()})
    assert loaded.optics.bend_optics_scale == 1.0
    default = Twin(loaded)
    explicit = Twin(with_overrides(loaded, optics__bend_optics_scale=1.0))
    k = _fields(default.cfg.fiber.n_segments)
    np.testing.assert_array_equal(default.static_spectrum(k), explicit.static_spectrum(k))
    a = SessionStream(default, default.setup_id(2), 7, 0, 100.0).next(30).spectra
    b = SessionStream(explicit, explicit.setup_id(2), 7, 0, 100.0).next(30).spectra
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize('preset', ['paper', 'harsh'])
def test_the_knob_changes_bent_spectra_only(preset):
    one, three = _twin(1.0, preset), _twin(3.0, preset)
    k = _fields(one.cfg.fiber.n_segments)
    s1, s3 = one.static_spectrum(k), three.static_spectrum(k)
    np.testing.assert_array_equal(s1[0], s3[0])
    assert np.all(np.abs(s3[1:] / s1[1:] - 1).max(axis=1) > 1e-3)


def test_the_knob_acts_through_bend_loss_and_birefringence_alone():
    off = dict(optics__macrobend_scale=0.0, optics__extra_loss_db_per_m=0.0,
               optics__bend_birefringence_coeff=0.0)
    one, three = _twin(1.0, **off), _twin(3.0, **off)
    k = _fields(one.cfg.fiber.n_segments)
    np.testing.assert_array_equal(one.static_spectrum(k), three.static_spectrum(k))


def test_the_knob_scales_both_bend_loss_terms():
    o1, o3 = OpticsConfig(), OpticsConfig(bend_optics_scale=3.0)
    lam, curv = np.array([815.0, 840.0, 868.0]), np.array([[5.0], [40.0], [120.0]])
    np.testing.assert_allclose(bend_alpha(o3, lam, curv), 3 * bend_alpha(o1, lam, curv),
                               rtol=1e-12)
    twin = _twin()
    gr, fib = twin.gratings, twin.cfg.fiber
    t1, t3 = BendLossTable(o1, gr.bragg_nm), BendLossTable(o3, gr.bragg_nm)
    np.testing.assert_allclose(t3.table, 3 * t1.table, rtol=1e-12)
    np.testing.assert_allclose(t3.extra, 3 * t1.extra, rtol=1e-12)
    # round trip: exp(-2 * 3 * integral) = (exp(-2 * integral))^3, Marcuse term engaged
    mag = np.zeros((3, fib.n_segments))
    mag[1, 20:30] = 60.0
    mag[2, 8:50] = 90.0
    l1, l3 = round_trip_loss(mag, fib, gr, t1), round_trip_loss(mag, fib, gr, t3)
    assert np.all(l1[2, gr.plane == 4] < 0.9)
    np.testing.assert_allclose(l3, l1 ** 3, rtol=1e-6)


def test_the_knob_scales_the_bend_birefringence():
    one, three = _twin(1.0), _twin(3.0)
    m = one.cfg.fiber.n_segments
    k = np.zeros((1, m, 2))
    k[0, :, 0] = 20.0      # bend axis along the input x: a pure retarder, a = exp(-i G / 2)
    retardance = []
    for twin in (one, three):
        a, b = fiber_jones(twin.cfg, twin.gratings, k, twist_rate=0.0)
        np.testing.assert_allclose(np.abs(b), 0.0, atol=1e-6)
        retardance.append(-2 * np.angle(a[0]))
    assert np.all(retardance[0][3:] > 0.05)
    np.testing.assert_allclose(retardance[1], 3 * retardance[0], rtol=1e-4, atol=1e-6)


def test_the_knob_is_a_simulator_setting_and_not_negative():
    key, value = sim_override('optics__bend_optics_scale=3')
    assert get_preset('paper', **{key: value}).optics.bend_optics_scale == 3
    with pytest.raises(ConfigError, match='bend_optics_scale'):
        _twin(-1.0)


def test_a_between_plane_bump_is_better_seen_with_stronger_bend_optics():
    crb = {}
    for scale in (1.0, 3.0):
        twin = _twin(scale)
        stream = SessionStream(twin, twin.setup_id(0), 7, 0, 100.0)
        state = stream.advance(60)
        sub = State(state.kappa[::15], state.drift[::15], state.wl_jitter[::15])
        bumps, _ = ref.between_plane_bumps(twin)
        crb[scale] = ref.bump_crb(twin, stream.session, sub, ref.plane_basis(twin), bumps)
    ratio = crb[3.0] / crb[1.0]
    assert np.median(ratio) < 0.8 and np.mean(ratio < 1.0) > 0.75
