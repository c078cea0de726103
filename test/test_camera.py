"""Camera models against OpenCV itself, their Jacobians against finite differences,
and the round trips every stage relies on (project <-> bearings, world <-> camera)."""

from __future__ import annotations

import warnings

import cv2
import numpy as np
import pytest

from uav_camera_array import geometry
from uav_camera_array.camera import Camera, CameraError, Intrinsics, Pose

SEED = 7

# Realistic coefficient sets (magnitudes from OpenCV calibrations of machine-vision
# and fisheye lenses); each is one-to-one over the field the tests sample.
DISTORTIONS = {
    "plumb_bob": [-0.28, 0.09, 1.2e-3, -6.0e-4, -0.012],
    "rational_polynomial": [0.4, -0.1, 1.0e-3, -6.0e-4, 0.02, 0.7, -0.05, 0.04],
    "equidistant": [0.05, -0.01, 0.002, -0.0003],
}
# Largest normalised radius |(x/z, y/z)| (pinhole) or off-axis angle (fisheye, rad)
# sampled when comparing with OpenCV.
PINHOLE_RADIUS = 0.6
FISHEYE_THETA = np.radians(85.0)

# OpenCV agreement target of the issue: 1e-6 px.
OPENCV_TOL_PX = 1e-6


def make_intrinsics(model: str, skew: float = 0.0) -> Intrinsics:
    K = np.array([[1402.5, skew, 1021.3], [0.0, 1398.1, 771.8], [0.0, 0.0, 1.0]])
    if model == "equidistant":
        K[:2, :2] *= 0.45  # ~190 degree lens on the same sensor
    return Intrinsics(2048, 1536, K, model, np.array(DISTORTIONS[model]), name=f"cam_{model}")


def random_pose(rng: np.random.Generator) -> Pose:
    R = geometry.rotvec_to_matrix(rng.normal(size=3))
    return Pose(rng.uniform(-50, 50, 3), R)


def sample_camera_points(
    rng: np.random.Generator, model: str, n: int, max_theta: float | None = None
):
    """Points in the optical frame inside the sampled field, 1 m to 1 km away."""
    phi = rng.uniform(0, 2 * np.pi, n)
    if model == "equidistant":
        theta = np.arccos(rng.uniform(np.cos(max_theta or FISHEYE_THETA), 1.0, n))
    else:
        theta = np.arctan(PINHOLE_RADIUS * np.sqrt(rng.uniform(0, 1, n)))
    rays = np.column_stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]
    )
    return rays * rng.uniform(1.0, 1000.0, (n, 1))


def opencv_project(cam: Camera, Xw: np.ndarray) -> np.ndarray:
    R_cw = cam.pose.rotation.T
    rvec, _ = cv2.Rodrigues(R_cw)
    tvec = -R_cw @ cam.pose.position
    intr = cam.intrinsics
    if intr.is_fisheye:
        K = intr.K.copy()
        alpha = K[0, 1] / K[0, 0]
        K[0, 1] = 0.0
        uv, _ = cv2.fisheye.projectPoints(Xw.reshape(-1, 1, 3), rvec, tvec, K, intr.D, alpha=alpha)
    else:
        uv, _ = cv2.projectPoints(Xw, rvec, tvec, intr.K, intr.D)
    return uv.reshape(-1, 2)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_project_matches_opencv_to_1e6_px(model):
    rng = np.random.default_rng(SEED)
    intr = make_intrinsics(model)
    for _ in range(5):
        cam = Camera("c", intr, random_pose(rng))
        Xw = cam.camera_to_world(sample_camera_points(rng, model, 2000))
        np.testing.assert_allclose(
            cam.project(Xw), opencv_project(cam, Xw), rtol=0, atol=OPENCV_TOL_PX
        )


def test_fisheye_skew_matches_opencv_alpha():
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics("equidistant", skew=3.2), random_pose(rng))
    Xw = cam.camera_to_world(sample_camera_points(rng, "equidistant", 2000))
    np.testing.assert_allclose(cam.project(Xw), opencv_project(cam, Xw), rtol=0, atol=OPENCV_TOL_PX)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial"])
