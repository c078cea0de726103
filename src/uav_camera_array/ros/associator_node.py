"""``ros2 run uav_camera_array associator``: per-camera detections -> ``/uav/observations``.

Frame sets are formed by stamp (cameras need not be triggered together) and
matched across cameras by epipolar geometry; the tracker's ``/uav/tracks``
help resolve ghosts. All callbacks share one callback group: the stage is
stateful and sees the messages one at a time.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from functools import partial
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from .. import association
from ..calibration.io import load_rig
from ..messages import rclpy_types
from .common import ParameterBinding, qos_for, ros_now, run_node
from .logic import (
    DIAGNOSTICS,
    OBSERVATIONS,
    TRACKS,
    AssociatorLogic,
    AssociatorNodeParams,
    SharedParams,
    detections_topic,
    find_calib_dir,
    select_cameras,
    stage_params_class,
)
from .params import SettingsGroup

NODE = "associator"


class AssociatorNode(Node):
    def __init__(self, name: str = NODE, **node_options: Any) -> None:
        """``node_options``: rclpy ``Node`` keywords (``context``, ``parameter_overrides``, ...).

        Raises :class:`~uav_camera_array.errors.UserError` for a bad parameter or calibration.
        """
        super().__init__(name, **node_options)
        source = self.get_name()
        params_cls = stage_params_class(
            association.AssociatorStage, association, "AssociationParams"
        )
        self.shared = SettingsGroup(SharedParams, source)
        self.node_group = SettingsGroup(AssociatorNodeParams, source)
        self.stage_group = SettingsGroup(params_cls, source)
        self.binding = ParameterBinding(self, [self.shared, self.node_group, self.stage_group])
        rig = load_rig(find_calib_dir(self.shared.settings.calib_dir))
        cameras = select_cameras(rig, self.shared.settings.cameras, source)
        self.logic = AssociatorLogic(
            rig,
            cameras,
            self.stage_group.settings,
            self.node_group.settings,
            rclpy_types(),
            ros_now(self),
        )
        self.obs_pub = self.create_publisher(PointCloud2, OBSERVATIONS, qos_for(OBSERVATIONS))
        for cam in cameras:
            topic = detections_topic(cam)
            self.create_subscription(
                PointCloud2, topic, partial(self._on_detections, cam), qos_for(topic)
            )
        self.create_subscription(PointCloud2, TRACKS, self.logic.on_tracks, qos_for(TRACKS))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))
        self.create_timer(self.node_group.settings.diagnostics_period, self._publish_diagnostics)
        self.binding.on_change = self._on_change
        self.get_logger().info(f"associating {', '.join(cameras)}")

    def _on_detections(self, camera: str, msg: Any) -> None:
        for _topic, out in self.logic.on_detections(camera, msg):
            self.obs_pub.publish(out)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.logic.diagnostics())

    def _on_change(self, changed: dict) -> None:
        self.logic.configure(self.node_group.settings, self.stage_group.settings)


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``nodes/associator``."""
    return run_node(AssociatorNode, args, threads=2)


if __name__ == "__main__":
    sys.exit(main())
