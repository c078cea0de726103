"""ROS ENU (REP-103) to MAVLink NED, and the covariance layouts MAVLink messages use."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.mavlink.frames import (
    TRIU6_DIAGONAL,
    FrameError,
    covariance_enu_to_ned,
    enu_to_ned,
    from_upper_triangle,
    ned_to_enu,
    state_enu_to_ned,
    upper_triangle,
)


def test_east_north_up_become_north_east_down():
    np.testing.assert_array_equal(enu_to_ned([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0])  # east
    np.testing.assert_array_equal(enu_to_ned([0.0, 1.0, 0.0]), [1.0, 0.0, 0.0])  # north
    np.testing.assert_array_equal(enu_to_ned([0.0, 0.0, 1.0]), [0.0, 0.0, -1.0])  # up
    pts = np.random.default_rng(0).normal(size=(10, 3))
    np.testing.assert_array_equal(ned_to_enu(enu_to_ned(pts)), pts)


def test_covariance_rotates_with_the_axes():
    # Variances of east, north, up = 1, 4, 9 and an east-up correlation of 0.5:
    # north, east, down variances 4, 1, 9; east-down covariance -0.5.
    p = np.diag([1.0, 4.0, 9.0])
    p[0, 2] = p[2, 0] = 0.5
    q = covariance_enu_to_ned(p)
    np.testing.assert_array_equal(np.diag(q), [4.0, 1.0, 9.0])
    assert q[1, 2] == q[2, 1] == -0.5 and q[0, 1] == 0.0


def test_indexed_state_conversion_equals_the_matrix_product():
    rng = np.random.default_rng(1)
    a = rng.normal(size=(6, 6))
    cov = a @ a.T
    x = rng.normal(size=6)
    ned, cov_ned = state_enu_to_ned(x, cov)
    np.testing.assert_array_equal(ned, np.concatenate([enu_to_ned(x[:3]), enu_to_ned(x[3:])]))
    np.testing.assert_allclose(cov_ned, covariance_enu_to_ned(cov), rtol=0, atol=1e-15)


def test_upper_triangle_is_row_major_with_the_diagonal_where_px4_reads_it():
    m = np.arange(36, dtype=float).reshape(6, 6)
    m = np.triu(m) + np.triu(m, 1).T
    tri = upper_triangle(m)
    assert tri.shape == (21,)
    np.testing.assert_array_equal(tri[:6], m[0])  # "first six entries are the first ROW"
    np.testing.assert_array_equal(tri[6:11], m[1, 1:])  # "next five entries are the second ROW"
    np.testing.assert_array_equal(tri[list(TRIU6_DIAGONAL)], np.diag(m))
    np.testing.assert_array_equal(from_upper_triangle(tri), m)


@pytest.mark.parametrize(
    "call",
    [
        lambda: enu_to_ned(np.zeros((3, 2))),
        lambda: covariance_enu_to_ned(np.zeros((4, 4))),
        lambda: upper_triangle(np.zeros((3, 3))),
        lambda: from_upper_triangle(np.zeros(20)),
        lambda: state_enu_to_ned(np.zeros(3), np.zeros((3, 3))),
    ],
    ids=["vector", "covariance", "triangle", "from-triangle", "state"],
)
def test_wrong_shapes_are_refused(call):
    with pytest.raises(FrameError):
        call()
