"""``uav-camera-array calibrate extrinsics``: camera poses from surveyed control points.

Thin action over :mod:`uav_camera_array.calibration.extrinsics` (NIR landing
paper 2.2): reads the control points (``name,x,y,z``) and their pixels (a CSV
``camera,name,u,v``, or bright spots found in one calibration image per camera,
or in the first image of each camera's stream in a bag, named through
``--initial`` poses or ``--order``), fits every camera, and
writes ``OUT/extrinsics.yaml`` plus ``OUT/extrinsics_report.json``; prints the
per-camera fit, the per-point residuals and the leave-one-out table (Table 6).
Cameras that cannot be placed are named with the reason, and the others written.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from ..calibration.extrinsics import (
    ControlPoints,
    ExtrinsicsError,
    ExtrinsicsResult,
    Sightings,
    calibrate_extrinsics,
    match_spots,
    read_control_points,
    read_sightings,
)
from ..calibration.io import (
    EXTRINSICS_FILE,
    CalibrationError,
    load_extrinsics,
    save_camera_info,
    save_extrinsics,
)
from ..calibration.report import load_intrinsics, write_json
from ..camera import Camera, Intrinsics, Pose

REPORT_FILE = "extrinsics_report.json"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "extrinsics",
        help="camera poses from surveyed control points (DLT + LM, leave-one-out check)",
        description="Fit each camera's pose to surveyed control points (CSV name,x,y,z) seen in "
        "its image: DLT initial pose on undistorted bearings, then Levenberg-Marquardt with the "
        "camera model. Writes OUT/extrinsics.yaml and OUT/extrinsics_report.json and prints "
        "residuals per point and the leave-one-out errors (m).",
    )
    parser.add_argument(
        "--points", type=Path, required=True, metavar="CSV", help="control points name,x,y,z (m)"
    )
    parser.add_argument(
        "--calib",
        type=Path,
        required=True,
        metavar="DIR",
        help="folder with the cameras' intrinsics (<camera>.yaml camera_info)",
    )
    src = parser.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--pixels", type=Path, metavar="CSV", help="pixel positions camera,name,u,v (raw pixels)"
    )
    src.add_argument(
        "--image",
        action="append",
        metavar="CAMERA=IMAGE",
        help="calibration image of a camera; control-point lamps found as bright spots "
        "(repeat per camera)",
    )
    src.add_argument(
        "--bag",
        type=Path,
        metavar="BAG",
        help="rosbag2 with /<camera>/image_raw[/compressed]: the first image of every "
        "camera calibrated in --calib is searched for the lamps",
    )
    parser.add_argument(
        "--initial",
        type=Path,
        metavar="EXTRINSICS",
        help="rough poses (extrinsics.yaml) to name the spots by their nearest projection",
    )
    parser.add_argument(
        "--order",
        metavar="NAMES",
        help="comma-separated control point names of the spots from left to right",
    )
    parser.add_argument(
        "--gate-px",
        type=float,
        default=50.0,
        metavar="PX",
        help="with --initial: a spot farther than this from a projection is not that point",
    )
    add_output_options(parser)
    parser.add_argument("--frame-id", default="map", help="world frame of the control points")
    parser.set_defaults(func=run)


def calibrated_cameras(calib: Path) -> list[str]:
    """Names of the camera_info files (``<camera>.yaml`` with a camera_matrix) in ``calib``.

    Raises:
        ExtrinsicsError: no such folder or no camera_info file in it.
    """
    import yaml

    if not calib.is_dir():
        raise ExtrinsicsError(f"{calib}: no such calibration folder")
    names = []
    for p in sorted(calib.glob("*.yaml")):
        try:
            doc = yaml.safe_load(p.read_text())
        except (OSError, yaml.YAMLError):
            continue
        if isinstance(doc, dict) and "camera_matrix" in doc:
            names.append(p.stem)
    if not names:
        raise ExtrinsicsError(f"{calib}: no camera_info files (<camera>.yaml)")
    return names


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """``-o DIR`` and ``--force`` of the steps that write a calib/ folder (see :func:`output_folder`)."""
    parser.add_argument(
        "-o",
        "--out",
        type=Path,
        default=None,
        metavar="DIR",
        help="output folder: extrinsics.yaml and each placed camera's <camera>.yaml, a "
        "complete calib/ folder (default --calib, which must not hold an extrinsics.yaml "
        "yet unless --force)",
    )
    parser.add_argument(
        "--force",
        action="store_true",
        help="without -o: overwrite --calib's existing extrinsics.yaml",
    )


def output_folder(
    calib: Path, out: Path | None, force: bool, error: type[Exception] = ExtrinsicsError
) -> Path:
    """Where a calibration command writes: ``out``, or ``calib`` when none is given.

    Writing into ``calib`` by default would silently replace the calibration the
    folder holds, so that needs ``-o`` naming it or ``--force``.

    Raises:
        error: no ``-o``, no ``force``, and ``calib`` already has an extrinsics.yaml.
    """
    if out is not None:
        return out
    existing = calib / EXTRINSICS_FILE
    if existing.exists() and not force:
        raise error(
            f"{existing}: exists; give -o DIR for the new calibration "
            "(-o with this folder, or --force, to overwrite it)"
        )
    return calib


def write_intrinsics(
    calib: Path, out_dir: Path, names: Iterable[str], refined: Mapping[str, Intrinsics] | None
) -> list[Path]:
    """Make ``out_dir`` a complete calib/ folder: ``<camera>.yaml`` of each named camera.

    ``refined`` intrinsics are written (also into ``calib`` itself); otherwise, when
    ``out_dir`` is another folder, ``calib``'s files are copied byte for byte (what
    was calibrated with is what goes with the poses). Returns the files written.

    Raises:
        CalibrationError: a file that cannot be read or written.
    """
    written = []
    same = out_dir.resolve() == calib.resolve()
    for name in names:
        dst = out_dir / f"{name}.yaml"
        if refined is not None:
            save_camera_info(dst, refined[name])
        elif not same:
            src = calib / f"{name}.yaml"
            try:
                out_dir.mkdir(parents=True, exist_ok=True)
                shutil.copyfile(src, dst)
            except OSError as exc:
                raise CalibrationError(f"{dst}: cannot copy {src}: {exc.strerror or exc}") from exc
        else:
            continue
        written.append(dst)
    return written


def _parse_images(items: list[str]) -> dict[str, Path]:
    out: dict[str, Path] = {}
    for item in items:
        cam, sep, path = item.partition("=")
        if not sep or not cam or not path:
            raise ExtrinsicsError(f"--image: expected CAMERA=IMAGE, got {item!r}")
        out[cam] = Path(path)
    return out


def read_image(path: Path) -> np.ndarray:
    """A calibration image as a grey array.

    Raises:
        ExtrinsicsError: if the image cannot be read.
    """
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None:
        raise ExtrinsicsError(f"{path}: cannot read the image")
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    return img


def images_from_bag(bag: Path, names: list[str]) -> dict[str, np.ndarray]:
    """The first image of each camera's ``/<camera>/image_raw[/compressed]`` stream.

    Raises:
        BagError: an unusable bag.
        ExtrinsicsError: no camera has an image stream in the bag.
    """
    from ..bagio import BagReader
    from ..messages import image_from_msg

    owner = {}
    for n in names:
        owner[f"/{n}/image_raw"] = n
        owner[f"/{n}/image_raw/compressed"] = n
    out: dict[str, np.ndarray] = {}
    with BagReader(bag, topics=list(owner)) as reader:
        present = {owner[t] for t in reader.topics if t in owner}
        if not present:
            raise ExtrinsicsError(
                f"{bag}: no /<camera>/image_raw[/compressed] stream of {', '.join(names)}"
            )
        for m in reader.messages():
            cam = owner[m.topic]
            if cam not in out:
                out[cam] = image_from_msg(m.msg)
            if len(out) == len(present):
                break
    return out


def spots_in_image(img: np.ndarray) -> np.ndarray:
    """Bright spots (raw pixels, (N, 2)) in a calibration image, with the spot detector.

    Raises:
        DetectionError: if the image is unusable for the detector.
    """
    from ..detection.spot import SpotDetector

    return SpotDetector().detect(img).uv


def sightings_from_images(
    images: dict[str, np.ndarray],
    control: ControlPoints,
    intrinsics: dict[str, Intrinsics],
    initial: dict[str, Pose] | None,
    order: list[str] | None,
    gate_px: float,
    failed: dict[str, str],
) -> dict[str, Sightings]:
    """Find and name the control points in each camera's image; failures go to ``failed``."""
    out: dict[str, Sightings] = {}
    for cam, img in images.items():
        if cam not in intrinsics:
            continue
        uv = spots_in_image(img)
        rough = None
        if order is None:
            if not initial or cam not in initial:
                failed[cam] = (
                    f"{cam}: no rough pose in --initial to name the spots (or give --order)"
                )
                continue
            rough = Camera(cam, intrinsics[cam], initial[cam])
        try:
            out[cam] = match_spots(uv, control, rough, order, gate_px)
        except ExtrinsicsError as exc:
            failed[cam] = f"{cam}: {exc}"
    return out


