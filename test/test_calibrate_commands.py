"""``uav-camera-array calibrate intrinsics|extrinsics|selfcal``: files in, calib/ files and
reports out, one-line refusals of bad input."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import cv2
import numpy as np
import pytest

from uav_camera_array.calibration.io import load_extrinsics, save_camera_info
from uav_camera_array.cli import main

sys.path.insert(0, str(Path(__file__).parent))
from test_calibration_extrinsics import runway_cameras, runway_points  # noqa: E402


def write_survey(tmp_path: Path, cams, control, noise=0.2):
    rng = np.random.default_rng(0)
    calib = tmp_path / "calib"
    for c in cams.values():
        save_camera_info(calib / f"{c.name}.yaml", c.intrinsics)
    (tmp_path / "points.csv").write_text(
        "name,x,y,z\n"
        + "".join(f"{n},{x},{y},{z}\n" for n, (x, y, z) in zip(control.names, control.xyz))
    )
    rows = []
    for c in cams.values():
        uv = c.project(control.xyz) + rng.normal(0, noise, (len(control.names), 2))
        rows += [f"{c.name},{n},{u},{v}\n" for n, (u, v) in zip(control.names, uv)]
    (tmp_path / "pixels.csv").write_text("camera,name,u,v\n" + "".join(rows))
    return calib


def test_extrinsics_from_a_pixel_csv_writes_poses_and_the_table_6_report(tmp_path, capsys):
    cams, control = runway_cameras(), runway_points()
    calib = write_survey(tmp_path, cams, control)
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"),
               "--pixels", str(tmp_path / "pixels.csv"), "--calib", str(calib)])  # fmt: skip
    assert rc == 0
    _, poses = load_extrinsics(calib / "extrinsics.yaml")
    report = json.loads((calib / "extrinsics_report.json").read_text())
    for name, cam in cams.items():
        sigma = np.array(report["cameras"][name]["position_sigma_m"])
        assert np.all(np.abs(poses[name].position - cam.center) < 4 * sigma)
    assert set(report["leave_one_out"]) == set(control.names)
    out = capsys.readouterr().out
    assert "leave-one-out" in out and all(n in out for n in control.names)


def render_lamps(cam, xyz, seed=0) -> np.ndarray:
    """A dark NIR frame with a Gaussian spot (sigma 1.5 px) at each lamp's projection."""
    rng = np.random.default_rng(seed)
    h, w = cam.intrinsics.height, cam.intrinsics.width
    img = rng.normal(10.0, 2.0, (h, w))
    yy, xx = np.mgrid[0:h, 0:w]
    for u, v in cam.project(xyz):
        x0, y0 = int(round(u)), int(round(v))
        sl = (slice(max(y0 - 8, 0), y0 + 9), slice(max(x0 - 8, 0), x0 + 9))
        img[sl] += 200.0 * np.exp(-((xx[sl] - u) ** 2 + (yy[sl] - v) ** 2) / (2 * 1.5**2))
    return np.clip(img, 0, 255).astype(np.uint8)


def test_extrinsics_finds_lamps_in_images_and_names_them_through_rough_poses(tmp_path, capsys):
    # the narrow lens only: through the fisheye the far lamps are a few pixels apart
    cams, control = {"left": runway_cameras()["left"]}, runway_points()
    calib = write_survey(tmp_path, cams, control)
    rough = {n: c.pose.perturbed([0.002, 0.001, -0.002, 0.3, 0.2, -0.1]) for n, c in cams.items()}
    from uav_camera_array.calibration.io import save_extrinsics

    save_extrinsics(tmp_path / "rough.yaml", rough)
    args = []
    for name, cam in cams.items():
        cv2.imwrite(str(tmp_path / f"{name}.png"), render_lamps(cam, control.xyz))
        args += ["--image", f"{name}={tmp_path / f'{name}.png'}"]
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"), *args,
               "--initial", str(tmp_path / "rough.yaml"), "--calib", str(calib), "-o", str(out_dir)])  # fmt: skip
    assert rc == 0
    report = json.loads((out_dir / "extrinsics_report.json").read_text())
    _, poses = load_extrinsics(out_dir / "extrinsics.yaml")
    for name, cam in cams.items():
        assert len(report["cameras"][name]["points"]) == len(control.names)
        # spot centroids on a 2-sigma-noise frame are good to ~0.05 px
        assert report["cameras"][name]["rms_px"] < 0.2
        assert np.linalg.norm(poses[name].position - cam.center) < 0.5