def test_normalized_matches_opencv_undistort_points(model):
    rng = np.random.default_rng(SEED)
    intr = make_intrinsics(model)
    cam = Camera("c", intr, random_pose(rng))
    uv = cam.project_camera(sample_camera_points(rng, model, 2000))
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 500, 1e-12)
    # OpenCV 4 (Jazzy: 4.6 / pip 4.10) takes the criteria in undistortPointsIter only;
    # OpenCV 5 folded it into undistortPoints and dropped the Iter variant.
    if hasattr(cv2, "undistortPointsIter"):
        ref = cv2.undistortPointsIter(uv.reshape(-1, 1, 2), intr.K, intr.D, None, None, criteria)
    else:
        ref = cv2.undistortPoints(uv.reshape(-1, 1, 2), intr.K, intr.D, None, None, None, criteria)
    # OpenCV's fixed-point iteration converges linearly; given 500 steps it ends far
    # below 1e-9 (1.4e-6 px at f = 1400 px).
    np.testing.assert_allclose(cam.normalized(uv), ref.reshape(-1, 2), rtol=0, atol=1e-9)


def test_fisheye_bearings_match_opencv_fisheye_undistort_points():
    rng = np.random.default_rng(SEED)
    intr = make_intrinsics("equidistant")
    cam = Camera("c", intr, random_pose(rng))
    uv = cam.project_camera(
        sample_camera_points(rng, "equidistant", 2000, max_theta=np.radians(70))
    )
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-15)
    ref = cv2.fisheye.undistortPoints(uv.reshape(-1, 1, 2), intr.K, intr.D, criteria=criteria)
    np.testing.assert_allclose(cam.normalized(uv), ref.reshape(-1, 2), rtol=0, atol=1e-9)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_bearings_invert_project(model):
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics(model), random_pose(rng))
    Xc = sample_camera_points(rng, model, 5000)
    b = cam.bearings(cam.project_camera(Xc))
    np.testing.assert_allclose(b, geometry.unit(Xc), rtol=0, atol=1e-12)


def test_fisheye_projects_rays_100_degrees_off_axis_by_eq1():
    intr = make_intrinsics("equidistant")
    cam = Camera("c", intr, Pose(np.zeros(3), np.eye(3)))
    theta = np.radians(100.0)
    phi = np.linspace(0, 2 * np.pi, 13)
    Xc = np.column_stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.full_like(phi, np.cos(theta))]
    )
    uv = cam.project_camera(Xc * 25.0)
    k1, k2, k3, k4 = intr.D
    theta_d = theta * (1 + k1 * theta**2 + k2 * theta**4 + k3 * theta**6 + k4 * theta**8)
    expected = np.column_stack(
        [intr.fx * theta_d * np.cos(phi) + intr.cx, intr.fy * theta_d * np.sin(phi) + intr.cy]
    )
    np.testing.assert_allclose(uv, expected, rtol=0, atol=1e-9)
    np.testing.assert_allclose(cam.bearings(uv), Xc, rtol=0, atol=1e-12)


def test_fisheye_keeps_rays_behind_the_lens_apart_from_their_mirror_images():
    # OpenCV divides by z, so a ray at 100 degrees lands where the ray at 80 does.
    cam = Camera("c", make_intrinsics("equidistant"), Pose(np.zeros(3), np.eye(3)))
    a, b = np.radians([80.0, 100.0])
    uv = cam.project_camera(np.array([[np.sin(a), 0.0, np.cos(a)], [np.sin(b), 0.0, np.cos(b)]]))
    assert uv[1, 0] - uv[0, 0] > 0.1 * cam.intrinsics.fx * np.radians(20.0)


def test_fisheye_is_nan_beyond_its_monotonic_range():
    intr = Intrinsics.create(1000, 1000, 300.0, model="equidistant", D=[-0.1, 0.0, 0.0, 0.0])
    # d theta_d / d theta = 1 - 0.3 theta^2 = 0 at theta = sqrt(1/0.3)
    assert intr.max_theta == pytest.approx(np.sqrt(1 / 0.3), abs=1e-12)
    cam = Camera("c", intr, Pose(np.zeros(3), np.eye(3)))
    t = np.array([intr.max_theta - 1e-3, intr.max_theta + 1e-3])
    uv = cam.project_camera(np.column_stack([np.sin(t), 0 * t, np.cos(t)]))
    assert np.all(np.isfinite(uv[0])) and np.all(np.isnan(uv[1]))
    far = np.array([[cam.intrinsics.cx + 300.0 * 2.0, cam.intrinsics.cy]])  # theta_d = 2 > max
    assert np.all(np.isnan(cam.bearings(far)))


