"""Random rigs, pixels, points and stamps through the geometry: never a crash, never a warning.

Seeded, so a failure reproduces; each case is small, so the whole file runs in a
few seconds. Rigs of 2-8 cameras mix the three lens models (pinhole with and
without distortion, rational, equidistant fisheye) and the degenerate layouts
(coincident centres, parallel axes, points behind the cameras); pixels include
empty sets, duplicates, NaN/inf and pixels far outside the image; stamps repeat,
go back and jump. The only exceptions allowed out are each module's documented
UserError subclass, and every number that comes out is finite or the documented
NaN.
"""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.association import (
    AssociationError,
    AssociationParams,
    Associator,
    AssociatorStage,
    FrameSet,
    FrameSetParams,
)
from uav_camera_array.calibration.io import Rig
from uav_camera_array.camera import Camera, CameraError, Intrinsics, Pose
from uav_camera_array.epipolar import EpipolarError, epipolar_error, fundamental_matrix
from uav_camera_array.tracking import Tracker, TrackerStage, TrackingError, TrackingParams
from uav_camera_array.triangulation import (
    OK,
    TriangulationError,
    triangulate,
    triangulate_dlt,
    triangulate_rays,
)
from uav_camera_array.types import DetectionFrame, Detections, Observations

D_CHOICES = {
    "plumb_bob": ([0.0] * 5, [-0.05, 0.01, 1e-4, -1e-4, 0.0], [-0.3, 0.1, 0.001, 0.001, -0.02]),
    "rational_polynomial": (
        [0.0] * 8,
        [-0.01, 0.002, 1e-4, -1e-4, 0.0, 0.003, -0.001, 0.0005],
    ),
    "equidistant": ([0.0] * 4, [0.02, -0.005, 0.001, 0.0], [-0.05, 0.01, -0.002, 0.0001]),
}


def _random_camera(rng: np.random.Generator, name: str, model: str | None = None) -> Camera:
    model = model or str(rng.choice(list(D_CHOICES)))
    choices = D_CHOICES[model]
    D = choices[int(rng.integers(len(choices)))]
    w, h = (int(v) for v in rng.integers(16, 2500, 2))
    f = float(rng.uniform(0.3, 3.0)) * w / 2
    fy = f * float(rng.uniform(0.9, 1.1)) if rng.random() < 0.3 else None
    cx = float(rng.uniform(-0.2, 1.2) * w) if rng.random() < 0.2 else None
    intr = Intrinsics.create(w, h, f, fy=fy, cx=cx, model=model, D=D, name=name)
    pos = rng.normal(0, 20, 3)
    target = rng.normal(0, 20, 3) + [0, 0, 25]
    return Camera(name, intr, Pose.look_at(pos, target if np.any(target != pos) else pos + 1))


def _random_rig(rng: np.random.Generator, n: int | None = None) -> list[Camera]:
    """2-8 cameras, random lenses and poses, with degenerate layouts mixed in."""
    n = n or int(rng.integers(2, 9))
    kind = int(rng.integers(0, 5))
    model = None if kind != 4 else str(rng.choice(list(D_CHOICES)))  # one lens for all
    cams = [_random_camera(rng, f"c{k}", model) for k in range(n)]
    if kind == 1:  # two cameras share an optical centre
        a, b = rng.choice(n, 2, replace=False)
        cams[b] = cams[b].with_pose(Pose(cams[a].pose.position, cams[b].pose.rotation))
    elif kind == 2:  # every optical axis parallel (a line of cameras looking up)
        R = cams[0].pose.rotation
        cams = [c.with_pose(Pose([3.0 * k, 0.0, 0.0], R)) for k, c in enumerate(cams)]
    elif kind == 3:  # every camera at one point
        cams = [c.with_pose(Pose(cams[0].pose.position, c.pose.rotation)) for c in cams]
    return cams


def _random_points(rng: np.random.Generator, n: int) -> np.ndarray:
    X = rng.normal([0, 0, 25], 30, (n, 3))
    if n and rng.random() < 0.3:
        X[rng.integers(0, n)] = [np.nan, 0, 0]
    if n and rng.random() < 0.2:
        X[rng.integers(0, n)] = [np.inf, -np.inf, 1.0]
    if n and rng.random() < 0.3:
        X[rng.integers(0, n)] = X[0] * 1e6
    return X