def test_extrinsics_names_a_camera_without_intrinsics_and_writes_the_others(tmp_path, capsys):
    cams, control = runway_cameras(), runway_points()
    calib = write_survey(tmp_path, cams, control)
    (calib / "right.yaml").unlink()
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"),
               "--pixels", str(tmp_path / "pixels.csv"), "--calib", str(calib)])  # fmt: skip
    assert rc == 1
    _, poses = load_extrinsics(calib / "extrinsics.yaml")
    assert list(poses) == ["left"]
    err = capsys.readouterr().err
    assert "not placed: right: no intrinsics file" in err


def test_extrinsics_refuses_a_bad_points_file_in_one_line(tmp_path, capsys):
    cams, control = runway_cameras(), runway_points()
    calib = write_survey(tmp_path, cams, control)
    (tmp_path / "points.csv").write_text("name,x,y\n")
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"),
               "--pixels", str(tmp_path / "pixels.csv"), "--calib", str(calib)])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing column 'z'" in err[0]


def write_flight(tmp_path: Path, duration=12.0):
    from test_calibration_selfcal import fly, small_rig

    from uav_camera_array.csvio import DetectionWriter

    cams = small_rig()
    calib = tmp_path / "calib"
    for c in cams:
        save_camera_info(calib / f"{c.name}.yaml", c.intrinsics)
    with DetectionWriter(tmp_path / "detections.csv") as w:
        for fr in fly(cams, duration=duration):
            w.write(fr)
    return cams, calib


def test_selfcal_writes_extrinsics_report_and_plot(tmp_path, capsys):
    cams, calib = write_flight(tmp_path)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(out_dir)])  # fmt: skip
    assert rc == 0
    _, poses = load_extrinsics(out_dir / "extrinsics.yaml")
    assert set(poses) == {c.name for c in cams}
    assert np.linalg.norm(poses["cam1"].position - poses["cam0"].position) == pytest.approx(
        d, rel=1e-4
    )
    report = json.loads((out_dir / "selfcal_report.json").read_text())
    for c in cams:
        entry = report["cameras"][c.name]
        assert entry["inliers"] <= entry["sightings"] and entry["rms_px"] < 2.0
        assert {"clock_offset_s", "clock_rate"} <= set(entry)
    png = (out_dir / "selfcal.png").read_bytes()
    assert png.startswith(b"\x89PNG")
    out = capsys.readouterr().out
    assert all(c.name in out for c in cams) and "reference clock" in out


def test_selfcal_names_a_camera_without_intrinsics_and_writes_the_rest(tmp_path, capsys):
    cams, calib = write_flight(tmp_path)
    (calib / "sky.yaml").unlink()
    survey = tmp_path / "survey.csv"
    survey.write_text(
        "name,x,y,z\n"
        + "".join(f"{c.name},{c.center[0]},{c.center[1]},{c.center[2]}\n" for c in cams)
    )
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--survey", str(survey)])  # fmt: skip
    assert rc == 1
    frame, poses = load_extrinsics(calib / "extrinsics.yaml")
    assert set(poses) == {"cam0", "cam1", "cam2"}
    assert frame == "map"  # the survey's positions are in the world frame
    assert "not placed: sky: no intrinsics file" in capsys.readouterr().err


def test_selfcal_refuses_a_baseline_camera_that_is_not_in_the_flight(tmp_path, capsys):
    _, calib = write_flight(tmp_path, duration=6.0)
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "nosuch", "10"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--baseline: camera nosuch has no detections" in err[0]


