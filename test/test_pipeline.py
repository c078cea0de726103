"""Offline replay (pipeline.replay): a recorded flight through the nodes' own stages.

The bags here are small simulated recordings written with the package's own
BagWriter and message conversions: three 320x240 pinhole cameras (f = 260 px)
around a UAV circling 20 m up, its lamp a Gaussian spot (sigma 1.2 px, peak
150 DN) on read noise of 2.5 DN, rendered at each camera's own exposure time
(free-running, 2 ms apart). The Cramer-Rao bound of such a spot's centroid in
white noise is sigma_n / peak * sqrt(2 / pi) = 0.013 px per axis, so three
views triangulate to a few hundredths of a pixel; the tolerance allows a
quarter pixel at the farthest range (45 m, where 1 px = 0.17 m) for detector
bias, the association's handling of the 2 ms offsets and the filter's lag on
the turn.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from uav_camera_array import messages, pipeline
from uav_camera_array.bagio import BagReader, BagWriter
from uav_camera_array.calibration.io import Rig, save_rig
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.csvio import read_tracks
from uav_camera_array.pipeline import ReplayError, replay
from uav_camera_array.types import TrackEstimate, TrackSet

WIDTH, HEIGHT, FOCAL = 320, 240, 260.0
FPS = 20.0
T0 = 1_700_000_000.0
READ_NOISE = 2.5
SPOT_SIGMA, SPOT_PEAK = 1.2, 150.0
# 1 px at the farthest range (45 m) with f = 260 px; the tolerances below are in these units.
PX_AT_RANGE = 45.0 / FOCAL
TOLERANCE = 0.25 * PX_AT_RANGE


def rig_of(width: int = WIDTH, height: int = HEIGHT) -> Rig:
    corners = [(-25.0, -20.0), (25.0, -20.0), (0.0, 30.0)]
    cams = []
    for i, (x, y) in enumerate(corners):
        name = f"cam{i}"
        intr = Intrinsics.create(width, height, FOCAL, name=name)
        cams.append(Camera(name, intr, Pose.look_at((x, y, 1.0), (0.0, 0.0, 20.0))))
    return Rig(cams)


def uav_at(t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position and velocity (len(t), 3) of a UAV circling 8 m round (0, 0, 20) in 12 s."""
    w = 2 * np.pi / 12.0
    pos = np.stack([8 * np.cos(w * t), 8 * np.sin(w * t), 20 + 0.5 * np.sin(0.5 * w * t)], axis=-1)
    vel = np.stack(
        [-8 * w * np.sin(w * t), 8 * w * np.cos(w * t), 0.25 * w * np.cos(0.5 * w * t)], axis=-1
    )
    return pos, vel


