"""``uav-camera-array calibrate check DIR``: load and validate a calibration folder.

Prints, per camera, the distortion model, image size, field of view, focal
length, position and pointing; then the baselines between every pair of
cameras. With ``--bag``, each camera's calibrated image size is also checked
against the first image (or camera_info) of its stream in a recording. Bad
files, and a stream whose size disagrees, exit 2 with the one-line
:class:`CalibrationError`; suspicious but loadable values (principal point off
the sensor, strongly non-square pixels, coincident cameras, a single camera, a
camera without a stream in the bag) are warnings.
"""

from __future__ import annotations

import argparse
import json
import math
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
    parser.add_argument(
        "--bag",
        type=Path,
        metavar="BAG",
        help="also check each camera's image size against its stream in this rosbag2 "
        "(/<camera>/image_raw[/compressed] or /<camera>/camera_info)",
    )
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
        # (None where undefined: JSON has no NaN; rig_warnings says why.)
        h, v, d = (a if math.isfinite(a) else None for a in cam.fov_deg())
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
        fov = cam.fov_deg()
        if not all(math.isfinite(a) for a in fov):
            # A distortion polynomial that turns back before the sensor's edge (an
            # over-fitted k2/k3): no ray exists for the pixels beyond the fold.
            out.append(
                f"{src / (cam.name + '.yaml')}: distortion_coefficients: the lens model "
                "cannot be inverted out to the sensor's edge (it folds back inside the "
                "image): pixels beyond the fold have no ray and the field of view is undefined"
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


def stream_topics(name: str) -> tuple[str, ...]:
    """The bag topics that carry camera ``name``'s image size (CONTRACTS.md)."""
    return (f"/{name}/image_raw", f"/{name}/image_raw/compressed", f"/{name}/camera_info")


def stream_sizes(bag: Path, rig: Rig) -> dict[str, tuple[int, int, str]]:
    """``{camera: (width, height, topic)}`` from the first sized message of each camera's
    stream in ``bag``; cameras without a stream are absent.

    Reads only until every camera that has a stream has delivered one message.

    Raises:
        BagError: the bag cannot be opened or is damaged.
        MessageError: a compressed image cannot be decoded.
    """
    from ..bagio import BagReader
    from ..messages import image_from_msg

    owner = {t: cam for cam in rig.names for t in stream_topics(cam)}
    sizes: dict[str, tuple[int, int, str]] = {}
    with BagReader(bag, topics=list(owner)) as reader:
        present = {owner[t] for t in reader.topics if t in owner}
        if not present:
            return sizes
        for m in reader.messages():
            cam = owner[m.topic]
            if cam in sizes:
                continue
            if m.msgtype.endswith("CompressedImage"):
                h, w = image_from_msg(m.msg).shape[:2]
            else:
                w, h = int(m.msg.width), int(m.msg.height)
            sizes[cam] = (int(w), int(h), m.topic)
            if len(sizes) == len(present):
                break
    return sizes


def check_streams(bag: Path, rig: Rig) -> tuple[list[str], list[str]]:
    """Check every camera's calibrated size against ``bag``: (report lines, warnings).

    Raises:
        CalibrationError: the first camera whose stream size disagrees.
        BagError: the bag is unusable.
    """
    sizes = stream_sizes(bag, rig)
    lines, warnings = [f"image sizes in {bag}"], []
    for name in rig.names:
        if name not in sizes:
            warnings.append(
                f"{bag}: no stream for camera {name} ({', '.join(stream_topics(name))})"
            )
            continue
        w, h, topic = sizes[name]
        rig.check_image_size(name, w, h)
        lines.append(f"  {name:<10} {w}x{h} on {topic}: matches")
    return lines, warnings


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
        fov_text = " / ".join(
            "n/a" if fov[k] is None else f"{fov[k]:.2f}"
            for k in ("horizontal", "vertical", "diagonal")
        )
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
        CalibrationError: any unusable file or field, or (``--bag``) a stream whose
            image size disagrees with the calibration (the CLI prints it, exits 2).
        BagError: ``--bag`` names an unusable bag.
    """
    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    rig = load_rig(args.calib)
    summary = rig_summary(rig)
    warnings = rig_warnings(rig)
    stream_lines: list[str] = []
    if getattr(args, "bag", None) is not None:
        stream_lines, stream_warnings = check_streams(args.bag, rig)
        warnings += stream_warnings
    if args.json:
        summary["warnings"] = warnings
        json.dump(summary, out, indent=2)
        out.write("\n")
    else:
        out.write(format_summary(summary) + "\n")
        if stream_lines:
            out.write("\n" + "\n".join(stream_lines) + "\n")
        for warning in warnings:
            err.write(f"warning: {warning}\n")
    return 0
