"""The nodes' callback logic, run without ROS on real Jazzy message classes.

Every message here is built by the rosbags type store's ROS 2 Jazzy definitions
(``messages.rosbags_types()``) and goes through a CDR serialisation round trip
before the next node sees it, as it would through DDS. The scene: three
cameras around a UAV flying a straight line; detections carry 0.3 px of noise.
"""

from __future__ import annotations

import math
import socket
from pathlib import Path

import numpy as np
import pytest
import yaml
from ros_scene import H, W, make_rig, truth  # the scene the live tests in ros/ use too

from uav_camera_array import messages as M
from uav_camera_array.calibration.io import Rig
from uav_camera_array.capture import CaptureParams, Frame
from uav_camera_array.config import ConfigError, load_parameter_files
from uav_camera_array.ros import qos
from uav_camera_array.ros.health import StreamHealth
from uav_camera_array.ros.logic import (
    AssociatorLogic,
    AssociatorNodeParams,
    CaptureLogic,
    DetectorLogic,
    DetectorNodeParams,
    SharedParams,
    TrackerLogic,
    TrackerNodeParams,
    UplinkLogic,
    select_cameras,
)
from uav_camera_array.ros.params import SettingsGroup, check_disjoint, declarations
from uav_camera_array.selection import SelectionParams
from uav_camera_array.types import DetectionFrame, Detections, TrackEstimate, TrackSet

TYPES = M.rosbags_types()
STORE = TYPES.typestore
REPO = Path(__file__).resolve().parents[1]

NOISE_PX = 0.3
RATE = 20.0
T0 = 1_700_000_000.0


def through_dds(msg):
    """A CDR round trip: what a subscriber receives."""
    return STORE.deserialize_cdr(TYPES.serialize(msg), msg.__msgtype__)


class Clock:
    def __init__(self, t: float = T0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t


@pytest.fixture(scope="module")
def rig() -> Rig:
    return make_rig()


def detection_msgs(rig: Rig, duration: float, seed: int = 0):
    """(stamp, camera, PointCloud2) of every camera's detections, in stamp order.

    cam2's clock is 10 ms behind the others: frame sets must pair by stamp.
    """
    rng = np.random.default_rng(seed)
    out = []
    for k in range(int(duration * RATE)):
        for i, cam in enumerate(rig.cameras):
            t = k / RATE + (0.01 if i == 2 else 0.0)
            uv = cam.project(truth(t)[0][None])
            uv = uv + rng.normal(0.0, NOISE_PX, uv.shape)
            frame = DetectionFrame(cam.name, T0 + t, Detections(uv, [9.0], [500.0]))
            out.append((T0 + t, cam.name, M.detections_to_msg(frame, f"{cam.name}_optical", TYPES)))
    out.sort(key=lambda e: e[0])
    return out


def run_station(rig: Rig, duration: float, tracker_params=None, cameras=None, observed=None):
    """Associator and tracker over the detections, tracks fed back as the graph does.

    ``cameras``: the associator's configured camera list (default: the rig's);
    ``observed``: a list that collects every ``/uav/observations`` message.
    """
    clock = Clock()
    names = select_cameras(rig, list(cameras or []), "associator")
    assoc = AssociatorLogic(rig, names, None, AssociatorNodeParams(), TYPES, clock)
    tracker = TrackerLogic(rig, tracker_params, TrackerNodeParams(), TYPES, clock)
    published: list[tuple[str, object]] = []
    for stamp, cam, msg in detection_msgs(rig, duration):
        if cam not in names:
            continue
        clock.t = stamp + 0.005
        for topic, obs in assoc.on_detections(cam, through_dds(msg)):
            assert topic == "/uav/observations"
            if observed is not None:
                observed.append(through_dds(obs))
            for out_topic, out in tracker.on_observations(through_dds(obs)):
                out = through_dds(out)
                published.append((out_topic, out))
                if out_topic == "/uav/tracks":
                    assoc.on_tracks(out)
    return assoc, tracker, published


@pytest.fixture(scope="module")
def station(rig):
    return run_station(rig, duration=3.0)


def of(published, topic):
    return [m for t, m in published if t == topic]


# --------------------------------------------------------------------------- station


def test_tracker_publishes_the_target_pose_close_to_the_truth(station):
    _, _, published = station
    poses = of(published, "/uav/pose")
    assert len(poses) > 20
    last = poses[-1]
    assert last.header.frame_id == "map"
    t = M.stamp_from_msg(last.header) - T0
    p = last.pose.position
    # Triangulation error ~ noise * range / focal = 0.3 px * 40 m / 300 px = 0.04 m per
    # view; the filtered track is better still. 0.25 m is > 5 sigma.
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - truth(t)[0]) < 0.25


