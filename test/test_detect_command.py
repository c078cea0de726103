"""``uav-camera-array detect``: video files, image folders and bags to a detections CSV."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from render_helpers import add_spots, noise_frame, quantise

from uav_camera_array.bagio import BagWriter
from uav_camera_array.cli import main
from uav_camera_array.csvio import read_detections
from uav_camera_array.messages import compressed_image_to_msg, image_to_msg, rosbags_types

N_FRAMES = 6
SPOTS = np.array([[60.3, 40.7], [200.6, 150.2]])


def _frames() -> list[np.ndarray]:
    rng = np.random.default_rng(0)
    out = []
    for i in range(N_FRAMES):
        fr = noise_frame(rng, (200, 260), 15.0, 1.5)
        add_spots(fr, SPOTS + [i * 1.5, 0.0], 1.2, 90.0)
        out.append(quantise(fr))
    return out


def _truth(i: int) -> np.ndarray:
    return SPOTS + [i * 1.5, 0.0]


def _check(csv: Path, stamps: list[float], camera: str = "cam0", tol: float = 0.15) -> None:
    frames = list(read_detections(csv))
    assert [f.stamp for f in frames] == pytest.approx(stamps)
    for i, f in enumerate(frames):
        assert f.camera == camera and len(f) == 2
        uv = f.uv[np.argsort(f.uv[:, 0])]
        assert np.allclose(uv, _truth(i), atol=tol)


@pytest.fixture
def folder(tmp_path: Path) -> Path:
    d = tmp_path / "frames"
    d.mkdir()
    for i, img in enumerate(_frames()):
        cv2.imwrite(str(d / f"img_{i:04d}.png"), img)
    (d / "notes.txt").write_text("not an image")
    return d


def test_numeric_file_names_are_the_stamps(tmp_path, caplog):
    d = tmp_path / "stamped"
    d.mkdir()
    stamps = [1700000000.0 + 0.05 * i for i in range(N_FRAMES)]
    # Written in a scrambled order, and with names whose text order is not their time order.
    for i in (3, 0, 5, 1, 4, 2):
        cv2.imwrite(str(d / f"{stamps[i]:.2f}.png"), _frames()[i])
    out = tmp_path / "d.csv"
    assert main(["detect", str(d), "-o", str(out), "--camera", "cam0", "--fps", "7"]) == 0
    _check(out, stamps)
    assert "--fps 7 is not used" in caplog.text


def test_names_are_in_natural_order_at_fps(tmp_path):
    d = tmp_path / "numbered"
    d.mkdir()
    for i, img in enumerate(_frames()):  # frame9.png ... frame14.png: "frame10" < "frame9" as text
        cv2.imwrite(str(d / f"frame{9 + i}.png"), img)
    out = tmp_path / "d.csv"
    assert main(["detect", str(d), "-o", str(out), "--camera", "cam0", "--fps", "5"]) == 0
    _check(out, [i / 5 for i in range(N_FRAMES)])


def _bag(tmp_path: Path, compressed: bool) -> Path:
    types = rosbags_types()
    path = tmp_path / ("bag_c" if compressed else "bag_r")
    topic = "/cam0/image_raw/compressed" if compressed else "/cam0/image_raw"
    with BagWriter(path) as bag:
        for i, img in enumerate(_frames()):
            t = 50.0 + 0.04 * i
            msg = (compressed_image_to_msg if compressed else image_to_msg)(
                img, t, "cam0_optical", types
            )
            bag.write(topic, msg, t)
    return path


def test_image_folder_in_name_order_with_stamps_from_fps(folder, tmp_path, capsys):
    out = tmp_path / "det.csv"
    assert main(["detect", str(folder), "-o", str(out), "--camera", "cam0", "--fps", "20"]) == 0
    _check(out, [i / 20 for i in range(N_FRAMES)])
    summary = capsys.readouterr().out
    assert f"{N_FRAMES} frames of cam0" in summary and "12 detections" in summary


def test_a_corrupt_image_is_skipped_and_reported(folder, tmp_path, capsys):
    (folder / "img_0002.png").write_bytes(b"\x89PNG\r\n\x1a\n truncated")
    out = tmp_path / "det.csv"
    assert main(["detect", str(folder), "-o", str(out), "--camera", "cam0", "--fps", "10"]) == 0
    frames = list(read_detections(out))
    assert len(frames) == N_FRAMES - 1 and 0.2 not in [f.stamp for f in frames]
    text = capsys.readouterr().out
    assert "skipped 1 unreadable" in text and "img_0002.png" in text


def test_video_file_with_its_own_timestamps(tmp_path):
    video = tmp_path / "flight.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"FFV1"), 25.0, (260, 200), True)
    assert writer.isOpened()
    for img in _frames():
        writer.write(cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    writer.release()
    out = tmp_path / "det.csv"
    assert main(["detect", str(video), "-o", str(out), "--camera", "cam0"]) == 0
    _check(out, [i / 25 for i in range(N_FRAMES)])


@pytest.mark.parametrize("compressed", [True, False])
def test_bag_topic_found_from_the_camera_name(tmp_path, compressed):
    bag = _bag(tmp_path, compressed)
    out = tmp_path / "det.csv"
    assert main(["detect", str(bag), "-o", str(out), "--camera", "cam0"]) == 0
    _check(out, [50.0 + 0.04 * i for i in range(N_FRAMES)])


def test_bag_topic_given_explicitly_under_another_camera_name(tmp_path):
    bag = _bag(tmp_path, True)
    out = tmp_path / "det.csv"
    args = [
        "detect",
        str(bag),
        "-o",
        str(out),
        "--camera",
        "left",
        "--topic",
        "/cam0/image_raw/compressed",
    ]
    assert main(args) == 0
    _check(out, [50.0 + 0.04 * i for i in range(N_FRAMES)], camera="left")


def test_missing_bag_topic_names_the_topics_there(tmp_path, capsys):
    bag = _bag(tmp_path, True)
    assert main(["detect", str(bag), "-o", str(tmp_path / "x.csv"), "--camera", "cam3"]) == 2
    err = capsys.readouterr().err
    assert "/cam3/image_raw" in err and "/cam0/image_raw/compressed" in err


def test_config_file_and_method_override(folder, tmp_path):
    cfg = tmp_path / "detector.yaml"
    cfg.write_text("detector:\n  ros__parameters:\n    spot:\n      threshold: 200.0\n")
    out = tmp_path / "det.csv"
    assert (
        main(
            [
                "detect",
                str(folder),
                "-o",
                str(out),
                "--camera",
                "c",
                "--fps",
                "5",
                "--config",
                str(cfg),
            ]
        )
        == 0
    )
    assert all(len(f) == 0 for f in read_detections(out))  # spots peak near 105 DN
    out2 = tmp_path / "vibe.csv"
    assert (
        main(
            [
                "detect",
                str(folder),
                "-o",
                str(out2),
                "--camera",
                "c",
                "--fps",
                "5",
                "--method",
                "vibe",
            ]
        )
        == 0
    )
    assert len(list(read_detections(out2))) == N_FRAMES


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["nowhere"], "no such video file"),
        (["{tmp}/empty_dir"], "no images"),
        (["{tmp}/junk.bin"], "cannot be opened as a video"),
        (["{folder}", "--fps", "0"], "--fps"),
        (["{folder}", "--config", "{tmp}/missing.yaml"], "missing.yaml"),
        (
            ["{folder}", "--config", "{tmp}/typo.yaml"],
            "typo.yaml: detector: unknown parameter methd",
        ),
        (["{folder}", "--config", "{tmp}/value.yaml"], "value.yaml: detector: roi_margin"),
    ],
)
def test_bad_input_exits_2_with_one_line(args, words, folder, tmp_path, capsys):
    (tmp_path / "empty_dir").mkdir()
    (tmp_path / "junk.bin").write_bytes(b"\x00" * 100)
    (tmp_path / "typo.yaml").write_text('detector:\n  ros__parameters:\n    methd: "vibe"\n')
    (tmp_path / "value.yaml").write_text("detector:\n  ros__parameters:\n    roi_margin: abc\n")
    args = [a.format(tmp=tmp_path, folder=folder) for a in args]
    assert main(["detect", *args, "-o", str(tmp_path / "x.csv"), "--camera", "cam0"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and words in err[0]


def test_an_unwritable_output_is_one_line_naming_it(folder, tmp_path, capsys):
    out = tmp_path / "no_such_dir" / "d.csv"
    assert main(["detect", str(folder), "-o", str(out), "--camera", "cam0", "--fps", "5"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(out) in err[0] and "cannot write" in err[0]
