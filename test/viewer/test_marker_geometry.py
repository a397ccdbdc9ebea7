"""The markers node's ROS-free side: finite points only, deletes instead of NaN, ellipsoids."""

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from edgefbg_ros.errors import ParameterError
from edgefbg_ros.viewer.marker_geometry import (
    MIN_DIAMETER,
    NS_SHAPE,
    NS_TIP,
    NS_TRUTH,
    MarkersConfig,
    chi2_3_quantile,
    ellipsoid,
    finite_rows,
    matrix_quaternion,
    shape_markers,
    tip_markers,
    truth_markers,
)

REPO = Path(__file__).resolve().parents[2]
CFG = MarkersConfig()


def _rotation(q) -> np.ndarray:
    """The rotation matrix of a unit quaternion (x, y, z, w)."""
    x, y, z, w = np.asarray(q, float) / np.linalg.norm(q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _numbers(spec) -> np.ndarray:
    return np.concatenate([spec.points.ravel(), spec.position, spec.orientation, spec.scale,
                           spec.color])


def _fiber(n: int = 21) -> np.ndarray:
    s = np.linspace(0.0, 0.3, n)
    return np.stack([s, 0.02 * np.sin(8 * s), 0.01 * s], axis=1)


def test_finite_rows_drops_every_row_with_a_nan_or_inf_and_keeps_the_order():
    p = _fiber()
    p[3] = np.nan
    p[7, 0] = np.nan
    p[11, 2] = np.inf
    kept = finite_rows(p)
    np.testing.assert_array_equal(kept, np.delete(_fiber(), [3, 7, 11], axis=0))
    assert finite_rows(np.full((21, 3), np.nan)).shape == (0, 3)


def test_shape_is_a_line_strip_and_spheres_of_its_finite_points():
    line, spheres = shape_markers(_fiber(), CFG)
    assert (line.ns, line.id, line.kind, spheres.ns, spheres.id, spheres.kind) == \
        (NS_SHAPE, 0, 'LINE_STRIP', NS_SHAPE, 1, 'SPHERE_LIST')
    np.testing.assert_array_equal(line.points, _fiber())
    assert line.scale[0] == CFG.line_width and spheres.scale == (CFG.sphere_size,) * 3
    assert line.color == spheres.color == tuple(CFG.shape_color)
    one = _fiber()
    one[1:] = np.nan
    line, spheres = shape_markers(one, CFG)
    assert line.delete and not spheres.delete and len(spheres.points) == 1


def test_truth_keeps_exactly_the_visible_markers_and_deletes_when_none_is():
    p = _fiber()
    p[[0, 5, 20]] = np.nan
    spec, = truth_markers(p, CFG)
    assert (spec.ns, spec.id, spec.kind, spec.delete) == (NS_TRUTH, 0, 'SPHERE_LIST', False)
    np.testing.assert_array_equal(spec.points, np.delete(_fiber(), [0, 5, 20], axis=0))
    gone, = truth_markers(np.full((21, 3), np.nan), CFG)
    assert gone.delete and (gone.ns, gone.id) == (NS_TRUTH, 0)
    assert np.isfinite(_numbers(gone)).all() and len(gone.points) == 0


def test_chi2_quantile_with_three_degrees_of_freedom():
    # scipy.stats.chi2.ppf(p, 3), written out: the runtime has no scipy
    for p, q in ((0.5, 2.365973884375338), (0.9, 6.251388631170325),
                 (0.95, 7.814727903251178), (0.999999, 30.664849706015)):
        assert chi2_3_quantile(p) == pytest.approx(q, rel=1e-12)
    with pytest.raises(ValueError):
        chi2_3_quantile(1.0)


@pytest.mark.parametrize('q', [(0, 0, 0, 1), (1, 0, 0, 0), (0, 1, 0, 0), (0, 0, 1, 0),
                               (0.3, -0.5, 0.2, 0.78), (-0.7, 0.1, 0.7, 0.05)])
def test_matrix_quaternion_inverts_the_rotation_matrix(q):
    want = np.asarray(q, float) / np.linalg.norm(q)
    got = matrix_quaternion(_rotation(want))
    assert got[3] >= 0 and np.linalg.norm(got) == pytest.approx(1.0)
    assert min(np.abs(got - want).max(), np.abs(got + want).max()) < 1e-12


def test_ellipsoid_reproduces_the_covariance_at_the_chi2_radius():
    rot = _rotation((0.3, -0.5, 0.2, 0.78))
    variances = np.array([4e-6, 1e-6, 2.5e-7])                   # m^2: 2 mm, 1 mm, 0.5 mm
    cov = rot @ np.diag(variances) @ rot.T
    diameters, quat = ellipsoid(cov, 0.9)
    k = chi2_3_quantile(0.9)
    np.testing.assert_allclose(np.sort(diameters), np.sort(2 * np.sqrt(k * variances)))
    axes = _rotation(quat)
    rebuilt = axes @ np.diag((diameters / 2) ** 2 / k) @ axes.T
    np.testing.assert_allclose(rebuilt, cov, atol=1e-18)
    assert np.linalg.det(axes) == pytest.approx(1.0)


def test_ellipsoid_of_a_diagonal_covariance_and_of_a_flat_one():
    diameters, quat = ellipsoid(np.diag([1e-6, 1e-6, 1e-6]), 0.9)
    np.testing.assert_allclose(diameters, 2e-3 * math.sqrt(chi2_3_quantile(0.9)))
    flat, _ = ellipsoid(np.diag([1e-6, 1e-6, 0.0]), 0.9)
    assert np.sort(flat)[0] == MIN_DIAMETER


@pytest.mark.parametrize('cov', [np.zeros((3, 3)), np.diag([-1.0, 0, 0]),
                                 np.diag([1e-6, np.nan, 1e-6]), np.diag([1e-6, -1e-6, 1e-6])],
                         ids=['zero', 'unknown', 'nan', 'indefinite'])
def test_no_ellipsoid_for_a_covariance_that_says_nothing(cov):
    assert ellipsoid(cov, 0.9) is None
    spec, = tip_markers((0.3, 0.0, 0.0), cov, CFG)
    assert spec.delete and (spec.ns, spec.id) == (NS_TIP, 0)


def test_tip_marker_from_the_36_values_of_a_pose_covariance():
    cov = np.zeros((6, 6))
    cov[:3, :3] = [[2e-6, 5e-7, 0], [5e-7, 1e-6, 0], [0, 0, 3e-7]]
    cov[3:, 3:] = np.diag([0.1, 0.1, 0.1])                      # rotation block: not drawn
    spec, = tip_markers((0.29, 0.01, -0.02), cov.ravel(), CFG)
    assert (spec.kind, spec.delete, spec.position) == ('SPHERE', False, (0.29, 0.01, -0.02))
    assert np.isfinite(_numbers(spec)).all()
    diameters, quat = ellipsoid(cov[:3, :3], CFG.confidence)
    assert spec.scale == tuple(diameters) and spec.orientation == tuple(quat)
    assert tip_markers((np.nan, 0, 0), cov.ravel(), CFG)[0].delete


def test_every_spec_number_is_finite_whatever_the_input():
    rng = np.random.default_rng(0)
    for _ in range(50):
        p = _fiber()
        p[rng.random((21, 3)) < 0.2] = rng.choice([np.nan, np.inf, -np.inf])
        for spec in (*shape_markers(p, CFG), *truth_markers(p, CFG)):
            assert np.isfinite(_numbers(spec)).all()


@pytest.mark.parametrize('kwargs, name', [
    ({'shape_color': [1.0, 0.0, 0.0]}, 'shape_color'),
    ({'truth_color': [1.0, 0.0, 0.0, 2.0]}, 'truth_color'),
    ({'line_width': 0.0}, 'line_width'), ({'confidence': 1.0}, 'confidence'),
    ({'shape': False, 'truth': False, 'tip_uncertainty': False}, 'shape')])
def test_config_names_the_bad_parameter(kwargs, name):
    with pytest.raises(ParameterError, match=f"'{name}'"):
        MarkersConfig(**kwargs)


def test_shipped_markers_yaml_has_the_config_defaults():
    text = (REPO / 'config' / 'markers.yaml').read_text()
    params = yaml.safe_load(text)['/**']['ros__parameters']
    fields = {f.name: getattr(CFG, f.name) for f in dataclasses.fields(MarkersConfig)}
    assert params == fields