def render(rng: np.random.Generator, uv: np.ndarray, width: int, height: int) -> np.ndarray:
    img = rng.normal(10.0, READ_NOISE, (height, width))
    ys, xs = np.mgrid[0:height, 0:width]
    for u, v in uv[np.isfinite(uv).all(axis=1)]:
        img += SPOT_PEAK * np.exp(-((xs - u) ** 2 + (ys - v) ** 2) / (2 * SPOT_SIGMA**2))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def write_flight(
    root: Path,
    seconds: float = 3.0,
    compressed: bool = True,
    image_rig: Rig | None = None,
    garbage_at: tuple[int, ...] = (),
    extra_topic: bool = False,
    before_zero_at: tuple[int, ...] = (),
) -> tuple[Path, Path]:
    """A simulated flight: ``root/bag`` (images + /ground_truth/tracks) and ``root/calib``.

    ``image_rig``: render with other intrinsics than calibrated (size mismatch);
    ``garbage_at``: frame indices at which cam0 gets bytes that are not an Image;
    ``extra_topic``: also record a topic the pipeline does not know;
    ``before_zero_at``: frame indices at which cam0's header stamp has sec = -2.
    """
    rig = rig_of()
    save_rig(root / "calib", rig)
    render_rig = image_rig or rig
    types = messages.rosbags_types()
    rng = np.random.default_rng(7)
    n = int(round(seconds * FPS))
    t = np.arange(n) / FPS
    pos, vel = uav_at(t)
    suffix, msgtype = (
        ("/image_raw/compressed", "sensor_msgs/msg/CompressedImage")
        if compressed
        else ("/image_raw", "sensor_msgs/msg/Image")
    )
    with BagWriter(root / "bag") as bag:
        for name in rig.names:
            bag.add_topic(f"/{name}{suffix}", msgtype)
        bag.add_topic("/ground_truth/tracks", "sensor_msgs/msg/PointCloud2")
        if extra_topic:
            bag.add_topic("/rosout_like", "std_msgs/msg/String")
        for k in range(n):
            stamp = T0 + t[k]
            truth = TrackSet(stamp, (TrackEstimate(stamp, 0, pos[k], vel[k], np.eye(6) * 1e-6),))
            bag.write("/ground_truth/tracks", messages.tracks_to_msg(truth, types), stamp)
            if extra_topic:
                bag.write("/rosout_like", types.new("std_msgs/msg/String", data="hello"), stamp)
            for i, cam in enumerate(render_rig.cameras):
                cam_stamp = stamp + 0.002 * i  # free-running cameras, a few ms apart
                if k in garbage_at and i == 0:
                    bag.write(f"/{cam.name}{suffix}", b"\x00\x01\x00\x00not an image", cam_stamp)
                    continue
                w, h = cam.intrinsics.width, cam.intrinsics.height
                uvs = cam.project(_pos_at(cam_stamp - T0))
                img = render(rng, uvs, w, h)
                build = messages.compressed_image_to_msg if compressed else messages.image_to_msg
                msg = build(img, cam_stamp, f"{cam.name}_optical", types)
                if k in before_zero_at and i == 0:
                    msg.header.stamp.sec = -2
                bag.write(f"/{cam.name}{suffix}", msg, cam_stamp)
    return root / "bag", root / "calib"


def _pos_at(t: float) -> np.ndarray:
    return uav_at(np.array([t]))[0]


def position_errors(tracks_csv: Path) -> np.ndarray:
    """(N, 3) track minus truth at the track stamps, confirmed rows only."""
    rows = [(t.stamp, *t.position) for ts in read_tracks(tracks_csv) for t in ts.tracks]
    arr = np.asarray(rows).reshape(-1, 4)
    truth, _ = uav_at(arr[:, 0] - T0)
    return arr[:, 1:] - truth


@pytest.fixture(scope="module")
def flight(tmp_path_factory) -> tuple[Path, Path]:
    return write_flight(tmp_path_factory.mktemp("flight"))


@pytest.fixture(scope="module")
def replayed(flight, tmp_path_factory):
    bag, calib = flight
    out = tmp_path_factory.mktemp("replay")
    return replay(bag, calib, out, workers=2, progress=False), out


def test_replay_tracks_the_simulated_uav_within_a_quarter_pixel_at_range(replayed):
    result, out = replayed
    err = position_errors(out / "tracks.csv")
    assert len(err) > 0.8 * 3.0 * FPS  # a track for nearly every frame set once confirmed
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert np.all(rmse < TOLERANCE), rmse
    assert result.report["counts"]["track_ids"] == 1


def test_replay_writes_csvs_report_and_evaluation(replayed):
    result, out = replayed
    report = json.loads((out / "report.json").read_text())
    assert report["status"] == "ok"
    assert report["counts"]["frames"] == {"cam0": 60, "cam1": 60, "cam2": 60}
    assert set(report["stages"]) == {"read", "deserialize", "detect", "associate", "track", "write"}
    assert report["realtime_factor"] > 0
    assert report["counts"]["truth_rows"] == 60
    # The nodes' own health counters: every frame reached the detector node's logic.
    assert report["nodes"]["detector: cam0"]["received"] == 60
    assert report["nodes"]["detector: cam0"]["published"] == 60
    assert "evaluation" in report and report["evaluation"]["truth"] == "/ground_truth/tracks"
    assert (out / "detections.csv").read_text().startswith("stamp,camera,u,v,area,intensity\n")