def _random_pixels(rng: np.random.Generator, cam: Camera, n: int) -> np.ndarray:
    """Pixels of ``cam``: on the sensor, far outside, duplicated, NaN / inf, huge."""
    w, h = cam.intrinsics.width, cam.intrinsics.height
    uv = rng.uniform([-0.5, -0.5], [w - 0.5, h - 0.5], (n, 2))
    if n == 0:
        return uv
    for _ in range(int(rng.integers(0, 4))):
        i = int(rng.integers(0, n))
        kind = int(rng.integers(0, 6))
        if kind == 0:
            uv[i] = rng.uniform(-1e5, 1e5, 2)
        elif kind == 1:
            uv[i] = [np.nan, 1.0]
        elif kind == 2:
            uv[i] = [np.inf, -np.inf]
        elif kind == 3:
            uv[i] = uv[0]  # a duplicate
        elif kind == 4:
            uv[i] = [1e300, -1e300]
        else:
            uv[i] = [cam.intrinsics.cx, cam.intrinsics.cy]  # the principal point
    return uv


def _nan_or_finite_rows(a: np.ndarray) -> bool:
    """Every row is all finite or all NaN (no inf, no half rows)."""
    a = a.reshape(a.shape[0], int(np.prod(a.shape[1:])))
    fin = np.isfinite(a).all(axis=1)
    nan = np.isnan(a).all(axis=1)
    return bool((fin | nan).all())


# --------------------------------------------------------------------------- cameras


@pytest.mark.parametrize("seed", [11, 12])
def test_camera_models_survive_random_points_and_pixels(seed, strict):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        cam = _random_camera(rng, "cam")
        n = int(rng.choice([0, 1, 5, 50]))
        X = _random_points(rng, n)
        uv = cam.project(X)
        assert uv.shape == (n, 2) and _nan_or_finite_rows(uv)
        uvj, J_point, J_pose = cam.project_jacobian(X)
        np.testing.assert_array_equal(np.isnan(uvj), np.isnan(uv))
        assert _nan_or_finite_rows(np.concatenate([uvj, J_point.reshape(n, 6)], axis=1))
        Xc = cam.world_to_camera(X)
        assert _nan_or_finite_rows(cam.project_camera(Xc))
        px = _random_pixels(rng, cam, n)
        b = cam.bearings(px)
        assert _nan_or_finite_rows(b)
        ok = np.isfinite(b).all(axis=1)
        np.testing.assert_allclose(np.linalg.norm(b[ok], axis=1), 1.0, rtol=1e-12)
        xy = cam.normalized(px)
        assert not np.isinf(xy[np.isfinite(px).all(axis=1)]).any()
        if not cam.intrinsics.is_fisheye:  # (a fisheye's rays past 90 degrees have none)
            assert np.isfinite(xy[ok]).all()
        origin, d = cam.rays(px)
        assert np.isfinite(origin).all() and _nan_or_finite_rows(d)
        inside = cam.in_image(px, margin=float(rng.uniform(0, 5)))
        assert inside.dtype == bool and not inside[~np.isfinite(px).all(axis=1)].any()
        # (NaN where a pinhole's sensor edge lies past the fold of its distortion.)
        fov = np.array(cam.fov_deg())
        assert not np.isinf(fov).any() and (fov[np.isfinite(fov)] > 0).all()
        if cam.intrinsics.is_fisheye or not cam.intrinsics.D.any():
            assert np.isfinite(fov).all()
        if not cam.intrinsics.is_fisheye:
            assert np.isfinite(cam.projection_matrix()).all()
        with pytest.raises(CameraError):
            cam.bearings(np.zeros((3, 3)))


# --------------------------------------------------------------------------- epipolar


@pytest.mark.parametrize("seed", [21, 22])
def test_epipolar_error_survives_random_rigs_and_pixels(seed, strict):
    rng = np.random.default_rng(seed)
    for _ in range(60):
        cams = _random_rig(rng, 2)
        na, nb = (int(rng.choice([0, 1, 7, 100])) for _ in range(2))
        uva = _random_pixels(rng, cams[0], na)
        uvb = _random_pixels(rng, cams[1], nb)
        try:
            err = epipolar_error(cams[0], uva, cams[1], uvb)
        except EpipolarError:
            assert np.array_equal(cams[0].center, cams[1].center)
            continue
        assert err.shape == (na, nb)
        assert (err[~np.isnan(err)] >= 0).all()
        # A pixel that undistorts has a finite error against every other that does.
        good_a = np.isfinite(cams[0].bearings(uva)).all(axis=1)
        good_b = np.isfinite(cams[1].bearings(uvb)).all(axis=1)
        if not (cams[0].intrinsics.is_fisheye or cams[1].intrinsics.is_fisheye):
            assert np.isfinite(fundamental_matrix(cams[0], cams[1])).all()
            good_a &= np.isfinite(cams[0].normalized(uva)).all(axis=1)
            good_b &= np.isfinite(cams[1].normalized(uvb)).all(axis=1)
        assert np.isfinite(err[np.ix_(good_a, good_b)]).all()


