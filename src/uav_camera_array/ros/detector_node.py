"""``ros2 run uav_camera_array detector``: ``/<camera>/image_raw`` -> ``/<camera>/detections``.

One detector per camera, each camera in its own callback group so cameras are
processed in parallel and every camera's frames in order. With
``roi_from_tracks`` the tracker's ``/uav/tracks`` are reprojected into each
image and the detector searches around them (ROI mode).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.callback_groups import MutuallyExclusiveCallbackGroup
from rclpy.node import Node
from sensor_msgs.msg import Image, PointCloud2

from .. import detection
from ..calibration.io import load_rig
from ..messages import rclpy_types
from .common import ParameterBinding, qos_for, ros_now, run_node
from .logic import (
    DIAGNOSTICS,
    TRACKS,
    DetectorLogic,
    DetectorNodeParams,
    SharedParams,
    detections_topic,
    find_calib_dir,
    image_topic,
    select_cameras,
    stage_params_class,
)
from .params import SettingsGroup

NODE = "detector"


class DetectorNode(Node):
    def __init__(self, name: str = NODE, **node_options: Any) -> None:
        """``node_options``: rclpy ``Node`` keywords (``context``, ``parameter_overrides``, ...).

        Raises :class:`~uav_camera_array.errors.UserError` for a bad parameter or calibration.
        """
        super().__init__(name, **node_options)
        source = self.get_name()
        params_cls = stage_params_class(detection.make_detector, detection, "DetectorParams")
        self.shared = SettingsGroup(SharedParams, source)
        self.node_group = SettingsGroup(DetectorNodeParams, source)
        self.stage_group = SettingsGroup(params_cls, source)
        self.binding = ParameterBinding(self, [self.shared, self.node_group, self.stage_group])
        rig = load_rig(find_calib_dir(self.shared.settings.calib_dir))
        cameras = select_cameras(rig, self.shared.settings.cameras, source)
        self.logic = DetectorLogic(
            rig,
            cameras,
            self.stage_group.settings,
            self.node_group.settings,
            rclpy_types(),
            ros_now(self),
        )
        self.pubs: dict[str, Any] = {}
        for cam in cameras:
            group = MutuallyExclusiveCallbackGroup()
            out = detections_topic(cam)
            self.pubs[out] = self.create_publisher(PointCloud2, out, qos_for(out))
            topic = image_topic(cam)
            self.create_subscription(
                Image, topic, partial(self._on_image, cam), qos_for(topic), callback_group=group
            )
        self.create_subscription(PointCloud2, TRACKS, self.logic.on_tracks, qos_for(TRACKS))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))
        self.create_timer(self.node_group.settings.diagnostics_period, self._publish_diagnostics)
        self.binding.on_change = self._on_change
        self.get_logger().info(f"detecting in {', '.join(cameras)}")

    def _on_image(self, camera: str, msg: Image) -> None:
        for topic, out in self.logic.on_image(camera, msg):
            self.pubs[topic].publish(out)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.logic.diagnostics())

    def _on_change(self, changed: dict) -> None:
        self.logic.configure(self.node_group.settings, self.stage_group.settings)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``nodes/detector``."""
    return run_node(DetectorNode, args, threads=4)


if __name__ == "__main__":
    sys.exit(main())
