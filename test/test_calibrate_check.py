"""``uav-camera-array calibrate check DIR``: the summary a user reads before flying, and the
one-line refusal of a broken folder."""

from __future__ import annotations

import json

import numpy as np
import pytest

from uav_camera_array.calibration import Rig, load_rig, save_rig
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.cli import main


def fisheye_rig() -> Rig:
    # Upward-looking ring of fisheyes (anti-UAV paper layout): 1000 px from centre to
    # the sensor edge at f = 500 px is 2 rad off axis, a 229 degree field.
    intr = Intrinsics.create(2000, 2000, 500.0, model="equidistant", D=[0, 0, 0, 0])
    cams = [
        Camera(f"sky{i}", intr, Pose.look_at([30.0 * np.cos(a), 30.0 * np.sin(a), 0.5], [30.0 * np.cos(a), 30.0 * np.sin(a), 100.0]))
        for i, a in enumerate(np.radians([90.0, 210.0, 330.0]))
    ]  # fmt: skip
    return Rig(cams)


def test_prints_each_camera_and_the_baseline_table(repo_root, capsys):
    assert main(["calibrate", "check", str(repo_root / "calib")]) == 0
    out = capsys.readouterr().out
    rig = load_rig(repo_root / "calib")
    for cam in rig:
        row = next(line for line in out.splitlines() if line.startswith(cam.name + " "))
        h, v, d = cam.fov_deg()
        assert "plumb_bob" in row and "2048x2048" in row
        assert f"{h:.2f} / {v:.2f} / {d:.2f}" in row
        assert all(f"{x:.2f}" in row for x in cam.center)
    table = out.split("baselines (m)\n", 1)[1].splitlines()
    assert table[0].split() == list(rig.names)
    b = rig.baselines()
    for i, line in enumerate(table[1:5]):
        cells = line.split()
        assert cells[0] == rig.names[i] and cells[1 + i] == "-"
        others = [float(c) for j, c in enumerate(cells[1:]) if j != i]
        np.testing.assert_allclose(others, np.delete(b[i], i), atol=0.005)