def report_document(
    result: ExtrinsicsResult, control: ControlPoints, inputs: dict, seconds: float
) -> dict:
    """The JSON report of a run."""
    cams = {}
    for name, fit in result.fits.items():
        cams[name] = {
            "position": fit.camera.center,
            "orientation": fit.camera.pose.quaternion(),
            "position_sigma_m": fit.position_sigma,
            "rms_px": fit.rms_px,
            "initial_pose": fit.method,
            "iterations": fit.iterations,
            "points": {
                n: {"residual_px": r, "error_px": float(np.hypot(*r))}
                for n, r in zip(fit.names, fit.residuals)
            },
        }
    loo = result.loo
    loo_doc = {}
    if loo is not None:
        for i, n in enumerate(loo.names):
            loo_doc[n] = {
                "surveyed": loo.surveyed[i],
                "triangulated": loo.triangulated[i],
                "error_m": loo.error[i],
                "distance_m": float(loo.distance[i]),
                "n_cameras": int(loo.n_cameras[i]),
            }
    return {
        "inputs": inputs,
        "cameras": cams,
        "failed": result.failed,
        "leave_one_out": loo_doc,
        "seconds": seconds,
    }


def format_report(result: ExtrinsicsResult) -> str:
    """Printed tables: per camera, per point residuals, leave-one-out errors."""
    lines = [
        f"{'camera':<10} {'points':>6} {'rms px':>8} {'init':>7}  "
        f"{'position x, y, z (m)':>30}  {'1-sigma (m)':>24}"
    ]
    for name, fit in result.fits.items():
        pos = ", ".join(f"{x:9.3f}" for x in fit.camera.center)
        sig = ", ".join(f"{x:6.3f}" for x in fit.position_sigma)
        lines.append(
            f"{name:<10} {len(fit.names):>6} {fit.rms_px:8.3f} {fit.method:>7}  {pos:>30}  {sig:>24}"
        )
    lines += ["", "residuals (px, projection - measured)"]
    lines.append(f"{'camera':<10} {'point':<10} {'du':>8} {'dv':>8} {'|d|':>8}")
    for name, fit in result.fits.items():
        for n, r in zip(fit.names, fit.residuals):
            lines.append(f"{name:<10} {n:<10} {r[0]:8.3f} {r[1]:8.3f} {np.hypot(*r):8.3f}")
    loo = result.loo
    if loo is not None:
        lines += ["", "leave-one-out (each point triangulated from the others' calibration, m)"]
        lines.append(
            f"{'point':<10} {'X':>10} {'Y':>10} {'Z':>10} {'X`':>10} {'Y`':>10} {'Z`':>10} "
            f"{'dX':>9} {'dY':>9} {'dZ':>9} {'|d|':>8} {'cams':>4}"
        )
        for i, n in enumerate(loo.names):
            s, t, e = loo.surveyed[i], loo.triangulated[i], loo.error[i]
            lines.append(
                f"{n:<10} {s[0]:10.3f} {s[1]:10.3f} {s[2]:10.3f} {t[0]:10.3f} {t[1]:10.3f} "
                f"{t[2]:10.3f} {e[0]:9.4f} {e[1]:9.4f} {e[2]:9.4f} {loo.distance[i]:8.4f} "
                f"{int(loo.n_cameras[i]):>4}"
            )
    return "\n".join(lines)