@pytest.mark.parametrize("order", [(2, 0, 1), (2, 1)], ids=["reordered", "partial"])
def test_observation_camera_index_is_the_extrinsics_order_whatever_the_list(rig, order):
    # The associator runs a reordered or partial camera list; the tracker (maybe on
    # another computer) loads the whole rig. Index k must mean rig.cameras[k].
    observed: list = []
    cameras = [rig.names[i] for i in order]
    _, _, published = run_station(rig, 2.0, cameras=cameras, observed=observed)
    seen = set()
    for msg in observed:
        obs = M.observations_from_msg(msg)
        t = obs.stamp - T0
        for k, uv in zip(obs.camera.tolist(), obs.uv):
            cam = rig.cameras[int(k)]
            # cam2's clock runs 10 ms late (detection_msgs); its pixels are of then.
            at = t + (0.01 if cam.name == rig.names[2] else 0.0)
            assert np.linalg.norm(cam.project(truth(at)[0][None])[0] - uv) < 6 * NOISE_PX
            seen.add(int(k))
    assert seen == set(order)
    last = of(published, "/uav/pose")[-1]
    p = last.pose.position
    t = M.stamp_from_msg(last.header) - T0
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - truth(t)[0]) < 0.25


def test_outputs_and_tf_use_the_calibrations_world_frame_name():
    # CONTRACTS.md's world frame is map; a calibration naming it otherwise gets every
    # output in that frame, so tf stays one tree (the launch file's static transforms
    # use the file's frame_id too).
    base = make_rig()
    world = Rig(list(base.cameras), frame_id="world")
    _, tracker, published = run_station(world, 1.0)
    frames = {
        topic: {(h.header if hasattr(h, "header") else h.markers[0].header).frame_id}
        for topic, h in published
        if topic != "/uav/markers" or h.markers
    }
    assert frames and all(f == {"world"} for f in frames.values()), frames
    assert {t.header.frame_id for t in tracker.static_transforms(T0)} == {"world"}


def test_odometry_carries_the_velocity_and_covariances(station):
    _, _, published = station
    odom = of(published, "/uav/odom")[-1]
    v = odom.twist.twist.linear
    # Constant velocity: the filter converges well inside 0.5 m/s in 3 s of 20 Hz fixes.
    assert np.linalg.norm(np.array([v.x, v.y, v.z]) - truth(0)[1]) < 0.5
    pcov = np.asarray(odom.pose.covariance).reshape(6, 6)
    assert np.all(np.diag(pcov)[:3] > 0) and np.all(np.diag(pcov)[:3] < 0.25**2)
    assert odom.child_frame_id == "base_link"
    estimate = M.odometry_from_msg(odom)
    assert estimate.sigma < 0.25


def test_tracks_pose_cov_and_markers_are_published_for_each_frame_set(station):
    _, tracker, published = station
    tracks = [M.tracks_from_msg(m) for m in of(published, "/uav/tracks")]
    assert len(tracks) == len(of(published, "/uav/markers"))
    assert max(len(ts) for ts in tracks) == 1  # one UAV, no ghosts
    assert len(of(published, "/uav/pose_cov")) == len(of(published, "/uav/pose"))
    assert tracker.selector.target_id is not None


def test_station_diagnostics_report_rates_and_latency(station):
    assoc, tracker, _ = station
    for logic in (assoc, tracker):
        msg = through_dds(logic.diagnostics())
        statuses = M.diagnostics_from_msg(msg)
        assert statuses and all(s["level"] in (0, 1, 3) or s["level"] == 2 for s in statuses)
        names = [s["name"] for s in statuses]
        assert all(n.split(":")[0] in ("associator", "tracker") for n in names)
        first = statuses[0]["values"]
        assert int(first["received"]) > 0 and "latency_mean_ms" in first


