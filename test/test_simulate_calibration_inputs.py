"""``simulate --calibration-inputs``: calibration data whose answer is the scenario's truth.

The generated chessboard views, survey and pixels are what the ``calibrate`` commands
read, and calibrating from them gives back the cameras the flight was rendered with.
"""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import yaml

from uav_camera_array.calibration.extrinsics import read_control_points, read_sightings
from uav_camera_array.calibration.intrinsics import BoardSpec, frames_from
from uav_camera_array.calibration.io import load_extrinsics, load_rig
from uav_camera_array.calibration.report import load_intrinsics
from uav_camera_array.cli import main
from uav_camera_array.sim.scenario import load_scenario

# Three distorted NIR cameras beside a runway, like the demo but smaller images and
# a flight of a few frames: the calibration inputs do not depend on the flight.
SCENARIO = {
    "name": "calib_inputs",
    "duration": 0.3,
    "seed": 11,
    "scene": {"mode": "nir"},
    "cameras": [
        {"name": "cam0", "resolution": [480, 384], "fov_deg": 50.0, "rate": 10.0,
         "distortion": [-0.1, 0.03, 0.0, 0.0, 0.0],
         "position": [-12.0, 90.0, 1.5], "look_at": [0.0, -200.0, 35.0]},
        {"name": "cam1", "resolution": [480, 384], "fov_deg": 50.0, "rate": 10.0,
         "distortion": [-0.07, 0.015, 0.0, 0.0, 0.0],
         "position": [12.0, 90.0, 1.5], "look_at": [0.0, -200.0, 35.0]},
        {"name": "cam2", "resolution": [480, 384], "fov_deg": 55.0, "rate": 10.0,
         "position": [-35.0, 40.0, 3.0], "look_at": [0.0, -200.0, 40.0]},
    ],
    "uavs": [{"id": 1, "waypoints": {"points": [[0, -50, 20], [0, -60, 22]], "speed": 5.0}}],
}  # fmt: skip


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    root = tmp_path_factory.mktemp("calib_inputs")
    scenario = root / "scenario.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    out = root / "flight"
    assert main(["simulate", str(scenario), "-o", str(out), "--calibration-inputs"]) == 0
    return out, load_scenario(scenario)


@pytest.fixture(scope="module")
def inputs(flight):
    return flight[0] / "calibration_inputs"


def test_the_option_writes_every_input_with_the_true_calibration(flight, inputs):
    out, scenario = flight
    names = [c.name for c in scenario.cameras]
    for name in ("README.md", "board.json", "survey.csv", "survey_true.csv", "pixels.csv",
                 "camera_positions.csv"):  # fmt: skip
        assert (inputs / name).is_file(), name
    truth = load_rig(inputs / "calib_true")
    assert list(truth.names) == names
    for spec in scenario.cameras:
        assert truth[spec.name].intrinsics == spec.intrinsics
        np.testing.assert_allclose(truth[spec.name].pose.rotation, spec.pose.rotation, atol=1e-12)
        np.testing.assert_allclose(truth[spec.name].pose.position, spec.pose.position)
        assert (inputs / "lamps" / f"{spec.name}.png").is_file()
    # the README's commands name this folder's files and board
    readme = (inputs / "README.md").read_text()
    assert "--cols 9 --rows 6 --square 0.04" in readme and "--pixels pixels.csv" in readme


def test_board_views_are_what_calibrate_intrinsics_reads(flight, inputs):
    _, scenario = flight
    board = BoardSpec(**json.loads((inputs / "board.json").read_text()))
    assert (board.kind, board.cols, board.rows, board.square) == ("chessboard", 9, 6, 0.04)
    for spec in scenario.cameras:
        frames = list(frames_from(inputs / "board" / spec.name))
        assert len(frames) == 20
        assert all(img.shape == (spec.intrinsics.height, spec.intrinsics.width)
                   for _, img in frames)  # fmt: skip


