"""Physics of the twin's optics (docs/physics.md §1a–e), on noise-free spectra."""

import numpy as np
import pytest

from edgefbg_ros.sim.optics import (
    BendLossTable,
    bend_alpha,
    fiber_jones,
    marcuse_alpha,
    round_trip_loss,
)
from edgefbg_ros.sim.presets import get_preset
from edgefbg_ros.sim.twin import Twin
from edgefbg_ros.sim.twin_config import OpticsConfig

LEFT, TOP, RIGHT = 0, 1, 2


@pytest.fixture(scope='module')
def flat_ideal():
    # flat source: peak heights then compare the gratings themselves
    return Twin(get_preset('ideal', source__fwhm_nm=1e6))


@pytest.fixture(scope='module')
def paper():
    return Twin(get_preset('paper'))


def _areas(twin, kappa):
    return twin.line_areas(twin.static_spectrum(kappa)).reshape(len(kappa), 5, 3)


def _line_shifts(twin, before, after, lines=(0, 7, 14)):
    """Centroid shift (nm) of Bragg lines ``lines`` from spectrum ``before`` to ``after``."""
    wl = twin.spectrometer.wl.astype(float)
    out = []
    for lam in twin.gratings.bragg_nm[list(lines)]:
        sel = np.abs(wl - lam) < 1.2
        c0 = np.sum(wl[sel] * before[sel]) / before[sel].sum()
        c1 = np.sum(wl[sel] * after[sel]) / after[sel].sum()
        out.append(c1 - c0)
    return np.array(out)


def _bends(twin, curv=20.0):
    """Straight; centre of curvature to the left (-N1), to the bottom (-N2), to the right."""
    m = twin.cfg.fiber.n_segments
    k = np.zeros((4, m, 2))
    k[1, :, 0] = -curv
    k[2, :, 1] = -curv
    k[3, :, 0] = curv
    return k


def test_straight_fiber_left_right_symmetric(flat_ideal):
    h = _areas(flat_ideal, _bends(flat_ideal))[0]
    np.testing.assert_allclose(h[:, LEFT] / h[:, RIGHT], 1.0, atol=0.01)


def test_outer_side_grating_rises_inner_falls(flat_ideal):
    h = _areas(flat_ideal, _bends(flat_ideal))
    rel = h[1:] / h[0]
    # centre of curvature on the left: the mode moves right (outer side)
    assert np.all(rel[0, :, RIGHT] > 1.08) and np.all(rel[0, :, LEFT] < 0.92)
    assert np.all(np.abs(rel[0, :, TOP] - 1) < 0.02)
    # turned by 90 deg: centre below, the top grating is now on the outer side
    assert np.all(rel[1, :, TOP] > 1.08)
    assert np.all(np.abs(rel[1, :, LEFT] - 1) < 0.02)
    assert np.all(np.abs(rel[1, :, RIGHT] - 1) < 0.02)
    np.testing.assert_allclose(rel[1, :, LEFT], rel[1, :, RIGHT], rtol=1e-3)
    # mirrored bend mirrors the effect
    np.testing.assert_allclose(rel[2, :, LEFT], rel[0, :, RIGHT], rtol=0.01)


def test_effect_grows_with_curvature_and_mode_shift_is_linear(flat_ideal):
    ratios = [(_areas(flat_ideal, _bends(flat_ideal, c))[1] / _areas(
        flat_ideal, _bends(flat_ideal, c))[0])[:, RIGHT] for c in (5.0, 10.0, 20.0)]
    logs = np.log(np.array(ratios))
    assert np.all(np.diff(logs, axis=0) > 0)
    # ln R is linear in the mode shift, hence in curvature, to first order (physics §1b)
    np.testing.assert_allclose(logs[1] / logs[0], 2.0, rtol=0.05)


def test_local_bend_only_affects_its_plane(flat_ideal):
    m = flat_ideal.cfg.fiber.n_segments
    k = np.zeros((2, m, 2))
    seg = flat_ideal.gratings.plane_segment[2]
    k[1, seg - 3:seg + 3, 0] = -20.0
    rel = _areas(flat_ideal, k)
    rel = rel[1] / rel[0]
    assert rel[2, RIGHT] > 1.08 and rel[2, LEFT] < 0.92
    np.testing.assert_allclose(np.delete(rel, 2, axis=0), 1.0, atol=0.003)


def test_bend_loss_grows_with_curvature_and_wavelength():
    opt = OpticsConfig()
    lam = np.array([812.0, 840.0, 871.0])
    for curv in (20.0, 100.0, 200.0):
        a = bend_alpha(opt, lam, curv)
        assert np.all(np.diff(a) > 0)
        assert np.all(np.diff(marcuse_alpha(opt, lam, curv)) > 0)
    a = bend_alpha(opt, 840.0, np.array([5.0, 20.0, 50.0, 150.0]))
    assert np.all(np.diff(a) > 0)
    # Marcuse numbers of the physics notes (§1c table): R = 5 mm, 840 nm ~ 1.7 dB/turn
    r = 5e-3
    db_turn = marcuse_alpha(opt, 840.0, 1 / r) * 10 / np.log(10) * 2 * np.pi * r
    assert 1.2 < db_turn < 2.4