# --------------------------------------------------------------------------- triangulation


def _random_sightings(rng: np.random.Generator, cams: list[Camera]):
    """Sightings of random points (some behind cameras) plus garbage; (point, camera, uv, P)."""
    P = int(rng.choice([0, 1, 3, 20]))
    X = rng.normal([0, 0, 25], 30, (P, 3))
    point, camera, uv = [], [], []
    for p in range(P):
        k = int(rng.integers(1, len(cams) + 2))
        for c in rng.choice(len(cams), min(k, len(cams)), replace=False):
            px = cams[c].project(X[p : p + 1])[0]
            if not np.isfinite(px).all() or rng.random() < 0.2:
                px = _random_pixels(rng, cams[c], 1)[0]  # a false view
                if not np.isfinite(px).all():
                    px = np.array([10.0, 10.0])
            point.append(p)
            camera.append(int(c))
            uv.append(px + rng.normal(0, 0.5, 2))
            if rng.random() < 0.1:  # the same camera twice for one point
                point.append(p)
                camera.append(int(c))
                uv.append(px)
    uv = np.array(uv, float).reshape(-1, 2)
    return np.array(point, np.int64), np.array(camera, np.int64), uv, P


@pytest.mark.parametrize("seed", [31, 32, 33])
def test_triangulation_survives_random_rigs_and_sightings(seed, strict):
    rng = np.random.default_rng(seed)
    runs = 0
    for _ in range(40):
        cams = _random_rig(rng)
        point, camera, uv, P = _random_sightings(rng, cams)
        sigma = float(rng.choice([0.1, 1.0, 5.0]))
        robust = bool(rng.random() < 0.7)
        for solve in (triangulate, triangulate_rays):
            tri = solve(cams, point, camera, uv, n_points=P, sigma_px=sigma, robust=robust)
            runs += 1
            assert len(tri) == P
            ok = tri.status == OK
            assert np.isfinite(tri.points[ok]).all() and np.isnan(tri.points[~ok]).all()
            assert np.isfinite(tri.covariance[ok]).all() and np.isfinite(tri.rms[ok]).all()
            assert (tri.rms[ok] >= 0).all() and (tri.n_views[ok] >= 2).all()
            assert tri.residuals.shape == uv.shape and _nan_or_finite_rows(tri.residuals)
        X = triangulate_dlt(cams, point, camera, uv, n_points=P)
        assert X.shape == (P, 3) and _nan_or_finite_rows(X)
        # Non-finite pixels are refused with the documented error, not solved.
        if uv.shape[0]:
            bad = uv.copy()
            bad[int(rng.integers(0, uv.shape[0]))] = [np.nan, np.inf][int(rng.integers(0, 2))]
            for solve in (triangulate, triangulate_rays, triangulate_dlt):
                with pytest.raises(TriangulationError):
                    solve(cams, point, camera, bad, n_points=P)
    assert runs == 80


# --------------------------------------------------------------------------- association


def _random_detections(rng: np.random.Generator, cam: Camera, X: np.ndarray) -> Detections:
    kind = int(rng.integers(0, 6))
    if kind == 0:
        return Detections.empty()
    uv = cam.project(X)
    uv = uv[np.isfinite(uv).all(axis=1) & cam.in_image(uv)]
    uv = uv + rng.normal(0, 0.5, uv.shape)
    n_extra = {1: 1, 2: 0, 3: 5, 4: int(rng.integers(100, 300)), 5: 3}[kind]
    extra = _random_pixels(rng, cam, n_extra)
    if kind == 5 and uv.shape[0]:
        extra = np.repeat(uv[:1], 3, axis=0)  # duplicated detections
    uv = np.concatenate([uv, extra])
    n = uv.shape[0]
    return Detections(uv, rng.uniform(1, 50, n), rng.uniform(0, 1000, n))