def test_intrinsics_from_an_image_folder_writes_camera_info_report_and_coverage(tmp_path, capsys):
    from test_calibration_intrinsics import PINHOLE, rendered

    from uav_camera_array.calibration.io import load_camera_info

    folder = tmp_path / "images"
    folder.mkdir()
    frames = rendered(PINHOLE, 8, seed=7)
    for name, img in frames:
        cv2.imwrite(str(folder / name), img)
    cv2.imwrite(str(folder / "zz_blank.png"), np.full((480, 640), 110, np.uint8))
    rc = main(["calibrate", "intrinsics", str(folder), "--camera", "cam", "-o", str(tmp_path / "calib"),
               "--cols", "9", "--rows", "6", "--square", "0.03"])  # fmt: skip
    assert rc == 0
    intr = load_camera_info(tmp_path / "calib" / "cam.yaml")
    assert intr.model == "plumb_bob" and intr.fx == pytest.approx(520.0, rel=5e-3)
    report = json.loads((tmp_path / "calib" / "cam_intrinsics_report.json").read_text())
    assert report["views_used"] == 8 and "zz_blank.png" in report["rejected"]
    assert len(report["per_image_rms_px"]) == 8 and report["worst_images"]
    assert (tmp_path / "calib" / "cam_coverage.png").read_bytes().startswith(b"\x89PNG")
    assert "worst images" in capsys.readouterr().out


def test_intrinsics_refuses_a_folder_without_enough_views(tmp_path, capsys):
    folder = tmp_path / "images"
    folder.mkdir()
    cv2.imwrite(str(folder / "blank.png"), np.full((480, 640), 110, np.uint8))
    rc = main(
        ["calibrate", "intrinsics", str(folder), "--camera", "cam", "-o", str(tmp_path / "calib")]
    )
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "0 usable views of the board, need at least 4" in err[0]


def test_selfcal_settings_come_from_the_selfcal_section_then_the_options(tmp_path):
    import argparse

    from uav_camera_array.commands.calibrate_selfcal import build_params
    from uav_camera_array.config import ConfigError

    cfg = tmp_path / "selfcal.yaml"
    cfg.write_text("selfcal:\n  ros__parameters:\n    node_rate: 5.0\n    max_offset: 2.0\n")
    args = argparse.Namespace(config=[cfg], refine_intrinsics=True, max_offset=0.7)
    p = build_params(args)
    assert (p.node_rate, p.max_offset, p.refine_intrinsics) == (5.0, 0.7, True)
    cfg.write_text("selfcal:\n  ros__parameters:\n    node_rate: -1.0\n")
    with pytest.raises(ConfigError, match="node_rate"):
        build_params(argparse.Namespace(config=[cfg], refine_intrinsics=False, max_offset=None))


def test_extrinsics_finds_lamps_in_the_first_image_of_each_stream_of_a_bag(tmp_path, capsys):
    from uav_camera_array import messages as M
    from uav_camera_array.bagio import BagWriter
    from uav_camera_array.calibration.io import save_extrinsics

    cams, control = {"left": runway_cameras()["left"]}, runway_points()
    calib = write_survey(tmp_path, cams, control)
    cam = cams["left"]
    save_extrinsics(tmp_path / "rough.yaml", {"left": cam.pose.perturbed([0.002, 0, 0, 0.3, 0, 0])})
    T = M.rosbags_types()
    with BagWriter(tmp_path / "bag") as bag:
        img = render_lamps(cam, control.xyz)
        for k in range(2):
            bag.write("/left/image_raw/compressed", M.compressed_image_to_msg(img, 0.1 * k, "left_optical", T), 0.1 * k)  # fmt: skip
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"), "--bag", str(tmp_path / "bag"),
               "--initial", str(tmp_path / "rough.yaml"), "--calib", str(calib)])  # fmt: skip
    assert rc == 0
    _, poses = load_extrinsics(calib / "extrinsics.yaml")
    assert np.linalg.norm(poses["left"].position - cam.center) < 0.5


