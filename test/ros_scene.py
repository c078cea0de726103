"""The small simulated scene of the node tests: test_node_logic.py and the live ROS 2 tests in ros/."""

from __future__ import annotations

import numpy as np

from uav_camera_array.calibration.io import Rig
from uav_camera_array.camera import Camera, Intrinsics, Pose

W, H, F = 320, 240, 300.0
RATE = 20.0


def make_rig() -> Rig:
    """Three cameras around the flight volume."""
    K = np.array([[F, 0, W / 2 - 0.5], [0, F, H / 2 - 0.5], [0, 0, 1]])
    target = np.array([0.0, 0.0, 20.0])
    positions = [(-25.0, -20.0, 2.0), (25.0, -20.0, 2.0), (0.0, 30.0, 2.0)]
    cams = [
        Camera(
            f"cam{i}",
            Intrinsics(W, H, K, "plumb_bob", np.zeros(5), f"cam{i}"),
            Pose.look_at(p, target),
        )
        for i, p in enumerate(positions)
    ]
    return Rig(cams)


def truth(t: float) -> tuple[np.ndarray, np.ndarray]:
    """The UAV: a straight line at 3.2 m/s."""
    velocity = np.array([3.0, 1.0, 0.5])
    return np.array([-4.0, -1.0, 18.0]) + velocity * t, velocity


def render(
    camera: Camera, position: np.ndarray, peak: float = 200.0, sigma: float = 1.0
) -> np.ndarray:
    """A dark mono8 frame with the UAV's lamp as a Gaussian spot."""
    uv = camera.project(np.asarray(position, dtype=np.float64)[None])[0]
    vv, uu = np.mgrid[0:H, 0:W]
    img = 4.0 + peak * np.exp(-((uu - uv[0]) ** 2 + (vv - uv[1]) ** 2) / (2 * sigma**2))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