def test_selection_change_retargets_without_restarting_the_tracks(rig):
    from uav_camera_array.tracking import TrackerStageParams

    group = SettingsGroup(TrackerStageParams, "tracker")
    _, tracker, _ = run_station(rig, duration=1.5, tracker_params=group.load({}))
    stage = tracker.stage
    ids = {t.track_id for t in stage.tracker.tracks} if hasattr(stage.tracker, "tracks") else None
    new = group.change({"selection.policy": "approach", "selection.approach.max_distance": 500.0})
    assert tracker.configure(TrackerNodeParams(), new) is False
    assert tracker.stage is stage and tracker.selector.params.policy == "approach"
    if ids is not None:
        assert {t.track_id for t in stage.tracker.tracks} == ids


def test_observations_going_back_in_time_restart_the_station(rig):
    _, tracker, _ = run_station(rig, duration=2.5)
    old = tracker.stage
    # A bag played again from its start: 2.45 s back.
    out = dict(
        tracker.on_observations(through_dds(M.observations_to_msg(_one_obs(rig, 0.0), TYPES)))
    )
    assert tracker.stage is not old and "/uav/tracks" in out


def test_a_late_frame_set_is_dropped_not_fed_to_the_filter(rig):
    _, tracker, _ = run_station(rig, duration=1.0)
    assert tracker.on_observations(M.observations_to_msg(_one_obs(rig, 0.5), TYPES)) == []
    assert tracker.health.dropped["late"] == 1


def _one_obs(rig, t):
    from uav_camera_array.types import Observations

    uv = np.vstack([c.project(truth(t)[0][None]) for c in rig.cameras])
    return Observations(T0 + t, np.zeros(3, np.int64), np.arange(3), uv)


# --------------------------------------------------------------------------- detector


def render(rig: Rig, camera: str, position: np.ndarray) -> np.ndarray:
    from render_helpers import add_spots

    frame = np.full((H, W), 4.0)
    uv = rig[camera].project(position[None])
    add_spots(frame, uv, 1.0, 200.0)
    return np.clip(np.rint(frame), 0, 255).astype(np.uint8)


def detector_logic(rig, clock=None, **node):
    return DetectorLogic(rig, rig.names, {}, DetectorNodeParams(**node), TYPES, clock or Clock())


def test_detector_finds_the_spot_in_an_image_message(rig):
    det = detector_logic(rig)
    p = truth(0.0)[0]
    img = M.image_to_msg(render(rig, "cam0", p), T0, "cam0_optical", TYPES)
    [(topic, out)] = det.on_image("cam0", through_dds(img))
    assert topic == "/cam0/detections"
    frame = M.detections_from_msg(through_dds(out), "cam0")
    assert frame.stamp == pytest.approx(T0)
    assert len(frame) >= 1
    best = np.min(np.linalg.norm(frame.uv - rig["cam0"].project(p[None]), axis=1))
    # A noise-free 200 DN spot: the centroid is good to a small fraction of a pixel.
    assert best < 0.2
    assert det.statuses()[0]["values"]["detections_per_frame"] == len(frame)