# ----------------------------------------------------------------- progress (CONTRACTS)


def run_command(argv: list[str], progress: bool | None) -> tuple[int, str, str]:
    """One command's run() with stdout and stderr captured; ``progress`` as the run takes it."""
    import io

    from uav_camera_array.cli import build_parser

    args = build_parser().parse_args(argv)
    out, err = io.StringIO(), io.StringIO()
    rc = args.func(args, out=out, err=err, progress=progress)
    return rc, out.getvalue(), err.getvalue()


def final_lines(err: str) -> list[str]:
    """The progress lines as a terminal leaves them (each redraw overwrites the line)."""
    return [line.split("\r")[-1].replace("\x1b[K", "") for line in err.rstrip("\n").split("\n")]


def test_intrinsics_shows_frames_read_and_searched_on_stderr_and_the_same_results(tmp_path):
    from test_calibration_intrinsics import PINHOLE, rendered

    folder = tmp_path / "images"
    folder.mkdir()
    for name, img in rendered(PINHOLE, 6, seed=3):
        cv2.imwrite(str(folder / name), img)
    calib = tmp_path / "calib"
    argv = ["calibrate", "intrinsics", str(folder), "--camera", "cam", "-o", str(calib),
            "--square", "0.03"]  # fmt: skip
    rc, quiet_out, quiet_err = run_command(argv, progress=None)  # stderr is no terminal
    assert rc == 0 and quiet_err == ""
    written = (calib / "cam.yaml").read_bytes()
    rc, out, err = run_command(argv, progress=True)
    assert rc == 0 and out == quiet_out and (calib / "cam.yaml").read_bytes() == written
    lines = final_lines(err)
    assert lines[0].startswith("intrinsics read [" + "#" * 24 + "] 6/6 frames")
    assert lines[1].startswith("intrinsics board search [" + "#" * 24 + "] 6/6 frames")
    assert len(lines) == 2


def test_selfcal_shows_each_stage_on_stderr_and_the_same_results(tmp_path):
    import re

    cams, calib = write_flight(tmp_path)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    argv = ["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
            "--baseline", "cam0", "cam1", str(d), "-o", str(tmp_path / "out")]  # fmt: skip
    rc, quiet_out, quiet_err = run_command(argv, progress=None)
    assert rc == 0 and quiet_err == ""
    written = (tmp_path / "out" / "extrinsics.yaml").read_bytes()
    rc, out, err = run_command(argv, progress=True)

    def untimed(text: str) -> str:
        return re.sub(r" in \d+\.\d+ s$", "", text, flags=re.M)

    assert rc == 0 and untimed(out) == untimed(quiet_out)
    # The same calibration (to rounding: OpenCV's RANSAC may split its work over
    # threads differently from run to run on some builds).
    again = (tmp_path / "out" / "extrinsics.yaml").read_bytes()
    if again != written:
        (tmp_path / "first.yaml").write_bytes(written)
        _, first = load_extrinsics(tmp_path / "first.yaml")
        _, second = load_extrinsics(tmp_path / "out" / "extrinsics.yaml")
        for name in first:
            assert np.allclose(first[name].position, second[name].position, atol=1e-9)
            assert np.allclose(first[name].rotation, second[name].rotation, atol=1e-9)
    full = "[" + "#" * 24 + "]"
    # four cameras: two in the initial pair, two registered against its trajectory
    expected = [
        "selfcal read ",
        f"selfcal tracks {full} 4/4 cameras",
        "selfcal initial pair 1 pairs",
        f"selfcal pair adjustment {full} 2/2 rounds",
        f"selfcal registration {full} 2/2 cameras",
        f"selfcal bundle adjustment {full} 3/3 rounds",
    ]
    lines = final_lines(err)
    assert len(lines) == len(expected)
    assert all(line.startswith(e) for line, e in zip(lines, expected))


