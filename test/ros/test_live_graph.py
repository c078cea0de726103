"""The real nodes in one process under an rclpy executor, fed a small simulated scene.

Needs a ROS 2 Jazzy runtime (skipped where rclpy is absent). Images or
detections are published by a feeder node exactly as a camera / detector would
(sensor-data QoS, stamps on the ROS clock); probes subscribe to what the
pipeline publishes and the assertions read their messages.
"""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from geometry_msgs.msg import PoseStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import ReliabilityPolicy  # noqa: E402
from ros_scene import RATE, render, truth  # noqa: E402
from sensor_msgs.msg import Image, PointCloud2  # noqa: E402

from uav_camera_array import messages as M  # noqa: E402
from uav_camera_array.errors import UserError  # noqa: E402
from uav_camera_array.ros.common import qos_for  # noqa: E402
from uav_camera_array.types import DetectionFrame, Detections  # noqa: E402

TYPES = M.rclpy_types()
NOISE_PX = 0.3


class Probe(Node):
    """Collects what the pipeline publishes."""

    def __init__(self, context) -> None:
        super().__init__("probe", context=context)
        self.got: dict[str, list] = {}
        for topic, cls in (
            ("/uav/pose", PoseStamped),
            ("/uav/odom", Odometry),
            ("/uav/tracks", PointCloud2),
            ("/uav/observations", PointCloud2),
            ("/diagnostics", DiagnosticArray),
            ("/cam0/detections", PointCloud2),
            ("/cam0/image_raw", Image),
        ):
            self.got[topic] = []
            self.create_subscription(
                cls, topic, lambda m, t=topic: self.got[t].append(m), qos_for(topic)
            )

    def statuses(self) -> dict[str, dict]:
        out = {}
        for msg in self.got["/diagnostics"]:
            for s in M.diagnostics_from_msg(msg):
                out[s["name"]] = s
        return out


class Feeder(Node):
    """Publishes the scene at 20 Hz: detections (0.3 px noise) or rendered images."""

    def __init__(self, context, rig, kind: str) -> None:
        super().__init__("feeder", context=context)
        self.rig, self.kind = rig, kind
        self.rng = np.random.default_rng(0)
        self.t0 = self.get_clock().now().nanoseconds * 1e-9
        cls = PointCloud2 if kind == "detections" else Image
        suffix = "detections" if kind == "detections" else "image_raw"
        self.pubs = {
            c: self.create_publisher(cls, f"/{c}/{suffix}", qos_for(f"/{c}/{suffix}"))
            for c in rig.names
        }
        self.create_timer(1.0 / RATE, self._tick)

    def _tick(self) -> None:
        # Stamped now, like a camera: the uplink drops estimates older than max_age.
        stamp = self.get_clock().now().nanoseconds * 1e-9
        t = stamp - self.t0
        p = truth(t)[0]
        for cam in self.rig.cameras:
            if self.kind == "detections":
                uv = cam.project(p[None]) + self.rng.normal(0.0, NOISE_PX, (1, 2))
                frame = DetectionFrame(cam.name, stamp, Detections(uv, [9.0], [500.0]))
                msg = M.detections_to_msg(frame, f"{cam.name}_optical", TYPES)
            else:
                msg = M.image_to_msg(render(cam, p), stamp, f"{cam.name}_optical", TYPES)
            self.pubs[cam.name].publish(msg)

    def position_at(self, stamp: float) -> np.ndarray:
        return truth(stamp - self.t0)[0]


def common(calib_dir) -> list:
    return [Parameter("calib_dir", value=str(calib_dir))]


def test_detections_become_a_pose_odometry_tracks_and_diagnostics(executor, rig, calib_dir):
    from uav_camera_array.ros.associator_node import AssociatorNode
    from uav_camera_array.ros.tracker_node import TrackerNode

    ctx = executor.context
    executor.add(AssociatorNode(context=ctx, parameter_overrides=common(calib_dir)))
    executor.add(TrackerNode(context=ctx, parameter_overrides=common(calib_dir)))
    probe = executor.add(Probe(ctx))
    feeder = executor.add(Feeder(ctx, rig, "detections"))
    assert executor.spin_until(lambda: len(probe.got["/uav/pose"]) >= 30, timeout=30.0)
    last = probe.got["/uav/pose"][-1]
    p = last.pose.position
    expected = feeder.position_at(M.stamp_from_msg(last.header))
    # 0.3 px at ~40 m with f = 300 px: ~0.04 m per view; 0.25 m is > 5 sigma.
    assert np.linalg.norm(np.array([p.x, p.y, p.z]) - expected) < 0.25
    assert last.header.frame_id == "map"
    odom = probe.got["/uav/odom"][-1]
    v = odom.twist.twist.linear
    assert np.linalg.norm(np.array([v.x, v.y, v.z]) - truth(0)[1]) < 0.5
    tracks = M.tracks_from_msg(probe.got["/uav/tracks"][-1])
    assert len(tracks.confirmed()) == 1
    assert executor.spin_until(lambda: "tracker: observations" in probe.statuses(), timeout=5.0)
    statuses = probe.statuses()
    assert statuses["tracker: observations"]["level"] == 0
    assert float(statuses["associator: cam0"]["values"]["rate_hz"]) > 5.0


