import numpy as np
import pytest

from edgefbg_ros.geometry import (
    arclength,
    discrete_curvature,
    integrate_bishop,
    integrate_bishop_frames,
    resample_arclength,
    tip_motion,
)


def test_straight_fiber_is_along_x():
    pts = integrate_bishop(np.zeros((10, 2)), 0.03)
    assert pts.shape == (11, 3)
    np.testing.assert_allclose(pts[:, 0], np.linspace(0, 0.3, 11), atol=1e-12)
    np.testing.assert_allclose(pts[:, 1:], 0.0, atol=1e-12)


@pytest.mark.parametrize('comp, axis', [(0, 1), (1, 2)])
def test_constant_curvature_is_a_circle_towards_the_normal(comp, axis):
    r = 0.05
    kappa = np.zeros((60, 2))
    kappa[:, comp] = 1.0 / r
    pts = integrate_bishop(kappa, 0.005)
    centre = np.zeros(3)
    centre[axis] = r
    np.testing.assert_allclose(np.linalg.norm(pts - centre, axis=1), r, atol=1e-12)
    other = 3 - axis
    np.testing.assert_allclose(pts[:, other], 0.0, atol=1e-12)
    # 0.3 m on a 5 cm circle: angle 6 rad
    np.testing.assert_allclose(pts[-1, 0], r * np.sin(6.0), atol=1e-12)


def test_arc_length_preserved_and_frames_orthonormal():
    rng = np.random.default_rng(1)
    kappa = rng.normal(0, 20, size=(7, 50, 2))
    pts, frames = integrate_bishop_frames(kappa, 0.006)
    assert pts.shape == (7, 51, 3) and frames.shape == (7, 51, 3, 3)
    eye = np.broadcast_to(np.eye(3), frames.shape)
    np.testing.assert_allclose(np.swapaxes(frames, -1, -2) @ frames, eye, atol=1e-10)
    # chords are shorter than arcs, but the fine polyline of an exact-arc integration is 0.3 m
    fine = integrate_bishop(np.repeat(kappa, 20, axis=-2), 0.006 / 20)
    length = arclength(fine)[..., -1]
    assert np.all(np.abs(length / 0.3 - 1) < 1e-3)


def test_bishop_frame_tangent_matches_polyline_direction():
    kappa = np.tile([[3.0, -7.0]], (200, 1))
    pts, frames = integrate_bishop_frames(kappa, 0.0015)
    chord = np.diff(pts, axis=0)
    chord /= np.linalg.norm(chord, axis=1, keepdims=True)
    tangent_mid = frames[:-1, :, 0] + frames[1:, :, 0]
    tangent_mid /= np.linalg.norm(tangent_mid, axis=1, keepdims=True)
    np.testing.assert_allclose(chord, tangent_mid, atol=1e-6)


def test_resample_equal_spacing_and_endpoints():
    theta = np.linspace(0, np.pi, 400)
    circle = np.stack([np.sin(theta), 1 - np.cos(theta), 0 * theta], axis=-1) * 0.1
    batch = np.stack([circle, circle * 0.5])
    res = resample_arclength(batch, 21)
    assert res.shape == (2, 21, 3)
    np.testing.assert_allclose(res[:, 0], batch[:, 0])
    np.testing.assert_allclose(res[:, -1], batch[:, -1], atol=1e-12)
    gaps = np.linalg.norm(np.diff(res, axis=-2), axis=-1)
    np.testing.assert_allclose(gaps / gaps.mean(axis=-1, keepdims=True), 1.0, rtol=1e-4)


def test_discrete_curvature_of_circle_and_line():
    r = 0.04
    theta = np.linspace(0, 2.0, 30)
    pts = np.stack([r * np.sin(theta), r * (1 - np.cos(theta)), np.zeros_like(theta)], -1)
    np.testing.assert_allclose(discrete_curvature(pts), 1 / r, rtol=1e-9)
    line = np.stack([np.linspace(0, 1, 5), np.zeros(5), np.zeros(5)], -1)
    np.testing.assert_allclose(discrete_curvature(line), 0.0, atol=1e-12)
    pts_nan = pts.copy()
    pts_nan[5] = np.nan
    k = discrete_curvature(pts_nan)
    assert np.isnan(k[3:6]).all() and np.isfinite(k[:3]).all()


def test_tip_motion():
    seq = np.zeros((4, 3, 3))
    seq[:, -1, 0] = [0.0, 0.001, 0.003, 0.003]
    np.testing.assert_allclose(tip_motion(seq), [0.001, 0.002, 0.0])


def test_bad_shapes_raise():
    with pytest.raises(ValueError, match='kappa'):
        integrate_bishop(np.zeros((4, 3)), 0.01)
    with pytest.raises(ValueError, match='points'):
        resample_arclength(np.zeros((4, 2)), 5)


def test_keep_selects_points_and_frames():
    rng = np.random.default_rng(2)
    kappa = rng.normal(0, 10, size=(3, 12, 2))
    pts, frames = integrate_bishop_frames(kappa, 0.01)
    sub_p, sub_f = integrate_bishop_frames(kappa, 0.01, keep=[0, 4, 12])
    np.testing.assert_allclose(sub_p, pts[:, [0, 4, 12]])
    np.testing.assert_allclose(sub_f, frames[:, [0, 4, 12]])
    with pytest.raises(ValueError, match='keep'):
        integrate_bishop_frames(kappa, 0.01, keep=[13])