def test_pinhole_is_nan_behind_the_camera():
    cam = Camera("c", make_intrinsics("plumb_bob"), Pose(np.zeros(3), np.eye(3)))
    uv = cam.project_camera(np.array([[0.1, 0.2, -5.0], [0.0, 0.0, 0.0], [0.1, 0.2, 5.0]]))
    assert np.isnan(uv[:2]).all() and np.isfinite(uv[2]).all()
    _, J = cam.project_camera_jacobian(np.array([[0.1, 0.2, -5.0]]))
    assert np.isnan(J).all()


def test_world_camera_round_trip():
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics("plumb_bob"), random_pose(rng))
    Xw = rng.uniform(-500, 500, (1000, 3))
    np.testing.assert_allclose(cam.camera_to_world(cam.world_to_camera(Xw)), Xw, rtol=0, atol=1e-10)
    # X_cam = R^T (X - C): the optical centre maps to the origin, the axis to +z.
    np.testing.assert_allclose(cam.world_to_camera(cam.center[None]), 0.0, atol=1e-12)
    ahead = cam.world_to_camera((cam.center + 3.0 * cam.pose.rotation[:, 2])[None])
    np.testing.assert_allclose(ahead, [[0.0, 0.0, 3.0]], atol=1e-12)


def test_rays_start_at_the_optical_centre_and_pass_through_the_point():
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics("rational_polynomial"), random_pose(rng))
    Xw = cam.camera_to_world(sample_camera_points(rng, "rational_polynomial", 500))
    origin, d = cam.rays(cam.project(Xw))
    np.testing.assert_allclose(origin, cam.center)
    np.testing.assert_allclose(d, geometry.unit(Xw - origin), rtol=0, atol=1e-12)


# ---------------------------------------------------------------- Jacobians


def central_difference(f, x: np.ndarray, h: np.ndarray) -> np.ndarray:
    """(N, 2, k) derivative of f: (N, k) -> (N, 2) by central differences with steps h (N,)."""
    cols = []
    for i in range(x.shape[1]):
        e = np.zeros_like(x)
        e[:, i] = h
        cols.append((f(x + e) - f(x - e)) / (2 * h[:, None]))
    return np.stack(cols, axis=2)


# Central differences with h = 1e-5 * |X| have truncation error ~1e-10 relative and
# rounding ~1e-11; 1e-7 of the largest entry is far above both and far below any bug.
JAC_RTOL = 1e-7


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_project_camera_jacobian_matches_finite_differences(model):
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics(model, skew=1.5), random_pose(rng))
    Xc = sample_camera_points(rng, model, 300)
    uv, J = cam.project_camera_jacobian(Xc)
    np.testing.assert_array_equal(uv, cam.project_camera(Xc))
    fd = central_difference(cam.project_camera, Xc, 1e-5 * np.linalg.norm(Xc, axis=1))
    scale = np.abs(J).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(fd - J) <= JAC_RTOL * scale)


