"""``uav-camera-array demo``: the bundled sample flight, scored against its ground truth."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from uav_camera_array import pipeline
from uav_camera_array.cli import main
from uav_camera_array.commands import demo


def test_sample_recording_is_bundled_with_calibration_and_under_20_mb():
    bag, calib = demo.sample_bag()
    assert (bag / "metadata.yaml").is_file()
    assert (calib / "extrinsics.yaml").is_file()
    size = sum(p.stat().st_size for p in bag.rglob("*") if p.is_file())
    assert size <= 20 * 1024 * 1024, size


def test_demo_prints_accuracy_and_where_the_outputs_are(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out)]) == 0
    text = capsys.readouterr().out
    assert "accuracy against /ground_truth/tracks" in text
    for word in ("RMSE x", "MOTA", "identity switches"):
        assert word in text, word
    assert str(out / "tracks.csv") in text
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok" and report["counts"]["track_ids"] >= 1
    # Both UAVs of the sample are followed for (nearly) the whole 20 s without an
    # identity switch: what the README's first command promises a newcomer.
    ev = report["evaluation"]
    assert ev["matches"] >= 0.95 * ev["truth_objects"], ev
    assert ev["id_switches"] == 0, ev
    assert report["plots"] and all(Path(p).is_file() for p in report["plots"])


def test_sample_is_found_under_the_install_prefix_share_folder(tmp_path, monkeypatch):
    # pip/colcon layout: <prefix>/lib/python3.X/site-packages/uav_camera_array/ and the
    # data_files of setup.py under <prefix>/share/uav_camera_array/.
    pkg = tmp_path / "prefix" / "lib" / "python3.11" / "site-packages" / "uav_camera_array"
    pkg.mkdir(parents=True)
    sample = tmp_path / "prefix" / "share" / "uav_camera_array" / "bags" / demo.SAMPLE
    (sample / "calib").mkdir(parents=True)
    (sample / "metadata.yaml").write_text("rosbag2_bagfile_information: {}\n")
    (sample / "calib" / "extrinsics.yaml").write_text("cameras: {}\n")
    monkeypatch.setattr(pipeline, "__file__", str(pkg / "pipeline.py"))
    monkeypatch.setattr(pipeline.sys, "prefix", str(tmp_path / "elsewhere"))
    assert demo.sample_bag() == (sample, sample / "calib")


def test_missing_sample_is_a_one_line_error(tmp_path, monkeypatch):
    monkeypatch.setattr(pipeline, "share_dirs", lambda: [tmp_path / "share" / "uav_camera_array"])
    with pytest.raises(demo.DemoError, match=r"bags/sample/ is not installed"):
        demo.sample_bag()


@pytest.mark.parametrize("workers", ["0", "-2"])
def test_a_worker_count_below_one_is_refused_as_replay_refuses_it(workers, tmp_path, capsys):
    code = main(["demo", "-o", str(tmp_path / "demo"), "--workers", workers])
    err = capsys.readouterr().err.strip()
    assert code == 2
    assert err == f"uav-camera-array: --workers: expected a positive number, got {workers}"
    assert not (tmp_path / "demo").exists()


@pytest.fixture()
def small_sample(tmp_path, monkeypatch):
    """A 0.5 s flight standing in for the 20 s sample (the demo's folder handling)."""
    from test_pipeline import write_flight

    bag, calib = write_flight(tmp_path / "sample", seconds=0.5)
    monkeypatch.setattr(demo, "sample_bag", lambda: (bag, calib))
    return bag


def test_demo_runs_again_into_its_default_output_without_force(small_sample, tmp_path,
                                                              monkeypatch, capsys):  # fmt: skip
    monkeypatch.chdir(tmp_path)
    (tmp_path / "demo_out").mkdir()
    (tmp_path / "demo_out" / "notes.txt").write_text("mine")
    assert main(["demo", "--no-plots"]) == 2  # not an earlier demo: refused
    assert "--force" in capsys.readouterr().err
    assert main(["demo", "--no-plots", "--force"]) == 0
    assert main(["demo"]) == 0  # an earlier demo's output now
    assert (tmp_path / "demo_out" / "top_view.png").is_file()
    assert main(["demo", "--no-plots"]) == 0
    assert not (tmp_path / "demo_out" / "top_view.png").exists()
    assert (tmp_path / "demo_out" / "notes.txt").read_text() == "mine"


def test_demo_refuses_to_write_into_the_sample_recording(small_sample, capsys):
    code = main(["demo", "-o", str(small_sample / "out"), "--force"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and "input bag" in err[-1]
    assert not (small_sample / "out").exists()


def test_demo_exits_2_when_no_frame_fits_the_calibration(tmp_path, monkeypatch, capsys):
    from test_pipeline import rig_of, write_flight

    from uav_camera_array.calibration.io import Rig, save_rig
    from uav_camera_array.camera import Camera, Intrinsics

    bag, _ = write_flight(tmp_path / "sample", seconds=0.25)
    big = Rig([Camera(c.name, Intrinsics.create(2048, 2048, 1700.0, name=c.name), c.pose)
               for c in rig_of().cameras])  # fmt: skip
    save_rig(tmp_path / "big_calib", big)
    monkeypatch.setattr(demo, "sample_bag", lambda: (bag, tmp_path / "big_calib"))
    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out)]) == 2
    assert "no usable frames" in capsys.readouterr().err.strip().splitlines()[-1]
    assert json.loads((out / "report.json").read_text())["status"] == "failed"
