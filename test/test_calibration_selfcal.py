"""Self-calibration from a UAV flight (fisheye anti-UAV paper 3.1): poses, clocks, exclusions."""

from __future__ import annotations

import math

import numpy as np
import pytest

from uav_camera_array.calibration.selfcal import (
    BaselineScale,
    CameraReport,
    SelfCalError,
    SelfCalParams,
    SelfCalResult,
    SurveyScale,
    judge,
    link_tracks,
    self_calibrate,
    similarity,
    time_shift_symmetry,
)
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.sim.detection_level import (
    CameraTiming,
    CircleTrajectory,
    DetectorModel,
    LinearTrajectory,
    simulate_detections,
)
from uav_camera_array.types import DetectionFrame, Detections

SIGMA_PX = 1.0
SPREAD_M = 80.0


def small_rig() -> list[Camera]:
    """Three narrow-ish pinhole cameras around the flight area and one upward fisheye."""
    f = 0.5 * 1280 / math.tan(math.radians(100.0) / 2)
    pin = [
        Camera(f"cam{k}", Intrinsics.create(1280, 960, f, D=[-0.05, 0.01, 0, 0, 0], name=f"cam{k}"),
               Pose.look_at((40.0 * math.cos(a), 40.0 * math.sin(a), 1.0 + 0.7 * k), (0.0, 0.0, 35.0)))
        for k, a in enumerate(np.radians([0.0, 120.0, 240.0]))
    ]  # fmt: skip
    fish = Intrinsics.create(
        1024, 1024, 300.0, model="equidistant", D=[0.01, -0.003, 0, 0], name="sky"
    )
    pin.append(Camera("sky", fish, Pose.look_at((5.0, -8.0, 0.5), (5.0, -7.99, 60.0))))
    return pin


CLOCKS = {  # (offset s, rate) of each camera against true time
    "cam0": (0.0, 0.0),
    "cam1": (0.31, 6e-4),
    "cam2": (-0.22, -8e-4),
    "sky": (0.45, 3e-4),
}


def fly(
    cams,
    duration=24.0,
    trajectory=None,
    outliers=0.1,
    seed=0,
    clocks=CLOCKS,
):
    """Detections of ``cams`` watching a climbing circle, with clock offsets/rates applied
    to the stamps and ``outliers`` of the sightings replaced by random pixels."""
    rng = np.random.default_rng(seed)
    traj = trajectory or CircleTrajectory((0.0, 0.0, 35.0), 25.0, 0.45, bob=8.0, bob_omega=0.7)
    fps = {"cam0": 30.0, "cam1": 25.0, "cam2": 40.0, "sky": 50.0}
    timing = [
        CameraTiming(rate_hz=fps.get(c.name, 30.0), offset=0.01 * k) for k, c in enumerate(cams)
    ]
    sim = simulate_detections(
        cams, [traj], duration, DetectorModel(sigma_px=SIGMA_PX, p_miss=0.05, false_per_frame=0.3),
        timing, seed=seed,
    )  # fmt: skip
    frames = []
    for fr in sim.frames:
        off, rate = clocks.get(fr.camera, (0.0, 0.0))
        uv = fr.uv.copy()
        bad = rng.random(len(uv)) < outliers
        uv[bad] = rng.uniform([0, 0], [1000, 900], (int(bad.sum()), 2))
        # camera clock: t_true = (1 + rate) t_local + offset
        local = (fr.stamp - off) / (1.0 + rate)
        frames.append(
            DetectionFrame(
                fr.camera, local, Detections(uv, fr.detections.area, fr.detections.intensity)
            )
        )
    frames.sort(key=lambda f: (f.stamp, f.camera))
    return frames


def survey(cams):
    return SurveyScale({c.name: c.center for c in cams})


def intr(cams):
    return {c.name: c.intrinsics for c in cams}


@pytest.fixture(scope="module")
def rig_and_result():
    cams = small_rig()
    res = self_calibrate(fly(cams), intr(cams), survey(cams))
    return cams, res