def test_selfcal_draws_progress_on_a_terminal_by_default(tmp_path, monkeypatch):
    import io

    class Terminal(io.StringIO):
        def isatty(self) -> bool:
            return True

    cams, calib = write_flight(tmp_path, duration=6.0)
    term = Terminal()
    monkeypatch.setattr(sys, "stderr", term)
    # "nosuch" has no detections: refused after reading, the reading stage left drawn
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "nosuch", "10"])  # fmt: skip
    assert rc == 2
    lines = final_lines(term.getvalue())
    assert lines[0].startswith("selfcal read ") and "frames" in lines[0]
    assert "--baseline: camera nosuch has no detections" in lines[-1]


# ------------------------------------------------------- config/ as the source (CONTRACTS)

REPO_CONFIG = Path(__file__).resolve().parents[1] / "config"


@pytest.mark.parametrize("config", [REPO_CONFIG, REPO_CONFIG / "pipeline.yaml"])
def test_selfcal_takes_the_shipped_config_whose_shared_section_it_does_not_use(config):
    import argparse

    from uav_camera_array.calibration.selfcal import SelfCalParams
    from uav_camera_array.commands.calibrate_selfcal import build_params

    # pipeline.yaml's /** (calib_dir, ...) is for the ROS nodes; nothing there is selfcal's
    args = argparse.Namespace(config=[config], refine_intrinsics=False, max_offset=None)
    assert build_params(args) == SelfCalParams()


def test_selfcal_runs_with_the_shipped_config_folder_and_a_selfcal_section(tmp_path, capsys):
    cams, calib = write_flight(tmp_path)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    own = tmp_path / "selfcal.yaml"
    own.write_text("selfcal:\n  ros__parameters:\n    rounds: 2\n")
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(out_dir),
               "--config", str(REPO_CONFIG), "--config", str(own)])  # fmt: skip
    assert rc == 0, capsys.readouterr().err
    report = json.loads((out_dir / "selfcal_report.json").read_text())
    assert report["parameters"]["rounds"] == 2
    # the two-camera pair rounds, then the two rounds asked for over all cameras
    assert len(report["stats"]["adjustment_rounds"]) == 2 + 2


@pytest.mark.parametrize(
    "section",
    [
        "selfcal:\n  ros__parameters:\n    nod_rate: 5.0\n",
        # a /** name in the selfcal section is selfcal's own, so checked
        "/**:\n  ros__parameters:\n    calib_dir: c\nselfcal:\n  ros__parameters:\n    calib_dir: c\n",
    ],
    ids=["typo", "shared-name-in-own-section"],
)
def test_selfcal_refuses_an_unknown_name_in_a_selfcal_section_naming_the_file(
    tmp_path, capsys, section
):
    typo = tmp_path / "mine.yaml"
    typo.write_text(section)
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(tmp_path),
               "--baseline", "cam0", "cam1", "10", "--config", str(REPO_CONFIG),
               "--config", str(typo)])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    name = "nod_rate" if "nod_rate" in section else "calib_dir"
    assert len(err) == 1 and f"{typo}: selfcal: unknown parameter {name}" in err[0]


def test_selfcal_refuses_a_negative_seed_in_one_line(tmp_path, capsys):
    cfg = tmp_path / "selfcal.yaml"
    cfg.write_text("selfcal:\n  ros__parameters:\n    seed: -1\n")
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(tmp_path),
               "--baseline", "cam0", "cam1", "10", "--config", str(cfg)])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{cfg}: selfcal: seed: -1 is below the minimum 0" in err[0]


def test_selfcal_writes_status_ok_and_no_warnings_for_a_good_flight(tmp_path, capsys):
    cams, calib = write_flight(tmp_path)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(tmp_path / "out")])  # fmt: skip
    assert rc == 0
    report = json.loads((tmp_path / "out" / "selfcal_report.json").read_text())
    assert report["status"] == "ok" and report["warnings"] == []
    assert "warning" not in capsys.readouterr().err


