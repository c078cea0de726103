"""``uav-camera-array simulate``: a real rosbag2 with images, calibration and ground truth."""

from __future__ import annotations

import csv

import numpy as np
import pytest
import yaml

from uav_camera_array import messages as M
from uav_camera_array.bagio import BagReader
from uav_camera_array.calibration.io import load_rig
from uav_camera_array.cli import main
from uav_camera_array.csvio import read_truth
from uav_camera_array.sim.scenario import load_scenario

SCENARIO = {
    "name": "tiny",
    "duration": 1.0,
    "seed": 5,
    "start_time": 100.0,
    "truth_rate": 20.0,
    "scene": {"mode": "nir", "background": 1.0, "read_noise": 0.4, "psf_sigma": 0.8},
    "cameras": [
        {"name": "a", "resolution": [160, 120], "fov_deg": 60.0, "rate": 10.0,
         "position": [-5, 0, 1], "look_at": [0, 60, 15], "clock_offset": 0.002},
        {"name": "b", "resolution": [160, 120], "fov_deg": 60.0, "rate": 10.0, "phase": 0.03,
         "outages": [[0.5, 0.8]], "position": [5, 0, 1], "look_at": [0, 60, 15]},
    ],
    "uavs": [
        {"id": 4, "waypoints": {"points": [[-10, 60, 15], [10, 60, 15]], "speed": 20.0}, "lamp": 3000.0},
        {"id": 9, "circle": {"center": [0, 70, 20], "radius": 5, "speed": 3}, "lamp": 3000.0},
    ],
}  # fmt: skip


@pytest.fixture()
def scenario_file(tmp_path):
    path = tmp_path / "tiny.yaml"
    path.write_text(yaml.safe_dump(SCENARIO))
    return path


@pytest.fixture()
def bag(tmp_path, scenario_file):
    out = tmp_path / "bag"
    assert main(["simulate", str(scenario_file), "-o", str(out)]) == 0
    return out


def test_bag_holds_images_camera_info_truth_and_tf(bag):
    with BagReader(bag) as r:
        topics = {t: (i.msgtype, i.count) for t, i in r.topics.items()}
    assert topics == {
        "/a/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", 10),
        "/a/camera_info": ("sensor_msgs/msg/CameraInfo", 10),
        "/b/image_raw/compressed": ("sensor_msgs/msg/CompressedImage", 7),  # 3 frames in the outage
        "/b/camera_info": ("sensor_msgs/msg/CameraInfo", 7),
        "/ground_truth/tracks": ("sensor_msgs/msg/PointCloud2", 20),
        "/tf_static": ("tf2_msgs/msg/TFMessage", 1),
    }
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert (
        meta["version"] == 9
        and meta["storage_identifier"] == "mcap"
        and meta["message_count"] == 55
    )


def test_images_are_png_of_the_calibrated_size_with_stamps_on_the_camera_clock(bag):
    rig = load_rig(bag / "calib")
    stamps = {"a": [], "b": []}
    logs = []
    with BagReader(bag, topics=["/a/image_raw/compressed", "/b/image_raw/compressed"]) as r:
        for m in r.messages():
            cam = m.topic.split("/")[1]
            img = M.image_from_msg(m.msg)
            assert (
                m.msg.format == "mono8; png compressed"
                and m.msg.header.frame_id == f"{cam}_optical"
            )
            rig.check_image_size(cam, img.shape[1], img.shape[0])
            stamps[cam].append(m.stamp - 100.0)
            logs.append(m.log_time)
    assert logs == sorted(logs)
    np.testing.assert_allclose(stamps["a"], np.arange(10) * 0.1 + 0.002, atol=1e-6)  # clock offset
    np.testing.assert_allclose(stamps["b"], [0.03, 0.13, 0.23, 0.33, 0.43, 0.83, 0.93], atol=1e-6)


def test_calibration_folder_is_the_scenario_truth(bag, scenario_file):
    rig = load_rig(bag / "calib")
    sc = load_scenario(scenario_file)
    assert rig.names == ("a", "b")
    for spec in sc.cameras:
        assert rig[spec.name].intrinsics == spec.intrinsics
        np.testing.assert_allclose(rig[spec.name].pose.rotation, spec.pose.rotation, atol=1e-12)
        np.testing.assert_allclose(rig[spec.name].pose.position, spec.pose.position)


