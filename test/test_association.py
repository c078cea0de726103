"""Frame sets by stamp and multi-view association of detections."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from uav_camera_array.association import (
    AssociationError,
    AssociationParams,
    Associator,
    AssociatorStage,
    FrameSet,
    FrameSetBuilder,
    FrameSetParams,
    epipolar_cost_sphere,
    interpolate_frames,
)
from uav_camera_array.calibration.io import Rig
from uav_camera_array.epipolar import epipolar_error
from uav_camera_array.sim.detection_level import (
    DetectorModel,
    LinearTrajectory,
    crossing_circles,
    ring_rig,
    simulate_detections,
)
from uav_camera_array.types import DetectionFrame, Detections

SIGMA_PX = 0.5


def _frame(camera: str, stamp: float, uv=((100.0, 100.0),)) -> DetectionFrame:
    uv = np.asarray(uv, float).reshape(-1, 2)
    return DetectionFrame(camera, stamp, Detections(uv, np.ones(len(uv)), np.ones(len(uv))))


def _triggered_sets(sim) -> list[tuple[FrameSet, dict]]:
    """Frame sets of a simulation whose cameras are triggered together, with labels."""
    by: dict[float, dict] = {}
    labels: dict[float, dict] = {}
    for f, lab in zip(sim.frames, sim.labels):
        by.setdefault(f.stamp, {})[f.camera] = f
        labels.setdefault(f.stamp, {})[f.camera] = lab
    return [(FrameSet(t, by[t]), labels[t]) for t in sorted(by)]


def _group_labels(obs, names, labels) -> list[np.ndarray]:
    """The truth label of every detection in each group of ``obs``."""
    out = []
    for g in np.unique(obs.group):
        m = obs.group == g
        labs = []
        for cam, uv in zip(obs.camera[m], obs.uv[m]):
            frame_labels = labels[names[cam]]
            frame_uv = frame_uv_of[(names[cam], obs.stamp)]
            k = int(np.argmin(np.linalg.norm(frame_uv - uv, axis=1)))
            labs.append(frame_labels[k])
        out.append(np.array(labs))
    return out


frame_uv_of: dict = {}


# --------------------------------------------------------------------------- epipolar cost


def test_sphere_cost_agrees_with_the_epipolar_module_for_pinhole_cameras():
    cams = ring_rig(2, hfov_deg=40.0)
    rng = np.random.default_rng(0)
    X = rng.normal([0, 0, 25], 3.0, (20, 3))
    uva = cams[0].project(X) + rng.normal(0, 2.0, (20, 2))
    uvb = cams[1].project(X) + rng.normal(0, 2.0, (20, 2))
    ref = epipolar_error(cams[0], uva, cams[1], uvb)
    ra = cams[0].bearings(uva) @ cams[0].pose.rotation.T
    rb = cams[1].bearings(uvb) @ cams[1].pose.rotation.T
    got = epipolar_cost_sphere(
        cams[0].center, ra, cams[0].focal_px, cams[1].center, rb, cams[1].focal_px
    )
    # The sphere distance is the image-plane one shrunk by up to cos^2 of the
    # off-axis angle (20 deg at most here): never larger, at most 12 % smaller.
    assert np.all(got <= ref * 1.0001 + 1e-9)
    assert np.all(got >= ref * np.cos(np.radians(20.0)) ** 2 - 1e-9)


def test_sphere_cost_equals_the_epipolar_module_for_fisheye_cameras():
    cams = ring_rig(2, model="equidistant", hfov_deg=150.0, width=1280, height_px=1280)
    rng = np.random.default_rng(1)
    X = rng.normal([0, 0, 25], 5.0, (15, 3))
    uva = cams[0].project(X) + rng.normal(0, 1.0, (15, 2))
    uvb = cams[1].project(X) + rng.normal(0, 1.0, (15, 2))
    ra = cams[0].bearings(uva) @ cams[0].pose.rotation.T
    rb = cams[1].bearings(uvb) @ cams[1].pose.rotation.T
    got = epipolar_cost_sphere(
        cams[0].center, ra, cams[0].focal_px, cams[1].center, rb, cams[1].focal_px
    )
    np.testing.assert_allclose(
        got, epipolar_error(cams[0], uva, cams[1], uvb), rtol=1e-9, atol=1e-9
    )


# --------------------------------------------------------------------------- frame sets


def test_frames_are_paired_by_stamp_not_by_index():
    # cam0 at 30 fps, cam1 at 25 fps: by index they drift apart, by stamp they pair.
    b = FrameSetBuilder(["cam0", "cam1"], FrameSetParams(mode="nearest", tolerance=0.01))
    frames = [_frame("cam0", k / 30.0) for k in range(31)] + [
        _frame("cam1", 0.003 + k / 25.0) for k in range(26)
    ]
    sets = []
    for f in sorted(frames, key=lambda f: f.stamp):
        sets += b.push(f)
    sets += b.flush()
    assert len(sets) == 31  # one per reference (cam0) exposure
    paired = [fs for fs in sets if "cam1" in fs.frames]
    assert all(abs(fs.frames["cam1"].stamp - fs.stamp) <= 0.01 for fs in paired)
    # 25 fps against 30 fps: a cam1 frame is within 10 ms of a cam0 frame 5 times a second or so.
    used = [fs.frames["cam1"].stamp for fs in paired]
    assert len(used) == len(set(used))  # each frame joins one set


def test_interpolation_moves_detections_to_the_reference_exposure():
    a = _frame("cam1", 1.0, [(100.0, 200.0), (500.0, 500.0)])
    b = _frame("cam1", 1.04, [(110.0, 204.0), (900.0, 100.0)])
    got = interpolate_frames(a, b, 1.01, gate_px=25.0)
    assert got.stamp == 1.01
    # The pair within the gate is a tracklet, moved a quarter of the way.
    assert np.min(np.linalg.norm(got.uv - [102.5, 201.0], axis=1)) < 1e-9
    # Unpaired detections come from the frame closer in time.
    assert np.min(np.linalg.norm(got.uv - [500.0, 500.0], axis=1)) < 1e-9
    assert len(got) == 2


def test_a_silent_camera_does_not_stall_the_output():
    p = FrameSetParams(mode="nearest", tolerance=0.005, max_latency=0.1)
    b = FrameSetBuilder(["cam0", "cam1"], p)
    out = []
    for k in range(60):
        t = k / 30.0
        out += b.push(_frame("cam0", t))
        if t < 0.5:
            out += b.push(_frame("cam1", t + 0.001))
    # Every reference frame older than max_latency is out, cam1 or not.
    assert len(out) >= 60 - int(np.ceil(0.1 * 30)) - 1
    late = [fs for fs in out if fs.stamp > 0.6]
    assert late and all("cam1" not in fs.frames for fs in late)


def test_a_set_waits_for_a_live_camera_at_most_max_latency():
    b = FrameSetBuilder(
        ["cam0", "cam1"], FrameSetParams(mode="nearest", tolerance=0.005, max_latency=0.1)
    )
    b.push(_frame("cam1", 0.45))
    assert b.push(_frame("cam0", 0.5)) == []  # cam1 is live and may still send 0.5
    # 0.1 s later the set goes without it; cam1 is now silent, so 0.61 does not wait either.
    assert [fs.stamp for fs in b.push(_frame("cam0", 0.61))] == [0.5, 0.61]


def test_the_reference_camera_is_replaced_when_it_goes_silent():
    b = FrameSetBuilder(
        ["cam0", "cam1"], FrameSetParams(mode="nearest", tolerance=0.005, max_latency=0.1)
    )
    out = []
    for k in range(90):
        t = k / 30.0
        if t < 1.0:
            out += b.push(_frame("cam0", t))
        out += b.push(_frame("cam1", t + 0.002))
    out += b.flush()
    stamps = [fs.stamp for fs in out]
    assert stamps == sorted(stamps)
    assert max(stamps) > 2.9  # cam1's exposures carry on after cam0 stopped
    assert any(set(fs.frames) == {"cam1"} and fs.stamp > 1.2 for fs in out)


def test_frames_of_unknown_cameras_are_refused():
    b = FrameSetBuilder(["cam0"])
    with pytest.raises(AssociationError, match="unknown camera 'cam7'"):
        b.push(_frame("cam7", 0.0))


def test_a_frame_behind_what_was_emitted_is_counted_late():
    b = FrameSetBuilder(["cam0", "cam1"], FrameSetParams(mode="nearest", max_latency=0.05))
    for k in range(10):
        b.push(_frame("cam0", k * 0.1))
    b.push(_frame("cam1", 0.0))
    assert b.late == 1


# --------------------------------------------------------------------------- association


@pytest.fixture(scope="module")
def cluttered():
    """4 cameras, 5 crossing UAVs, 5 % misses, 20 false detections per camera and frame."""
    cams = ring_rig(4)
    sim = simulate_detections(
        cams, crossing_circles(5), 2.0, DetectorModel(SIGMA_PX, 0.05, 20.0), seed=11
    )
    for f in sim.frames:
        frame_uv_of[(f.camera, f.stamp)] = f.uv
    return cams, sim


def test_groups_in_heavy_clutter_hold_one_uav_each_and_find_nearly_all(cluttered):
    cams, sim = cluttered
    names = [c.name for c in cams]
    assoc = Associator(cams, AssociationParams())
    pure = total = found = 0
    visible = 0
    for fs, labels in _triggered_sets(sim):
        obs = assoc.associate(fs)
        for labs in _group_labels(obs, names, labels):
            total += 1
            pure += int(np.all(labs == labs[0]) and labs[0] > 0)
        found += len(
            {
                int(np.bincount(np.maximum(lab, 0)).argmax())
                for lab in _group_labels(obs, names, labels)
            }
        )
        seen = np.concatenate([lab[lab > 0] for lab in labels.values()])
        visible += int(sum(np.sum(seen == u) >= 3 for u in range(1, 6)))
    # A mixed group needs a UAV missed in one view while another's image lies within
    # the 3 px gate there (near the crossings): rare, but not impossible.
    assert pure >= 0.99 * total
    assert found >= 0.97 * visible  # nearly every UAV seen by 3 cameras is grouped


def test_a_detection_belongs_to_at_most_one_group(cluttered):
    cams, sim = cluttered
    assoc = Associator(cams, AssociationParams())
    for fs, _ in _triggered_sets(sim)[:20]:
        obs = assoc.associate(fs)
        keys = [(int(c), float(u), float(v)) for c, (u, v) in zip(obs.camera, obs.uv)]
        assert len(keys) == len(set(keys))


def test_the_third_view_resolves_a_two_camera_ghost():
    # Two UAVs placed so that, in cameras 0 and 1, each lies on the other's epipolar
    # plane: the pair alone admits the crossed (ghost) matching as well.
    cams = ring_rig(3, radius=40.0)
    c0, c1 = cams[0].center, cams[1].center
    A = np.array([0.0, 0.0, 25.0])
    n = np.cross(c1 - c0, A - c0)
    along = np.cross(n, c1 - c0)
    B = A + 4.0 * along / np.linalg.norm(along)  # in the same epipolar plane of cams 0, 1
    X = np.stack([A, B])
    frames = {
        c.name: DetectionFrame(c.name, 0.0, Detections(c.project(X), np.ones(2), np.ones(2)))
        for c in cams
    }
    obs = Associator(cams).associate(FrameSet(0.0, frames))
    assert obs.n_groups == 2
    for g in range(2):
        m = obs.group == g
        pts = [
            np.argmin(np.linalg.norm(cams[c].project(X) - uv, axis=1))
            for c, uv in zip(obs.camera[m], obs.uv[m])
        ]
        assert len(set(pts)) == 1 and m.sum() == 3


def test_with_two_cameras_the_tracks_predictions_pick_the_real_pairing():
    cams = ring_rig(2, radius=40.0)
    c0, c1 = cams[0].center, cams[1].center
    A = np.array([0.0, 0.0, 25.0])
    n = np.cross(c1 - c0, A - c0)
    along = np.cross(n, c1 - c0)
    B = A + 4.0 * along / np.linalg.norm(along)
    X = np.stack([A, B])
    frames = {
        c.name: DetectionFrame(c.name, 0.0, Detections(c.project(X), np.ones(2), np.ones(2)))
        for c in cams
    }
    obs = Associator(cams).associate(FrameSet(0.0, frames), predictions=X + 0.05)
    assert obs.n_groups == 2
    for g in range(2):
        m = obs.group == g
        pts = [
            np.argmin(np.linalg.norm(cams[c].project(X) - uv, axis=1))
            for c, uv in zip(obs.camera[m], obs.uv[m])
        ]
        assert len(set(pts)) == 1


def test_two_uavs_merged_into_one_blob_in_one_camera_both_keep_a_group():
    cams = ring_rig(4)
    X = np.array([[0.0, 0.0, 25.0], [0.0, 0.0, 28.0]])
    frames = {}
    for c in cams:
        uv = c.project(X)
        if c.name == "cam0":
            uv = uv.mean(axis=0, keepdims=True)  # one merged detection
        frames[c.name] = DetectionFrame(
            c.name, 0.0, Detections(uv, np.ones(len(uv)), np.ones(len(uv)))
        )
    cam0_uv = frames["cam0"].uv
    # cam0's blob is off both true projections by ~half their separation; give it a chance.
    params = AssociationParams(
        reprojection_gate_px=float(np.linalg.norm(cams[0].project(X)[0] - cam0_uv[0])) + 1.0
    )
    obs = Associator(cams, params).associate(FrameSet(0.0, frames))
    assert obs.n_groups == 2
    assert np.sum(obs.camera == 0) <= 1  # the blob serves one of them


def test_the_stage_streams_observations_with_rig_camera_indices():
    cams = ring_rig(3)
    traj = [LinearTrajectory((0.0, 0.0, 25.0), (5.0, 0.0, 0.0))]
    sim = simulate_detections(cams, traj, 1.0, DetectorModel(0.3, 0.0, 0.0), seed=2)
    stage = AssociatorStage(Rig(cams), {"framesets": {"mode": "nearest"}})
    out = []
    for f in sim.frames:
        out += stage.push(f)
    out += stage.flush()
    assert len(out) == 30
    assert all(o.n_groups == 1 and sorted(o.camera.tolist()) == [0, 1, 2] for o in out)


def test_stage_parameters_are_validated():
    from uav_camera_array.config import ConfigError

    with pytest.raises(ConfigError, match="epipolar_gate_px"):
        AssociatorStage(Rig(ring_rig(2)), {"epipolar_gate_px": -1.0})
    with pytest.raises(AssociationError, match="reference_camera"):
        AssociatorStage(Rig(ring_rig(2)), {"framesets": {"reference_camera": "camX"}})


def test_a_uav_seen_only_by_two_cameras_that_do_not_seed_together_is_still_grouped():
    # On an 8-camera ring with one seeding partner each (the opposite camera),
    # neighbours 0 and 1 never seed together; alone in a frame set they must.
    cams = ring_rig(8)
    X = np.array([[0.0, 0.0, 25.0]])
    frames = {
        c.name: DetectionFrame(c.name, 0.0, Detections(c.project(X), np.ones(1), np.ones(1)))
        for c in cams[:2]
    }
    obs = Associator(cams, AssociationParams(seed_partners=1, min_views=2)).associate(
        FrameSet(0.0, frames)
    )
    assert obs.n_groups == 1 and sorted(obs.camera.tolist()) == [0, 1]


def test_the_shipped_parameter_file_builds_the_stage(repo_root):
    from uav_camera_array.config import load_parameter_files

    params = load_parameter_files([repo_root / "config" / "associator.yaml"])["associator"]
    assert AssociatorStage(Rig(ring_rig(3)), params).params == AssociationParams()


def test_published_predictions_are_moved_to_the_frame_set_stamp_along_their_velocity():
    stage = AssociatorStage(Rig(ring_rig(2)))
    stage.set_predictions(1.0, np.array([[0.0, 0.0, 25.0]]), np.array([[10.0, 0.0, 0.0]]))
    np.testing.assert_allclose(stage.predictions(1.1), [[1.0, 0.0, 25.0]])
    assert stage.predictions(1.0 + stage.params.prediction_max_age + 0.01) is None


def test_the_image_plane_metric_finds_the_same_groups(cluttered):
    cams, sim = cluttered
    sphere = Associator(cams, AssociationParams())
    image = Associator(cams, AssociationParams(epipolar_metric="image"))
    for fs, _ in _triggered_sets(sim)[:10]:
        a, b = sphere.associate(fs), image.associate(fs)
        assert a.n_groups == b.n_groups
        np.testing.assert_array_equal(np.sort(a.uv, axis=0), np.sort(b.uv, axis=0))


# --------------------------------------------------------------------------- internals


def _one_view(cluttered):
    """An associator and the padded views of one cluttered frame set (cameras of unequal counts)."""
    cams, sim = cluttered
    assoc = Associator(cams, AssociationParams())
    fs, _ = _triggered_sets(sim)[3]
    v = assoc._rays(fs)
    assert len(set(v.count.tolist())) > 1  # padding is exercised
    return assoc, v


def test_reprojection_search_agrees_with_the_pixel_error_it_stands_for(cluttered):
    assoc, v = _one_view(cluttered)
    rng = np.random.default_rng(3)
    # Points on rays of camera 0's detections (seen there exactly, maybe elsewhere),
    # random points, one behind every camera and one NaN.
    on_ray = v.centers[0] + v.rays[0, : v.count[0]] * rng.uniform(10, 80, (v.count[0], 1))
    X = np.concatenate(
        [on_ray, rng.normal([0, 0, 25], 15, (200, 3)), [[0.0, 0.0, -500.0], [np.nan] * 3]]
    )
    got = assoc._search(v, X)
    gate = assoc.params.reprojection_gate_px
    for s in range(v.n):
        R = v.rays[s, : v.count[s]]
        V = X - v.centers[s]
        cos = (V @ R.T) / np.linalg.norm(V, axis=1)[:, None]
        err = v.focal[s] * np.sqrt(np.maximum(1.0 - cos**2, 0.0))
        err[~(cos > 0)] = np.inf
        best = np.argmin(err, axis=1)
        expect = np.where(err[np.arange(len(X)), best] <= gate, best, -1)
        np.testing.assert_array_equal(got[:, s], expect)
    assert np.all(got[: v.count[0], 0] == np.arange(v.count[0]))
    assert np.all(got[-2:] == -1)


def test_ray_intersection_solve_agrees_with_least_squares(cluttered):
    assoc, v = _one_view(cluttered)
    rng = np.random.default_rng(4)
    views = np.where(rng.random((40, v.n)) < 0.7, rng.integers(0, v.count.min(), (40, v.n)), -1)
    views[0] = -1
    views[0, 1] = 0  # a single ray fixes no point
    X, good, D, k = assoc._solve(v, views)
    for row, x, g, kk in zip(views, X, good, k):
        s = np.flatnonzero(row >= 0)
        assert kk == s.size
        if s.size < 2:
            assert not g and np.isnan(x).all()
            continue
        d = v.rays[s, row[s]]
        P = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        ref = np.linalg.solve(P.sum(axis=0), np.einsum("nij,nj->i", P, v.centers[s]))
        assert g
        np.testing.assert_allclose(x, ref, rtol=1e-9, atol=1e-9)
    np.testing.assert_array_equal(D[views < 0], 0.0)


def test_distinct_rows_are_those_of_np_unique():
    from uav_camera_array.association import _unique_rows

    rng = np.random.default_rng(5)
    for width, hi in [(8, 60), (40, 400)]:  # as int keys, and as row bytes (too wide for int64)
        a = rng.integers(-1, hi, (50, width))
        a[10:30] = a[3]
        a[40:] = a[5]
        first = _unique_rows(a, index=True)
        _, ref = np.unique(a, axis=0, return_index=True)
        np.testing.assert_array_equal(np.sort(first), np.sort(ref))
        assert {tuple(r) for r in _unique_rows(a).tolist()} == {tuple(r) for r in a.tolist()}


def test_pixels_that_do_not_undistort_are_left_out(cluttered):
    cams, sim = cluttered
    names = [c.name for c in cams]
    assoc = Associator(cams, AssociationParams())
    for fs, _ in _triggered_sets(sim)[:5]:
        # NaN pixels (no bearing) among cam1's detections, and a camera with nothing else.
        frames = dict(fs.frames)
        f1 = frames[names[1]]
        uv = np.insert(f1.uv, [0, 3, len(f1.uv)], np.nan, axis=0)
        frames[names[1]] = DetectionFrame(
            f1.camera, f1.stamp, Detections(uv, np.ones(len(uv)), np.ones(len(uv)))
        )
        ref = assoc.associate(
            FrameSet(fs.stamp, {k: f for k, f in frames.items() if k != names[3]})
        )
        frames[names[3]] = _frame(names[3], fs.stamp, [(np.nan, np.nan)] * 2)
        got = assoc.associate(FrameSet(fs.stamp, frames))
        assert ref.n_groups > 0
        np.testing.assert_array_equal(got.group, ref.group)
        np.testing.assert_array_equal(got.camera, ref.camera)
        np.testing.assert_array_equal(got.uv, ref.uv)
        assert not np.isnan(got.uv).any()


def test_pair_seeds_are_the_per_pair_gated_hungarian_matches(cluttered):
    """The batched pair stage (float32 pre-filter, exact costs, one block-diagonal
    assignment) against eq. 5 / eq. 6 pair by pair in float64."""
    from scipy.optimize import linear_sum_assignment

    assoc, v = _one_view(cluttered)
    p = assoc.params
    seeds, X = assoc._pair_seeds(v)
    ia, ib = assoc._pairs(v.cams)[:2]
    expect = set()
    for a, b in zip(ia.tolist(), ib.tolist()):
        ra, rb = v.rays[a, : v.count[a]], v.rays[b, : v.count[b]]
        t = v.centers[b] - v.centers[a]
        na, nb = np.cross(t, ra), np.cross(t, rb)
        triple = np.abs(na @ rb.T)
        cost = triple * (
            v.focal[b] / np.linalg.norm(na, axis=1)[:, None]
            + v.focal[a] / np.linalg.norm(nb, axis=1)[None, :]
        )
        # In front of both cameras, with parallax.
        cos = ra @ rb.T
        w0 = v.centers[a] - v.centers[b]
        d, e = (ra @ w0)[:, None], (rb @ w0)[None, :]
        den = np.maximum(1 - cos**2, 1e-12)
        lam_a, lam_b = (cos * e - d) / den, (e - cos * d) / den
        ok = (cost <= p.epipolar_gate_px) & (lam_a > p.min_range) & (lam_b > p.min_range)
        ok &= np.abs(cos) < np.cos(np.radians(p.min_parallax_deg))
        big = p.epipolar_gate_px * 1e3 + 1
        r, c = linear_sum_assignment(np.where(ok, cost, big))
        expect |= {(a, i, b, j) for i, j in zip(r.tolist(), c.tolist()) if ok[i, j]}
    assert len(expect) > 20
    assert {tuple(s) for s in seeds.tolist()} == expect
    # Each seed point is the midpoint of its rays' closest approach.
    for (a, i, b, j), x in zip(seeds.tolist(), X):
        for s, k in ((a, i), (b, j)):
            off = x - v.centers[s]
            assert np.linalg.norm(off - (off @ v.rays[s, k]) * v.rays[s, k]) < 0.5


def test_grown_groups_carry_their_least_squares_point_and_rms_error(cluttered):
    """Whether the second look changes the views (a new solve) or not (the first
    solve and the search's dot products reused), the point is the least-squares
    intersection of the views and the rms their reprojection error."""
    cams, sim = cluttered
    assoc = Associator(cams, AssociationParams())
    rng = np.random.default_rng(7)
    for fs, _ in _triggered_sets(sim)[:12]:
        v = assoc._rays(fs)
        seeds, X = assoc._pair_seeds(v)
        preds = X[rng.choice(len(X), 3)] + rng.normal(0, 0.2, (3, 3))
        views, P, rms, k = assoc._grow(v, np.concatenate([X, preds]), seeds, preds)
        ref, good, _, kk = assoc._solve(v, views)
        np.testing.assert_array_equal(k, kk)
        np.testing.assert_allclose(P[good], ref[good], rtol=1e-12, atol=1e-9)
        for row, x, e in zip(views, P, rms):
            s = np.flatnonzero(row >= 0)
            off = x - v.centers[s]
            cos = np.einsum("nk,nk->n", off, v.rays[s, row[s]]) / np.linalg.norm(off, axis=1)
            err = v.focal[s] * np.sqrt(1.0 - cos**2)
            assert e == pytest.approx(np.sqrt(np.mean(err**2)), rel=1e-6, abs=1e-9)


# --------------------------------------------------------------------------- bad input


def test_a_frame_with_a_non_finite_stamp_is_refused_and_changes_nothing():
    b = FrameSetBuilder(["a", "b"], FrameSetParams(mode="nearest"))
    b.push(_frame("a", 0.0))
    for stamp in (float("nan"), float("inf")):
        with pytest.raises(AssociationError, match="camera 'b': stamp .* not a finite time"):
            b.push(_frame("b", stamp))
    # (A NaN frame was buffered and never pruned: every later frame piled up behind it.)
    out = b.push(_frame("b", 0.001)) + b.flush()
    assert [len(fs) for fs in out] == [2] and b.late == 0


def test_interpolating_frames_with_non_finite_pixels_gives_no_warning():
    a = _frame("a", 0.0, ((np.inf, 1.0), (10.0, 10.0)))
    b = _frame("a", 0.1, ((np.inf, 1.0), (1e300, -1e300), (12.0, 10.0)))  # inf - inf
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        f = interpolate_frames(a, b, 0.05, 25.0)
    assert np.isfinite(f.uv).all(axis=1).sum() == 2  # the pair (11, 10) and the huge one
    assert [11.0, 10.0] in f.uv.tolist()


def test_image_metric_skips_cameras_that_share_an_optical_centre():
    cams = ring_rig(3, hfov_deg=40.0)
    twin = cams[0].with_pose(cams[0].pose)  # a second head on the first camera's mast
    from dataclasses import replace

    cams.append(replace(twin, name="twin"))
    X = np.array([[1.0, 2.0, 25.0]])
    frames = {c.name: _frame(c.name, 0.0, c.project(X)) for c in cams}
    for metric in ("sphere", "image"):
        assoc = Associator(cams, AssociationParams(epipolar_metric=metric))
        # (The image metric formerly raised EpipolarError for the pair, every frame set.)
        obs = assoc.associate(FrameSet(0.0, frames))
        assert obs.n_groups == 1 and len(obs) == 4