def test_fisheye_jacobian_on_and_near_the_axis_and_beyond_90_degrees():
    cam = Camera("c", make_intrinsics("equidistant"), Pose(np.zeros(3), np.eye(3)))
    theta = np.array([0.0, 1e-9, 1e-7, 1e-5, 1e-2, np.radians(100.0), np.radians(120.0)])
    Xc = 40.0 * np.column_stack([np.sin(theta) * 0.6, np.sin(theta) * 0.8, np.cos(theta)])
    _, J = cam.project_camera_jacobian(Xc)
    fd = central_difference(cam.project_camera, Xc, np.full(len(Xc), 1e-4))
    scale = np.abs(J).max(axis=(1, 2), keepdims=True)
    assert np.all(np.isfinite(J))
    assert np.all(np.abs(fd - J) <= JAC_RTOL * scale)


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_project_jacobian_point_and_pose_match_finite_differences(model):
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics(model), random_pose(rng))
    Xw = cam.camera_to_world(sample_camera_points(rng, model, 200))
    uv, J_point, J_pose = cam.project_jacobian(Xw)
    # Same formula as project; equal to rounding only: NumPy 1.26 (Jazzy) picks its SIMD
    # loops by the arrays' memory alignment, so repeated calls differ in the last ulp.
    np.testing.assert_allclose(uv, cam.project(Xw), rtol=0, atol=1e-9)
    depth = np.linalg.norm(Xw - cam.center, axis=1)
    fd_point = central_difference(cam.project, Xw, 1e-5 * depth)
    scale = np.abs(J_point).max(axis=(1, 2), keepdims=True)
    assert np.all(np.abs(fd_point - J_point) <= JAC_RTOL * scale)

    # J_pose columns: R <- exp([dtheta]x) R (world frame), C <- C + dC (Pose.perturbed)
    h = np.array([1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4])
    fd_pose = np.empty_like(J_pose)
    for i in range(6):
        e = np.zeros(6)
        e[i] = h[i]
        plus = cam.with_pose(cam.pose.perturbed(e)).project(Xw)
        minus = cam.with_pose(cam.pose.perturbed(-e)).project(Xw)
        fd_pose[:, :, i] = (plus - minus) / (2 * h[i])
    for block in (slice(0, 3), slice(3, 6)):
        scale = np.abs(J_pose[:, :, block]).max(axis=(1, 2), keepdims=True)
        assert np.all(np.abs(fd_pose[:, :, block] - J_pose[:, :, block]) <= 1e-6 * scale)


# ------------------------------------------------------------ image, FOV, P


def test_projection_matrix_reproduces_distortion_free_projection():
    rng = np.random.default_rng(SEED)
    intr = Intrinsics.create(2048, 2048, 6364.0, name="nir")
    cam = Camera("c", intr, random_pose(rng))
    Xw = cam.camera_to_world(sample_camera_points(rng, "plumb_bob", 100))
    x = np.hstack([Xw, np.ones((100, 1))]) @ cam.projection_matrix().T
    np.testing.assert_allclose(x[:, :2] / x[:, 2:], cam.project(Xw), rtol=0, atol=1e-7)


def test_fisheye_has_no_projection_matrix():
    cam = Camera("c", make_intrinsics("equidistant"), Pose(np.zeros(3), np.eye(3)))
    with pytest.raises(CameraError, match="projection_matrix"):
        cam.projection_matrix()


def test_fov_of_the_nir_landing_camera():
    # 2048 px x 5.5 um = 11.264 mm sensor behind a 35 mm lens: 2 atan(5.632 / 35).
    f = 35e-3 / 5.5e-6
    cam = Camera("c", Intrinsics.create(2048, 2048, f), Pose(np.zeros(3), np.eye(3)))
    h, v, d = cam.fov_deg()
    assert h == pytest.approx(np.degrees(2 * np.arctan(1024 / f)), abs=1e-9)
    assert v == pytest.approx(h, abs=1e-9)
    assert d == pytest.approx(np.degrees(2 * np.arctan(1024 * np.sqrt(2) / f)), abs=1e-9)
    assert cam.focal_px == pytest.approx(f)


def test_fov_of_a_fisheye_wider_than_180_degrees():
    # Equidistant, no distortion: the sensor edge 1000 px from the centre at f = 500 px
    # is 2 rad off axis.
    intr = Intrinsics.create(2000, 1000, 500.0, model="equidistant")
    h, v, _ = Camera("c", intr, Pose(np.zeros(3), np.eye(3))).fov_deg()
    assert h == pytest.approx(np.degrees(4.0), abs=1e-9)
    assert v == pytest.approx(np.degrees(2.0), abs=1e-9)


def test_in_image_follows_the_pixel_centre_convention():
    cam = Camera("c", Intrinsics.create(640, 480, 500.0), Pose(np.zeros(3), np.eye(3)))
    uv = np.array([[-0.5, -0.5], [639.5, 479.5], [-0.51, 10.0], [10.0, 479.51], [np.nan, 1.0]])
    np.testing.assert_array_equal(cam.in_image(uv), [True, True, False, False, False])
    np.testing.assert_array_equal(cam.in_image(uv[:2], margin=1.0), [False, False])


# ---------------------------------------------------------------- Pose


