"""``ros2 run uav_camera_array mavlink_uplink``: ``/uav/odom`` -> MAVLink to the autopilot.

A thin wrapper over :class:`uav_camera_array.mavlink.uplink.Uplink`: each
odometry (or ``/uav/pose_cov``, per ``input_topic``) is handed to it, a timer
polls the link at ``poll_rate`` (heartbeats, rate limit, reconnects) and its
status goes out on ``/diagnostics``.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from rclpy.node import Node

from ..mavlink.uplink import UplinkParams
from ..messages import rclpy_types
from .common import ParameterBinding, qos_for, ros_now, run_node
from .logic import DIAGNOSTICS, UplinkLogic
from .params import SettingsGroup

NODE = "mavlink_uplink"


class MavlinkUplinkNode(Node):
    def __init__(self, name: str = NODE, **node_options: Any) -> None:
        """``node_options``: rclpy ``Node`` keywords (``context``, ``parameter_overrides``, ...).

        Raises :class:`~uav_camera_array.errors.UserError` for a bad parameter or calibration.
        """
        super().__init__(name, **node_options)
        self.group = SettingsGroup(UplinkParams, self.get_name())
        self.binding = ParameterBinding(self, [self.group])
        params: UplinkParams = self.group.settings
        self.logic = UplinkLogic(params, rclpy_types(), ros_now(self))
        topic = params.input_topic
        if self.logic.input_kind == "pose_cov":
            self.create_subscription(
                PoseWithCovarianceStamped, topic, self.logic.on_pose_cov, qos_for(topic)
            )
        else:
            self.create_subscription(Odometry, topic, self.logic.on_odometry, qos_for(topic))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))
        self.create_timer(1.0 / params.poll_rate, self.logic.poll)
        self.create_timer(1.0, self._publish_diagnostics)
        self.logic.start()
        self.get_logger().info(f"uplink on {params.link.connection} from {topic}")

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.logic.diagnostics())

    def close(self) -> None:
        self.logic.close()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``nodes/mavlink_uplink``."""
    return run_node(MavlinkUplinkNode, args, threads=1)


if __name__ == "__main__":
    sys.exit(main())