def test_output_bag_holds_every_uav_topic_readable_with_rosbags(replayed):
    from rosbags.highlevel import AnyReader

    _, out = replayed
    with AnyReader([out / "bag"]) as reader:
        counts: dict[str, int] = {}
        for conn, _, raw in reader.messages():
            reader.deserialize(raw, conn.msgtype)
            counts[conn.topic] = counts.get(conn.topic, 0) + 1
    for topic in pipeline.OUTPUT_TOPICS:
        assert counts.get(topic, 0) > 0, topic
    for cam in ("cam0", "cam1", "cam2"):
        assert counts[f"/{cam}/detections"] == 60


def test_detections_only_bag_gives_the_same_tracks(replayed, flight, tmp_path):
    # The replay's output bag holds /<camera>/detections and no images: replaying it
    # skips detection and must reproduce the tracks (the /uav/* topics are ignored).
    _, out = replayed
    _, calib = flight
    again = replay(out / "bag", calib, tmp_path, workers=1, progress=False)
    assert again.report["inputs"]["images"] == {}
    assert again.report["counts"]["detections"] == replayed[0].report["counts"]["detections"]
    assert again.report["drops"]["unknown_topics"]["/uav/tracks"] > 0
    first = np.loadtxt(out / "tracks.csv", delimiter=",", skiprows=1)
    second = np.loadtxt(tmp_path / "tracks.csv", delimiter=",", skiprows=1)
    assert first.shape == second.shape
    # detections go through float32 PointCloud2: u, v keep ~1e-5 px
    np.testing.assert_allclose(second[:, 2:5], first[:, 2:5], atol=1e-3)


def test_results_do_not_depend_on_the_number_or_kind_of_workers(flight, replayed, tmp_path):
    bag, calib = flight
    _, out = replayed
    reference = (out / "tracks.csv").read_text()
    for workers, executor in ((1, "thread"), (2, "inline"), (2, "process")):
        dest = tmp_path / f"{executor}{workers}"
        replay(
            bag, calib, dest, workers=workers, executor=executor, write_bag=False, progress=False
        )
        assert (dest / "tracks.csv").read_text() == reference, (workers, executor)
        assert not (dest / "bag").exists()


def test_raw_image_bag_gives_the_same_tracks_as_the_png_bag(tmp_path):
    # What `ros2 bag record` stores for a camera driver: sensor_msgs/Image mono8.
    raw_bag, calib = write_flight(tmp_path / "raw", seconds=1.0, compressed=False)
    png_bag, _ = write_flight(tmp_path / "png", seconds=1.0, compressed=True)
    raw = replay(raw_bag, calib, tmp_path / "raw_out", write_bag=False, progress=False)
    png = replay(png_bag, calib, tmp_path / "png_out", write_bag=False, progress=False)
    assert raw.report["inputs"]["images"] == {f"/cam{i}/image_raw": f"cam{i}" for i in range(3)}
    # PNG is lossless: the same pixels, so the same tracks.
    assert (tmp_path / "raw_out" / "tracks.csv").read_text() == (
        tmp_path / "png_out" / "tracks.csv"
    ).read_text()
    assert raw.report["counts"]["frames"] == png.report["counts"]["frames"]


def test_a_message_that_does_not_deserialize_is_skipped_and_counted(tmp_path):
    bag, calib = write_flight(tmp_path, seconds=1.0, garbage_at=(3, 7), extra_topic=True)
    result = replay(bag, calib, tmp_path / "out", progress=False)
    assert result.report["drops"]["undeserializable_messages"] == 2
    assert result.report["counts"]["frames"]["cam0"] == 20 - 2
    assert result.report["drops"]["unknown_topics"] == {"/rosout_like": 20}
    assert any("/rosout_like" in w for w in result.report["warnings"])


