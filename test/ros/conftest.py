"""Fixtures of the live ROS 2 tests: an rclpy context, a calibrated test rig, a spinner.

These tests need a ROS 2 (Jazzy) runtime; every test module here starts with
``pytest.importorskip("rclpy")``, so they skip cleanly where rclpy is absent, and
nothing here imports rclpy at module level.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable
from pathlib import Path

import pytest
from ros_scene import make_rig

from uav_camera_array.calibration.io import Rig, save_rig


@pytest.fixture(scope="module")
def rig() -> Rig:
    return make_rig()


@pytest.fixture
def calib_dir(tmp_path: Path, rig: Rig) -> Path:
    path = tmp_path / "calib"
    save_rig(path, rig)
    return path


@pytest.fixture
def ros_context():
    """An rclpy context of its own, so each test starts from a clean graph."""
    import rclpy

    # Keep the test graph off the network and away from other ROS systems (and from
    # another test run on the same machine).
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=10 + os.getpid() % 90)
    yield context
    context.try_shutdown()


@pytest.fixture
def executor(ros_context):
    from rclpy.executors import MultiThreadedExecutor

    ex = MultiThreadedExecutor(num_threads=4, context=ros_context)
    nodes = []

    class Spinner:
        context = ros_context

        def add(self, node):
            nodes.append(node)
            ex.add_node(node)
            return node

        def spin_until(self, done: Callable[[], bool], timeout: float) -> bool:
            deadline = time.monotonic() + timeout
            while time.monotonic() < deadline:
                ex.spin_once(timeout_sec=0.02)
                if done():
                    return True
            return done()

    yield Spinner()
    for node in nodes:
        close = getattr(node, "close", None)
        if callable(close):
            close()
        ex.remove_node(node)
        node.destroy_node()
    ex.shutdown()