def test_camera_centres_agree_with_the_survey_to_a_thousandth_of_the_array(rig_and_result):
    cams, res = rig_and_result
    assert set(res.cameras) == {c.name for c in cams} and not res.excluded
    truth = np.array([c.center for c in cams])
    est = np.array([res.cameras[c.name].center for c in cams])
    # the target: 0.1 % of the array's size after the similarity fix
    assert np.max(np.linalg.norm(est - truth, axis=1)) < 1e-3 * SPREAD_M * 1.5


def test_orientations_agree_within_a_pixel_of_angle(rig_and_result):
    cams, res = rig_and_result
    for c in cams:
        R = res.cameras[c.name].pose.rotation
        angle = math.acos(min(1.0, (np.trace(R.T @ c.pose.rotation) - 1) / 2))
        assert angle < 1.0 / c.focal_px, c.name  # observed: a third of that


def test_clock_offsets_and_rates_are_recovered_relative_to_the_reference(rig_and_result):
    cams, res = rig_and_result
    ref_off, ref_rate = CLOCKS[res.reference]
    for name, rep in res.reports.items():
        off, rate = CLOCKS[name]
        # relative clock (reference reading of a camera's stamp): see the module docstring.
        # 5 ms is the time the UAV (11 m/s) needs to cross a pixel at 40 m; a rate error
        # of 2.5e-4 drifts that much over the 24 s flight
        assert rep.offset == pytest.approx((off - ref_off) / (1 + ref_rate), abs=5e-3), name
        assert rep.rate == pytest.approx((rate - ref_rate) / (1 + ref_rate), abs=2.5e-4), name


def test_residuals_match_the_injected_pixel_noise(rig_and_result):
    _, res = rig_and_result
    for name, rep in res.reports.items():
        # 2D rms of unit-sigma pixel noise is sqrt(2); the fit absorbs a little of it
        assert 0.8 * SIGMA_PX < rep.rms_px < 1.3 * math.sqrt(2) * SIGMA_PX, name
        assert rep.n_inliers > 0.7 * rep.n_sightings, name


def test_baseline_fixes_the_scale_and_a_z_up_frame_at_the_first_camera():
    cams = small_rig()
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    res = self_calibrate(fly(cams), intr(cams), BaselineScale("cam0", "cam1", d))
    c = {n: cam.center for n, cam in res.cameras.items()}
    assert np.allclose(c["cam0"], 0.0, atol=1e-9)
    assert np.linalg.norm(c["cam1"] - c["cam0"]) == pytest.approx(d, rel=1e-4)
    truth = np.array([cam.center for cam in cams])
    est = np.array([c[cam.name] for cam in cams])
    s, Q, _ = similarity(est, truth)
    assert s == pytest.approx(1.0, abs=2e-3)
    # the world z is the normal of the cameras' plane: the rig's heights tilt it by atan(dz/r)
    tilt = math.degrees(math.acos(abs(Q[2, 2])))
    assert tilt < 5.0
    assert np.mean(res.trajectory[:, 2]) > 0  # the flight is above the ground plane


def test_a_camera_whose_stamps_fit_no_clock_is_excluded_and_named():
    cams = small_rig()
    frames = fly(cams, duration=12.0)
    rng = np.random.default_rng(5)
    # cam2's stamps scrambled: every frame carries some other frame's time
    own = [f for f in frames if f.camera == "cam2"]
    stamps = np.sort(rng.permutation([f.stamp for f in own]))
    shuffled = rng.permutation(len(own))
    scrambled = [
        DetectionFrame("cam2", float(stamps[i]), own[j].detections) for i, j in enumerate(shuffled)
    ]
    frames = [f for f in frames if f.camera != "cam2"] + scrambled
    frames.sort(key=lambda f: f.stamp)
    res = self_calibrate(frames, intr(cams), survey([c for c in cams if c.name != "cam2"]))
    assert "cam2" in res.excluded and "cam2" not in res.cameras
    truth = {c.name: c.center for c in cams}
    for name, cam in res.cameras.items():
        # not wrecked: the 12 s flight's own accuracy (~0.15 m), not metres
        assert np.linalg.norm(cam.center - truth[name]) < 0.4, name


