"""Specification of the epipolar primitives (uav_camera_array.epipolar).

Eq. 5 of Yang et al. 2016 (NIR landing paper): the symmetric epipolar transfer
error d(x_a, F^T x_b) + d(x_b, F x_a) on undistorted pixels between pinhole
cameras; for fisheye cameras the angle between each ray and the other ray's
epipolar plane, times the focal length.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.epipolar import (
    EpipolarError,
    epipolar_error,
    fundamental_matrix,
    undistorted_pixels,
)


def pinhole_pair(distorted: bool = True):
    D = [-0.05, 0.01, 1e-4, -2e-4, 0.0] if distorted else None
    a = Camera(
        "a", Intrinsics.create(2048, 2048, 1800.0, D=D), Pose.look_at([0, -10, 2], [150, 0, 25])
    )
    b = Camera(
        "b",
        Intrinsics.create(1920, 1200, 1400.0, 1390.0, 950.0, 610.0, D=D),
        Pose.look_at([5, 12, 1], [150, 0, 25]),
    )
    return a, b


def fisheye_pair():
    intr = Intrinsics.create(2048, 2048, 480.0, model="equidistant", D=[0.02, -0.005, 0.001, 0])
    t = np.radians(40.0)
    a_pos, b_pos = np.array([30.0, 0, 1]), np.array([-30.0, 0, 1])
    a = Camera("fa", intr, Pose.look_at(a_pos, a_pos + [np.sin(t), 0, np.cos(t)]))
    b = Camera("fb", intr, Pose.look_at(b_pos, b_pos + [-np.sin(t), 0, np.cos(t)]))
    return a, b


def targets(centre, n=30, spread=20.0, seed=0):
    return np.asarray(centre, float) + np.random.default_rng(seed).normal(0, spread, (n, 3))


def mixed_pair():
    a, _ = pinhole_pair()
    _, b = fisheye_pair()
    return a, b


@pytest.mark.parametrize(
    "pair,centre",
    [(pinhole_pair, [150, 0, 25]), (fisheye_pair, [100, 0, 40]), (mixed_pair, [100, 0, 40])],
    ids=["pinhole", "fisheye", "pinhole-fisheye"],
)
def test_true_correspondences_have_zero_error(pair, centre):
    a, b = pair()
    X = targets(centre)
    E = epipolar_error(a, a.project(X), b, b.project(X))
    assert E.shape == (30, 30)
    assert np.abs(np.diag(E)).max() < 1e-6
    # Other pairs of targets are not on each other's epipolar lines.
    off = E[~np.eye(30, dtype=bool)]
    assert np.median(off) > 1.0


def test_fundamental_matrix_satisfies_the_epipolar_constraint():
    a, b = pinhole_pair()
    X = targets([150, 0, 25], n=100)
    xa = undistorted_pixels(a, a.project(X))
    xb = undistorted_pixels(b, b.project(X))
    F = fundamental_matrix(a, b)
    # x_b^T F x_a = 0, measured as point-to-line distance in pixels
    lines = xa @ F.T
    dist = np.abs(np.sum(lines * xb, axis=1)) / np.hypot(lines[:, 0], lines[:, 1])
    assert dist.max() < 1e-6


def test_fundamental_matrix_matches_opencv_eight_point_estimate():
    a, b = pinhole_pair()
    X = targets([150, 0, 25], n=100)
    xa = undistorted_pixels(a, a.project(X))[:, :2]
    xb = undistorted_pixels(b, b.project(X))[:, :2]
    F_cv, _ = cv2.findFundamentalMat(xa, xb, cv2.FM_8POINT)
    F_cv = F_cv / np.linalg.norm(F_cv)
    F = fundamental_matrix(a, b)
    assert min(np.abs(F - F_cv).max(), np.abs(F + F_cv).max()) < 1e-6


def test_error_grows_linearly_with_offset_from_the_epipolar_line():
    a, b = pinhole_pair(distorted=False)
    X = np.array([[150.0, 3.0, 25.0]])
    uv_a, uv_b = a.project(X), b.project(X)
    line = fundamental_matrix(a, b) @ np.append(uv_a[0], 1.0)
    normal = line[:2] / np.hypot(line[0], line[1])
    offsets = np.array([0.5, 1.0, 2.0, 4.0, 8.0])
    E = epipolar_error(a, uv_a, b, uv_b + offsets[:, None] * normal)[0]
    assert np.all(np.diff(E) > 0)
    # d(x_b, F x_a) is the offset itself; d(x_a, F^T x_b) adds a nearly fixed
    # fraction (the line F^T x_b in image a turns by ~offset / epipole distance).
    assert np.all(E >= offsets - 1e-9)
    assert np.allclose(E / offsets, E[0] / offsets[0], rtol=1e-4)


def test_fisheye_error_works_beyond_90_degrees_and_is_in_pixels():
    a, b = fisheye_pair()
    X = np.array([[120.0, 10.0, 40.0]])  # far beyond 90 degrees off b's axis
    vb = b.world_to_camera(X)[0]
    assert np.degrees(np.arccos(vb[2] / np.linalg.norm(vb))) > 100.0
    uv_a, uv_b = a.project(X), b.project(X)
    assert np.isnan(b.normalized(uv_b)).all()  # no undistorted pixel exists there
    assert epipolar_error(a, uv_a, b, uv_b)[0, 0] < 1e-6
    # Moving the sighting in a along its own epipolar line costs nothing; moving
    # it across the line by e rad costs about f * e pixels on a's side.
    t = b.center - a.center
    ray = a.rays(uv_a)[1][0]
    normal_a = np.cross(t, ray)
    normal_a /= np.linalg.norm(normal_a)
    e = 2e-3
    moved = a.project(a.center + (np.cos(e) * ray + np.sin(e) * normal_a)[None] * 100.0)
    err = epipolar_error(a, moved, b, uv_b)[0, 0]
    assert err > a.focal_px * e
    along = a.project(a.center + ray[None] * 50.0 + t[None] * 0.1)
    assert epipolar_error(a, along, b, uv_b)[0, 0] < 1e-6


def test_cameras_sharing_a_centre_have_no_epipolar_geometry():
    a, _ = pinhole_pair()
    b = Camera("b", a.intrinsics, Pose.look_at(a.center, [0, 100, 0]))
    with pytest.raises(EpipolarError, match="share an optical centre"):
        fundamental_matrix(a, b)
    with pytest.raises(EpipolarError, match="a and b"):
        epipolar_error(a, np.zeros((1, 2)), b, np.zeros((1, 2)))


def test_infinite_and_huge_pixels_give_no_warning_and_no_finite_error():
    intr = Intrinsics.create(640, 480, 500.0)
    a = Camera("a", intr, Pose.look_at([0, 0, 0], [0, 0, 10]))
    b = Camera("b", intr, Pose.look_at([2.0, 0, 0], [0, 0, 10]))
    uv = np.array([[np.inf, -np.inf], [np.nan, 1.0], [1e300, -1e300], [320.0, 240.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        e = epipolar_error(a, uv, b, uv)
        h = undistorted_pixels(a, uv)
    # NaN or infinite for the non-finite pixels, far beyond any gate for the huge one.
    assert not np.isfinite(e[:2]).any() and not np.isfinite(e[:, :2]).any()
    assert not (e[2] < 1e6).any() and not (e[:, 2] < 1e6).any()
    assert np.isfinite(e[3, 3]) and np.isnan(h[0]).any()
