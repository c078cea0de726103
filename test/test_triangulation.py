"""Specification of N-view triangulation (uav_camera_array.triangulation).

Rigs: the NIR landing paper's runway cameras (2048 px, f = 35 mm / 5.5 um), a
rational-polynomial variant, and a ring of tilted fisheye cameras that sees
targets beyond 90 degrees off axis. Statistical tolerances come from the trial
count: with N trials the mean squared error over the Cramér-Rao bound of an
efficient estimator is chi2(N)/N, standard deviation sqrt(2/N); the mean NEES is
chi2(3N)/N, standard deviation sqrt(6/N). Checks allow 4 standard deviations.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.config import ConfigError, from_parameters
from uav_camera_array.triangulation import (
    BEHIND,
    FEW_VIEWS,
    OK,
    PARALLEL,
    TriangulationError,
    TriangulationParams,
    triangulate,
    triangulate_dlt,
)

F_RUNWAY = 0.035 / 5.5e-6


def runway_cameras(n: int, aim, model: str = "plumb_bob", zero_distortion: bool = False):
    positions = [(0, -10, 1.5), (0, 10, 1.5), (-30, -10, 1.5), (-30, 10, 1.5), (-20, 0, 3)]
    D = {
        "plumb_bob": [-0.01, 0.002, 1e-4, -1e-4, 0.0],
        "rational_polynomial": [-0.01, 0.002, 1e-4, -1e-4, 0.0, 0.003, -0.001, 0.0005],
    }[model]
    if zero_distortion:
        D = np.zeros_like(D)
    return [
        Camera(
            f"nir{k}",
            Intrinsics.create(2048, 2048, F_RUNWAY, model=model, D=D),
            Pose.look_at(np.array(positions[k], float), aim),
        )
        for k in range(n)
    ]


def fisheye_ring(n: int = 4, radius: float = 30.0, tilt_deg: float = 40.0):
    cams = []
    for k in range(n):
        phi = np.radians(30.0) + 2 * np.pi * k / n
        pos = np.array([radius * np.cos(phi), radius * np.sin(phi), 1.0])
        t = np.radians(tilt_deg)
        axis = np.array([np.sin(t) * np.cos(phi), np.sin(t) * np.sin(phi), np.cos(t)])
        intr = Intrinsics.create(2048, 2048, 480.0, model="equidistant", D=[0.02, -0.005, 0.001, 0])
        cams.append(Camera(f"fish{k}", intr, Pose.look_at(pos, pos + axis)))
    return cams


def ring_target(distance: float) -> np.ndarray:
    az, el = np.radians(30.0), np.radians(20.0)
    return distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def sightings(cams, X: np.ndarray):
    """Flat (point, camera, uv) of points X (P, 3) seen by every camera."""
    P, n = X.shape[0], len(cams)
    uv = np.stack([c.project(X) for c in cams], axis=1).reshape(P * n, 2)
    return np.repeat(np.arange(P), n), np.tile(np.arange(n), P), uv


def crlb(cams, X: np.ndarray, sigma: float) -> np.ndarray:
    info = sum(
        c.project_jacobian(X[None])[1][0].T @ c.project_jacobian(X[None])[1][0] for c in cams
    )
    return sigma**2 * np.linalg.inv(info)


def off_axis_deg(cam: Camera, X: np.ndarray) -> float:
    v = cam.world_to_camera(X[None])[0]
    return float(np.degrees(np.arccos(v[2] / np.linalg.norm(v))))


RIGS = {
    "plumb_bob": lambda: (runway_cameras(3, [300, 0, 30]), np.array([300.0, 0, 30])),
    "rational_polynomial": lambda: (
        runway_cameras(3, [300, 0, 30], "rational_polynomial"),
        np.array([300.0, 0, 30]),
    ),
    "equidistant": lambda: (fisheye_ring(4), ring_target(150.0)),
}


# ------------------------------------------------------------------ noise-free exactness


@pytest.mark.parametrize("model", sorted(RIGS))
def test_dlt_is_exact_on_noise_free_sightings(model):
    cams, centre = RIGS[model]()
    X = centre + np.random.default_rng(1).normal(0, 10, (50, 3))
    point, camera, uv = sightings(cams, X)
    Xd = triangulate_dlt(cams, point, camera, uv)
    rel = np.linalg.norm(Xd - X, axis=1) / np.linalg.norm(X - cams[0].center, axis=1)
    assert rel.max() < 1e-10


@pytest.mark.parametrize("model", sorted(RIGS))
def test_lm_leaves_zero_residual_on_noise_free_sightings(model):
    cams, centre = RIGS[model]()
    X = centre + np.random.default_rng(2).normal(0, 10, (50, 3))
    tri = triangulate(cams, *sightings(cams, X))
    assert np.all(tri.status == OK)
    assert np.abs(tri.points - X).max() < 1e-7
    assert tri.rms.max() < 1e-6
    assert np.all(tri.n_views == len(cams))


def test_fisheye_rays_beyond_90_degrees_off_axis_triangulate():
    cams = fisheye_ring(2)
    X = ring_target(60.0)
    assert off_axis_deg(cams[1], X) > 100.0
    tri = triangulate(cams, *sightings(cams, X[None]))
    assert tri.status[0] == OK
    assert np.abs(tri.points[0] - X).max() < 1e-9


def test_residuals_are_projected_minus_observed_pixels():
    cams, X0 = RIGS["plumb_bob"]()
    point, camera, uv = sightings(cams, X0[None])
    uv = uv + np.random.default_rng(3).normal(0, 0.5, uv.shape)
    tri = triangulate(cams, point, camera, uv, sigma_px=0.5)
    expected = np.stack([c.project(tri.points)[0] for c in cams]) - uv
    assert np.allclose(tri.residuals, expected, atol=1e-9)
    assert tri.rms[0] == pytest.approx(np.sqrt(np.mean(np.sum(expected**2, axis=1))))


# ----------------------------------------------------------------------- statistics

N_TRIALS = 20000
GRID = [
    ("runway 2 cams, 1000 m, 1 px", lambda: runway_cameras(2, [1000, 0, 89]), [1000, 0, 89], 1.0),
    ("runway 4 cams, 100 m, 0.5 px", lambda: runway_cameras(4, [100, 0, 10]), [100, 0, 10], 0.5),
    ("fisheye ring, 300 m, 1 px", lambda: fisheye_ring(4), ring_target(300.0), 1.0),
]


def _trials(cams, X, sigma, seed):
    point, camera, uv = sightings(cams, np.repeat(np.asarray(X, float)[None], N_TRIALS, axis=0))
    uv = uv + np.random.default_rng(seed).normal(0, sigma, uv.shape)
    return triangulate(cams, point, camera, uv, sigma_px=sigma)


@pytest.mark.parametrize("name,make,X,sigma", GRID, ids=[g[0] for g in GRID])
def test_lm_error_reaches_the_cramer_rao_bound(name, make, X, sigma):
    cams, X = make(), np.asarray(X, float)
    tri = _trials(cams, X, sigma, seed=10)
    assert np.all(tri.valid)
    mse = np.mean((tri.points - X) ** 2, axis=0)
    ratio = mse / np.diag(crlb(cams, X, sigma))
    tol = 4.0 * np.sqrt(2.0 / N_TRIALS)
    assert np.all(np.abs(ratio - 1.0) < tol), ratio


@pytest.mark.parametrize("name,make,X,sigma", GRID, ids=[g[0] for g in GRID])
def test_covariance_is_consistent_with_the_errors(name, make, X, sigma):
    cams, X = make(), np.asarray(X, float)
    tri = _trials(cams, X, sigma, seed=11)
    e = tri.points - X
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(tri.covariance), e)
    assert abs(nees.mean() - 3.0) < 4.0 * np.sqrt(6.0 / N_TRIALS)
    # Evaluated at the estimates instead of the truth the bound moves only by the
    # Jacobians' change over the error, a fraction of a percent here.
    L = np.linalg.cholesky(crlb(cams, X, sigma))
    Li = np.linalg.inv(L)
    white = Li @ tri.covariance @ Li.T
    assert np.abs(white.mean(axis=0) - np.eye(3)).max() < 0.01


# ----------------------------------------------------------------------- robustness


def _four_view_points_with_a_false_view(n_points: int, sigma: float, seed: int):
    rng = np.random.default_rng(seed)
    cams = runway_cameras(4, [200, 0, 20])
    X = np.array([200.0, 0, 20]) + rng.normal(0, 15, (n_points, 3))
    point, camera, uv = sightings(cams, X)
    uv = uv + rng.normal(0, sigma, uv.shape)
    false = np.arange(n_points) * 4 + rng.integers(0, 4, n_points)
    angle = rng.uniform(0, 2 * np.pi, n_points)
    # From just beyond the gate to far enough that the DLT of all four views
    # lands behind a camera.
    offset = rng.uniform(15.0, 1000.0, n_points)
    uv[false] += offset[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    return cams, X, point, camera, uv, false


def test_one_false_view_among_four_is_dropped_and_does_not_drag_the_point():
    sigma = 0.5
    cams, X, point, camera, uv, false = _four_view_points_with_a_false_view(400, sigma, seed=5)
    tri = triangulate(cams, point, camera, uv, sigma_px=sigma)
    assert np.all(tri.valid)
    assert not tri.inlier[false].any()
    assert tri.inlier.sum() == uv.shape[0] - false.size
    assert np.all(tri.n_views == 3)
    # Each point is as good as its three true views allow: Mahalanobis error
    # against its own covariance is chi-square(3); 99.99 % lies below 21.1.
    e = tri.points - X
    nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(tri.covariance), e)
    assert nees.max() < 21.1


def test_without_robust_mode_a_false_view_drags_the_point():
    sigma = 0.5
    cams, X, point, camera, uv, false = _four_view_points_with_a_false_view(50, sigma, seed=6)
    tri = triangulate(cams, point, camera, uv, sigma_px=sigma, robust=False)
    assert tri.inlier.all()
    e = tri.points - X
    with np.errstate(invalid="ignore"):
        nees = np.einsum("ni,nij,nj->n", e, np.linalg.inv(tri.covariance), e)
    # Dragged far outside its own covariance, or pushed behind a camera.
    assert np.all(~tri.valid | (nees > 21.1))


def test_clean_views_are_kept():
    # thr = max(5 sigma, 3 px); P(chi2_2 > 25) = exp(-12.5) per view, so 8000 clean
    # views expect 0.03 false drops: more than 2 would be a bug, not bad luck.
    cams = runway_cameras(4, [500, 0, 45])
    rng = np.random.default_rng(7)
    X = np.array([500.0, 0, 45]) + rng.normal(0, 20, (2000, 3))
    point, camera, uv = sightings(cams, X)
    tri = triangulate(cams, point, camera, uv + rng.normal(0, 1.0, uv.shape), sigma_px=1.0)
    assert np.all(tri.valid)
    assert (~tri.inlier).sum() <= 2


def test_two_views_cannot_reject():
    cams = runway_cameras(2, [200, 0, 20])
    point, camera, uv = sightings(cams, np.array([[200.0, 0, 20]]))
    uv[1] += [0.0, 40.0]  # off the epipolar line: no exact intersection
    tri = triangulate(cams, point, camera, uv)
    assert tri.inlier.all() and tri.n_views[0] == 2
    assert tri.rms[0] > 10.0


# -------------------------------------------------------------------- status codes


def test_point_behind_the_cameras_is_flagged_not_returned():
    cams = runway_cameras(2, [200, 0, 20], zero_distortion=True)
    X_behind = np.array([-300.0, 5.0, -20.0])
    # The pixels whose rays, extended backwards, meet behind both cameras.
    uv = []
    for c in cams:
        x = c.projection_matrix() @ np.append(X_behind, 1.0)
        uv.append(x[:2] / x[2])
    tri = triangulate(cams, np.zeros(2, int), np.arange(2), np.array(uv))
    assert tri.status[0] == BEHIND
    assert np.isnan(tri.points[0]).all() and np.isnan(tri.covariance[0]).all()
    assert not tri.valid[0]


def test_parallel_rays_are_flagged():
    intr = Intrinsics.create(2048, 2048, F_RUNWAY)
    R = Pose.look_at([0, 0, 0], [100, 0, 0]).rotation
    cams = [
        Camera("a", intr, Pose(np.zeros(3), R)),
        Camera("b", intr, Pose(np.array([0, 1.0, 0]), R)),
    ]
    centre = [[1023.5, 1023.5], [1023.5, 1023.5]]  # both optical axes: parallel rays
    far = np.concatenate([c.project(np.array([[1e7, 0.0, 0.0]])) for c in cams])  # 6e-6 deg
    tri = triangulate(
        cams, np.array([0, 0, 1, 1]), np.array([0, 1, 0, 1]), np.vstack([centre, far])
    )
    assert list(tri.status) == [PARALLEL, PARALLEL]
    assert np.isnan(tri.points).all()


def test_too_few_cameras_are_flagged():
    cams = runway_cameras(3, [200, 0, 20])
    _, _, uv = sightings(cams, np.array([[200.0, 0, 20]]))
    # point 0: one view; point 1: two sightings from the same camera; point 2: none
    tri = triangulate(cams, np.array([0, 1, 1]), np.array([0, 1, 1]), uv[[0, 1, 1]], n_points=3)
    assert list(tri.status) == [FEW_VIEWS] * 3
    assert list(tri.n_views) == [1, 2, 0]


def test_points_with_2_to_16_views_solve_together_as_alone():
    rng = np.random.default_rng(8)
    positions = rng.uniform([-60, -60, 0], [60, 60, 5], (16, 3))
    intr = Intrinsics.create(2048, 2048, 1500.0, D=[-0.05, 0.01, 0, 0, 0])
    cams = [Camera(f"c{k}", intr, Pose.look_at(p, [0, 0, 80])) for k, p in enumerate(positions)]
    counts = rng.integers(2, 17, 40)
    point = np.repeat(np.arange(40), counts)
    camera = np.concatenate([rng.permutation(16)[:c] for c in counts])
    X = np.array([0, 0, 80.0]) + rng.normal(0, 8, (40, 3))
    uv = np.concatenate([cams[c].project(X[p][None]) for p, c in zip(point, camera)])
    uv += rng.normal(0, 0.3, uv.shape)
    together = triangulate(cams, point, camera, uv, sigma_px=0.3)
    assert np.all(together.valid)
    for p in (0, 17, 39):
        sel = point == p
        alone = triangulate(cams, np.zeros(sel.sum(), int), camera[sel], uv[sel], sigma_px=0.3)
        assert np.allclose(alone.points[0], together.points[p], rtol=0, atol=1e-6)
        assert np.allclose(alone.covariance[0], together.covariance[p], rtol=1e-6)
    assert list(together.n_views) == list(counts)


# ------------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "args,match",
    [
        (dict(point=np.array([0, 0]), camera=np.array([0]), uv=np.zeros((2, 2))), "camera"),
        (dict(point=np.array([0, 0]), camera=np.array([0, 5]), uv=np.zeros((2, 2))), "camera"),
        (dict(point=np.array([0, 0]), camera=np.array([0, 1]), uv=np.zeros((2, 3))), "uv"),
        (dict(point=np.array([0, 0]), camera=np.array([0, 1]), uv=np.full((2, 2), np.nan)), "uv"),
        (dict(point=np.array([0, -1]), camera=np.array([0, 1]), uv=np.zeros((2, 2))), "point"),
        (dict(point=np.array([0.0, 1]), camera=np.array([0, 1]), uv=np.zeros((2, 2))), "point"),
    ],
)
def test_bad_input_is_reported_by_argument(args, match):
    with pytest.raises(TriangulationError, match=match):
        triangulate(runway_cameras(2, [100, 0, 10]), **args)


def test_sigma_must_be_positive():
    with pytest.raises(TriangulationError, match="sigma_px"):
        triangulate(
            runway_cameras(2, [100, 0, 10]),
            np.zeros(2, int),
            np.arange(2),
            np.zeros((2, 2)),
            sigma_px=0,
        )


def test_settings_come_from_ros_parameters():
    p = from_parameters(TriangulationParams, {"robust_gate_px": 5.0, "max_iterations": 30})
    assert p.robust_gate_px == 5.0 and p.max_iterations == 30
    with pytest.raises(ConfigError, match="min_views"):
        from_parameters(TriangulationParams, {"min_views": 1}, "config/tracker.yaml")


def test_a_pixel_outside_the_fisheye_image_circle_is_not_used():
    cams = fisheye_ring(3)
    X = ring_target(100.0)
    point, camera, uv = sightings(cams, X[None])
    uv[0] = [-5000.0, -5000.0]  # no ray through it
    tri = triangulate(cams, point, camera, uv)
    assert tri.status[0] == OK and list(tri.inlier) == [False, True, True]
    assert np.abs(tri.points[0] - X).max() < 1e-8


def test_no_sightings_give_an_empty_result():
    tri = triangulate(
        runway_cameras(2, [100, 0, 10]), np.zeros(0, int), np.zeros(0, int), np.zeros((0, 2))
    )
    assert len(tri) == 0 and tri.residuals.shape == (0, 2)


def mixed_frame_set(cams, rng, n_points: int = 12):
    """A frame set's worth of points: pixel noise, missed views, a false view and a
    point behind the rig (the cases the solver's masks and statuses handle)."""
    aim = np.array([300.0, 0.0, 30.0])
    X = aim + rng.normal(0.0, 20.0, (n_points, 3))
    X[-1] = [-400.0, 0.0, 30.0]  # behind the cameras, which look down the runway
    point, camera, uv = sightings(cams, X)
    uv = uv + rng.normal(0.0, 0.5, uv.shape)
    uv[point == 0] += [40.0, -25.0] * (camera[point == 0] == 1)[:, None]  # one false view
    keep = np.isfinite(uv).all(axis=1) & ~((point == 1) & (camera >= 2))  # point 1: two views
    uv[~np.isfinite(uv)] = 0.0
    return point[keep], camera[keep], uv[keep], n_points


@pytest.mark.parametrize("rig", ["runway", "fisheye"])
def test_the_masked_lm_of_small_batches_gives_the_compacting_lm_results(rig):
    from uav_camera_array import triangulation as T

    cams = runway_cameras(4, [300, 0, 30]) if rig == "runway" else fisheye_ring(4)
    rng = np.random.default_rng(5)
    point, camera, uv, P = mixed_frame_set(cams, rng)
    for max_iterations in (1, 2, 20):  # 1 and 2: points stop unconverged, with masks in play
        params = TriangulationParams(max_iterations=max_iterations)
        out = []
        for method in ("_levenberg_marquardt_masked", "_levenberg_marquardt_compacting"):
            prob = T._Problem(cams, point, camera, uv, P, 0.5)
            pts = np.arange(P)
            obs = prob.select(np.ones(point.size, bool))
            X0 = prob.dlt(pts, obs, prob.point[obs])
            X0[2] = np.nan  # a point without a start value
            start = np.isfinite(X0).all(axis=1)
            res = getattr(prob, method)(obs, prob.point[obs], X0, start, params)
            out.append((*res, prob.res.copy(), prob.fresh.copy()))
        for a, b in zip(*out):
            np.testing.assert_array_equal(a, b)


def test_small_batch_solves_agree_with_the_large_batch_closed_forms(monkeypatch):
    """Below _SMALL_BATCH points the 3x3 algebra goes through LAPACK and einsum: the
    same solution to rounding, statuses and view choices identical."""
    from uav_camera_array import triangulation as T

    cams = runway_cameras(4, [300, 0, 30])
    point, camera, uv, P = mixed_frame_set(cams, np.random.default_rng(6))
    small = triangulate(cams, point, camera, uv, n_points=P, sigma_px=0.5)
    monkeypatch.setattr(T, "_SMALL_BATCH", 0)
    large = triangulate(cams, point, camera, uv, n_points=P, sigma_px=0.5)
    np.testing.assert_array_equal(small.status, large.status)
    np.testing.assert_array_equal(small.inlier, large.inlier)
    assert list(small.status[:2]) == [OK, OK] and small.status[-1] != OK
    assert not small.inlier[(point == 0) & (camera == 1)].any()  # the false view found
    np.testing.assert_allclose(small.points, large.points, rtol=0, atol=1e-9)
    np.testing.assert_allclose(small.covariance, large.covariance, rtol=1e-9, atol=0)
    np.testing.assert_allclose(small.rms, large.rms, rtol=0, atol=1e-9)
    np.testing.assert_allclose(small.residuals, large.residuals, rtol=0, atol=1e-8)
    H = np.stack([np.eye(3), np.diag([1.0, 1.0, 0.0])])  # one singular system
    x = T._solve_spd(H, np.ones((2, 3)))
    np.testing.assert_array_equal(x[0], np.ones(3))
    assert np.isfinite(x[1]).all() or np.isnan(x[1]).all()
    inv = T._inverse_3x3(H)
    np.testing.assert_array_equal(inv[0], np.eye(3))
    assert np.isnan(inv[1]).all()


def test_pinhole_fast_path_agrees_with_the_general_camera_model(monkeypatch) -> None:
    # A distortion-free rig goes through camera.PinholeProjector; the same problem
    # through the general model (the bank told it is not linear) must agree to
    # rounding: statuses, inliers and view counts exactly, numbers to ~1e-12.
    from uav_camera_array.camera import CameraBank

    cams = runway_cameras(5, [200, 0, 20], zero_distortion=True)
    bank = CameraBank.of(cams)
    assert bank.linear
    rng = np.random.default_rng(11)
    truth = rng.uniform([150, -20, 10], [250, 20, 40], (6, 3))
    point = np.repeat(np.arange(6), 5)
    camera = np.tile(np.arange(5), 6)
    uv = np.concatenate([c.project(truth) for c in cams], axis=0)
    uv = uv.reshape(5, 6, 2).transpose(1, 0, 2).reshape(-1, 2) + rng.normal(0, 0.5, (30, 2))
    uv[7] += [40.0, -25.0]  # a false view: the robust rounds run too
    fast = triangulate(cams, point, camera, uv, sigma_px=0.5)
    monkeypatch.setattr(bank, "linear", False)
    general = triangulate(cams, point, camera, uv, sigma_px=0.5)
    np.testing.assert_array_equal(fast.status, general.status)
    np.testing.assert_array_equal(fast.inlier, general.inlier)
    np.testing.assert_array_equal(fast.n_views, general.n_views)
    assert not fast.inlier[7] and (fast.status == OK).all()
    np.testing.assert_allclose(fast.points, general.points, rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(fast.covariance, general.covariance, rtol=1e-7, atol=1e-15)
    np.testing.assert_allclose(fast.rms, general.rms, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(fast.residuals, general.residuals, rtol=0, atol=1e-8)


def test_direct_lapack_calls_equal_numpy_linalg(monkeypatch) -> None:
    # The small-batch solves call numpy.linalg's LAPACK kernels directly: the same
    # results as np.linalg.solve / inv bit for bit, LinAlgError on a singular
    # system, and the public wrappers where the kernels are not importable.
    import uav_camera_array.triangulation as tri

    rng = np.random.default_rng(5)
    A = rng.normal(size=(7, 3, 3))
    H = A @ A.transpose(0, 2, 1) + 0.1 * np.eye(3)
    b = rng.normal(size=(7, 3))
    want_x = np.linalg.solve(H, b[..., None])[..., 0]
    want_inv = np.linalg.inv(H)
    for lapack in (tri._LAPACK, None):
        monkeypatch.setattr(tri, "_LAPACK", lapack)
        np.testing.assert_array_equal(tri._lapack_solve(H, b), want_x)
        np.testing.assert_array_equal(tri._lapack_inv(H), want_inv)
        S = H.copy()
        S[2] = 0.0
        with pytest.raises(np.linalg.LinAlgError):
            tri._lapack_solve(S, b)
        with pytest.raises(np.linalg.LinAlgError):
            tri._lapack_inv(S)
        # The callers' fallback: the singular system NaN (or its pseudo-inverse), the rest solved.
        x = tri._solve_spd(S, b)
        np.testing.assert_allclose(np.delete(x, 2, axis=0), np.delete(want_x, 2, axis=0), rtol=1e-9)
        inv = tri._inverse_3x3(S)
        assert np.isnan(inv[2]).all()
        np.testing.assert_allclose(
            np.delete(inv, 2, axis=0), np.delete(want_inv, 2, axis=0), rtol=1e-9
        )


def test_ray_triangulation_refuses_what_triangulate_refuses():
    from uav_camera_array.triangulation import triangulate_rays

    cams = runway_cameras(2, np.array([30.0, 0.0, 20.0]))
    uv = np.array([[100.0, 100.0], [120.0, 90.0]])
    # (Formerly an IndexError for the camera, and a NaN pixel silently left out.)
    with pytest.raises(TriangulationError, match="camera: index 2"):
        triangulate_rays(cams, np.array([0, 0]), np.array([0, 2]), uv)
    with pytest.raises(TriangulationError, match="non-finite"):
        triangulate_rays(cams, np.array([0, 0]), np.array([0, 1]), uv * [[1.0], [np.nan]])


def test_ray_triangulation_with_views_from_one_centre_left_is_not_ok_and_does_not_crash():
    """Two cameras sharing an optical centre and one elsewhere: the robust round leaves
    views whose weights blow up at a near-zero range and the last solve is singular
    (formerly a LinAlgError from the covariance, or an OK status with a NaN point)."""
    from uav_camera_array.triangulation import DIVERGED, triangulate_rays

    intr = Intrinsics.create(640, 480, 500.0)
    ca, cb = [5.0, 7.0, 3.0], [-9.0, 12.0, -14.0]
    cams = [
        Camera("a", intr, Pose.look_at(ca, [0, 0, 20])),
        Camera("b", intr, Pose.look_at(ca, [5, 0, 20])),
        Camera("c", intr, Pose.look_at(cb, [0, 0, 20])),
    ]
    uv = np.array([[462.0, 1.0], [37.0, 326.0], [105.0, 319.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        tri = triangulate_rays(cams, np.zeros(3, np.int64), np.arange(3), uv)
    assert tri.status[0] == DIVERGED and np.isnan(tri.points).all()


def test_a_pixel_whose_ray_overflows_is_not_used_on_a_distortion_free_rig():
    cams = runway_cameras(3, np.array([30.0, 0.0, 20.0]), zero_distortion=True)
    X = np.array([[30.0, 1.0, 20.0]])
    point, camera, uv = sightings(cams, X)
    uv[2] = [1e160, 5.0]  # finite, but |K^-1 uv|^2 overflows: formerly a (0, 0, 0) ray
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        tri = triangulate(cams, point, camera, uv, robust=False)
    assert tri.status[0] == OK and not tri.inlier[2] and tri.n_views[0] == 2
    np.testing.assert_allclose(tri.points[0], X[0], atol=1e-6)