def test_a_camera_without_intrinsics_is_named_and_the_others_placed():
    cams = small_rig()
    given = {c.name: c.intrinsics for c in cams if c.name != "sky"}
    res = self_calibrate(fly(cams, duration=12.0), given, survey(cams))
    assert res.excluded["sky"] == "sky: no intrinsics"
    assert set(res.cameras) == {"cam0", "cam1", "cam2"}


def test_a_camera_that_saw_too_little_of_the_flight_is_named():
    cams = small_rig()
    frames = [f for f in fly(cams, duration=12.0) if f.camera != "sky" or f.stamp < 0.3]
    res = self_calibrate(frames, intr(cams), survey(cams[:3]))
    assert "sky" in res.excluded and "sky" not in res.cameras
    assert "need" in res.excluded["sky"]


def test_a_straight_flight_is_refused_as_degenerate_naming_what_was_measured():
    cams = small_rig()
    line = LinearTrajectory((-30.0, -10.0, 30.0), (6.0, 2.0, 0.5))
    with pytest.raises(
        SelfCalError,
        match=r"degenerate flight: \d+ of \d+ \w+ sightings pair up with \w+, "
        r"spanning \d+\.\d+ % out of one plane through \w+ \(need 1 %\)",
    ):
        self_calibrate(
            fly(cams, duration=10.0, trajectory=line, outliers=0.0), intr(cams), survey(cams)
        )


def test_refining_intrinsics_recovers_a_mis_stated_focal_length():
    cams = small_rig()
    given = dict(intr(cams))
    wrong = cams[1].intrinsics
    K = wrong.K.copy()
    K[0, 0] *= 1.02
    K[1, 1] *= 1.02
    given["cam1"] = Intrinsics(wrong.width, wrong.height, K, wrong.model, wrong.D, wrong.name)
    res = self_calibrate(fly(cams), given, survey(cams), SelfCalParams(refine_intrinsics=True))
    # a 2 % error shrinks below 1 % (the flight constrains focal lengths weakly; the
    # 3 % prior keeps the others where they were given)
    assert res.cameras["cam1"].intrinsics.fx == pytest.approx(cams[1].intrinsics.fx, rel=1e-2)
    assert res.cameras["cam0"].intrinsics.fx == pytest.approx(cams[0].intrinsics.fx, rel=1e-2)


def test_tracks_link_a_moving_spot_through_clutter_and_drop_the_clutter():
    cam = small_rig()[0]
    rng = np.random.default_rng(2)
    frames = []
    for k in range(60):
        t = k / 30.0
        spot = np.array([[300.0 + 200.0 * t, 400.0 + 50.0 * t]])
        clutter = rng.uniform([0, 0], [1280, 960], (3, 2))
        uv = np.vstack([spot, clutter])
        frames.append(DetectionFrame("cam0", t, Detections(uv, np.ones(4), np.ones(4))))
    tr = link_tracks("cam0", cam.intrinsics, frames, 0.0, SelfCalParams())
    assert tr.n_tracks == 1 and len(tr) == 60
    assert np.allclose(tr.uv[:, 0], 300.0 + 200.0 * tr.t)


def test_two_uavs_with_ghost_pairings_calibrate_the_array():
    cams = small_rig()
    rng = np.random.default_rng(0)
    a = CircleTrajectory((0.0, 0.0, 35.0), 25.0, 0.45, bob=8.0, bob_omega=0.7)
    b = CircleTrajectory((5.0, 5.0, 45.0), 18.0, -0.5, phase=1.0, bob=5.0, bob_omega=0.5)
    fps = {"cam0": 30.0, "cam1": 25.0, "cam2": 40.0, "sky": 50.0}
    timing = [CameraTiming(rate_hz=fps[c.name], offset=0.01 * k) for k, c in enumerate(cams)]
    det = DetectorModel(sigma_px=SIGMA_PX, p_miss=0.05, false_per_frame=0.3)
    sim = simulate_detections(cams, [a, b], 12.0, det, timing, seed=0)
    frames = []
    for fr in sim.frames:
        off, rate = CLOCKS[fr.camera]
        uv = fr.uv.copy()
        bad = rng.random(len(uv)) < 0.1
        uv[bad] = rng.uniform([0, 0], [1000, 900], (int(bad.sum()), 2))
        frames.append(DetectionFrame(fr.camera, (fr.stamp - off) / (1 + rate), Detections(uv, fr.detections.area, fr.detections.intensity)))  # fmt: skip
    res = self_calibrate(frames, intr(cams), survey(cams))
    assert not res.excluded and res.stats["n_segments"] >= 2
    for c in cams:
        assert np.linalg.norm(res.cameras[c.name].center - c.center) < 1e-3 * SPREAD_M, c.name