def _random_stamps(rng: np.random.Generator, n: int) -> np.ndarray:
    dt = rng.choice([0.0, 1 / 30, 1 / 30, 1 / 30, -0.05, 0.5, 5.0], n)
    return np.cumsum(dt) + 100.0


@pytest.mark.parametrize("seed", [41, 42])
def test_associator_survives_random_rigs_and_detections(seed, strict):
    rng = np.random.default_rng(seed)
    for _ in range(25):
        cams = _random_rig(rng)
        X = rng.normal([0, 0, 25], 10, (int(rng.integers(0, 5)), 3))
        params = AssociationParams(
            epipolar_metric=str(rng.choice(["sphere", "image"])),
            seed_partners=int(rng.choice([0, 1, 3])),
            max_detections=int(rng.choice([1, 50, 400])),
            max_range=float(rng.choice([0.0, 100.0])),
        )
        assoc = Associator(cams, params)
        frames = {
            c.name: DetectionFrame(c.name, 1.0, _random_detections(rng, c, X))
            for c in cams
            if rng.random() < 0.9
        }
        preds = None if rng.random() < 0.5 else _random_points(rng, int(rng.integers(0, 4)))
        # (Every camera is known: not even the documented AssociationError may come out.)
        obs = assoc.associate(FrameSet(1.0, frames), preds, search=bool(rng.random() < 0.8))
        _check_observations(obs, cams)


def _check_observations(obs: Observations, cams: list[Camera]) -> None:
    assert np.isfinite(obs.uv).all()
    assert ((obs.camera >= 0) & (obs.camera < len(cams))).all()
    for g in np.unique(obs.group):
        cams_of_g = obs.camera[obs.group == g]
        assert np.unique(cams_of_g).size == cams_of_g.size  # one view per camera


@pytest.mark.parametrize("seed", [51, 52])
def test_association_stage_survives_random_frame_streams(seed, strict):
    rng = np.random.default_rng(seed)
    for _ in range(6):
        cams = _random_rig(rng, int(rng.integers(2, 6)))
        mode = str(rng.choice(["nearest", "interpolate"]))
        stage = AssociatorStage(
            Rig(cams), AssociationParams(framesets=FrameSetParams(mode=mode, tolerance=0.01))
        )
        stamps = _random_stamps(rng, 30)
        for k, t in enumerate(stamps):
            if rng.random() < 0.3:
                stage.set_predictions(t, _random_points(rng, 2), rng.normal(0, 5, (2, 3)))
            X = rng.normal([0, 0, 25], 10, (2, 3)) + 0.3 * k
            for c in cams:
                if rng.random() < 0.85:
                    jitter = float(rng.choice([0.0, 0.001, -0.002]))
                    frame = DetectionFrame(c.name, t + jitter, _random_detections(rng, c, X))
                    for obs in stage.push(frame):
                        _check_observations(obs, cams)
            if rng.random() < 0.05:
                with pytest.raises(AssociationError):
                    stage.push(DetectionFrame("nope", t, Detections.empty()))
            if rng.random() < 0.05:  # a corrupt stamp is refused, and changes nothing
                with pytest.raises(AssociationError, match="finite"):
                    stage.push(
                        DetectionFrame(
                            cams[0].name, float(rng.choice([np.nan, np.inf])), Detections.empty()
                        )
                    )
        for obs in stage.flush():
            _check_observations(obs, cams)


# --------------------------------------------------------------------------- tracking


def _random_covariances(rng: np.random.Generator, n: int) -> np.ndarray:
    A = rng.normal(0, float(rng.choice([1e-3, 0.05, 2.0])), (n, 3, 3))
    R = A @ A.transpose(0, 2, 1) + np.eye(3) * 1e-6
    for _ in range(int(rng.integers(0, 3)) if n else 0):
        i = int(rng.integers(0, n))
        kind = int(rng.integers(0, 4))
        if kind == 0:
            R[i] = 0.0  # a triangulation that claims no error
        elif kind == 1:
            R[i] = np.nan
        elif kind == 2:
            R[i] = np.diag([1e-12, 1.0, 1e6])  # badly conditioned
        else:
            R[i] = np.eye(3) * 1e20
    return R


def _check_tracks(ts, stamp) -> None:
    assert ts.stamp == stamp
    ids = [t.track_id for t in ts.tracks]
    assert len(set(ids)) == len(ids)
    for t in ts.tracks:
        assert np.isfinite(t.position).all() and np.isfinite(t.velocity).all()
        assert np.isfinite(t.covariance).all() and np.isfinite(t.sigma)