def test_images_go_through_detector_associator_and_tracker(executor, rig, calib_dir):
    from uav_camera_array.ros.associator_node import AssociatorNode
    from uav_camera_array.ros.detector_node import DetectorNode
    from uav_camera_array.ros.tracker_node import TrackerNode

    ctx = executor.context
    for cls in (DetectorNode, AssociatorNode, TrackerNode):
        executor.add(cls(context=ctx, parameter_overrides=common(calib_dir)))
    probe = executor.add(Probe(ctx))
    feeder = executor.add(Feeder(ctx, rig, "images"))
    assert executor.spin_until(lambda: len(probe.got["/uav/pose"]) >= 20, timeout=40.0)
    det = M.detections_from_msg(probe.got["/cam0/detections"][-1], "cam0")
    stamp = det.stamp
    uv = rig["cam0"].project(feeder.position_at(stamp)[None])
    assert np.min(np.linalg.norm(det.uv - uv, axis=1)) < 0.3
    last = probe.got["/uav/pose"][-1]
    p = last.pose.position
    assert (
        np.linalg.norm(
            np.array([p.x, p.y, p.z]) - feeder.position_at(M.stamp_from_msg(last.header))
        )
        < 0.3
    )


def test_odometry_reaches_an_autopilot_over_mavlink(executor, rig, calib_dir):
    from pymavlink import mavutil

    from uav_camera_array.ros.associator_node import AssociatorNode
    from uav_camera_array.ros.tracker_node import TrackerNode
    from uav_camera_array.ros.uplink_node import MavlinkUplinkNode

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    autopilot = mavutil.mavlink_connection(
        f"udpin:127.0.0.1:{port}", source_system=1, source_component=1
    )
    try:
        ctx = executor.context
        executor.add(AssociatorNode(context=ctx, parameter_overrides=common(calib_dir)))
        executor.add(TrackerNode(context=ctx, parameter_overrides=common(calib_dir)))
        executor.add(
            MavlinkUplinkNode(
                context=ctx,
                parameter_overrides=[
                    Parameter("link.connection", value=f"udpout:127.0.0.1:{port}")
                ],
            )
        )
        executor.add(Feeder(ctx, rig, "detections"))
        got = []

        def received() -> bool:
            msg = autopilot.recv_match(type="ODOMETRY", blocking=False)
            if msg is not None:
                got.append(msg)
            return len(got) >= 5

        assert executor.spin_until(received, timeout=30.0)
        # NED: x north = ENU y, y east = ENU x, z down = -ENU z; the UAV is ~18-20 m up.
        assert -25.0 < got[-1].z < -15.0
    finally:
        autopilot.close()


def test_a_camera_that_is_missing_is_reported_while_the_other_publishes(
    executor, rig, calib_dir, tmp_path
):
    import cv2

    from uav_camera_array.ros.capture_node import CameraCaptureNode

    folder = tmp_path / "cam0"
    folder.mkdir()
    for k in range(40):
        cv2.imwrite(str(folder / f"f{k:03d}.png"), render(rig["cam0"], truth(k / RATE)[0]))
    params = common(calib_dir) + [
        Parameter("cameras", value=["cam0", "cam1"]),
        Parameter("sources", value=[f"images:{folder}", f"images:{tmp_path / 'unplugged'}"]),
        Parameter("loop", value=True),
        Parameter("folder_fps", value=20.0),
        Parameter("reopen.initial_delay", value=0.1),
    ]
    executor.add(CameraCaptureNode(context=executor.context, parameter_overrides=params))
    probe = executor.add(Probe(executor.context))

    def reported() -> bool:
        s = probe.statuses().get("camera_capture: cam1")
        return s is not None and s["level"] == 2 and len(probe.got["/cam0/image_raw"]) >= 10

    assert executor.spin_until(reported, timeout=15.0)
    s = probe.statuses()["camera_capture: cam1"]
    assert "unplugged" in s["values"]["last_error"]
    assert probe.statuses()["camera_capture: cam0"]["level"] == 0
    img = probe.got["/cam0/image_raw"][-1]
    assert img.encoding == "mono8" and (img.width, img.height) == (320, 240)


