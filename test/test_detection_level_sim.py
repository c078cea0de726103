"""The detection-level simulator reports what it was told to: noise, misses, clutter, timing."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.sim.detection_level import (
    CameraTiming,
    CircleTrajectory,
    DetectionSimError,
    DetectorModel,
    Dropout,
    LinearTrajectory,
    crossing_circles,
    ring_rig,
    simulate_detections,
    write_csv,
)

HOVER = [LinearTrajectory((0.0, 0.0, 25.0), (0.0, 0.0, 0.0))]


def test_noise_free_detections_are_the_projections_of_the_truth():
    cams = ring_rig(3)
    sim = simulate_detections(cams, HOVER, 1.0, DetectorModel(0.0, 0.0, 0.0), seed=1)
    for f in sim.frames:
        cam = next(c for c in cams if c.name == f.camera)
        np.testing.assert_allclose(f.uv, cam.project(np.array([[0.0, 0.0, 25.0]])), atol=1e-9)


def test_pixel_noise_has_the_requested_sigma():
    cams = ring_rig(2)
    sigma = 0.7
    sim = simulate_detections(cams, HOVER, 20.0, DetectorModel(sigma, 0.0, 0.0), seed=2)
    res = np.concatenate(
        [
            f.uv - next(c for c in cams if c.name == f.camera).project(np.array([[0.0, 0.0, 25.0]]))
            for f in sim.frames
        ]
    )
    n = res.size
    # The sample standard deviation of n normal values is within 4 sigma/sqrt(2n) of sigma.
    assert abs(res.std() - sigma) < 4 * sigma / np.sqrt(2 * n)


def test_miss_and_false_alarm_rates_match_the_model():
    cams = ring_rig(2)
    det = DetectorModel(0.5, 0.2, 5.0)
    sim = simulate_detections(cams, HOVER, 30.0, det, seed=3)
    labels = np.concatenate(sim.labels)
    frames = len(sim.frames)
    hits = np.sum(labels == 1)
    # Binomial and Poisson counts, 4 sigma.
    assert abs(hits / frames - 0.8) < 4 * np.sqrt(0.2 * 0.8 / frames)
    assert abs(np.sum(labels == -1) / frames - 5.0) < 4 * np.sqrt(5.0 / frames)


def test_each_camera_keeps_its_own_rate_and_phase():
    cams = ring_rig(2)
    timing = [CameraTiming(30.0, 0.0), CameraTiming(25.0, 0.013)]
    sim = simulate_detections(cams, HOVER, 2.0, DetectorModel(0.0, 0.0, 0.0), timing=timing)
    s0 = np.array([f.stamp for f in sim.frames if f.camera == "cam0"])
    s1 = np.array([f.stamp for f in sim.frames if f.camera == "cam1"])
    np.testing.assert_allclose(np.diff(s0), 1 / 30.0)
    np.testing.assert_allclose(np.diff(s1), 1 / 25.0)
    assert s1[0] == pytest.approx(0.013)
    stamps = [f.stamp for f in sim.frames]
    assert stamps == sorted(stamps)


def test_a_silent_camera_sends_no_frames_and_a_dark_one_sends_empty_frames():
    cams = ring_rig(3)
    drops = [Dropout("cam1", 0.5, 1.0, silent=True), Dropout("cam2", 0.5, 1.0, silent=False)]
    sim = simulate_detections(cams, HOVER, 1.5, DetectorModel(0.0, 0.0, 3.0), dropouts=drops)
    during = [f for f in sim.frames if 0.5 <= f.stamp < 1.0]
    assert not any(f.camera == "cam1" for f in during)
    dark = [f for f in during if f.camera == "cam2"]
    assert dark and all(len(f) == 0 for f in dark)
    assert any(f.camera == "cam1" and f.stamp >= 1.0 for f in sim.frames)


def test_uavs_closer_than_merge_px_in_an_image_become_one_detection():
    cams = ring_rig(1)
    two = [
        LinearTrajectory((0.0, 0.0, 25.0), (0, 0, 0)),
        LinearTrajectory((0.0, 0.0, 25.01), (0, 0, 0)),
    ]
    sim = simulate_detections(cams, two, 0.2, DetectorModel(0.0, 0.0, 0.0, merge_px=2.0))
    assert all(len(f) == 1 for f in sim.frames)


def test_crossing_circles_meet_over_the_centre_and_fly_at_the_given_speed():
    trajs = crossing_circles(5, center=(0.0, 0.0, 25.0), radius=15.0, speed=8.0, altitude_step=1.5)
    p = np.array([t.position(np.array([0.0]))[0] for t in trajs])
    np.testing.assert_allclose(p[:, :2], 0.0, atol=1e-9)
    np.testing.assert_allclose(np.diff(p[:, 2]), 1.5)
    v = trajs[2].velocity(np.linspace(0, 5, 11))
    np.testing.assert_allclose(np.linalg.norm(v[:, :2], axis=1), 8.0)


def test_velocity_is_the_derivative_of_position():
    c = CircleTrajectory((1.0, 2.0, 20.0), 10.0, 0.4, 0.3, bob=0.5, bob_omega=0.9)
    t = np.linspace(0, 10, 50)
    h = 1e-6
    numeric = (c.position(t + h) - c.position(t - h)) / (2 * h)
    np.testing.assert_allclose(c.velocity(t), numeric, atol=1e-6)


def test_truth_is_sampled_at_the_truth_rate_with_ids_from_one(tmp_path):
    sim = simulate_detections(ring_rig(2), crossing_circles(3), 1.0, truth_rate=50.0)
    assert sorted(set(sim.truth["track_id"].tolist())) == [1, 2, 3]
    assert sim.truth.shape[0] == 3 * 50
    write_csv(sim, tmp_path / "d.csv", tmp_path / "t.csv")
    assert (tmp_path / "d.csv").read_text().startswith("stamp,camera,u,v,area,intensity\n")
    assert (tmp_path / "t.csv").read_text().startswith("stamp,track_id,x,y,z,vx,vy,vz\n")


def test_bad_scenarios_are_refused():
    cams = ring_rig(2)
    with pytest.raises(DetectionSimError, match="duration"):
        simulate_detections(cams, HOVER, 0.0)
    with pytest.raises(DetectionSimError, match="unknown camera 'cam9'"):
        simulate_detections(cams, HOVER, 1.0, dropouts=[Dropout("cam9", 0, 1)])
    with pytest.raises(DetectionSimError, match="rate_hz"):
        simulate_detections(cams, HOVER, 1.0, timing=CameraTiming(0.0))


def test_scenario_trajectories_are_flown_and_their_activity_honoured():
    from uav_camera_array.sim.trajectory import Waypoints

    wp = Waypoints(
        np.array([[-10.0, 0.0, 25.0], [10.0, 0.0, 25.0]]), np.array([10.0]), start=0.5, end=1.5
    )
    sim = simulate_detections(ring_rig(2), [wp], 2.0, DetectorModel(0.0, 0.0, 0.0), truth_rate=10.0)
    stamps = sorted({float(f.stamp) for f, lab in zip(sim.frames, sim.labels) if np.any(lab == 1)})
    assert stamps[0] >= 0.5 and stamps[-1] <= 1.5
    assert sim.truth["stamp"].min() >= 0.5 and sim.truth["stamp"].max() <= 1.5