def test_survey_and_pixels_parse_and_hold_the_injected_noise(flight, inputs):
    _, scenario = flight
    surveyed = read_control_points(inputs / "survey.csv")
    true = read_control_points(inputs / "survey_true.csv")
    assert surveyed.names == true.names
    # 1 cm 1-sigma per axis (the default): the rms over all coordinates is near it
    rms = np.sqrt(np.mean((surveyed.xyz - true.xyz) ** 2))
    assert 0.005 < rms < 0.02
    sightings = read_sightings(inputs / "pixels.csv")
    assert set(sightings) == {c.name for c in scenario.cameras}
    residual = []
    for spec in scenario.cameras:
        s = sightings[spec.name]
        assert len(s.names) >= 6  # a DLT's minimum
        cam = spec.camera
        uv_true = cam.project(true.xyz[[true.names.index(n) for n in s.names]])
        assert np.all(cam.in_image(s.uv))
        residual.append(s.uv - uv_true)
        # lamps stay apart in every image, so a spot detector can tell them apart
        d = np.linalg.norm(uv_true[:, None] - uv_true[None], axis=2)
        assert np.min(d + 1e9 * np.eye(len(d))) >= 15.0
    # 0.2 px 1-sigma per axis
    assert 0.1 < np.sqrt(np.mean(np.vstack(residual) ** 2)) < 0.3
    # some lamps are raised (masts), so the DLT has non-coplanar points
    assert np.ptp(true.xyz[:, 2]) > 5.0


@pytest.fixture(scope="module")
def intrinsics_calib(inputs, tmp_path_factory):
    calib = tmp_path_factory.mktemp("calib")
    for cam in ("cam0", "cam1", "cam2"):
        args = ["calibrate", "intrinsics", str(inputs / "board" / cam), "--camera", cam,
                "--cols", "9", "--rows", "6", "--square", "0.04", "-o", str(calib)]  # fmt: skip
        assert main(args) == 0
    return calib


def test_calibrate_intrinsics_recovers_the_true_focal_length(flight, intrinsics_calib):
    _, scenario = flight
    got, failed = load_intrinsics(intrinsics_calib, [c.name for c in scenario.cameras])
    assert not failed
    for spec in scenario.cameras:
        true, est = spec.intrinsics, got[spec.name]
        # 20 views of a 2x2-supersampled board with 1 DN noise fix the focal length
        # to ~0.1 %; it trades against k3 at the image corners, hence 0.5 %
        assert est.fx == pytest.approx(true.fx, rel=5e-3), spec.name
        assert est.fy == pytest.approx(true.fy, rel=5e-3), spec.name
        assert np.hypot(est.cx - true.cx, est.cy - true.cy) < 3.0, spec.name


def _positions(path) -> dict[str, np.ndarray]:
    return {n: p.position for n, p in load_extrinsics(path)[1].items()}