def test_selfcal_writes_a_failed_result_but_exits_1_naming_the_figure(
    tmp_path, capsys, monkeypatch
):
    from uav_camera_array.calibration import selfcal

    cams, calib = write_flight(tmp_path, duration=8.0)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    reason = "final rms 0.678 px is 8.7 x the pair adjustment's 0.078 px"
    monkeypatch.setattr(selfcal, "judge", lambda result, params: ("failed", [reason], {}))
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(out_dir)])  # fmt: skip
    assert rc == 1
    # what was computed is kept, marked as failed
    assert (out_dir / "extrinsics.yaml").exists() and (out_dir / "selfcal.png").exists()
    report = json.loads((out_dir / "selfcal_report.json").read_text())
    assert report["status"] == "failed" and report["warnings"] == [reason]
    err = capsys.readouterr().err.strip().splitlines()
    assert f"warning: {reason}" in err
    assert err[-1].startswith(f"selfcal: the calibration is unusable ({reason})")


def test_selfcal_of_the_bundled_two_uav_flight_finds_the_true_clocks_and_baselines(tmp_path):
    # The newcomer's case: the only flight data in the repository is the sample bag
    # (two UAVs in view at once and a runway light). Its detections, from a replay,
    # used to give clock offsets of -0.63 s / +0.47 s and baselines 5-7 m short, with
    # status ok; the truth is offsets 0 and the calibration the bag was rendered with.
    from uav_camera_array import pipeline
    from uav_camera_array.commands import demo

    bag, calib = demo.sample_bag()
    pipeline.replay(bag, calib, tmp_path / "replay", write_bag=False, plots=False, progress=False)
    _, truth = load_extrinsics(calib / "extrinsics.yaml")
    names = list(truth)
    d01 = float(np.linalg.norm(truth[names[0]].position - truth[names[1]].position))
    rc = main(["calibrate", "selfcal", str(tmp_path / "replay" / "detections.csv"),
               "--calib", str(calib), "--baseline", names[0], names[1], str(d01),
               "-o", str(tmp_path / "out")])  # fmt: skip
    assert rc == 0
    report = json.loads((tmp_path / "out" / "selfcal_report.json").read_text())
    assert report["status"] == "ok", report["warnings"]
    for name, cam in report["cameras"].items():
        assert abs(cam["clock_offset_s"]) < 0.005, (name, cam["clock_offset_s"])
        assert abs(cam["clock_rate"]) < 2e-4, (name, cam["clock_rate"])
    _, got = load_extrinsics(tmp_path / "out" / "extrinsics.yaml")
    for a in names:
        for b in names:
            true_d = np.linalg.norm(truth[a].position - truth[b].position)
            got_d = np.linalg.norm(got[a].position - got[b].position)
            assert abs(got_d - true_d) < 0.01 * d01 + 0.05, (a, b, got_d, true_d)


# ------------------------------------------- -o is a whole calib/ folder; --calib is kept


def test_selfcal_output_folder_is_a_calib_folder_that_check_accepts(tmp_path, capsys):
    cams, calib = write_flight(tmp_path)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(out_dir)])  # fmt: skip
    assert rc == 0
    for c in cams:  # the intrinsics the poses were fitted with, as given
        assert (out_dir / f"{c.name}.yaml").read_bytes() == (calib / f"{c.name}.yaml").read_bytes()
    capsys.readouterr()
    assert main(["calibrate", "check", str(out_dir)]) == 0, capsys.readouterr().err


def test_selfcal_without_o_refuses_to_overwrite_the_calib_folders_extrinsics(tmp_path, capsys):
    _, calib = write_flight(tmp_path, duration=6.0)
    existing = calib / "extrinsics.yaml"
    existing.write_text("frame_id: map\ncameras: {}\n")
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", "10"])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{existing}: exists; give -o DIR" in err[0]
    assert existing.read_text() == "frame_id: map\ncameras: {}\n"


