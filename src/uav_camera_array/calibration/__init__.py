"""Camera calibration: file formats (``io``), intrinsics, surveyed extrinsics, self-calibration."""

from __future__ import annotations

from .io import (
    CalibrationError,
    Rig,
    load_camera_info,
    load_extrinsics,
    load_rig,
    save_camera_info,
    save_extrinsics,
    save_rig,
)

__all__ = [
    "CalibrationError",
    "Rig",
    "load_camera_info",
    "load_extrinsics",
    "load_rig",
    "save_camera_info",
    "save_extrinsics",
    "save_rig",
]
