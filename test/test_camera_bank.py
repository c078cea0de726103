"""CameraBank: the per-camera models stacked, with the same results row by row."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.camera import Camera, CameraBank, CameraError, Intrinsics, Pose


def _rig() -> list[Camera]:
    rng = np.random.default_rng(3)
    lenses = [
        ("plumb_bob", [0.0] * 5, 0.0),
        ("plumb_bob", [-0.2, 0.05, 0.001, -0.001, 0.01], 0.0),
        ("rational_polynomial", [-0.2, 0.05, 0.001, -0.001, 0.01, 0.1, 0.01, 0.001], 0.0),
        ("equidistant", [0.01, -0.01, 0.001, 0.0], 0.0),
        ("plumb_bob", [0.0] * 5, 0.5),
    ]
    cams = []
    for k, (model, D, skew) in enumerate(lenses):
        K = np.array([[800.0, skew, 640.0], [0.0, 810.0, 360.0], [0.0, 0.0, 1.0]])
        intr = Intrinsics(1280, 720, K, model, np.array(D), f"c{k}")
        pose = Pose.look_at(rng.normal(size=3) * 5.0, [0.0, 0.0, 20.0])
        cams.append(Camera(f"c{k}", intr, pose))
    return cams


@pytest.mark.parametrize("subset", [slice(None), slice(0, 1), slice(0, 3), slice(4, 5)])
def test_bank_bearings_and_rays_equal_the_cameras(subset: slice) -> None:
    cams = _rig()[subset]
    bank = CameraBank(cams)
    rng = np.random.default_rng(1)
    cam = rng.integers(0, len(cams), 300)
    uv = rng.uniform([-50.0, -50.0], [1330.0, 770.0], (300, 2))
    b, r = bank.bearings(cam, uv), bank.rays(cam, uv)
    for k, c in enumerate(cams):
        s = cam == k
        # Same formulas in the same order: equal, NaN where the camera gives NaN.
        np.testing.assert_array_equal(b[s], c.bearings(uv[s]))
        np.testing.assert_allclose(r[s], c.rays(uv[s])[1], rtol=0, atol=1e-15)


def test_bank_projection_equals_the_cameras() -> None:
    cams = _rig()
    bank = CameraBank(cams)
    rng = np.random.default_rng(2)
    cam = rng.integers(0, len(cams), 300)
    X = rng.normal(size=(300, 3)) * 10.0 + [0.0, 0.0, 20.0]
    X[:5] = cams[0].center  # at a camera centre: undefined where the camera sees it so
    uv, J = bank.project_jacobian(cam, X)
    for k, c in enumerate(cams):
        s = cam == k
        uv_c, J_c, _ = c.project_jacobian(X[s])
        np.testing.assert_array_equal(np.isnan(uv[s]), np.isnan(uv_c))
        # Only the world-to-camera rotation is summed in another order: rounding.
        np.testing.assert_allclose(uv[s], uv_c, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(J[s], J_c, rtol=1e-9, atol=1e-9)


def test_bank_of_is_built_once_per_camera_list() -> None:
    cams = _rig()
    assert CameraBank.of(cams) is CameraBank.of(list(cams))
    assert CameraBank.of(cams[:2]) is not CameraBank.of(cams)


def test_empty_bank_is_an_error() -> None:
    with pytest.raises(CameraError, match="empty camera list"):
        CameraBank([])


def test_pinhole_projector_equals_the_bank() -> None:
    # Undistorted pinhole cameras (one skewed): the homogeneous fast path.
    cams = [c for c in _rig() if not (c.intrinsics.is_fisheye or np.any(c.intrinsics.radial8))]
    bank = CameraBank(cams)
    assert bank.linear
    rng = np.random.default_rng(4)
    cam = rng.integers(0, len(cams), 200)
    X = rng.normal(size=(200, 3)) * 10.0 + [0.0, 0.0, 20.0]
    X[:5] = cams[0].center  # undefined at a centre and behind: NaN as the bank gives
    uv_b, J_b = bank.project_jacobian(cam, X)
    proj = bank.pinhole_projector(cam)
    uv, J = proj.project_jacobian(X)
    np.testing.assert_array_equal(np.isnan(uv), np.isnan(uv_b))
    np.testing.assert_array_equal(np.isnan(J), np.isnan(J_b))
    np.testing.assert_allclose(uv, uv_b, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(J, J_b, rtol=1e-9, atol=1e-9)
    # The joint array: Jacobian rows and residuals against the observed pixels.
    observed = rng.uniform(0.0, 1000.0, (2, 200))
    out = proj.residuals_jacobian(X, observed)
    assert out.shape == (2, 4, 200) and out.flags.c_contiguous
    np.testing.assert_array_equal(out[:, 3], uv.T - observed)
    np.testing.assert_array_equal(out[:, :3], J.transpose(1, 2, 0))


def test_pinhole_projector_needs_a_linear_bank() -> None:
    bank = CameraBank(_rig())
    assert not bank.linear
    with pytest.raises(CameraError, match="distorted or fisheye"):
        bank.pinhole_projector(np.array([0]))