def test_ground_truth_in_bag_and_csv_matches_the_trajectories(bag, scenario_file):
    sc = load_scenario(scenario_file)
    truth = read_truth(bag / "truth.csv")
    assert len(truth) == 20 * 2  # two UAVs at 20 Hz for 1 s
    with BagReader(bag, topics=["/ground_truth/tracks"]) as r:
        sets = [M.tracks_from_msg(m.msg, "/ground_truth/tracks") for m in r.messages()]
    for ts in sets:
        t = ts.stamp - 100.0
        for tr in ts.tracks:
            uav = next(u for u in sc.uavs if u.id == tr.track_id)
            p, v = uav.trajectory.state(t)
            np.testing.assert_allclose(tr.position, p[0], atol=1e-4)  # float32 in the cloud
            np.testing.assert_allclose(tr.velocity, v[0], atol=1e-5)
    row = truth[truth["track_id"] == 9][3]
    p = next(u for u in sc.uavs if u.id == 9).trajectory.position(row["stamp"] - 100.0)[0]
    np.testing.assert_allclose([row["x"], row["y"], row["z"]], p, atol=1e-5)


def test_spots_are_where_truth_pixels_says(bag):
    rows = list(csv.DictReader(open(bag / "truth_pixels.csv")))
    first = {(r["camera"], r["track_id"]): r for r in reversed(rows)}  # earliest row per pair
    with BagReader(bag, topics=["/a/image_raw/compressed"]) as r:
        img = M.image_from_msg(next(iter(r.messages())).msg).astype(float)
    row = first[("a", "4")]
    u, v = float(row["u"]), float(row["v"])
    x0, y0 = int(round(u)) - 4, int(round(v)) - 4
    win = img[y0 : y0 + 9, x0 : x0 + 9] - 1.0  # background level
    yy, xx = np.mgrid[y0 : y0 + 9, x0 : x0 + 9]
    # ~3000 DN at 100 m -> ~1000 DN at 60 m; 0.4 DN read noise: centroid within 0.1 px
    np.testing.assert_allclose(
        [(win * xx).sum() / win.sum(), (win * yy).sum() / win.sum()], [u, v], atol=0.1
    )


def test_same_seed_same_bag_contents(tmp_path, scenario_file, bag):
    again = tmp_path / "again"
    assert main(["simulate", str(scenario_file), "-o", str(again)]) == 0

    def frames(path):
        with BagReader(path, topics=["/b/image_raw/compressed"]) as r:
            return [bytes(m.msg.data) for m in r.messages()]

    assert frames(again) == frames(bag)


def test_raw_images_sqlite3_duration_and_seed_options(tmp_path, scenario_file):
    out = tmp_path / "raw"
    argv = ["simulate", str(scenario_file), "-o", str(out), "--raw-images", "--storage", "sqlite3",
            "--duration", "0.5", "--seed", "2"]  # fmt: skip
    assert main(argv) == 0
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "sqlite3"
    with BagReader(out, topics=["/a/image_raw"]) as r:
        msgs = list(r.messages())
    assert len(msgs) == 5 and msgs[0].msg.encoding == "mono8"
    assert M.image_from_msg(msgs[0].msg).shape == (120, 160)


