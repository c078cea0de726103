"""Scenario files: the shipped ones load, and every mistake names the file and field."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

from uav_camera_array.sim.record import frame_schedule
from uav_camera_array.sim.scenario import ScenarioError, load_scenario, parse_scenario
from uav_camera_array.sim.trajectory import Circle, GlideSlope, Waypoints

SCENARIOS = sorted((Path(__file__).resolve().parents[1] / "config" / "scenarios").glob("*.yaml"))


def minimal(**over):
    doc = {
        "duration": 2.0,
        "cameras": [
            {"name": "cam0", "resolution": [320, 240], "fov_deg": 60.0, "rate": 10.0,
             "position": [0, 0, 1], "look_at": [0, 100, 10]},
        ],
        "uavs": [{"id": 1, "circle": {"center": [0, 100, 30], "radius": 20, "speed": 5}}],
    }  # fmt: skip
    doc.update(over)
    return doc


@pytest.mark.parametrize("path", SCENARIOS, ids=[p.stem for p in SCENARIOS])
def test_shipped_scenarios_load(path):
    sc = load_scenario(path)
    assert sc.cameras and sc.uavs and sc.duration > 0
    # every UAV is in some camera's view at some time: a scenario that shows nothing is a bug
    t = np.linspace(0, sc.duration, 50)
    seen = np.zeros(len(sc.uavs), bool)
    for i, u in enumerate(sc.uavs):
        X = u.trajectory.position(t)
        for cam in sc.cameras:
            seen[i] |= bool(cam.camera.in_image(cam.camera.project(X)).any())
    assert seen.all()


def test_the_required_scenarios_are_shipped():
    names = {p.stem for p in SCENARIOS}
    assert {"runway_landing_2cam", "fisheye_array_3uav", "camera_dropout", "demo"} <= names


def test_paper_geometries():
    runway = load_scenario(next(p for p in SCENARIOS if p.stem == "runway_landing_2cam"))
    a, b = (c.pose.position for c in runway.cameras)
    assert len(runway.cameras) == 2 and np.linalg.norm(a - b) == pytest.approx(
        20.0
    )  # Yang et al.: 20 m
    assert isinstance(runway.uavs[0].trajectory, GlideSlope)
    fisheye = load_scenario(next(p for p in SCENARIOS if p.stem == "fisheye_array_3uav"))
    assert len(fisheye.cameras) == 4 and len(fisheye.uavs) == 3 and fisheye.scene.mode == "visible"
    assert all(
        c.intrinsics.model == "equidistant" and c.pose.rotation[2, 2] > 0.99
        for c in fisheye.cameras
    )


def test_field_of_view_sets_the_focal_length_for_each_lens_model():
    pin = parse_scenario(minimal())
    assert pin.cameras[0].intrinsics.fx == pytest.approx(160.0 / math.tan(math.radians(30.0)))
    fish = minimal()
    fish["cameras"][0].update(model="equidistant", fov_deg=180.0)
    assert parse_scenario(fish).cameras[0].intrinsics.fx == pytest.approx(160.0 / (math.pi / 2))


def test_trajectory_kinds_are_chosen_by_key():
    doc = minimal(uavs=[
        {"id": 1, "waypoints": {"points": [[0, 0, 10], [10, 0, 10]], "speed": 2}},
        {"id": 2, "glide_slope": {"threshold": [0, 0, 0], "heading_deg": 90}},
        {"id": 3, "circle": {"center": [0, 0, 10], "radius": 5, "speed": 1}},
    ])  # fmt: skip
    kinds = [type(u.trajectory) for u in parse_scenario(doc).uavs]
    assert kinds == [Waypoints, GlideSlope, Circle]


@pytest.mark.parametrize(
    "mutate,match",
    [
        (lambda d: d.pop("duration"), r"duration: missing"),
        (lambda d: d["cameras"][0].update(rate=-1), r"cameras\[0\]\.rate: -1 must be > 0"),
        (lambda d: d["cameras"][0].update(focal_px=300), r"cameras\[0\]\.fov_deg: give exactly one"),
        (lambda d: d["cameras"][0].update(orientation=[0, 0, 0, 1]), r"cameras\[0\]\.look_at: give exactly one"),
        (lambda d: d["cameras"][0].update(resolution=[320]), r"cameras\[0\]\.resolution: expected 2 numbers"),
        (lambda d: d["cameras"][0].update(model="kb"), r"cameras\[0\]\.model: 'kb' is not one of"),
        (lambda d: d["cameras"][0].update(name="0cam"), r"cameras\[0\]\.name"),
        (lambda d: d["cameras"][0].update(outages=[[5, 3]]), r"cameras\[0\]\.outages"),
        (lambda d: d["cameras"][0].update(exposure=1), r"cameras\[0\]\.exposure: unknown field"),
        (lambda d: d["cameras"].append(dict(d["cameras"][0])), r"cameras: camera name 'cam0' appears more"),
        (lambda d: d["uavs"][0].update(waypoints={"points": [[0, 0, 0]], "speed": 1}), r"uavs\[0\]\.waypoints: give exactly one"),
        (lambda d: d["uavs"][0]["circle"].update(radius=0), r"uavs\[0\]\.circle: circle: radius"),
        (lambda d: d["uavs"][0]["circle"].update(speeed=3), r"uavs\[0\]\.circle\.speeed: unknown field"),
        (lambda d: d.update(calibration_error={"focal": 2}), r"calibration_error\.focal: 2 must be <= 0.5"),
        (lambda d: d.update(scene={"mode": "thermal"}), r"scene\.mode: 'thermal' is not one of nir, visible"),
        (lambda d: d.update(scene={"glints": [{"uv": [1, 2], "flux": 5}]}), r"scene\.glints\[0\]\.camera: an image-fixed"),
        (lambda d: d.update(scene={"glints": [{"uv": [1, 2], "flux": 5, "camera": "cam9"}]}), r"scene\.glints\[0\]\.camera: no camera 'cam9'"),
    ],
)  # fmt: skip
def test_mistakes_name_the_file_and_field(mutate, match):
    doc = minimal()
    mutate(doc)
    with pytest.raises(ScenarioError, match=r"^scn\.yaml: " + match):
        parse_scenario(doc, "scn.yaml")


def test_unreadable_and_invalid_files_name_the_path(tmp_path):
    with pytest.raises(ScenarioError, match="nope.yaml: cannot read"):
        load_scenario(tmp_path / "nope.yaml")
    bad = tmp_path / "bad.yaml"
    bad.write_text("cameras: [\n")
    with pytest.raises(ScenarioError, match=r"bad.yaml: not valid YAML \(line 2\): "):
        load_scenario(bad)
    good = tmp_path / "good.yaml"
    good.write_text(yaml.safe_dump(minimal()))
    assert load_scenario(good).name == "good"


def test_frame_schedule_follows_rate_phase_outages_and_drops():
    doc = minimal()
    doc["cameras"][0].update(
        rate=10.0, phase=0.05, outages=[[0.5, 1.0]], drop_rate=0.25, jitter=0.001
    )
    cam = parse_scenario(doc).cameras[0]
    s = frame_schedule(cam, 100.0, np.random.default_rng(0))
    nominal = 0.05 + np.arange(1000) * 0.1
    assert s.exposure.size == 1000
    assert np.abs(s.exposure - nominal).max() < 0.04  # jitter clipped to 0.4 of a period
    assert np.std(s.exposure - nominal) == pytest.approx(0.001, rel=0.1)
    assert not s.delivered[(s.exposure >= 0.5) & (s.exposure < 1.0)].any()
    # 1000 frames at 25 % drops: 250 +- 14 (1 sigma) lost, plus the 5 of the outage
    assert abs((~s.delivered).sum() - 255) < 60
    np.testing.assert_array_equal(s.stamp_error, 0.0)


def test_stamps_carry_clock_offset_and_stamp_noise():
    doc = minimal()
    doc["cameras"][0].update(clock_offset=0.02, stamp_noise=0.003)
    s = frame_schedule(parse_scenario(doc).cameras[0], 100.0, np.random.default_rng(1))
    # 1000 stamps: mean to 0.003 / sqrt(1000) ~ 1e-4 s, std to ~2 %
    assert s.stamp_error.mean() == pytest.approx(0.02, abs=5e-4)
    assert s.stamp_error.std() == pytest.approx(0.003, rel=0.1)


def test_a_real_calibration_file_can_give_the_lens(tmp_path):
    from uav_camera_array.calibration.io import save_camera_info
    from uav_camera_array.camera import Intrinsics

    intr = Intrinsics.create(1280, 1024, 2100.0, 2095.0, 650.2, 508.9, D=[-0.1, 0.05, 0, 0, 0])
    save_camera_info(tmp_path / "calib" / "cam0.yaml", intr)
    doc = minimal()
    cam = doc["cameras"][0]
    del cam["resolution"], cam["fov_deg"]
    cam["camera_info"] = "calib/cam0.yaml"
    sc = parse_scenario(doc, str(tmp_path / "s.yaml"))
    got = sc.cameras[0].intrinsics
    assert (got.width, got.height, got.name) == (1280, 1024, "cam0")
    np.testing.assert_array_equal(got.K, intr.K)
    cam["fov_deg"] = 40.0
    with pytest.raises(
        ScenarioError, match=r"cameras\[0\]\.fov_deg: camera_info already gives the lens"
    ):
        parse_scenario(doc, str(tmp_path / "s.yaml"))
    cam.pop("fov_deg")
    cam["camera_info"] = "calib/missing.yaml"
    with pytest.raises(ScenarioError, match=r"cameras\[0\]\.camera_info: .*missing.yaml"):
        parse_scenario(doc, str(tmp_path / "s.yaml"))