def run(args: argparse.Namespace, out: TextIO | None = None, err: TextIO | None = None) -> int:
    """Calibrate, write extrinsics.yaml and the report; returns 0 (1 if a camera failed).

    Raises:
        ExtrinsicsError: unusable inputs or no camera placed (the CLI prints it, exits 2).
        CalibrationError: unusable --initial file or unwritable output.
    """
    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    t0 = time.perf_counter()
    out_dir = output_folder(args.calib, args.out, getattr(args, "force", False))
    control = read_control_points(args.points)
    initial = load_extrinsics(args.initial)[1] if args.initial is not None else None
    order = [n.strip() for n in args.order.split(",") if n.strip()] if args.order else None
    if args.pixels is not None:
        sightings = read_sightings(args.pixels)
        names = list(sightings)
        intrinsics, failed = load_intrinsics(args.calib, names)
    elif args.image:
        paths = _parse_images(args.image)
        names = list(paths)
        intrinsics, failed = load_intrinsics(args.calib, names)
        images = {n: read_image(p) for n, p in paths.items() if n in intrinsics}
    else:
        names = calibrated_cameras(args.calib)
        intrinsics, failed = load_intrinsics(args.calib, names)
        images = images_from_bag(args.bag, list(intrinsics))
        for n in intrinsics:
            if n not in images:
                failed[n] = f"{n}: no image stream in {args.bag}"
    if args.pixels is None:
        sightings = sightings_from_images(
            images, control, intrinsics, initial, order, args.gate_px, failed
        )
    result = calibrate_extrinsics(
        intrinsics, control, {n: s for n, s in sightings.items() if n not in failed}, initial
    )
    result.failed = {**failed, **result.failed}
    save_extrinsics(out_dir / EXTRINSICS_FILE, result.poses, args.frame_id)
    infos = write_intrinsics(args.calib, out_dir, result.poses, None)
    inputs = {
        "points": str(args.points),
        "pixels": str(args.pixels) if args.pixels else None,
        "images": args.image,
        "bag": str(args.bag) if getattr(args, "bag", None) else None,
        "calib": str(args.calib),
    }
    write_json(
        out_dir / REPORT_FILE,
        report_document(result, control, inputs, time.perf_counter() - t0),
    )
    out.write(format_report(result) + "\n")
    out.write(
        f"\nwrote {out_dir / EXTRINSICS_FILE}, {out_dir / REPORT_FILE}"
        + "".join(f", {p}" for p in infos)
        + "\n"
    )
    for reason in result.failed.values():
        err.write(f"not placed: {reason}\n")
    return 1 if result.failed else 0