def test_existing_output_is_refused_unless_forced(tmp_path, scenario_file, bag, capsys):
    assert main(["simulate", str(scenario_file), "-o", str(bag)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "exists already" in err[0] and "--force" in err[0]
    assert (
        main(["simulate", str(scenario_file), "-o", str(bag), "--force", "--duration", "0.2"]) == 0
    )
    with BagReader(bag) as r:
        assert r.topics["/a/image_raw/compressed"].count == 2
    plain = tmp_path / "plain"
    plain.mkdir()
    assert main(["simulate", str(scenario_file), "-o", str(plain), "--force"]) == 2
    assert "only a bag folder" in capsys.readouterr().err


def test_bad_scenario_exits_2_naming_the_field(tmp_path, capsys):
    bad = dict(SCENARIO, cameras=[dict(SCENARIO["cameras"][0], rate="fast")])
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(bad))
    assert main(["simulate", str(path), "-o", str(tmp_path / "x")]) == 2
    assert "bad.yaml: cameras[0].rate: expected a finite number" in capsys.readouterr().err


def test_calibration_error_perturbs_the_written_calibration_only(tmp_path, scenario_file, bag):
    assert not (bag / "calib_true").exists()  # an exact calibration is written once
    doc = dict(SCENARIO, calibration_error={"position": 0.05, "rotation_deg": 0.1, "focal": 0.01,
                                            "principal_point": 2.0})  # fmt: skip
    path = tmp_path / "err.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "err"
    assert main(["simulate", str(path), "-o", str(out)]) == 0
    given, true = load_rig(out / "calib"), load_rig(out / "calib_true")
    sc = load_scenario(path)
    for spec in sc.cameras:
        assert true[spec.name].intrinsics == spec.intrinsics
        g = given[spec.name]
        d = np.linalg.norm(g.pose.position - spec.pose.position)
        assert 0 < d < 6 * 0.05 * np.sqrt(3)  # 3-D error of 5 cm per axis: well inside 6 sigma
        assert 0 < abs(g.intrinsics.fx / spec.intrinsics.fx - 1) < 6 * 0.01
    # the images are the same as without calibration error: only the files lie
    with (
        BagReader(out, topics=["/a/image_raw/compressed"]) as r,
        BagReader(bag, topics=["/a/image_raw/compressed"]) as r0,
    ):
        assert [bytes(m.msg.data) for m in r.messages()] == [
            bytes(m.msg.data) for m in r0.messages()
        ]


def test_shipped_scenarios_can_be_named_without_a_path(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["simulate", "demo", "-o", str(out), "--duration", "0.2"]) == 0
    with BagReader(out) as r:
        assert r.topics["/cam0/image_raw/compressed"].count == 4  # 20 fps for 0.2 s
    assert main(["simulate", "no_such_flight", "-o", str(tmp_path / "x")]) == 2
    err = capsys.readouterr().err
    assert "no_such_flight: no such scenario file or shipped scenario" in err and "demo" in err


def test_a_run_that_fails_part_way_leaves_a_readable_bag(tmp_path, scenario_file, monkeypatch):
    from uav_camera_array.sim import record, render

    calls = {"n": 0}
    real = render.CameraRenderer.render

    def failing(self, *args, **kwargs):
        calls["n"] += 1
        if calls["n"] > 6:
            raise KeyboardInterrupt  # the user pressed Ctrl-C
        return real(self, *args, **kwargs)

    monkeypatch.setattr(render.CameraRenderer, "render", failing)
    out = tmp_path / "partial"
    with pytest.raises(KeyboardInterrupt):
        record.simulate(load_scenario(scenario_file), out, show_progress=False)
    with BagReader(out) as r:
        images = sum(i.count for t, i in r.topics.items() if t.endswith("/compressed"))
        assert images == 6 and r.stats.skipped == 0
        assert len(list(r.messages())) > 6


@pytest.mark.parametrize("mode, method", [("nir", "spot"), ("visible", "vibe")])
def test_bag_config_folder_sets_the_detector_for_the_scene(tmp_path, capsys, mode, method):
    """BAG/config holds the package's parameter files, detector.yaml with the method that
    sees what the scene renders (bright lamps: spot; dark silhouettes among clouds: ViBe)
    and otherwise unchanged; the summary prints the replay command that uses it."""
    from uav_camera_array import config
    from uav_camera_array.pipeline import find_data

    doc = {**SCENARIO, "duration": 0.2, "scene": {**SCENARIO["scene"], "mode": mode}}
    path = tmp_path / f"{mode}.yaml"
    path.write_text(yaml.safe_dump(doc))
    out = tmp_path / "bag"
    assert main(["simulate", str(path), "-o", str(out)]) == 0
    folder = out / "config"
    shipped_dir = find_data("config")
    assert {p.name for p in folder.glob("*.yaml")} == {p.name for p in shipped_dir.glob("*.yaml")}
    got = config.unflatten(config.load_parameters([folder / "detector.yaml"], "detector"))
    shipped = config.unflatten(config.load_parameters([shipped_dir / "detector.yaml"], "detector"))
    assert got == {**shipped, "method": method}
    assert f"--config {folder}" in capsys.readouterr().out


@pytest.mark.parametrize("uav_id", [-4, 2**32])
def test_a_uav_id_the_uint32_truth_id_field_cannot_hold_is_refused_before_writing(
    tmp_path, uav_id, capsys
):
    doc = {**SCENARIO, "uavs": [{**SCENARIO["uavs"][0], "id": uav_id}]}
    path = tmp_path / "bad_id.yaml"
    path.write_text(yaml.safe_dump(doc))
    assert main(["simulate", str(path), "-o", str(tmp_path / "bag")]) != 0
    assert f"uavs[0].id: {uav_id} is outside 0 .. 4294967295" in capsys.readouterr().err
    assert not (tmp_path / "bag").exists()
