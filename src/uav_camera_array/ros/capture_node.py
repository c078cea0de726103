"""``ros2 run uav_camera_array camera_capture``: cameras -> ``/<camera>/image_raw`` + ``camera_info``.

One node captures one or several cameras (parameter ``cameras``), each in its
own thread; a camera that fails is reported on ``/diagnostics`` and reopened
with back-off while the others carry on. See :mod:`uav_camera_array.capture`
for the sources and :class:`.logic.CaptureLogic` for what is published.
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from typing import Any

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from sensor_msgs.msg import CameraInfo, CompressedImage, Image

from ..calibration.io import load_rig
from ..capture import CaptureArray, CaptureParams
from ..messages import rclpy_types
from .common import ParameterBinding, qos_for, ros_now, run_node
from .logic import (
    DIAGNOSTICS,
    CaptureLogic,
    camera_info_topic,
    compressed_topic,
    find_calib_dir,
    image_topic,
)
from .params import SettingsGroup

NODE = "camera_capture"


class CameraCaptureNode(Node):
    """The capture node; :meth:`close` stops the camera threads."""

    def __init__(self, name: str = NODE, **node_options: Any) -> None:
        """``node_options``: rclpy ``Node`` keywords (``context``, ``parameter_overrides``, ...).

        Raises :class:`~uav_camera_array.errors.UserError` for a bad parameter or calibration.
        """
        super().__init__(name, **node_options)
        self.group = SettingsGroup(CaptureParams, self.get_name())
        self.binding = ParameterBinding(self, [self.group])
        params: CaptureParams = self.group.settings
        rig = load_rig(find_calib_dir(params.calib_dir))
        clock = ros_now(self)
        self.logic = CaptureLogic(params, rig, rclpy_types(), clock)
        self.pubs: dict[str, Any] = {}
        for cam in self.logic.cameras:
            for topic, cls in ((image_topic(cam), Image), (camera_info_topic(cam), CameraInfo)):
                self.pubs[topic] = self.create_publisher(cls, topic, qos_for(topic))
            if params.publish_compressed:
                topic = compressed_topic(cam)
                self.pubs[topic] = self.create_publisher(CompressedImage, topic, qos_for(topic))
        self.diag_pub = self.create_publisher(DiagnosticArray, DIAGNOSTICS, qos_for(DIAGNOSTICS))
        self.array = CaptureArray(self.logic.runners, self._on_frame)
        self.binding.on_change = self._on_change
        self.create_timer(params.diagnostics_period, self._publish_diagnostics)
        self.array.start()
        self.get_logger().info(
            f"capturing {', '.join(self.logic.cameras)} from "
            + ", ".join(r.source.description for r in self.logic.runners)
        )

    def _on_frame(self, frame: Any) -> None:
        # Called from the camera's thread; rclpy publishers are thread safe.
        for topic, msg in self.logic.frame_messages(frame):
            self.pubs[topic].publish(msg)

    def _publish_diagnostics(self) -> None:
        self.diag_pub.publish(self.logic.diagnostics())

    def _on_change(self, changed: dict) -> None:
        params: CaptureParams = changed[self.group]
        for runner in self.logic.runners:
            runner.params = params.reopen
            if hasattr(runner.source, "stamp_offset"):
                runner.source.stamp_offset = params.stamp_offset

    def close(self) -> None:
        self.array.stop()


def main(args: Sequence[str] | None = None) -> int:
    """Entry point of ``nodes/camera_capture``."""
    return run_node(CameraCaptureNode, args, threads=2)


if __name__ == "__main__":
    sys.exit(main())
