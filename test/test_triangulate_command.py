"""``uav-camera-array triangulate``: detections CSV in, tracks or raw triangulations out."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from uav_camera_array.calibration.io import Rig, save_rig
from uav_camera_array.cli import main
from uav_camera_array.csvio import read_raw, read_tracks
from uav_camera_array.sim.detection_level import (
    CameraTiming,
    DetectorModel,
    crossing_circles,
    ring_rig,
    simulate_detections,
    write_csv,
)


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    """3 s of 3 crossing UAVs seen by 4 free-running cameras with clutter."""
    d = tmp_path_factory.mktemp("flight")
    cams = ring_rig(4)
    save_rig(d / "calib", Rig(cams))
    timing = [
        CameraTiming(30, 0.0),
        CameraTiming(30, 0.011),
        CameraTiming(25, 0.02),
        CameraTiming(40, 0.005),
    ]
    sim = simulate_detections(
        cams, crossing_circles(3), 3.0, DetectorModel(0.5, 0.05, 10.0), timing=timing, seed=5
    )
    write_csv(sim, d / "detections.csv", d / "truth.csv")
    return d


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.reader(f))


def test_tracks_come_out_in_the_contract_layout_with_a_summary(flight, tmp_path, capsys):
    out = tmp_path / "tracks.csv"
    code = main(
        [
            "triangulate",
            str(flight / "detections.csv"),
            "--calib",
            str(flight / "calib"),
            "-o",
            str(out),
        ]
    )
    assert code == 0
    assert _rows(out)[0] == ["stamp", "track_id", "x", "y", "z", "vx", "vy", "vz", "sigma"]
    sets = list(read_tracks(out))
    assert {t.track_id for ts in sets for t in ts.tracks} == {1, 2, 3}
    line = capsys.readouterr().out
    assert (
        "frame sets" in line
        and "groups" in line
        and "3 tracks" in line
        and "mean reprojection error" in line
    )


def test_raw_writes_per_frame_set_triangulations(flight, tmp_path):
    out = tmp_path / "raw.csv"
    assert (
        main(
            [
                "triangulate",
                str(flight / "detections.csv"),
                "--calib",
                str(flight / "calib"),
                "-o",
                str(out),
                "--raw",
            ]
        )
        == 0
    )
    raw = read_raw(out)
    assert _rows(out)[0] == ["stamp", "group", "x", "y", "z", "reproj_rms", "n_views"]
    assert raw.size > 200 and np.all(raw["n_views"] >= 2)
    # 0.5 px noise: a group's RMS reprojection error stays well inside the 3 px cut.
    assert np.median(raw["reproj_rms"]) < 1.0


def test_parameters_come_from_the_nodes_yaml(flight, tmp_path, capsys):
    cfg = tmp_path / "strict.yaml"
    cfg.write_text("tracker:\n  ros__parameters:\n    confirm_hits: 5\n    confirm_window: 5\n")
    out = tmp_path / "tracks.csv"
    argv = [
        "triangulate",
        str(flight / "detections.csv"),
        "--calib",
        str(flight / "calib"),
        "-o",
        str(out),
    ]
    assert main(argv + ["--config", str(cfg)]) == 0
    first_strict = min(ts.stamp for ts in read_tracks(out))
    assert main(argv) == 0
    first_default = min(ts.stamp for ts in read_tracks(out))
    assert first_strict > first_default  # five hits take longer than three


def _bad_copy(flight, tmp_path, line_no: int, text: str):
    lines = (flight / "detections.csv").read_text().splitlines()
    lines[line_no - 1] = text
    p = tmp_path / "bad.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def _run_bad(flight, path, capsys, *extra):
    code = main(
        [
            "triangulate",
            str(path),
            "--calib",
            str(flight / "calib"),
            "-o",
            str(path.with_suffix(".out.csv")),
            *extra,
        ]
    )
    return code, capsys.readouterr().err


def test_an_unknown_camera_is_a_one_line_error_with_the_line_number(flight, tmp_path, capsys):
    lines = (flight / "detections.csv").read_text().splitlines()
    p = tmp_path / "bad.csv"
    p.write_text(
        "\n".join([lines[0]] + [ln.replace(",cam2,", ",cam9,") for ln in lines[1:]]) + "\n"
    )
    code, err = _run_bad(flight, p, capsys)
    assert code == 2
    assert err.count("\n") == 1 and "unknown camera 'cam9'" in err and "bad.csv:" in err


def test_a_single_non_numeric_field_is_a_counted_warning(flight, tmp_path, capsys):
    p = _bad_copy(flight, tmp_path, 40, "0.5,cam0,abc,100.0,1.0,1.0")
    code, err = _run_bad(flight, p, capsys)
    assert code == 0
    assert "bad.csv:40: column u: 'abc' is not a number" in err and "skipped 1 bad row" in err


def test_strict_mode_turns_a_single_bad_row_into_an_error(flight, tmp_path, capsys):
    p = _bad_copy(flight, tmp_path, 40, "0.5,cam0,abc,100.0,1.0,1.0")
    code, err = _run_bad(flight, p, capsys, "--max-bad-rows", "0")
    assert code == 2 and "bad.csv:40:" in err and err.count("\n") == 1


def test_stamps_going_back_are_reported_with_the_line(flight, tmp_path, capsys):
    lines = (flight / "detections.csv").read_text().splitlines()
    body = lines[1:]
    cam0 = [ln for ln in body if ",cam0," in ln]
    # Reverse cam0's rows: its stamps now go back at every frame.
    rest = [ln for ln in body if ",cam0," not in ln]
    p = tmp_path / "unsorted.csv"
    p.write_text("\n".join([lines[0]] + cam0[::-1] + rest) + "\n")
    code, err = _run_bad(flight, p, capsys)
    assert (
        code == 2 and "unsorted.csv:" in err and "goes back" in err and "stamps increasing" in err
    )


def test_a_missing_calibration_folder_is_a_one_line_error(flight, tmp_path, capsys):
    code = main(
        [
            "triangulate",
            str(flight / "detections.csv"),
            "--calib",
            str(tmp_path / "nope"),
            "-o",
            str(tmp_path / "t.csv"),
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1


def test_a_repeated_frame_stamp_is_reported_with_the_line(flight, tmp_path, capsys):
    lines = (flight / "detections.csv").read_text().splitlines()
    cam0 = [ln for ln in lines[1:] if ",cam0," in ln]
    first_stamp = cam0[0].split(",")[0]
    repeat = [ln for ln in cam0 if ln.startswith(first_stamp + ",")]
    p = tmp_path / "dup.csv"
    # The first cam0 frame appears again after the second one.
    second = next(
        i for i, ln in enumerate(lines) if ",cam0," in ln and not ln.startswith(first_stamp + ",")
    )
    p.write_text("\n".join(lines[: second + 1] + repeat + lines[second + 1 :]) + "\n")
    code, err = _run_bad(flight, p, capsys, "--max-bad-rows", "0")
    assert code == 2 and err.count("\n") == 1
    assert "dup.csv:" in err and f"stamp {float(first_stamp)!r} goes back" in err