def test_frames_stamped_before_time_zero_are_skipped_and_the_replay_carries_on(tmp_path):
    # A negative header stamp reached detections_to_msg (MessageError out of the
    # detector lane) and killed the replay; now the record is skipped by topic.
    bag, calib = write_flight(tmp_path, seconds=1.0, before_zero_at=(4, 9))
    result = replay(bag, calib, tmp_path / "out", progress=False)
    assert result.report["status"] == "ok"
    assert result.report["drops"]["undeserializable_messages"] == 2
    assert result.report["counts"]["frames"] == {"cam0": 18, "cam1": 20, "cam2": 20}
    skipped = [w for w in result.report["warnings"] if "before time 0" in w]
    assert len(skipped) == 2 and all(
        "/cam0/image_raw/compressed: message skipped: header stamp -1." in w for w in skipped
    )
    assert result.report["counts"]["track_rows"] > 0


def test_an_undecodable_frame_is_reported_with_its_topic(tmp_path):
    bag, calib = write_flight(tmp_path, seconds=0.5, compressed=False)
    types = messages.rosbags_types()
    # Append a 0x0 colour frame for cam1 (once cv2.error out of the lane) to the bag.
    again = tmp_path / "again"
    with BagReader(bag) as src, BagWriter(again) as dst:
        for m in src.messages():
            dst.write(m.topic, m.msg, m.log_time * 1e-9)
        hdr = messages.header_to_msg(T0 + 0.5, "cam1_optical", types)
        empty = types.new("sensor_msgs/msg/Image", header=hdr, encoding="bgr8")
        dst.write("/cam1/image_raw", empty, T0 + 0.5)
    result = replay(again, calib, tmp_path / "out", progress=False)
    assert result.report["drops"]["image_decode_failed"] == {"cam1": 1}
    [warning] = [w for w in result.report["warnings"] if "no pixels" in w]
    assert f"{again}: /cam1/image_raw: sensor_msgs/Image: height x width 0x0" in warning


def rig_with_an_unstreamed_camera(root: Path) -> Path:
    """``root``: the calibration of :func:`rig_of` plus a cam3 that no bag here streams."""
    rig = rig_of()
    cam3 = Camera("cam3", Intrinsics.create(WIDTH, HEIGHT, FOCAL, name="cam3"),
                  Pose.look_at((0.0, -40.0, 1.0), (0.0, 0.0, 20.0)))  # fmt: skip
    save_rig(root, Rig([*rig.cameras, cam3]))
    return root


def test_a_replay_without_a_usable_frame_fails_after_writing_a_strict_json_report(tmp_path):
    # Every frame has the wrong size: the replay used to end "ok" with 0 frames and
    # NaN accuracy. It is a failure now, raised once the outputs are closed and
    # report.json (strict JSON: the NaN RMSE is null) records why.
    calibrated = rig_of()
    small = Rig([Camera(c.name, Intrinsics.create(32, 24, 26.0, name=c.name), c.pose)
                 for c in calibrated.cameras])  # fmt: skip
    bag, calib = write_flight(tmp_path, seconds=0.5, image_rig=small)
    out = tmp_path / "out"
    with pytest.raises(ReplayError, match=r"no usable frames") as info:
        replay(bag, calib, out, progress=False)
    assert "\n" not in str(info.value)

    def no_constants(name):
        raise ValueError(f"{name} in report.json")

    report = json.loads((out / "report.json").read_text(), parse_constant=no_constants)
    assert report["status"] == "failed" and report["error"].startswith(f"{bag}: no usable frames")
    assert report["drops"]["image_size_mismatch"] == {"cam0": 10, "cam1": 10, "cam2": 10}
    assert report["evaluation"]["rmse_3d"] is None and report["evaluation"]["matches"] == 0
    assert "plots" not in report and not list(out.glob("*.png"))
    # What was recorded is still there, closed and readable.
    assert (out / "detections.csv").read_text() == "stamp,camera,u,v,area,intensity\n"
    with BagReader(out / "bag") as written:
        assert "/tf_static" in written.topics