def test_extrinsics_output_folder_is_a_calib_folder_that_check_accepts(tmp_path, capsys):
    cams, control = runway_cameras(), runway_points()
    calib = write_survey(tmp_path, cams, control)
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"),
               "--pixels", str(tmp_path / "pixels.csv"), "--calib", str(calib), "-o", str(out_dir)])  # fmt: skip
    assert rc == 0
    for name in cams:
        assert (out_dir / f"{name}.yaml").read_bytes() == (calib / f"{name}.yaml").read_bytes()
    capsys.readouterr()
    assert main(["calibrate", "check", str(out_dir)]) == 0, capsys.readouterr().err


def test_extrinsics_without_o_overwrites_the_calib_folders_extrinsics_only_with_force(
    tmp_path, capsys
):
    cams, control = runway_cameras(), runway_points()
    calib = write_survey(tmp_path, cams, control)
    existing = calib / "extrinsics.yaml"
    existing.write_text("frame_id: map\ncameras: {}\n")
    argv = ["calibrate", "extrinsics", "--points", str(tmp_path / "points.csv"),
            "--pixels", str(tmp_path / "pixels.csv"), "--calib", str(calib)]  # fmt: skip
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and f"{existing}: exists; give -o DIR" in err[0]
    assert existing.read_text() == "frame_id: map\ncameras: {}\n"
    assert main([*argv, "--force"]) == 0
    _, poses = load_extrinsics(existing)
    assert set(poses) == set(cams)


# ------------------------------------- a baseline's local frame is not called map


def test_selfcal_with_a_baseline_names_its_local_frame_and_says_it_is_not_map(tmp_path, capsys):
    cams, calib = write_flight(tmp_path, duration=8.0)
    d = float(np.linalg.norm(cams[0].center - cams[1].center))
    out_dir = tmp_path / "out"
    rc = main(["calibrate", "selfcal", str(tmp_path / "detections.csv"), "--calib", str(calib),
               "--baseline", "cam0", "cam1", str(d), "-o", str(out_dir)])  # fmt: skip
    assert rc == 0
    frame, _ = load_extrinsics(out_dir / "extrinsics.yaml")
    assert frame == "selfcal_cam0"
    note = [line for line in capsys.readouterr().out.splitlines() if "local frame" in line]
    assert len(note) == 1
    assert "frame_id selfcal_cam0" in note[0] and "--survey of >= 3 camera positions" in note[0]


def test_selfcal_frame_id_option_overrides_the_default_of_either_scale():
    from uav_camera_array.cli import build_parser
    from uav_camera_array.commands.calibrate_selfcal import frame_id

    base = ["calibrate", "selfcal", "d.csv", "--calib", "c"]
    parse = build_parser().parse_args
    assert frame_id(parse([*base, "--baseline", "cam1", "cam2", "5"])) == "selfcal_cam1"
    assert frame_id(parse([*base, "--survey", "s.csv"])) == "map"
    assert (
        frame_id(parse([*base, "--baseline", "cam1", "cam2", "5", "--frame-id", "site"])) == "site"
    )


def test_selfcal_summary_says_what_the_rms_is_and_marks_a_round_stopped_at_the_limit():
    from types import SimpleNamespace

    from uav_camera_array.commands.calibrate_selfcal import format_report

    def round_(converged):
        return {"cameras": ["cam0", "cam1"], "n_sightings": 1596, "n_parameters": 1214,
                "initial_rms_px": 0.033, "final_rms_px": 0.041, "seconds": 0.5,
                "converged": converged}  # fmt: skip

    result = SimpleNamespace(
        cameras={}, reports={}, reference="cam0", status="ok", warnings=[],
        stats={"adjustment_rounds": [round_(False), round_(True)]},
    )  # fmt: skip
    lines = format_report(result).splitlines()
    rounds = [line for line in lines if line.startswith("adjustment cam0+cam1")]
    assert "(stopped at the iteration limit)" in rounds[0]
    assert "iteration limit" not in rounds[1]
    legend = [line for line in lines if line.startswith("adjustment rounds:")]
    assert len(legend) == 1 and "reprojection error over all" in legend[0]
    assert "acceleration prior" in legend[0]
