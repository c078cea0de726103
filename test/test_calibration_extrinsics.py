"""Surveyed extrinsics (NIR landing paper 2.2): DLT initial pose, LM refinement, leave-one-out."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import chi2

from uav_camera_array.calibration.extrinsics import (
    ControlPoints,
    ExtrinsicsError,
    Sightings,
    calibrate_extrinsics,
    dlt_pose,
    fit_camera,
    match_spots,
    read_control_points,
    read_sightings,
)
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.geometry import rotation_angle

SIGMA_PX = 0.3


def runway_points(n: int = 10, seed: int = 0) -> ControlPoints:
    """Lamps along both sides of a runway, some raised 2 m (the paper's layout)."""
    rng = np.random.default_rng(seed)
    x = np.linspace(20.0, 300.0, n)
    y = np.where(np.arange(n) % 2 == 0, -15.0, 15.0) + rng.uniform(-1, 1, n)
    z = np.where(np.arange(n) % 3 == 0, 2.0, 0.1)
    return ControlPoints(tuple(f"L{i}" for i in range(n)), np.c_[x, y, z])


def runway_cameras() -> dict[str, Camera]:
    pin = Intrinsics.create(1920, 1080, 1800.0, D=[-0.12, 0.03, 0.001, -0.001, 0.0], name="left")
    fish = Intrinsics.create(
        1280, 1280, 400.0, model="equidistant", D=[0.02, -0.01, 0.0, 0.0], name="right"
    )
    return {
        "left": Camera("left", pin, Pose.look_at((-10.0, -25.0, 1.5), (160.0, 0.0, 1.0))),
        "right": Camera("right", fish, Pose.look_at((-10.0, 25.0, 1.5), (160.0, 0.0, 1.0))),
    }  # fmt: skip


def sightings(cams, control, sigma=0.0, seed=1) -> dict[str, Sightings]:
    rng = np.random.default_rng(seed)
    return {
        n: Sightings(control.names, c.project(control.xyz) + rng.normal(0, sigma, (len(control.names), 2)))
        for n, c in cams.items()
    }  # fmt: skip


@pytest.mark.parametrize("name", ["left", "right"])
def test_dlt_on_bearings_is_exact_for_distorted_and_fisheye_lenses(name):
    control, cam = runway_points(), runway_cameras()[name]
    pose = dlt_pose(cam.intrinsics, control.xyz, cam.project(control.xyz))
    assert np.allclose(pose.position, cam.center, atol=1e-6)
    assert rotation_angle(pose.rotation, cam.pose.rotation) < 1e-8


def test_refined_pose_lies_within_its_reported_uncertainty():
    control, cams = runway_points(), runway_cameras()
    res = calibrate_extrinsics(
        {n: c.intrinsics for n, c in cams.items()}, control, sightings(cams, control, SIGMA_PX)
    )
    for name, fit in res.fits.items():
        err = fit.camera.center - cams[name].center
        # 4 sigma per axis of the Gauss-Newton covariance the fit reports
        assert np.all(np.abs(err) < 4.0 * fit.position_sigma), (name, err, fit.position_sigma)
        # N rms^2 / sigma^2 of N points (2N residuals, 6 fitted) is chi^2 with 2N - 6 dof
        n = len(fit.names)
        lo, hi = chi2.ppf([0.0005, 0.9995], 2 * n - 6)
        assert SIGMA_PX * np.sqrt(lo / n) < fit.rms_px < SIGMA_PX * np.sqrt(hi / n)
        assert fit.method == "dlt"


def test_leave_one_out_is_exact_without_noise_and_names_every_point():
    control, cams = runway_points(), runway_cameras()
    res = calibrate_extrinsics(
        {n: c.intrinsics for n, c in cams.items()}, control, sightings(cams, control)
    )
    assert res.loo.names == control.names
    assert np.all(res.loo.n_cameras == 2)
    assert np.all(res.loo.distance < 1e-4)


def test_leave_one_out_error_grows_with_pixel_noise_at_range():
    control, cams = runway_points(), runway_cameras()
    res = calibrate_extrinsics(
        {n: c.intrinsics for n, c in cams.items()}, control, sightings(cams, control, SIGMA_PX)
    )
    d = res.loo.distance
    assert np.all(np.isfinite(d))
    # Along-runway depth error of a 50 m baseline at range R grows as R^2 (Table 6):
    # the far half of the points errs more than the near half.
    assert d[5:].mean() > d[:5].mean()


def test_coplanar_points_fall_back_to_pnp():
    control, cams = runway_points(), runway_cameras()
    flat = ControlPoints(control.names, control.xyz * [1.0, 1.0, 0.0])
    cam = cams["left"]
    fit = fit_camera("left", cam.intrinsics, flat.xyz, Sightings(flat.names, cam.project(flat.xyz)))
    assert fit.method == "sqpnp"
    assert np.allclose(fit.camera.center, cam.center, atol=1e-5)


def test_a_camera_with_too_few_points_is_named_and_the_others_placed():
    control, cams = runway_points(), runway_cameras()
    s = sightings(cams, control)
    s["right"] = Sightings(control.names[:4], s["right"].uv[:4])
    res = calibrate_extrinsics({n: c.intrinsics for n, c in cams.items()}, control, s)
    assert list(res.fits) == ["left"]
    assert "right" in res.failed and "4 control points" in res.failed["right"]


def test_a_camera_without_intrinsics_is_named():
    control, cams = runway_points(), runway_cameras()
    res = calibrate_extrinsics({"left": cams["left"].intrinsics}, control, sightings(cams, control))
    assert "no intrinsics" in res.failed["right"]


def test_spots_are_named_through_a_rough_pose():
    control, cam = runway_points(), runway_cameras()["left"]
    uv = cam.project(control.xyz)
    rng = np.random.default_rng(3)
    shuffled = rng.permutation(len(uv))
    clutter = np.array([[100.0, 100.0], [1800.0, 50.0]])
    rough = cam.with_pose(cam.pose.perturbed([0.003, -0.002, 0.001, 0.5, -0.5, 0.2]))
    s = match_spots(np.vstack([uv[shuffled], clutter]), control, rough, gate_px=40.0)
    assert s.names == control.names
    assert np.allclose(s.uv, uv)


def test_spots_are_named_by_the_users_left_to_right_order():
    control, cam = runway_points(6), runway_cameras()["left"]
    uv = cam.project(control.xyz)
    left_to_right = [control.names[i] for i in np.argsort(uv[:, 0])]
    s = match_spots(uv[::-1], control, order=left_to_right)
    assert np.allclose(s.uv, uv[np.argsort(uv[:, 0])])


def test_control_point_file_errors_name_the_line(tmp_path):
    p = tmp_path / "points.csv"
    p.write_text("name,x,y,z\nA,1,2,3\nB,1,x,3\n")
    with pytest.raises(ExtrinsicsError, match=r"points.csv:3: column y"):
        read_control_points(p)
    p.write_text("name,x,y\nA,1,2\n")
    with pytest.raises(ExtrinsicsError, match="missing column 'z'"):
        read_control_points(p)


def test_pixel_file_groups_points_by_camera(tmp_path):
    p = tmp_path / "pixels.csv"
    p.write_text("camera,name,u,v\nc0,A,1,2\nc1,A,3,4\nc0,B,5,6\n")
    s = read_sightings(p)
    assert s["c0"].names == ("A", "B") and np.allclose(s["c0"].uv, [[1, 2], [5, 6]])
    p.write_text("camera,name,u,v\nc0,A,1,2\nc0,A,3,4\n")
    with pytest.raises(ExtrinsicsError, match="listed twice"):
        read_sightings(p)