def test_a_survey_of_fewer_than_three_flying_cameras_is_refused_up_front():
    cams = small_rig()
    frames = fly(cams, duration=3.0)
    with pytest.raises(SelfCalError, match="--survey: 2 of the surveyed cameras"):
        self_calibrate(frames, intr(cams), survey(cams[:2]))


def runway_rig() -> list[Camera]:
    """The bundled sample's array: two cameras 24 m apart looking the same way along the
    approach (a near-parallel baseline: the epipolar constraint pins mostly one image
    direction), and a third one off to the side."""

    def cam(name, pos, look, fov):
        f = 320.0 / math.tan(math.radians(fov) / 2)
        return Camera(name, Intrinsics.create(640, 512, f, D=[-0.07, 0.015, 0, 0, 0], name=name),
                      Pose.look_at(pos, look))  # fmt: skip

    return [
        cam("cam0", (-12.0, 90.0, 1.5), (0.0, -200.0, 35.0), 50.0),
        cam("cam1", (12.0, 90.0, 1.5), (0.0, -200.0, 35.0), 50.0),
        cam("cam2", (-35.0, 40.0, 3.0), (0.0, -200.0, 40.0), 55.0),
    ]


def test_with_two_uavs_in_view_each_cameras_tracks_pair_up_by_uav_not_as_ghosts():
    from uav_camera_array.calibration.selfcal import _corresponding_fit

    cams = runway_rig()[:2]
    landing = LinearTrajectory((0.0, -330.0, 31.5), (0.0, 18.0, -18.0 * math.tan(math.radians(6))))
    circling = CircleTrajectory((10.0, -170.0, 55.0), 50.0, -13.0 / 50.0, phase=math.pi / 2)
    timing = [CameraTiming(20.0, 0.0), CameraTiming(20.0, 0.013)]
    det = DetectorModel(sigma_px=0.1, p_miss=0.01, false_per_frame=0.05)
    sim = simulate_detections(cams, [landing, circling], 20.0, det, timing, seed=1)
    params = SelfCalParams()
    tracks = {}
    uav = {}  # camera -> truth id of each 2D track
    for c in cams:
        frames = [f for f in sim.frames if f.camera == c.name]
        tr = link_tracks(c.name, c.intrinsics, frames, 0.0, params)
        truth = {
            (round(f.stamp, 6), round(float(u), 4), round(float(v), 4)): int(lab)
            for f, labs in zip(sim.frames, sim.labels) if f.camera == c.name
            for (u, v), lab in zip(f.uv, labs)
        }  # fmt: skip
        lab = np.array(
            [truth[(round(t, 6), round(u, 4), round(v, 4))] for t, (u, v) in zip(tr.t, tr.uv)]
        )
        tracks[c.name] = tr
        uav[c.name] = np.array(
            [np.bincount(lab[tr.track == k] + 1).argmax() - 1 for k in range(tr.n_tracks)]
        )
    a, b = tracks["cam0"], tracks["cam1"]
    assert {1, 2} <= set(uav["cam0"]) and {1, 2} <= set(uav["cam1"])
    f = a.camera.focal_px
    E, inl, allowed, *_ = _corresponding_fit(
        a, b, np.arange(len(a)), 0.0, 0.0, params.coarse_px / f, params, 300
    )
    assert E is not None
    pairs = np.argwhere(allowed)
    # every pairing is of one UAV with itself, and both UAVs are paired
    assert all(uav["cam0"][i] == uav["cam1"][j] for i, j in pairs)
    assert {int(uav["cam0"][i]) for i, _ in pairs} >= {1, 2}
    # the inliers cover (nearly) all sightings of both UAVs in cam0
    assert inl.sum() >= 0.9 * np.isin(uav["cam0"][a.track], [1, 2]).sum()