def test_detector_drops_an_image_of_the_wrong_size(rig):
    det = detector_logic(rig)
    img = M.image_to_msg(np.zeros((H // 2, W // 2), np.uint8), T0, "cam0_optical", TYPES)
    assert det.on_image("cam0", img) == []
    status = det.statuses()[0]
    assert status["values"]["dropped.size"] == 1 and status["level"] == 1


def test_detector_counts_a_frame_its_detector_refuses_and_carries_on(rig):
    from uav_camera_array.detection.frames import DetectionError

    det = detector_logic(rig)

    class Refusing:
        def detect(self, image, predicted_uv=None):
            raise DetectionError("cam0: frame 1: refused")

        def reset(self):
            pass

    good = det.detectors["cam0"]
    det.detectors["cam0"] = Refusing()
    img = M.image_to_msg(np.zeros((H, W), np.uint8), T0, "cam0_optical", TYPES)
    assert det.on_image("cam0", img) == []
    assert det.statuses()[0]["values"]["dropped.frame"] == 1
    det.detectors["cam0"] = good
    img = M.image_to_msg(np.zeros((H, W), np.uint8), T0 + 0.05, "cam0_optical", TYPES)
    [(topic, _)] = det.on_image("cam0", img)
    assert topic == "/cam0/detections"


def test_messages_stamped_before_time_zero_are_dropped_and_the_nodes_carry_on(rig):
    # The output builders refuse a stamp before 0, so such an input once raised
    # MessageError out of the callback (a live node's executor dies on it); each
    # node now drops it, counts it on /diagnostics and handles the next message.
    clock = Clock()
    det = detector_logic(rig, clock)
    img = M.image_to_msg(render(rig, "cam0", truth(0.0)[0]), T0, "cam0_optical", TYPES)
    img.header.stamp.sec = -2
    assert det.on_image("cam0", img) == []
    assert det.statuses()[0]["values"]["dropped.stamp"] == 1
    img.header.stamp.sec = int(T0)
    assert [t for t, _ in det.on_image("cam0", img)] == ["/cam0/detections"]

    assoc = AssociatorLogic(rig, rig.names, None, AssociatorNodeParams(), TYPES, clock)
    stamp, cam, good = detection_msgs(rig, 0.1)[0]
    bad = through_dds(good)
    bad.header.stamp.sec = -2
    assert assoc.on_detections(cam, bad) == []
    assert assoc.health[cam].dropped["stamp"] == 1
    assoc.on_detections(cam, through_dds(good))
    assert assoc.health[cam].dropped["stamp"] == 1 and not assoc.health[cam].dropped.get("decode")

    tracker = TrackerLogic(rig, None, TrackerNodeParams(), TYPES, clock)
    obs = M.observations_to_msg(_one_obs(rig, 0.0), TYPES)
    obs.header.stamp.sec = -2
    assert tracker.on_observations(obs) == []
    assert tracker.health.dropped["stamp"] == 1
    out = dict(tracker.on_observations(M.observations_to_msg(_one_obs(rig, 0.0), TYPES)))
    assert "/uav/tracks" in out


def tracks_msg(stamp: float, position, velocity) -> object:
    est = TrackEstimate(stamp, 7, position, velocity, np.eye(6) * 0.01)
    return M.tracks_to_msg(TrackSet(stamp, (est,)), TYPES)


def test_roi_predictions_are_the_tracks_extrapolated_and_projected(rig):
    det = detector_logic(rig, prediction_max_age=0.5)
    p, v = truth(0.0)
    det.on_tracks(through_dds(tracks_msg(T0, p, v)))
    pred = det.predictions("cam1", T0 + 0.1)
    np.testing.assert_allclose(pred, rig["cam1"].project((p + 0.1 * v)[None]), atol=1e-3)
    assert det.predictions("cam1", T0 + 0.6) is None  # stale: full-frame search


def test_roi_predictions_outside_the_image_mean_a_full_frame_search(rig):
    det = detector_logic(rig)
    det.on_tracks(tracks_msg(T0, [500.0, 500.0, 20.0], [0, 0, 0]))
    assert det.predictions("cam0", T0) is None


def test_roi_mode_off_never_predicts(rig):
    det = detector_logic(rig, roi_from_tracks=False)
    det.on_tracks(tracks_msg(T0, truth(0)[0], truth(0)[1]))
    assert det.predictions("cam0", T0) is None


def test_detector_in_roi_mode_still_finds_the_spot(rig):
    det = detector_logic(rig)
    p, v = truth(0.0)
    det.on_tracks(tracks_msg(T0, p, v))
    for k in range(3):
        t = k / RATE
        img = M.image_to_msg(render(rig, "cam2", truth(t)[0]), T0 + t, "cam2_optical", TYPES)
        [(_, out)] = det.on_image("cam2", img)
    frame = M.detections_from_msg(out, "cam2")
    assert det.roi_frames == 3
    assert np.min(np.linalg.norm(frame.uv - rig["cam2"].project(truth(t)[0][None]), axis=1)) < 0.2


# --------------------------------------------------------------------------- capture


def capture_logic(rig, tmp_path, sources):
    params = CaptureParams(
        cameras=("cam0", "cam1"), sources=tuple(sources), publish_compressed=True
    )
    return CaptureLogic(params, rig, TYPES, Clock(T0 + 1.0))


def test_capture_publishes_image_compressed_and_camera_info(rig, tmp_path):
    cap = capture_logic(rig, tmp_path, [f"images:{tmp_path}", f"images:{tmp_path}"])
    img = np.arange(W * H, dtype=np.uint32).reshape(H, W).astype(np.uint16)
    out = dict(cap.frame_messages(Frame("cam0", img, T0, 1)))
    assert set(out) == {"/cam0/image_raw", "/cam0/image_raw/compressed", "/cam0/camera_info"}
    image = through_dds(out["/cam0/image_raw"])
    assert image.encoding == "mono16" and image.header.frame_id == "cam0_optical"
    np.testing.assert_array_equal(M.image_from_msg(image), img)
    np.testing.assert_array_equal(
        M.image_from_msg(through_dds(out["/cam0/image_raw/compressed"])), img
    )
    info = M.camera_info_from_msg(through_dds(out["/cam0/camera_info"]))
    np.testing.assert_allclose(info.K, rig["cam0"].intrinsics.K)
    assert M.stamp_from_msg(image.header) == M.stamp_from_msg(out["/cam0/camera_info"].header)


def test_capture_drops_frames_of_the_wrong_size(rig, tmp_path):
    cap = capture_logic(rig, tmp_path, [f"images:{tmp_path}"] * 2)
    assert cap.frame_messages(Frame("cam1", np.zeros((10, 10), np.uint8), T0, 1)) == []
    assert cap.health["cam1"].dropped["size"] == 1


def test_a_missing_camera_is_an_error_on_diagnostics_and_the_other_keeps_working(rig, tmp_path):
    import cv2

    good = tmp_path / "good"
    good.mkdir()
    for k in range(3):
        cv2.imwrite(str(good / f"{k}.png"), np.full((H, W), 10 * k, np.uint8))
    cap = capture_logic(rig, tmp_path, [f"images:{good}", f"images:{tmp_path / 'unplugged'}"])
    seen = []
    runner_bad = cap.runners[1]
    # While the camera is being retried, diagnostics say so; stop after the first wait.
    runner_bad.wait = lambda delay: (
        seen.append(M.diagnostics_from_msg(through_dds(cap.diagnostics()))) or True
    )
    runner_good = cap.runners[0]
    runner_good.source.pacer.rate = 0.0
    frames = list(runner_good.frames())
    assert list(runner_bad.frames()) == []
    published = [cap.frame_messages(f) for f in frames]
    assert len(published) == 3 and all(len(p) == 3 for p in published)
    statuses = {s["name"]: s for s in seen[0]}
    bad = statuses["camera_capture: cam1"]
    assert bad["level"] == 2 and bad["message"].startswith("reopening in 0.5 s")
    assert "unplugged" in bad["values"]["last_error"]
    good_status = {s["name"]: s for s in M.diagnostics_from_msg(cap.diagnostics())}[
        "camera_capture: cam0"
    ]
    assert good_status["values"]["frames"] == "3" and good_status["values"]["published"] == "3"


def test_capture_rejects_a_source_list_that_does_not_fit_the_cameras(rig):
    with pytest.raises(ConfigError, match="sources: 3 entries for 2 cameras"):
        CaptureLogic(
            CaptureParams(cameras=("cam0", "cam1"), sources=("sim",) * 3), rig, TYPES, Clock()
        )


def test_capture_checks_the_source_size_against_the_calibration(rig, tmp_path):
    import cv2

    folder = tmp_path / "small"
    folder.mkdir()
    cv2.imwrite(str(folder / "0.png"), np.zeros((50, 60), np.uint8))
    cap = CaptureLogic(
        CaptureParams(cameras=("cam0",), sources=(f"images:{folder}",)), rig, TYPES, Clock()
    )
    runner = cap.runners[0]
    runner.wait = lambda d: True
    assert list(runner.frames()) == []
    assert "320x240 calibrated, but the cam0 stream delivers 60x50" in runner.health().last_error


# --------------------------------------------------------------------------- uplink


def test_uplink_sends_the_odometry_to_a_mavlink_peer():
    from pymavlink import mavutil

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as probe:
        probe.bind(("127.0.0.1", 0))
        port = probe.getsockname()[1]
    receiver = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=1, source_component=1
    )
    try:
        from uav_camera_array.config import from_parameters
        from uav_camera_array.mavlink.uplink import UplinkParams

        params = from_parameters(
            UplinkParams, {"link": {"connection": f"udpout:127.0.0.1:{port}"}}, "mavlink_uplink"
        )
        clock = Clock(T0)
        up = UplinkLogic(params, TYPES, clock)
        up.start()
        est = TrackEstimate(T0, 0, (1.0, 2.0, 3.0), (0.5, -0.5, 0.1), np.eye(6) * 0.01)
        assert up.on_odometry(through_dds(M.odometry_to_msg(est, TYPES))) == "sent"
        got = None
        for _ in range(50):
            msg = receiver.recv_match(type="ODOMETRY", blocking=True, timeout=0.1)
            if msg is not None:
                got = msg
                break
        assert got is not None
        # ENU (x east, y north, z up) -> NED (north, east, down)
        assert (got.x, got.y, got.z) == pytest.approx((2.0, 1.0, -3.0), abs=1e-5)
        statuses = M.diagnostics_from_msg(up.diagnostics())
        assert statuses[1]["values"]["outcome.sent"] == "1"
        up.close()
    finally:
        receiver.close()


# --------------------------------------------------------------------------- parameters and QoS


def test_every_parameter_is_declared_with_a_type_and_a_description():
    from uav_camera_array.tracking import TrackerStageParams

    for cls in (
        SharedParams,
        CaptureParams,
        DetectorNodeParams,
        TrackerNodeParams,
        TrackerStageParams,
    ):
        for d in declarations(cls):
            assert d.description, d.name
            assert d.kind in ("bool", "integer", "double", "string", "bool_array", "integer_array",
                              "double_array", "string_array")  # fmt: skip
    kinds = {d.name: d.kind for d in declarations(CaptureParams)}
    assert kinds["cameras"] == "string_array" and kinds["reopen.max_delay"] == "double"
    sel = {d.name: d for d in declarations(SelectionParams, "selection.")}
    assert sel["selection.approach.touchdown"].kind == "double_array"
    assert sel["selection.policy"].dynamic and not sel["selection.policy"].read_only


def test_a_bad_start_value_is_rejected_naming_the_parameter():
    group = SettingsGroup(SelectionParams, "tracker", prefix="selection.")
    with pytest.raises(
        ConfigError, match=r"tracker: selection\.hold_time: -1\.0 is below the minimum 0"
    ):
        group.load({"selection.hold_time": -1.0})


def test_dynamic_changes_are_validated_and_read_only_ones_refused():
    group = SettingsGroup(CaptureParams, "camera_capture")
    group.load({"sources": ["sim"]})
    assert group.change({"stamp_offset": -0.002}).stamp_offset == -0.002
    with pytest.raises(ConfigError, match="stamp_offset: 5.0 is above the maximum"):
        group.change({"stamp_offset": 5.0})
    assert group.settings.stamp_offset == -0.002  # a refused change leaves the settings alone
    with pytest.raises(ConfigError, match="pixel_format cannot change while the node runs"):
        group.change({"pixel_format": "Y16"})


def test_integer_values_are_accepted_for_float_parameters():
    group = SettingsGroup(CaptureParams, "camera_capture")
    assert group.load({"fps": 60}).fps == 60.0


def test_node_glue_parameters_do_not_collide_with_the_stages():
    from uav_camera_array.association import AssociationParams
    from uav_camera_array.detection import DetectorParams
    from uav_camera_array.tracking import TrackerStageParams

    for node_cls, stage_cls in (
        (DetectorNodeParams, DetectorParams),
        (AssociatorNodeParams, AssociationParams),
        (TrackerNodeParams, TrackerStageParams),
    ):
        check_disjoint(
            [
                SettingsGroup(SharedParams, "n"),
                SettingsGroup(node_cls, "n"),
                SettingsGroup(stage_cls, "n"),
            ]
        )


def test_unknown_camera_names_the_parameter(rig):
    with pytest.raises(ConfigError, match="cameras: 'cam9' is not in the calibration"):
        select_cameras(rig, ["cam0", "cam9"], "detector")


def _yaml_lists(node, where=""):
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _yaml_lists(v, f"{where}.{k}" if where else str(k))
    elif isinstance(node, list):
        yield where, node


def test_shipped_parameter_files_are_loadable_by_rcl():
    """rcl's YAML parser refuses empty lists, lists of mappings and mixed-type lists,
    and a null value; any of them stops every node that reads the file."""
    files = sorted((REPO / "config").glob("*.yaml"))
    assert files
    for path in files:
        doc = yaml.safe_load(path.read_text())
        for node, body in doc.items():
            params = body["ros__parameters"]
            for name, values in _yaml_lists(params):
                where = f"{path.name}: {node}.{name}"
                assert values, f"{where}: empty list"
                kinds = {type(v) for v in values}
                assert len(kinds) == 1 and kinds <= {str, int, float, bool}, f"{where}: {kinds}"

            def nulls(n, w=""):
                if isinstance(n, dict):
                    for k, v in n.items():
                        yield from nulls(v, f"{w}.{k}")
                elif n is None:
                    yield w

            assert not list(nulls(params)), (
                f"{path.name}: {node}: null values {list(nulls(params))}"
            )


NODE_GROUPS = {
    "camera_capture": lambda: [SettingsGroup(CaptureParams, "camera_capture")],
    "detector": lambda: _groups("detector", DetectorNodeParams, "uav_camera_array.detection", "DetectorParams"),
    "associator": lambda: _groups("associator", AssociatorNodeParams, "uav_camera_array.association", "AssociationParams"),
    "tracker": lambda: _groups("tracker", TrackerNodeParams, "uav_camera_array.tracking", "TrackerStageParams"),
}  # fmt: skip


def _groups(node, node_cls, module, name):
    import importlib

    stage_cls = getattr(importlib.import_module(module), name)
    return [
        SettingsGroup(SharedParams, node),
        SettingsGroup(node_cls, node),
        SettingsGroup(stage_cls, node),
    ]


@pytest.mark.parametrize("node", sorted(NODE_GROUPS))
def test_each_node_starts_from_the_shipped_parameter_files(node):
    """What the launch file gives a node (pipeline.yaml, then <node>.yaml) is exactly
    what it declares: no unknown names, every value valid."""
    from uav_camera_array.config import flatten

    files = load_parameter_files([REPO / "config"])
    values = flatten({**files.get("**", {}), **files.get(node, {})})
    groups = NODE_GROUPS[node]()
    declared = {d.name for g in groups for d in g.declarations}
    unknown = sorted(set(values) - declared)
    assert not unknown, f"{node}: parameters no group declares: {unknown}"
    for g in groups:
        g.load(values)


def test_uplink_node_starts_from_its_parameter_file():
    from uav_camera_array.config import flatten
    from uav_camera_array.mavlink.uplink import UplinkParams

    files = load_parameter_files([REPO / "config"])
    values = flatten(files.get("mavlink_uplink", {}))
    group = SettingsGroup(UplinkParams, "mavlink_uplink")
    unknown = sorted(set(values) - {d.name for d in group.declarations})
    assert not unknown
    group.load(values)


def test_camera_streams_are_best_effort_and_uav_topics_reliable():
    for topic in (
        "/cam0/image_raw",
        "/cam0/camera_info",
        "/cam0/detections",
        "/cam0/image_raw/compressed",
    ):
        spec = qos.QOS[qos.topic_qos(topic)]
        assert spec.reliability == "best_effort" and spec.depth <= 10
    for topic in ("/uav/observations", "/uav/tracks", "/uav/pose", "/uav/pose_cov", "/uav/odom",
                  "/uav/markers", "/diagnostics"):  # fmt: skip
        assert qos.QOS[qos.topic_qos(topic)].reliability == "reliable"
    assert qos.QOS[qos.topic_qos("/tf_static")].durability == "transient_local"


def test_qos_compatibility_follows_the_dds_request_offered_rules():
    sensor, reliable, latched = qos.QOS["sensor"], qos.QOS["reliable"], qos.QOS["latched"]
    assert qos.compatible(sensor, sensor) and qos.compatible(reliable, sensor)
    # A reliable subscriber (e.g. a default rviz display) gets nothing from a best-effort camera.
    assert not qos.compatible(sensor, reliable)
    assert qos.compatible(latched, reliable) and not qos.compatible(reliable, latched)


def test_stream_health_levels():
    now = [0.0]
    h = StreamHealth("detector: cam0", stale_after=2.0, clock=lambda: now[0])
    assert h.status()["level"] == 0
    now[0] = 2.5
    assert h.status()["level"] == 2 and h.status()["message"] == "no input yet"
    h.receive()
    h.done(0.004, 0.010)
    s = h.status()
    assert s["level"] == 0 and s["values"]["processing_mean_ms"] == pytest.approx(4.0)
    assert s["values"]["latency_mean_ms"] == pytest.approx(10.0)
    h.drop("size")
    assert h.status()["level"] == 1
    now[0] = 10.0
    assert h.status()["level"] == 2 and "no input for 7.5 s" in h.status()["message"]
    assert math.isfinite(h.rate())


# --------------------------------------------------------------------------- the whole graph


def _node_settings(node: str, node_cls, stage_cls):
    from uav_camera_array.config import flatten, load_parameters

    values = flatten(load_parameters([REPO / "config"], node))
    groups = [
        SettingsGroup(SharedParams, node),
        SettingsGroup(node_cls, node),
        SettingsGroup(stage_cls, node),
    ]
    return [g.load(values) for g in groups]


def test_simulated_cameras_to_pose_with_the_shipped_configuration():
    """camera_capture (simulator, bundled demo scenario) -> detector -> associator ->
    tracker, every node on its config/ parameters and every message through CDR.

    The scene has a UAV landing on the glide slope, one circling 50+ m away and a
    runway light: /uav/pose must follow the landing UAV."""
    from uav_camera_array.association import AssociationParams
    from uav_camera_array.calibration.io import load_rig
    from uav_camera_array.detection import DetectorParams
    from uav_camera_array.tracking import TrackerStageParams

    sample = REPO / "bags" / "sample"
    if not (sample / "calib" / "extrinsics.yaml").is_file():
        pytest.skip("the bundled sample recording is not in this checkout")
    rig = load_rig(sample / "calib")
    clock = Clock()
    capture = CaptureLogic(
        CaptureParams(sources=(f"sim:{sample / 'scenario.yaml'}",), rate=0.0), rig, TYPES, clock
    )
    _, dn, ds = _node_settings("detector", DetectorNodeParams, DetectorParams)
    _, an, ast = _node_settings("associator", AssociatorNodeParams, AssociationParams)
    _, tn, ts = _node_settings("tracker", TrackerNodeParams, TrackerStageParams)
    det = DetectorLogic(rig, rig.names, ds, dn, TYPES, clock)
    assoc = AssociatorLogic(rig, rig.names, ast, an, TYPES, clock)
    tracker = TrackerLogic(rig, ts, tn, TYPES, clock)
    streams = [runner.frames() for runner in capture.runners]
    heads = [next(s) for s in streams]
    poses = []
    for _ in range(3 * 20 * 5):  # 5 s of three 20 Hz cameras, in exposure order
        i = min(range(len(heads)), key=lambda j: heads[j].stamp)
        frame, heads[i] = heads[i], next(streams[i])
        clock.t = frame.stamp
        for topic, msg in capture.frame_messages(frame):
            if not topic.endswith("/image_raw"):
                continue
            for _, dets in det.on_image(frame.camera, through_dds(msg)):
                for _, obs in assoc.on_detections(frame.camera, through_dds(dets)):
                    for out_topic, out in tracker.on_observations(through_dds(obs)):
                        if out_topic == "/uav/tracks":
                            assoc.on_tracks(out)
                            det.on_tracks(out)
                        elif out_topic == "/uav/pose":
                            poses.append(out)
    for s in streams:
        s.close()
    assert len(poses) > 50 and det.roi_frames > 0
    truth_rows = np.loadtxt(sample / "truth.csv", delimiter=",", skiprows=1)
    for pose in poses[-20:]:
        # Scenario time = stamp - the node-clock time of scenario t = 0 (the truth's first row).
        t = M.stamp_from_msg(pose.header) - capture.sim_epoch
        p = pose.pose.position
        at = truth_rows[
            np.isclose(truth_rows[:, 0] - truth_rows[0, 0], round(t * 100) / 100, atol=1e-6)
        ]
        dist = {int(r[1]): np.linalg.norm(r[2:5] - [p.x, p.y, p.z]) for r in at}
        assert min(dist, key=dist.get) == 1, dist  # the landing UAV, not the circling one
        assert dist[1] < 2.0  # at 150-300 m range; the other UAV and the light are > 50 m off


def test_every_declared_name_is_a_valid_ros_parameter_name():
    import re

    from uav_camera_array.mavlink.uplink import UplinkParams

    groups = [g for node in NODE_GROUPS.values() for g in node()]
    groups.append(SettingsGroup(UplinkParams, "mavlink_uplink"))
    for g in groups:
        for d in g.declarations:
            # rcl: tokens of letters, digits and underscores, not starting with a digit, joined by dots
            assert re.fullmatch(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*", d.name), (
                d.name
            )
            assert d.name not in ("use_sim_time", "qos_overrides"), d.name  # rclpy's own


def test_the_library_and_the_node_logic_import_without_rclpy():
    import subprocess
    import sys

    code = (
        "import importlib, pkgutil, sys, uav_camera_array\n"
        "skip = ('_node', '.common')\n"
        "for m in pkgutil.walk_packages(uav_camera_array.__path__, 'uav_camera_array.'):\n"
        "    if not m.name.endswith(skip):\n"
        "        importlib.import_module(m.name)\n"
        "print(sorted(n for n in sys.modules if n.split('.')[0] in ('rclpy', 'rcl_interfaces')))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == "[]"
