"""uav_camera_array: a ground array of cameras as a position sensor for UAVs.

The library runs without ROS; only :mod:`uav_camera_array.ros` imports rclpy.
The folder tree reads like the pipeline: ``camera`` and ``calibration`` (geometry),
``detection`` (per-camera spots / ViBe), ``association`` (multi-view matching),
``triangulation`` (DLT + LM), ``tracking`` (3D multi-target tracker),
``mavlink`` (uplink to the autopilot), ``sim`` (synthetic flights), ``pipeline``
(offline replay) and ``commands`` (the ``uav-camera-array`` command line).
"""

from __future__ import annotations

__version__ = "0.1.0"