@pytest.mark.parametrize("seed", [61, 62, 63])
def test_tracker_survives_any_frame_sequence(seed, strict):
    rng = np.random.default_rng(seed)
    params = TrackingParams(
        metric=str(rng.choice(["mahalanobis", "euclidean"])),
        report_tentative=True,
        min_measurement_sigma=float(rng.choice([0.0, 0.002])),
    )
    tr = Tracker(params)
    truth = rng.normal([0, 0, 20], 10, (3, 3))
    vel = rng.normal(0, 5, (3, 3))
    last = None
    for t in _random_stamps(rng, 150):
        n_clutter = int(rng.choice([0, 0, 1, 10, 100]))
        pts = np.concatenate(
            [
                truth + vel * (t - 100.0) + rng.normal(0, 0.02, truth.shape),
                rng.normal([0, 0, 20], 30, (n_clutter, 3)),
            ]
        )
        if rng.random() < 0.2:
            pts = np.concatenate([pts, pts[:2]])  # duplicate points
        if rng.random() < 0.1:
            pts[int(rng.integers(0, len(pts)))] = np.nan
        if rng.random() < 0.05:
            pts = np.zeros((0, 3))
        R = _random_covariances(rng, len(pts))
        if rng.random() < 0.03:
            with pytest.raises(TrackingError, match="finite"):
                tr.step(float(rng.choice([np.nan, np.inf, -np.inf])), pts, R)
        if last is not None and t < last:
            with pytest.raises(TrackingError):
                tr.step(float(t), pts, R)
            continue
        ts = tr.step(float(t), pts, R)
        _check_tracks(ts, float(t))
        ids, pos = tr.predict(float(t) + 0.1)
        assert np.isfinite(pos).all() and ids.shape == (pos.shape[0],)
        last = t
    with pytest.raises(TrackingError):
        tr.step(float(last), np.zeros((2, 3)), np.zeros((3, 3, 3)))


@pytest.mark.parametrize("seed, method", [(71, "lm"), (72, "rays")])
def test_tracker_stage_survives_random_observations(seed, method, strict):
    rng = np.random.default_rng(seed)
    cams = _random_rig(rng, int(rng.integers(2, 7)))
    stage = TrackerStage(Rig(cams), {"triangulation": {"method": method}})
    X = rng.normal([0, 0, 25], 10, (2, 3))
    last = None
    for t in _random_stamps(rng, 40):
        point, camera, uv, _ = _random_sightings(rng, cams)
        group = point * int(rng.choice([1, 3])) + int(rng.choice([0, 5]))  # gapped ids too
        if rng.random() < 0.5:  # the real UAVs, seen by every camera
            uvx = np.concatenate([c.project(X) for c in cams])
            keep = np.isfinite(uvx).all(axis=1)
            group = np.concatenate([group, np.tile([100, 101], len(cams))[keep]])
            camera = np.concatenate([camera, np.repeat(np.arange(len(cams)), 2)[keep]])
            uv = np.concatenate([uv, uvx[keep]])
        obs = Observations(float(t), group, camera, uv)
        if len(obs) and rng.random() < 0.1:  # a corrupt message: refused, nothing changes
            bad_uv, bad_cam, bad_t = uv.copy(), camera.copy(), float(t)
            kind = int(rng.integers(0, 3))
            if kind == 0:
                bad_uv[int(rng.integers(0, len(obs)))] = np.nan
            elif kind == 1:
                bad_cam[int(rng.integers(0, len(obs)))] = len(cams)
            else:
                bad_t = float("nan")
            before = (stage.tracker.stamp, stage.framesets, stage.points, stage.rms_sum)
            last_tri = stage.last_triangulation
            with pytest.raises(TrackingError if kind == 2 else TriangulationError):
                stage.push(Observations(bad_t, group, bad_cam, bad_uv))
            assert (stage.tracker.stamp, stage.framesets, stage.points, stage.rms_sum) == before
            assert stage.last_triangulation is last_tri
        if last is not None and t < last:  # a stale stamp: refused, statistics unchanged
            before = (stage.framesets, stage.points, stage.rms_sum)
            with pytest.raises(TrackingError):
                stage.push(obs)
            assert (stage.framesets, stage.points, stage.rms_sum) == before
            continue
        _check_tracks(stage.push(obs), float(t))
        assert np.isfinite(stage.predict(float(t) + 0.05)).all()
        last = t
