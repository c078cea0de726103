"""Rotations, quaternions (tf order x, y, z, w) and look-at, checked against SciPy."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from uav_camera_array import geometry

RNG_SEED = 20261213


@pytest.fixture
def rotations() -> Rotation:
    return Rotation.random(500, random_state=RNG_SEED)


def test_quaternion_to_matrix_uses_tf_order_xyzw(rotations):
    np.testing.assert_allclose(
        geometry.quaternion_to_matrix(rotations.as_quat()), rotations.as_matrix(), atol=1e-14
    )


def test_quaternion_to_matrix_normalises_its_input(rotations):
    q = rotations.as_quat() * 1.7
    np.testing.assert_allclose(geometry.quaternion_to_matrix(q), rotations.as_matrix(), atol=1e-14)


def test_matrix_to_quaternion_returns_unit_quaternion_with_nonnegative_w(rotations):
    q = geometry.matrix_to_quaternion(rotations.as_matrix())
    expected = rotations.as_quat()
    expected = np.where(expected[:, 3:] < 0, -expected, expected)
    np.testing.assert_allclose(q, expected, atol=1e-14)


def test_matrix_to_quaternion_is_accurate_near_half_turns():
    axes = geometry.unit(np.random.default_rng(RNG_SEED).normal(size=(50, 3)))
    r = Rotation.from_rotvec(axes * (np.pi - 1e-9))
    q = geometry.matrix_to_quaternion(r.as_matrix())
    np.testing.assert_allclose(geometry.quaternion_to_matrix(q), r.as_matrix(), atol=1e-14)


def test_rotvec_round_trips_through_matrix(rotations):
    rv = rotations.as_rotvec()
    np.testing.assert_allclose(geometry.rotvec_to_matrix(rv), rotations.as_matrix(), atol=1e-14)
    np.testing.assert_allclose(geometry.matrix_to_rotvec(rotations.as_matrix()), rv, atol=1e-12)


def test_rotvec_is_accurate_for_tiny_angles():
    rv = np.array([[1e-9, -2e-9, 3e-10], [0.0, 0.0, 0.0], [3e-5, 1e-5, -2e-5]])
    np.testing.assert_allclose(
        geometry.rotvec_to_matrix(rv), Rotation.from_rotvec(rv).as_matrix(), atol=1e-16
    )
    np.testing.assert_allclose(
        geometry.matrix_to_rotvec(geometry.rotvec_to_matrix(rv)), rv, atol=1e-16
    )


def test_skew_is_the_cross_product_matrix():
    rng = np.random.default_rng(RNG_SEED)
    a, b = rng.normal(size=(2, 100, 3))
    np.testing.assert_allclose(
        (geometry.skew(a) @ b[..., None])[..., 0], np.cross(a, b), atol=1e-14
    )


def test_quaternion_multiply_composes_like_matrices(rotations):
    a, b = rotations[:250], rotations[250:]
    q = geometry.quaternion_multiply(a.as_quat(), b.as_quat())
    np.testing.assert_allclose(
        geometry.quaternion_to_matrix(q), a.as_matrix() @ b.as_matrix(), atol=1e-14
    )


def test_rotation_angle_is_the_angle_of_the_relative_rotation():
    r = Rotation.from_rotvec([0.0, 0.0, 0.3])
    assert geometry.rotation_angle(r.as_matrix(), np.eye(3)) == pytest.approx(0.3, abs=1e-14)


def test_look_at_points_optical_z_at_target_with_image_down_towards_ground():
    R = geometry.look_at_rotation([10.0, 0.0, 1.0], [10.0, 500.0, 40.0])
    assert geometry.is_rotation(R)
    np.testing.assert_allclose(R[:, 2], geometry.unit([0.0, 500.0, 39.0]), atol=1e-14)
    assert R[2, 1] < 0  # optical y (image down) has a downward world component
    assert R[0, 0] > 0.999  # optical x (image right) is east for a camera looking north


def test_look_at_zenith_camera_has_image_top_north():
    R = geometry.look_at_rotation([0.0, 0.0, 0.0], [0.0, 0.0, 100.0])
    assert geometry.is_rotation(R)
    np.testing.assert_allclose(R[:, 2], [0.0, 0.0, 1.0], atol=1e-15)
    np.testing.assert_allclose(R[:, 1], [0.0, -1.0, 0.0], atol=1e-15)  # image down = south


def test_degenerate_inputs_raise_geometry_error():
    with pytest.raises(geometry.GeometryError):
        geometry.quaternion_to_matrix([0.0, 0.0, 0.0, 0.0])
    with pytest.raises(geometry.GeometryError):
        geometry.look_at_rotation([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])


def test_unit_turns_zero_vectors_into_nan():
    out = geometry.unit([[3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    np.testing.assert_allclose(out[0], [0.6, 0.8, 0.0])
    assert np.all(np.isnan(out[1]))


def test_unit_of_an_infinite_or_overflowing_vector_is_a_nan_row_without_a_warning():
    v = np.array([[np.inf, 1.0, 0.0], [1e200, 1e200, 0.0], [3.0, 4.0, 0.0], [0.0, 0.0, 0.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        u = geometry.unit(v)
    assert np.isnan(u[[0, 1, 3]]).all()  # (the first was [nan, 0, 0])
    np.testing.assert_array_equal(u[2], [0.6, 0.8, 0.0])
