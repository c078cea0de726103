"""The QoS of every topic of the graph (CONTRACTS.md), as plain data.

Camera streams (``/<camera>/image_raw``, ``camera_info``, ``detections``) are
sensor data: best effort, a small depth, volatile; a late frame is worth less
than the next one, and a reliable image stream over a lossy link stalls the
sender. Everything under ``/uav/`` and ``/diagnostics`` is reliable: a dropped
track update or pose reaches the autopilot late rather than never.
``/tf_static`` is reliable and transient-local, like tf2's static broadcaster,
so late joiners get the camera frames.

:mod:`.common` turns these into ``rclpy.qos.QoSProfile`` objects; the tests
check the contract and the compatibility rules (a reliable subscription cannot
receive from a best-effort publisher) here, without ROS.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class QosSpec:
    reliability: str  # "reliable" | "best_effort"
    durability: str  # "volatile" | "transient_local"
    depth: int


QOS = {
    "sensor": QosSpec("best_effort", "volatile", 5),
    "reliable": QosSpec("reliable", "volatile", 10),
    "latched": QosSpec("reliable", "transient_local", 1),
}


def topic_qos(topic: str) -> str:
    """The QoS kind of a topic of the graph."""
    if topic == "/tf_static":
        return "latched"
    if topic.startswith("/uav/") or topic == "/diagnostics" or topic == "/tf":
        return "reliable"
    if topic.endswith(("/image_raw", "/image_raw/compressed", "/camera_info", "/detections")):
        return "sensor"
    return "reliable"


def compatible(publisher: QosSpec, subscription: QosSpec) -> bool:
    """Whether DDS matches the two (request-vs-offered rules for reliability and durability)."""
    if subscription.reliability == "reliable" and publisher.reliability == "best_effort":
        return False
    if subscription.durability == "transient_local" and publisher.durability == "volatile":
        return False
    return True
