"""``uav-camera-array calibrate check DIR``: load and validate a calibration folder.

Prints, per camera, the distortion model, image size, field of view, focal
length, position and pointing; then the baselines between every pair of
cameras. Bad files exit 2 with the one-line :class:`CalibrationError`;
suspicious but loadable values (principal point off the sensor, strongly
non-square pixels, coincident cameras, a single camera) are warnings.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from ..calibration.io import Rig, load_rig

# Pixels whose aspect fy/fx is off 1 by more than this are rare enough on machine-vision
# sensors to suggest a failed calibration.
ASPECT_WARN = 0.05
# Cameras closer than this (m) cannot triangulate anything at range.
MIN_BASELINE_M = 0.05


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "check",
        help="load and validate a calib/ folder; print each camera's model, image size, "
        "field of view and position, and the baselines between cameras",
        description="Load DIR/extrinsics.yaml and DIR/<camera>.yaml (ROS camera_info), check "
        "every field, and summarise the rig. Exits 2 with a one-line reason on bad input.",
    )
    parser.add_argument("calib", type=Path, metavar="DIR", help="calibration folder")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON instead")
    parser.set_defaults(func=run)


def rig_summary(rig: Rig) -> dict[str, Any]:
    """Per-camera facts and the baseline table of ``rig`` as plain data.

    Pointing is the optical axis as azimuth (degrees clockwise from north, +y of
    the ENU world) and elevation above the horizon.
    """
    cameras = []
    for cam in rig:
        intr = cam.intrinsics
        h, v, d = cam.fov_deg()
        axis = cam.pose.rotation[:, 2]
        azimuth = float(np.degrees(np.arctan2(axis[0], axis[1])) % 360.0)
        elevation = float(np.degrees(np.arcsin(np.clip(axis[2], -1.0, 1.0))))
        cameras.append(
            {
                "name": cam.name,
                "model": intr.model,
                "width": intr.width,
                "height": intr.height,
                "fov_deg": {"horizontal": h, "vertical": v, "diagonal": d},
                "focal_px": cam.focal_px,
                "principal_point": [intr.cx, intr.cy],
                "distortion": intr.D.tolist(),
                "position": cam.center.tolist(),
                "azimuth_deg": azimuth,
                "elevation_deg": elevation,
            }
        )
    return {
        "calib": rig.source,
        "frame_id": rig.frame_id,
        "cameras": cameras,
        "baselines_m": rig.baselines().tolist(),
    }


def rig_warnings(rig: Rig) -> list[str]:
    """Loadable but suspicious calibration values, one line each."""
    out = []
    src = Path(rig.source) if rig.source else Path(".")
    for cam in rig:
        intr = cam.intrinsics
        if not (-0.5 <= intr.cx <= intr.width - 0.5 and -0.5 <= intr.cy <= intr.height - 0.5):
            out.append(
                f"{src / (cam.name + '.yaml')}: camera_matrix: principal point "
                f"({intr.cx:.1f}, {intr.cy:.1f}) is off the {intr.width}x{intr.height} sensor"
            )
        if abs(intr.fy / intr.fx - 1.0) > ASPECT_WARN:
            out.append(
                f"{src / (cam.name + '.yaml')}: camera_matrix: fy/fx = {intr.fy / intr.fx:.3f}, "
                "pixels this far from square suggest a failed calibration"
            )
    if len(rig) < 2:
        out.append(f"{src}: only one camera: nothing can be triangulated")
    base = rig.baselines()
    n = len(rig)
    for i in range(n):
        for j in range(i + 1, n):
            if base[i, j] < MIN_BASELINE_M:
                out.append(
                    f"{src / 'extrinsics.yaml'}: cameras {rig.names[i]} and {rig.names[j]} are "
                    f"{base[i, j]:.3f} m apart: no baseline to triangulate with"
                )
    return out


def format_summary(summary: dict[str, Any]) -> str:
    """The human-readable report of :func:`rig_summary`."""
    cams = summary["cameras"]
    lines = [f"{summary['calib']}: {len(cams)} cameras, frame {summary['frame_id']}", ""]
    header = (
        f"{'camera':<10} {'model':<20} {'size':>10}  {'fov h / v / diag (deg)':>24}  "
        f"{'f (px)':>8}  {'position x, y, z (m)':>28}  {'az / el (deg)':>14}"
    )
    lines.append(header)
    for c in cams:
        fov = c["fov_deg"]
        size = f"{c['width']}x{c['height']}"
        fov_text = f"{fov['horizontal']:.2f} / {fov['vertical']:.2f} / {fov['diagonal']:.2f}"
        pos = ", ".join(f"{x:8.2f}" for x in c["position"])
        pointing = f"{c['azimuth_deg']:.1f} / {c['elevation_deg']:.1f}"
        lines.append(
            f"{c['name']:<10} {c['model']:<20} {size:>10}  {fov_text:>24}  "
            f"{c['focal_px']:8.1f}  {pos:>28}  {pointing:>14}"
        )
    lines += ["", "baselines (m)"]
    names = [c["name"] for c in cams]
    width = max(8, *(len(n) + 1 for n in names))
    lines.append(" " * width + "".join(f"{n:>{width}}" for n in names))
    for name, row in zip(names, summary["baselines_m"]):
        cells = "".join(
            f"{'-':>{width}}" if a == name else f"{d:>{width}.2f}" for a, d in zip(names, row)
        )
        lines.append(f"{name:<{width}}{cells}")
    return "\n".join(lines)


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Load, validate and summarise ``args.calib``; returns 0.

    Raises:
        CalibrationError: any unusable file or field (the CLI prints it and exits 2).
    """
    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    rig = load_rig(args.calib)
    summary = rig_summary(rig)
    if args.json:
        summary["warnings"] = rig_warnings(rig)
        json.dump(summary, out, indent=2)
        out.write("\n")
    else:
        out.write(format_summary(summary) + "\n")
        for warning in rig_warnings(rig):
            err.write(f"warning: {warning}\n")
    return 0