def test_calibrate_extrinsics_recovers_the_true_camera_positions(flight, inputs, tmp_path):
    _, scenario = flight
    args = ["calibrate", "extrinsics", "--points", str(inputs / "survey.csv"),
            "--calib", str(inputs / "calib_true"), "--pixels", str(inputs / "pixels.csv"),
            "-o", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    got = _positions(tmp_path / "extrinsics.yaml")
    for spec in scenario.cameras:
        # 1 cm survey and 0.2 px pixel noise over >= 12 lamps 8-120 m away leave the
        # optical centre a few cm out (reported 1-sigma ~2 cm along the view)
        assert np.linalg.norm(got[spec.name] - spec.pose.position) < 0.15, spec.name


def test_intrinsics_then_extrinsics_from_generated_files_place_the_cameras(
    flight, inputs, intrinsics_calib, tmp_path
):
    _, scenario = flight
    args = ["calibrate", "extrinsics", "--points", str(inputs / "survey.csv"),
            "--calib", str(intrinsics_calib), "--pixels", str(inputs / "pixels.csv"),
            "-o", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    got = _positions(tmp_path / "extrinsics.yaml")
    for spec in scenario.cameras:
        # the estimated intrinsics' 0.1-0.3 % focal error moves the camera along its
        # view by that share of the lamps' ~50 m range, on top of the survey's error
        assert np.linalg.norm(got[spec.name] - spec.pose.position) < 0.4, spec.name


def test_lamp_images_name_their_spots_through_the_flights_calibration(flight, inputs, tmp_path):
    out, scenario = flight
    images = [a for c in scenario.cameras
              for a in ("--image", f"{c.name}={inputs / 'lamps' / (c.name + '.png')}")]  # fmt: skip
    args = ["calibrate", "extrinsics", "--points", str(inputs / "survey.csv"),
            "--calib", str(inputs / "calib_true"), *images,
            "--initial", str(out / "calib" / "extrinsics.yaml"), "-o", str(tmp_path)]  # fmt: skip
    assert main(args) == 0
    report = json.loads((tmp_path / "extrinsics_report.json").read_text())
    sightings = read_sightings(inputs / "pixels.csv")
    got = _positions(tmp_path / "extrinsics.yaml")
    for spec in scenario.cameras:
        # every listed lamp found in its image and named right
        assert set(report["cameras"][spec.name]["points"]) == set(sightings[spec.name].names)
        assert np.linalg.norm(got[spec.name] - spec.pose.position) < 0.15, spec.name


def test_camera_positions_survey_lists_every_camera(flight, inputs):
    _, scenario = flight
    with open(inputs / "camera_positions.csv", newline="") as f:
        rows = {r["name"]: np.array([float(r[k]) for k in "xyz"]) for r in csv.DictReader(f)}
    assert set(rows) == {c.name for c in scenario.cameras}
    for spec in scenario.cameras:
        assert np.linalg.norm(rows[spec.name] - spec.pose.position) < 0.06  # 1 cm per axis


def test_without_the_option_nothing_extra_is_written(tmp_path):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump({**SCENARIO, "duration": 0.1}))
    out = tmp_path / "flight"
    assert main(["simulate", str(scenario), "-o", str(out)]) == 0
    assert not (out / "calibration_inputs").exists()


def test_a_negative_noise_is_refused_before_the_flight_is_rendered(tmp_path, capsys):
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    out = tmp_path / "flight"
    code = main(["simulate", str(scenario), "-o", str(out), "--calibration-inputs",
                 "--survey-sigma", "-0.1"])  # fmt: skip
    assert code == 2
    assert "survey_sigma" in capsys.readouterr().err
    assert not out.exists()


def test_same_seed_same_inputs(flight, tmp_path):
    _, scenario_spec = flight
    scenario = tmp_path / "scenario.yaml"
    scenario.write_text(yaml.safe_dump(SCENARIO))
    out = tmp_path / "flight"
    assert main(["simulate", str(scenario), "-o", str(out), "--calibration-inputs"]) == 0
    a, b = flight[0] / "calibration_inputs", out / "calibration_inputs"
    for name in ("survey.csv", "pixels.csv", "board/cam1/view07.png"):
        assert (a / name).read_bytes() == (b / name).read_bytes(), name


def test_fisheye_board_views_calibrate_to_the_true_lens(tmp_path):
    # OpenCV's fisheye calibration diverges on boards far off axis; the generated
    # views stay within 50 degrees, where it recovers the lens (the shipped
    # fisheye_array_3uav's: 1280x720, 200 degrees)
    fisheye = {
        "name": "fisheye", "duration": 0.1, "seed": 3, "scene": {"mode": "nir"},
        "cameras": [
            {"name": f"fe{k}", "model": "equidistant", "resolution": [1280, 720],
             "fov_deg": 200.0, "distortion": [0.02, -0.005, 0.001, 0.0], "rate": 10.0,
             "position": [20.0 * k, 0.0, 1.0], "look_at": [20.0 * k, 0.0, 100.0],
             "up": [0.0, 1.0, 0.0]}
            for k in range(1)
        ],
        "uavs": [{"id": 1, "circle": {"center": [10, 0, 40], "radius": 10, "speed": 5}}],
    }  # fmt: skip
    scenario = tmp_path / "fisheye.yaml"
    scenario.write_text(yaml.safe_dump(fisheye))
    out = tmp_path / "flight"
    assert main(["simulate", str(scenario), "-o", str(out), "--calibration-inputs"]) == 0
    inputs = out / "calibration_inputs"
    args = ["calibrate", "intrinsics", str(inputs / "board" / "fe0"), "--camera", "fe0",
            "--cols", "9", "--rows", "6", "--square", "0.04", "--model", "equidistant",
            "-o", str(tmp_path / "calib")]  # fmt: skip
    assert main(args) == 0
    got = load_intrinsics(tmp_path / "calib", ["fe0"])[0]["fe0"]
    true = load_scenario(scenario).cameras[0].intrinsics
    assert got.fx == pytest.approx(true.fx, rel=5e-3) and got.fy == pytest.approx(true.fy, rel=5e-3)
    # every listed lamp lies where the board views calibrated the lens
    sightings = read_sightings(inputs / "pixels.csv")
    control = read_control_points(inputs / "survey_true.csv")
    for spec in load_scenario(scenario).cameras:
        s = sightings[spec.name]
        X = spec.camera.world_to_camera(control.xyz[[control.names.index(n) for n in s.names]])
        off_axis = np.degrees(np.arccos(X[:, 2] / np.linalg.norm(X, axis=1)))
        assert len(s.names) >= 6 and off_axis.max() <= 60.0