def test_bend_loss_only_beyond_the_bend(paper):
    gr, fib = paper.gratings, paper.cfg.fiber
    m = fib.n_segments
    mag = np.zeros((3, m))
    lo, hi = gr.plane_segment[1] + 1, gr.plane_segment[2] - 1
    mag[1, lo:hi] = 60.0
    mag[2, lo:hi] = 90.0
    loss = round_trip_loss(mag, fib, gr, BendLossTable(paper.cfg.optics, gr.bragg_nm))
    np.testing.assert_allclose(loss[0], 1.0)
    before = gr.plane <= 1
    np.testing.assert_allclose(loss[1:, before], 1.0)
    assert np.all(loss[1, ~before] < 0.995)
    assert np.all(loss[2, ~before] < loss[1, ~before])
    # same bend, longer wavelength (later gratings) -> more loss
    assert np.all(np.diff(loss[2, ~before]) < 0)


def test_bend_loss_reaches_the_spectrum_for_distal_gratings_only():
    # only the extra loss on: no overlap sensitivity, no polarization
    twin = Twin(get_preset('ideal', optics__sensitivity_scale=0.0,
                           optics__extra_loss_db_per_m=20.0, source__fwhm_nm=1e6))
    m = twin.cfg.fiber.n_segments
    k = np.zeros((2, m, 2))
    seg = twin.gratings.plane_segment
    k[1, seg[1] + 1:seg[2] - 1, 1] = 30.0
    rel = _areas(twin, k)
    rel = (rel[1] / rel[0]).ravel()
    before = twin.gratings.plane <= 1
    # the 7-bin windows pick up a little of the neighbouring (distal) line's tail
    np.testing.assert_allclose(rel[before], 1.0, atol=5e-3)
    assert np.all(rel[~before] < 0.97)


def test_bend_birefringence_changes_polarization_only_when_bent(paper):
    m = paper.cfg.fiber.n_segments
    k = np.zeros((2, m, 2))
    k[1, :, :] = 20.0  # bend axis at 45 deg to the input basis
    a, b = fiber_jones(paper.cfg, paper.gratings, k, twist_rate=0.0)
    np.testing.assert_allclose(np.abs(a) ** 2 + np.abs(b) ** 2, 1.0, atol=1e-5)
    np.testing.assert_allclose(a[0], 1.0)
    np.testing.assert_allclose(b[0], 0.0)
    # retardance accumulates along the fiber: x couples into y more at later planes
    per_plane = np.abs(b[1]).reshape(5, 3).mean(axis=1)
    assert np.all(np.diff(per_plane) > 0) and per_plane[-1] > 0.1
    # straight fiber again, but twisted: pure rotation, no retardance (|a| = cos of rotation)
    a, b = fiber_jones(paper.cfg, paper.gratings, k[:1], twist_rate=2.0)
    np.testing.assert_allclose(np.imag(a), 0.0, atol=1e-6)
    assert np.all(np.abs(b[0, 3:]) > 0)


def test_temperature_shifts_all_lines_together(flat_ideal):
    m = flat_ideal.cfg.fiber.n_segments
    k = np.zeros((1, m, 2))
    cold = flat_ideal.static_spectrum(k)[0]
    warm = flat_ideal.static_spectrum(k, temperature_k=10.0)[0]
    # ~6 pm/K (physics §1e): 10 K moves each line's centroid by ~ +60 pm
    shift = _line_shifts(flat_ideal, cold, warm)
    assert np.all((0.04 < shift) & (shift < 0.08))


def test_wavelength_calibration_offset_moves_every_line(flat_ideal):
    import dataclasses

    m = flat_ideal.cfg.fiber.n_segments
    k = np.zeros((1, m, 2))
    shifted = dataclasses.replace(flat_ideal.neutral_session(), wavelength_offset=0.05)
    a = flat_ideal.static_spectrum(k)[0]
    b = flat_ideal.static_spectrum(k, session=shifted)[0]
    shift = _line_shifts(flat_ideal, a, b)
    assert np.all((0.035 < shift) & (shift < 0.065))


def test_sessions_of_a_setup_differ_in_wavelength_calibration():
    from edgefbg_ros.sim.sessions import draw_session, draw_setup

    cfg = get_preset('paper')
    twin = Twin(cfg)
    setup = draw_setup(cfg, 0)
    offs = np.array([draw_session(cfg, setup, twin.gratings, 0, i).wavelength_offset
                     for i in range(400)])
    np.testing.assert_allclose(offs.mean(), setup.wavelength_offset, atol=0.004)
    np.testing.assert_allclose(offs.std(), cfg.nuisance.session_wavelength_offset_nm, rtol=0.15)
    ideal = get_preset('ideal')
    assert draw_session(ideal, draw_setup(ideal, 0), twin.gratings, 0, 1).wavelength_offset == 0