def test_pose_quaternion_round_trip_in_tf_order():
    q = geometry.unit(np.array([0.1, -0.7, 0.2, 0.6]))
    pose = Pose.from_quaternion([1.0, 2.0, 3.0], q)
    np.testing.assert_allclose(pose.quaternion(), q, atol=1e-15)
    np.testing.assert_allclose(pose.rotation, geometry.quaternion_to_matrix(q), atol=1e-15)


def test_pose_look_at_puts_the_target_on_the_optical_axis():
    cam = Camera(
        "c",
        Intrinsics.create(2048, 2048, 6364.0),
        Pose.look_at([0.0, -10.0, 1.5], [0.0, 800.0, 40.0]),
    )
    uv = cam.project(np.array([[0.0, 800.0, 40.0]]))
    np.testing.assert_allclose(uv, [[cam.intrinsics.cx, cam.intrinsics.cy]], atol=1e-9)
    above = cam.project(np.array([[0.0, 800.0, 60.0]]))
    assert above[0, 1] < cam.intrinsics.cy  # higher in the world is higher in the image


def test_pose_rejects_a_matrix_that_is_not_a_rotation():
    with pytest.raises(CameraError, match="rotation"):
        Pose(np.zeros(3), np.diag([1.0, 1.0, -1.0]))


# ---------------------------------------------------------------- Intrinsics


@pytest.mark.parametrize(
    ("model", "D", "match"),
    [
        ("plumb_bob", [0.1, 0.0, 0.0, 0.0], "takes 5 coefficients, got 4"),
        ("rational_polynomial", [0.0] * 5, "takes 8 coefficients, got 5"),
        ("equidistant", [0.0] * 5, "takes 4 coefficients, got 5"),
        ("kannala_brandt", [0.0] * 4, "unknown distortion model"),
        ("plumb_bob", [0.1, np.nan, 0.0, 0.0, 0.0], "non-finite"),
    ],
)
def test_intrinsics_reject_bad_distortion(model, D, match):
    with pytest.raises(CameraError, match=match):
        Intrinsics(640, 480, np.eye(3), model, np.array(D), name="cam0")


def test_intrinsics_reject_bad_camera_matrix_and_size():
    with pytest.raises(CameraError, match="3x3"):
        Intrinsics(640, 480, np.eye(2), "plumb_bob", np.zeros(5))
    with pytest.raises(CameraError, match="focal"):
        Intrinsics(640, 480, np.diag([-1.0, 1.0, 1.0]), "plumb_bob", np.zeros(5))
    with pytest.raises(CameraError, match="image size"):
        Intrinsics(0, 480, np.eye(3), "plumb_bob", np.zeros(5))


def test_arrays_must_be_n_by_3_or_n_by_2():
    cam = Camera("cam0", Intrinsics.create(640, 480, 500.0), Pose(np.zeros(3), np.eye(3)))
    with pytest.raises(CameraError, match=r"cam0: project_camera: expected an \(N, 3\)"):
        cam.project_camera(np.zeros(3))
    with pytest.raises(CameraError, match=r"cam0: bearings: expected an \(N, 2\)"):
        cam.bearings(np.zeros((4, 3)))


def test_fisheye_round_trip_over_a_240_degree_field():
    rng = np.random.default_rng(SEED)
    cam = Camera("c", make_intrinsics("equidistant"), random_pose(rng))
    assert cam.intrinsics.max_theta > np.radians(120.0)
    Xc = sample_camera_points(rng, "equidistant", 5000, max_theta=np.radians(120.0))
    assert np.mean(Xc[:, 2] < 0) > 0.2  # a good share of the rays point behind the lens
    Xw = cam.camera_to_world(Xc)
    np.testing.assert_allclose(cam.bearings(cam.project(Xw)), geometry.unit(Xc), rtol=0, atol=1e-12)
    origin, d = cam.rays(cam.project(Xw))
    np.testing.assert_allclose(d, geometry.unit(Xw - origin), rtol=0, atol=1e-12)


def test_undistortion_returns_the_ray_inside_the_fold_and_nan_beyond_its_image():
    # r_d(r) = r (1 - 0.5 r^2) rises to r_d = 0.544 at r = sqrt(2/3), then folds back.
    intr = Intrinsics.create(4000, 4000, 1000.0, model="plumb_bob", D=[-0.5, 0, 0, 0, 0])
    cam = Camera("c", intr, Pose(np.zeros(3), np.eye(3)))
    r_inner = 0.6
    uv = cam.project_camera(np.array([[r_inner, 0.0, 1.0]]))
    np.testing.assert_allclose(cam.normalized(uv), [[r_inner, 0.0]], atol=1e-14)
    beyond = np.array([[intr.cx + 1000.0 * 0.6, intr.cy]])  # r_d = 0.6 > 0.544: no ray
    assert np.isnan(cam.bearings(beyond)).all() and np.isnan(cam.normalized(beyond)).all()