def test_the_runway_rig_with_a_landing_and_a_circling_uav_calibrates_to_the_truth():
    cams = runway_rig()
    landing = LinearTrajectory((0.0, -330.0, 31.5), (0.0, 18.0, -18.0 * math.tan(math.radians(6))))
    circling = CircleTrajectory((10.0, -170.0, 55.0), 50.0, -13.0 / 50.0, phase=math.pi / 2)
    timing = [CameraTiming(20.0, 0.0), CameraTiming(20.0, 0.013), CameraTiming(20.0, 0.027)]
    det = DetectorModel(sigma_px=0.1, p_miss=0.01, false_per_frame=0.05)
    sim = simulate_detections(cams, [landing, circling], 20.0, det, timing, seed=1)
    res = self_calibrate(sim.frames, intr(cams), BaselineScale("cam0", "cam1", 24.0))
    assert not res.excluded and res.status == "ok", res.warnings
    src = np.array([res.cameras[c.name].center for c in cams])
    dst = np.array([c.center for c in cams])
    s, Q, T = similarity(src, dst)
    # 0.1 px noise at 100-400 m range over a 24 m baseline: decimetres, not metres
    assert np.all(np.linalg.norm(s * src @ Q.T + T - dst, axis=1) < 0.2)
    for n in ("cam1", "cam2"):
        assert abs(res.reports[n].offset) < 0.02, n


def test_a_correct_calibration_is_judged_ok(rig_and_result):
    _, res = rig_and_result
    assert res.status == "ok" and res.warnings == []
    assert res.stats["quality"]["status"] == "ok"


def test_clock_rates_beyond_the_plausible_are_flagged_with_their_figure(rig_and_result):
    _, res = rig_and_result
    # rates are against the reference (sky, +300 ppm): cam2 (-800 ppm) is -1100 ppm off
    # it, beyond a 400 ppm limit but within 5x of it; cam0 and cam1 are within it
    status, warnings, _ = judge(res, SelfCalParams(max_clock_rate=4e-4))
    assert res.reference == "sky" and status == "suspect"
    assert len(warnings) == 1 and warnings[0].startswith("cam2: clock rate -1")
    assert "ppm is beyond max_clock_rate (400 ppm)" in warnings[0]


def test_the_sample_flights_confidently_wrong_figures_are_judged_failed():
    """The figures of the two-UAV sample before tracks were paired by UAV: the pair
    fitted at 0.078 px, the array at 0.68 px, clocks 'drifting' 1 % and 3.3 %."""

    def rep(rate):
        return CameraReport(800, 611, 0.61, 0.5, 0.0, rate)

    rounds = [
        {"cameras": ["cam0", "cam1"], "final_rms_px": 0.067},
        {"cameras": ["cam0", "cam1"], "final_rms_px": 0.078},
        {"cameras": ["cam0", "cam1", "cam2"], "final_rms_px": 0.678},
    ]
    res = SelfCalResult(
        {}, {"cam0": rep(0.0), "cam1": rep(-0.0104), "cam2": rep(0.033)}, {}, "cam0", 0.0,
        np.zeros((0, 3)), np.zeros(0), np.zeros(0), {"adjustment_rounds": rounds},
    )  # fmt: skip
    status, warnings, figures = judge(res, SelfCalParams())
    assert status == "failed"
    assert "final rms 0.678 px is 8.7 x the pair adjustment's 0.078 px" in warnings[0]
    assert any(w.startswith("cam2: clock rate +33000 ppm is beyond 5 x") for w in warnings)
    assert figures["rms_ratio_to_pair"] == pytest.approx(0.678 / 0.078)