def test_no_usable_frame_error_names_each_camera_and_why(tmp_path):
    calibrated = rig_of()
    small = Rig([Camera(c.name, Intrinsics.create(32, 24, 26.0, name=c.name), c.pose)
                 for c in calibrated.cameras])  # fmt: skip
    bag, _ = write_flight(tmp_path, seconds=0.25, image_rig=small)
    calib = rig_with_an_unstreamed_camera(tmp_path / "calib4")
    with pytest.raises(ReplayError) as info:
        replay(bag, calib, tmp_path / "out", write_bag=False, progress=False)
    reason = "; ".join(f"cam{i}: 32x24 delivered, 320x240 calibrated" for i in range(3))
    assert (
        f"{bag}: no usable frames: every calibrated stream was skipped ({reason}; cam3: no stream)"
        in str(info.value)
    )


def test_a_calibrated_camera_without_a_stream_is_a_warning_and_not_listed_as_streamed(
    flight, tmp_path
):
    bag, _ = flight
    calib = rig_with_an_unstreamed_camera(tmp_path / "calib4")
    result = replay(bag, calib, tmp_path / "out", write_bag=False, plots=False, progress=False)
    assert result.report["cameras"] == ["cam0", "cam1", "cam2", "cam3"]
    assert result.report["streams"] == ["cam0", "cam1", "cam2"]
    assert any(
        "no images or detections for calibrated camera(s) cam3" in w
        for w in result.report["warnings"]
    )
    assert result.report["counts"]["track_rows"] > 0


def test_missing_bag_is_a_one_line_error(tmp_path, flight):
    _, calib = flight
    with pytest.raises(ReplayError, match=r"nope: no such rosbag2") as info:
        replay(tmp_path / "nope", calib, tmp_path / "out")
    assert "\n" not in str(info.value)