@pytest.mark.parametrize("model", ["plumb_bob", "rational_polynomial", "equidistant"])
def test_project_matches_opencv_for_random_coefficients(model):
    # Coefficient magnitudes span real lenses; sampled fields stay inside each draw's
    # one-to-one range (checked by the bearings round trip of the same points).
    rng = np.random.default_rng(SEED + 1)
    scale = {
        "plumb_bob": [0.3, 0.1, 2e-3, 2e-3, 0.02],
        "rational_polynomial": [0.5, 0.1, 2e-3, 2e-3, 0.02, 0.5, 0.1, 0.02],
        "equidistant": [0.05, 0.01, 2e-3, 3e-4],
    }[model]
    for _ in range(20):
        D = rng.uniform(-1, 1, len(scale)) * scale
        if model == "rational_polynomial":
            D[5:] = np.abs(D[5:])  # a denominator that cannot vanish in the field
        K = np.array([[rng.uniform(300, 3000), 0, rng.uniform(400, 600)], [0, 0, 0], [0, 0, 1.0]])
        K[1, 1] = K[0, 0] * rng.uniform(0.98, 1.02)
        K[1, 2] = rng.uniform(300, 500)
        cam = Camera("c", Intrinsics(1000, 800, K, model, D), random_pose(rng))
        Xc = sample_camera_points(rng, model, 500, max_theta=np.radians(80.0))
        if model != "equidistant":
            Xc[:, :2] *= 0.6  # |x/z| <= 0.36: inside the fold of every draw
        Xw = cam.camera_to_world(Xc)
        np.testing.assert_allclose(
            cam.project(Xw), opencv_project(cam, Xw), rtol=0, atol=OPENCV_TOL_PX
        )
        np.testing.assert_allclose(
            cam.bearings(cam.project(Xw)), geometry.unit(Xc), rtol=0, atol=1e-11
        )


# --------------------------------------------------------------------------- non-finite input


@pytest.mark.parametrize("model", ["plumb_bob", "equidistant"])
def test_an_infinite_or_overflowing_pixel_has_a_nan_ray_without_a_warning(model):
    from uav_camera_array.camera import CameraBank

    intr = Intrinsics.create(640, 480, 500.0, model=model)
    cam = Camera("c", intr, Pose.look_at([0, 0, 0], [0, 0, 10]))
    bank = CameraBank([cam, cam.with_pose(Pose([1.0, 0, 0], cam.pose.rotation))])
    uv = np.array([[np.inf, 1.0], [np.nan, np.inf], [1e160, 5.0], [1e300, -1e300], [100.0, 50.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        got = [cam.bearings(uv), cam.rays(uv)[1], bank.bearings(np.zeros(5, int), uv)]
        got.append(bank.rays(np.zeros(5, int), uv))
    for b in got:
        # Whole rows of NaN (formerly (0, 0, 0) or half-NaN rays, and RuntimeWarnings).
        assert np.isnan(b[:4]).all()
        np.testing.assert_allclose(np.linalg.norm(b[4]), 1.0)


def test_points_at_infinity_and_overflowing_projections_give_no_warning():
    from uav_camera_array.camera import CameraBank

    intr = Intrinsics.create(640, 480, 500.0, D=[-0.3, 0.1, 0.0, 0.0, -0.02])
    cam = Camera("c", intr, Pose.look_at([0, 0, 0], [0, 0, 10]))
    X = np.array([[np.inf, 0.0, 1.0], [1e200, 0.0, 1e-100], [0.0, 0.0, 10.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        uv = cam.project(X)
        uvj, _, _ = cam.project_jacobian(X)
        uvb, _ = CameraBank([cam]).project_jacobian(np.zeros(3, int), X)
    for u in (uv, uvj, uvb):
        assert not np.isfinite(u[:2]).all(axis=1).any()
        np.testing.assert_allclose(u[2], [319.5, 239.5])