def test_a_bad_parameter_stops_the_node_naming_it(ros_context, calib_dir):
    from uav_camera_array.ros.tracker_node import TrackerNode

    with pytest.raises(UserError, match=r"selection\.policy"):
        TrackerNode(
            context=ros_context,
            parameter_overrides=common(calib_dir)
            + [Parameter("selection.policy", value="nearest")],
        )


def test_dynamic_parameters_are_validated_and_fixed_ones_refused(executor, calib_dir):
    from uav_camera_array.ros.tracker_node import TrackerNode

    node = executor.add(
        TrackerNode(context=executor.context, parameter_overrides=common(calib_dir))
    )
    ok = node.set_parameters([Parameter("selection.policy", value="approach")])[0]
    assert ok.successful and node.logic.selector.params.policy == "approach"
    bad = node.set_parameters([Parameter("selection.hold_time", value=-1.0)])[0]
    assert not bad.successful and "selection.hold_time" in bad.reason
    fixed = node.set_parameters([Parameter("child_frame_id", value="uav")])[0]
    assert not fixed.successful
    assert node.get_parameter("child_frame_id").value == "base_link"


def test_camera_streams_are_best_effort_and_uav_topics_reliable(executor, rig, calib_dir):
    from uav_camera_array.ros.associator_node import AssociatorNode
    from uav_camera_array.ros.detector_node import DetectorNode
    from uav_camera_array.ros.tracker_node import TrackerNode

    ctx = executor.context
    nodes = [executor.add(cls(context=ctx, parameter_overrides=common(calib_dir)))
             for cls in (DetectorNode, AssociatorNode, TrackerNode)]  # fmt: skip
    executor.spin_until(lambda: False, timeout=0.5)  # let discovery settle
    graph = nodes[0]
    det_pubs = graph.get_publishers_info_by_topic("/cam0/detections")
    assert det_pubs and all(
        i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in det_pubs
    )
    for topic in ("/uav/pose", "/uav/odom", "/uav/tracks", "/uav/observations"):
        pubs = graph.get_publishers_info_by_topic(topic)
        assert pubs and all(
            i.qos_profile.reliability == ReliabilityPolicy.RELIABLE for i in pubs
        ), topic
    image_subs = graph.get_subscriptions_info_by_topic("/cam0/image_raw")
    assert image_subs and all(
        i.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for i in image_subs
    )
    # Every subscription of the graph can receive from every publisher of its topic.
    from rclpy.qos import QoSCompatibility, qos_check_compatible

    for topic in ("/cam0/detections", "/uav/observations", "/uav/tracks"):
        for pub in graph.get_publishers_info_by_topic(topic):
            for sub in graph.get_subscriptions_info_by_topic(topic):
                verdict, reason = qos_check_compatible(pub.qos_profile, sub.qos_profile)
                assert verdict != QoSCompatibility.ERROR, f"{topic}: {reason}"


def test_the_detector_uses_track_predictions_for_roi(executor, rig, calib_dir):
    from uav_camera_array.ros.associator_node import AssociatorNode
    from uav_camera_array.ros.detector_node import DetectorNode
    from uav_camera_array.ros.tracker_node import TrackerNode

    ctx = executor.context
    det = executor.add(DetectorNode(context=ctx, parameter_overrides=common(calib_dir)))
    for cls in (AssociatorNode, TrackerNode):
        executor.add(cls(context=ctx, parameter_overrides=common(calib_dir)))
    executor.add(Feeder(ctx, rig, "images"))
    t_end = time.monotonic() + 40.0
    assert executor.spin_until(
        lambda: det.logic.roi_frames >= 10 or time.monotonic() > t_end, timeout=40.0
    )
    assert det.logic.roi_frames >= 10


def test_tracker_broadcasts_the_camera_frames_on_tf_static(executor, rig, calib_dir):
    from tf2_msgs.msg import TFMessage

    from uav_camera_array.ros.tracker_node import TrackerNode

    ctx = executor.context
    executor.add(
        TrackerNode(
            context=ctx,
            parameter_overrides=common(calib_dir) + [Parameter("publish_tf", value=True)],
        )
    )
    got = []
    listener = executor.add(Node("tf_listener", context=ctx))
    # Transient local: a listener that joins later still gets the latched transforms.
    listener.create_subscription(TFMessage, "/tf_static", got.append, qos_for("/tf_static"))
    assert executor.spin_until(lambda: bool(got), timeout=10.0)
    frames = {t.child_frame_id: t for t in got[-1].transforms}
    assert set(frames) == {f"{c}_optical" for c in rig.names}
    t = frames["cam1_optical"].transform.translation
    np.testing.assert_allclose([t.x, t.y, t.z], rig["cam1"].pose.position, atol=1e-9)
    assert frames["cam1_optical"].header.frame_id == "map"
