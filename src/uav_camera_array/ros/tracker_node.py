"""``ros2 run uav_camera_array tracker``: ``/uav/observations`` -> tracks, markers, pose, odometry.

Triangulates each frame set's groups, tracks in 3D, and publishes the target
chosen by :mod:`uav_camera_array.selection` (parameters ``selection.*``) on
``/uav/pose``, ``/uav/pose_cov`` and ``/uav/odom``. With ``publish_tf`` it
also broadcasts the static ``map -> <camera>_optical`` transforms.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2
from visualization_msgs.msg import MarkerArray

from .. import tracking
from ..calibration.io import load_rig
from ..messages import rclpy_types
from .common import ParameterBinding, qos_for, ros_now, run_node
from .logic import (
    DIAGNOSTICS,
    MARKERS,
    OBSERVATIONS,
    ODOM,
    POSE,
    POSE_COV,
    TRACKS,
    SharedParams,
    TrackerLogic,
    TrackerNodeParams,
    find_calib_dir,
    stage_params_class,
)
from .params import SettingsGroup

NODE = "tracker"


class TrackerNode(Node):
    def __init__(self, name: str = NODE, **node_options: Any) -> None:
        """``node_options``: rclpy ``Node`` keywords (``context``, ``parameter_overrides``, ...).

        Raises :class:`~uav_camera_array.errors.UserError` for a bad parameter or calibration.
        """
        super().__init__(name, **node_options)
        source = self.get_name()
        params_cls = stage_params_class(tracking.TrackerStage, tracking, "TrackerStageParams")
        self.shared = SettingsGroup(SharedParams, source)
        self.node_group = SettingsGroup(TrackerNodeParams, source)
        self.stage_group = SettingsGroup(params_cls, source)
        self.binding = ParameterBinding(self, [self.shared, self.node_group, self.stage_group])
        rig = load_rig(find_calib_dir(self.shared.settings.calib_dir))
        self.logic = TrackerLogic(
            rig, self.stage_group.settings, self.node_group.settings, rclpy_types(), ros_now(self)
        )
        kinds = {
            TRACKS: PointCloud2,
            MARKERS: MarkerArray,
            POSE: PoseStamped,
            POSE_COV: PoseWithCovarianceStamped,
            ODOM: Odometry,
        }
        self.pubs = {t: self.create_publisher(cls, t, qos_for(t)) for t, cls in kinds.items()}
        self.create_subscription(
            PointCloud2, OBSERVATIONS, self._on_observations, qos_for(OBSERVATIONS)
        )
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))
        self.create_timer(self.node_group.settings.diagnostics_period, self._publish_diagnostics)
        self._tf = None
        if self.node_group.settings.publish_tf:
            from tf2_ros.static_transform_broadcaster import StaticTransformBroadcaster

            self._tf = StaticTransformBroadcaster(self)
            self._tf.sendTransform(self.logic.static_transforms())
        self.binding.on_change = self._on_change
        self.get_logger().info(
            f"tracking with {len(rig)} cameras; /uav/pose policy {self.logic.selector.params.policy}"
        )

    def _on_observations(self, msg: PointCloud2) -> None:
        for topic, out in self.logic.on_observations(msg):
            self.pubs[topic].publish(out)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.logic.diagnostics())

    def _on_change(self, changed: dict) -> None:
        if self.logic.configure(self.node_group.settings, self.stage_group.settings):
            self.get_logger().warning("tracking parameters changed: tracks restarted")


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``nodes/tracker``."""
    return run_node(TrackerNode, args, threads=2)


if __name__ == "__main__":
    sys.exit(main())