def test_a_damaged_bag_is_a_one_line_error_naming_it(tmp_path, flight):
    from uav_camera_array.errors import UserError

    bag, calib = write_flight(tmp_path / "f", seconds=0.5)
    mcap = next(bag.glob("*.mcap"))
    mcap.write_bytes(mcap.read_bytes()[: mcap.stat().st_size // 2])
    with pytest.raises(UserError, match=str(bag)) as info:
        replay(bag, calib, tmp_path / "out")
    assert "\n" not in str(info.value)


def test_bag_without_inputs_for_the_calibrated_cameras_is_an_error(tmp_path):
    with BagWriter(tmp_path / "bag") as bag:
        bag.write("/other/topic", messages.rosbags_types().new("std_msgs/msg/String", data="x"), T0)
    save_rig(tmp_path / "calib", rig_of())
    with pytest.raises(ReplayError, match=r"no image or detection topic .*cam0.*/other/topic"):
        replay(tmp_path / "bag", tmp_path / "calib", tmp_path / "out")


def test_images_whose_size_disagrees_with_the_calibration_are_counted_and_skipped(tmp_path, caplog):
    calibrated = rig_of()
    # cam2 delivers 640x480 frames although calibrated for 320x240.
    wrong = Rig(
        list(calibrated.cameras[:2])
        + [
            Camera(
                "cam2",
                Intrinsics.create(2 * WIDTH, 2 * HEIGHT, 2 * FOCAL, name="cam2"),
                calibrated["cam2"].pose,
            )
        ]
    )
    bag, calib = write_flight(tmp_path, seconds=1.0, image_rig=wrong)
    result = replay(bag, calib, tmp_path / "out", progress=False)
    assert result.report["drops"]["image_size_mismatch"] == {"cam2": 20}
    assert "cam2" not in result.report["counts"]["frames"]
    assert sum("cam2" in w and "640" in w for w in result.report["warnings"]) == 1
    # Logged too (other cameras' frames were used: it is news, not the outcome).
    assert sum("cam2" in r.getMessage() and "640" in r.getMessage() for r in caplog.records) == 1
    # Two good views still triangulate.
    assert result.report["counts"]["track_rows"] > 0


def test_a_failure_part_way_leaves_the_outputs_of_what_was_processed(tmp_path, flight, monkeypatch):
    from uav_camera_array import tracking

    bag, calib = flight
    original = tracking.TrackerStage.push
    calls = {"n": 0}

    def failing_push(self, obs):
        calls["n"] += 1
        if calls["n"] > 30:
            raise RuntimeError("tracker exploded")
        return original(self, obs)

    monkeypatch.setattr(tracking.TrackerStage, "push", failing_push)
    with pytest.raises(RuntimeError, match="tracker exploded"):
        replay(bag, calib, tmp_path, progress=False)
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["status"] == "failed" and "tracker exploded" in report["error"]
    assert report["counts"]["track_sets"] == 30
    assert len((tmp_path / "tracks.csv").read_text().splitlines()) > 1
    with BagReader(tmp_path / "bag") as out_bag:
        assert out_bag.topics["/uav/tracks"].count == 30


def test_topic_plan_prefers_raw_images_and_reports_superseded_detections():
    plan = pipeline.plan_topics(
        {
            "/cam0/image_raw": "sensor_msgs/msg/Image",
            "/cam0/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
            "/cam0/detections": "sensor_msgs/msg/PointCloud2",
            "/cam1/detections": "sensor_msgs/msg/PointCloud2",
            "/cam9/image_raw": "sensor_msgs/msg/Image",
            "/cam0/camera_info": "sensor_msgs/msg/CameraInfo",
            "/tf_static": "tf2_msgs/msg/TFMessage",
        },
        ["cam0", "cam1"],
    )
    assert plan.images == {"/cam0/image_raw": "cam0"}
    assert plan.detections == {"/cam1/detections": "cam1"}
    assert plan.superseded == {"/cam0/detections": "cam0"}
    assert set(plan.unknown) == {"/cam0/image_raw/compressed", "/cam9/image_raw"}
    assert set(plan.passive) == {"/cam0/camera_info", "/tf_static"}


def test_evaluation_plots_count_seconds_from_the_first_stamp_and_draw_truth_over_tracks(
    replayed,
):
    # Absolute stamps (T0 = 1.7e9 s) showed as "+1.7e9" on the time axis, and the
    # truth line, drawn first, vanished under the track markers it is compared to.
    from uav_camera_array import evaluation

    result, _ = replayed
    figs = evaluation.figures(result.evaluation)
    try:
        assert list(figs) == list(evaluation.PLOT_NAMES)
        for name in ("top_view.png", "altitude.png"):
            ax = figs[name].axes[0]
            truth = [ln for ln in ax.get_lines() if ln.get_linestyle() == "-"]
            tracks = [ln for ln in ax.get_lines() if ln.get_marker() == "."]
            assert truth and tracks, name
            assert min(ln.get_zorder() for ln in truth) > max(ln.get_zorder() for ln in tracks)
        for name in ("altitude.png", "error.png"):
            ax = figs[name].axes[0]
            t = np.concatenate([ln.get_xdata() for ln in ax.get_lines()])
            # The 3 s flight, counted from its first stamp (errors start at the first match).
            assert 0.0 <= t.min() < 0.5 and t.max() < 3.0, name
            assert "first stamp" in ax.get_xlabel() and f"{T0:.3f}" in ax.get_xlabel()
    finally:
        import matplotlib.pyplot as plt

        for fig in figs.values():
            plt.close(fig)


def test_without_matplotlib_the_replay_skips_the_plots_with_a_warning(
    flight, tmp_path, monkeypatch
):
    import sys

    bag, calib = flight
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib -> ImportError
    monkeypatch.setitem(sys.modules, "matplotlib.pyplot", None)
    result = replay(bag, calib, tmp_path, write_bag=False, progress=False)
    assert result.report["status"] == "ok"
    assert result.report["plots"] == [] and not list(tmp_path.glob("*.png"))
    assert result.report["evaluation"]["matches"] > 0
    assert any("plots need matplotlib" in w for w in result.report["warnings"])