def test_a_flight_that_maps_onto_itself_in_time_is_told_from_two_uavs_on_different_paths():
    t = np.arange(0.0, 20.0, 0.1)
    circling = CircleTrajectory((10.0, -170.0, 55.0), 50.0, -13.0 / 50.0, phase=math.pi / 2)
    landing = LinearTrajectory((0.0, -330.0, 31.5), (0.0, 18.0, -1.9))
    shifts = np.arange(0.25, 1.01, 0.25)
    ratio, _ = time_shift_symmetry(t, circling.position(t), np.zeros(t.size, int), shifts)
    assert ratio < 1e-9  # a constant-speed circle is its own rotation shifted in time
    both = np.vstack([circling.position(t), landing.position(t)])
    seg = np.repeat([0, 1], t.size)
    ratio, _ = time_shift_symmetry(np.tile(t, 2), both, seg, shifts)
    assert ratio > 0.3  # no one rigid motion turns both paths into themselves


def test_one_uav_on_a_constant_speed_circle_is_not_passed_as_a_good_calibration():
    """Seen from the runway rig, 20 s of one constant-speed circle barely fixes the
    clocks (a time shift is a rotation of the circle): the camera placed from it is
    uncertain by metres, which the result must say."""
    cams = runway_rig()
    circling = CircleTrajectory((10.0, -170.0, 55.0), 50.0, -13.0 / 50.0, phase=math.pi / 2)
    timing = [CameraTiming(20.0, 0.0), CameraTiming(20.0, 0.013), CameraTiming(20.0, 0.027)]
    det = DetectorModel(sigma_px=0.1, p_miss=0.01, false_per_frame=0.05)
    sim = simulate_detections(cams, [circling], 20.0, det, timing, seed=1)
    res = self_calibrate(sim.frames, intr(cams), BaselineScale("cam0", "cam1", 24.0))
    assert res.status == "suspect"
    assert any(
        "position uncertain to" in w and "of the 24 m scale length" in w for w in res.warnings
    )


def test_a_weak_pair_fit_is_blamed_on_the_pair_with_its_figures_not_on_the_flight():
    from uav_camera_array.calibration.selfcal import _check_not_degenerate

    # 149 bearings close to one plane, out of 399 sightings the pair had to offer
    rng = np.random.default_rng(0)
    b = np.c_[rng.uniform(-0.3, 0.3, (149, 2)), np.ones(149)]
    b[:, 1] = 0.2 * b[:, 0] + rng.normal(0, 1e-4, 149)
    with pytest.raises(SelfCalError) as exc:
        _check_not_degenerate("cam0", "cam1", b, 399, "triangulate")
    msg = str(exc.value)
    assert msg.startswith("cam1: only 149 of 399 cam0 sightings triangulate with cam1, spanning")
    assert "out of one plane through cam0 (need 1 %)" in msg and "degenerate" not in msg
    # most of them on that plane: then it is the flight
    with pytest.raises(SelfCalError, match=r"^degenerate flight: 149 of 160 cam0 sightings"):
        _check_not_degenerate("cam0", "cam1", b, 160, "triangulate")


def test_a_long_flight_keeps_every_piece_of_its_tracks_for_the_adjustment():
    # Over a long flight the UAV's 2D tracks break into many pieces (misses, clutter).
    # The initial pair's clock search samples a few hundred sightings; track pairs
    # that sample never met used to be left out of the pair's triangulation, and
    # with them about a third of every camera's sightings from the adjustment.
    cams = small_rig()
    res = self_calibrate(fly(cams, duration=130.0, seed=3), intr(cams), survey(cams))
    assert res.status == "ok", res.warnings
    for name, rep in res.reports.items():
        assert rep.n_inliers > 0.95 * rep.n_sightings, (name, rep.n_inliers, rep.n_sightings)
    truth = np.array([c.center for c in cams])
    est = np.array([res.cameras[c.name].center for c in cams])
    assert np.max(np.linalg.norm(est - truth, axis=1)) < 1e-3 * SPREAD_M