def test_json_summary_carries_the_same_numbers(tmp_path, capsys):
    rig = fisheye_rig()
    save_rig(tmp_path, rig)
    assert main(["calibrate", "check", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert [c["name"] for c in summary["cameras"]] == ["sky0", "sky1", "sky2"]
    sky0 = summary["cameras"][0]
    assert sky0["model"] == "equidistant"
    assert sky0["fov_deg"]["horizontal"] == pytest.approx(np.degrees(4.0), abs=1e-9)
    assert sky0["elevation_deg"] == pytest.approx(90.0)
    # three cameras on a 30 m circle, 120 degrees apart: sides of 30 * sqrt(3) m
    np.testing.assert_allclose(
        np.array(summary["baselines_m"])[[0, 0, 1], [1, 2, 2]], 30 * np.sqrt(3), atol=1e-9
    )
    assert summary["warnings"] == []


def test_bad_folder_exits_2_with_one_line_naming_file_and_field(tmp_path, capsys):
    save_rig(tmp_path, fisheye_rig())
    path = tmp_path / "sky1.yaml"
    path.write_text(path.read_text().replace("cols: 4\n", "cols: 5\n", 1))
    assert main(["calibrate", "check", str(tmp_path)]) == 2
    captured = capsys.readouterr()
    assert captured.out == ""
    assert captured.err.count("\n") == 1
    assert captured.err.startswith(f"uav-camera-array: {path}: distortion_coefficients")


def test_missing_folder_exits_2(tmp_path, capsys):
    assert main(["calibrate", "check", str(tmp_path / "nothing")]) == 2
    assert "no such calibration folder" in capsys.readouterr().err


def test_suspicious_values_are_warnings_not_errors(tmp_path, capsys):
    intr = Intrinsics.create(640, 480, 500.0, fy=560.0, cx=700.0, name="cam0")
    save_rig(tmp_path, Rig([Camera("cam0", intr, Pose.look_at([0, 0, 1], [0, 100, 20]))]))
    assert main(["calibrate", "check", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "principal point (700.0, 239.5) is off the 640x480 sensor" in err
    assert "fy/fx = 1.120" in err
    assert "only one camera" in err


def test_a_lens_model_that_folds_inside_the_image_is_a_warning(tmp_path, capsys):
    # k1 = -0.25 at f = 300 px turns back at about 0.77 (normalised), before the
    # 640 px sensor's edge (1.07): the edge pixels have no ray, and the field of
    # view is reported as n/a (null in JSON, which has no NaN) with a warning.
    folded = Intrinsics.create(640, 480, 300.0, D=[-0.25, 0.0, 0.0, 0.0, 0.0], name="cam0")
    fine = Intrinsics.create(640, 480, 300.0, name="cam1")
    rig = Rig(
        [
            Camera("cam0", folded, Pose.look_at([0, 0, 1], [0, 100, 20])),
            Camera("cam1", fine, Pose.look_at([5, 0, 1], [0, 100, 20])),
        ]
    )
    save_rig(tmp_path, rig)
    assert main(["calibrate", "check", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert "cam0.yaml: distortion_coefficients: the lens model cannot be inverted" in err
    assert "cam1.yaml" not in err
    assert "n/a / n/a / n/a" in out and "nan" not in out
    assert main(["calibrate", "check", str(tmp_path), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["cameras"][0]["fov_deg"] == {
        "horizontal": None,
        "vertical": None,
        "diagonal": None,
    }
    assert summary["cameras"][1]["fov_deg"]["horizontal"] > 90.0
    assert any("cannot be inverted" in w for w in summary["warnings"])


# ------------------------------------------------------------------ --bag


def three_camera_bag(tmp_path, sizes):
    """calib/ of three 64x48 cameras and a bag whose streams have ``sizes`` (None: absent)."""
    from uav_camera_array import messages as M
    from uav_camera_array.bagio import BagWriter

    T = M.rosbags_types()
    intr = Intrinsics.create(64, 48, 50.0)
    rig = Rig(
        [Camera(f"cam{i}", intr, Pose.look_at([5.0 * i, 0, 1], [0, 100, 20])) for i in range(3)]
    )
    save_rig(tmp_path / "calib", rig)
    with BagWriter(tmp_path / "bag") as bag:
        kinds = ("compressed", "raw", "camera_info")
        for i, (size, kind) in enumerate(zip(sizes, kinds)):
            if size is None:
                continue
            w, h = size
            img = np.zeros((h, w), np.uint8)
            for k in range(3):  # only the first message per camera is needed
                stamp = 0.1 * k + 0.01 * i
                if kind == "compressed":
                    bag.write(
                        f"/cam{i}/image_raw/compressed",
                        M.compressed_image_to_msg(img, stamp, "cam0_optical", T),
                        stamp,
                    )
                elif kind == "raw":
                    bag.write(
                        f"/cam{i}/image_raw", M.image_to_msg(img, stamp, "cam1_optical", T), stamp
                    )
                else:
                    info = Intrinsics.create(w, h, 50.0)
                    bag.write(
                        f"/cam{i}/camera_info",
                        M.camera_info_to_msg(info, stamp, "cam2_optical", T),
                        stamp,
                    )
    return tmp_path / "calib", tmp_path / "bag"


def test_bag_streams_of_the_calibrated_size_are_reported_as_matching(tmp_path, capsys):
    calib, bag = three_camera_bag(tmp_path, [(64, 48), (64, 48), None])
    assert main(["calibrate", "check", str(calib), "--bag", str(bag)]) == 0
    captured = capsys.readouterr()
    assert "cam0       64x48 on /cam0/image_raw/compressed: matches" in captured.out
    assert "cam1       64x48 on /cam1/image_raw: matches" in captured.out
    assert "warning: " in captured.err and "no stream for camera cam2" in captured.err


def test_bag_stream_of_another_size_exits_2_naming_camera_and_sizes(tmp_path, capsys):
    calib, bag = three_camera_bag(tmp_path, [(64, 48), (64, 48), (80, 60)])
    assert main(["calibrate", "check", str(calib), "--bag", str(bag)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1
    assert err.startswith(f"uav-camera-array: {calib / 'cam2.yaml'}: image_width/image_height")
    assert "64x48 calibrated, but the cam2 stream delivers 80x60" in err
