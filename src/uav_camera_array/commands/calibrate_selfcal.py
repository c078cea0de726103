"""``uav-camera-array calibrate selfcal DETECTIONS.csv --calib DIR (--baseline A B M | --survey CSV)``.

Thin action over :mod:`uav_camera_array.calibration.selfcal` (fisheye anti-UAV
paper 3.1): reads a flight's detections CSV and the cameras' intrinsics
(``DIR/<camera>.yaml``), self-calibrates the array, and writes
``OUT/extrinsics.yaml`` (the cameras that could be placed; ``frame_id: map`` with
``--survey``, ``selfcal_<CAM_A>`` with ``--baseline``, whose frame is local), each
placed camera's ``OUT/<camera>.yaml`` (the given intrinsics, or with
``--refine-intrinsics`` the refined ones), plus
``OUT/selfcal_report.json`` and ``OUT/selfcal.png`` (top and front view of the
cameras and the reconstructed flight). Prints per camera the sightings, inliers,
residual rms and clock; cameras that could not be placed are named with the
reason (exit status 1, the others still written). The result is judged
(:func:`~uav_camera_array.calibration.selfcal.judge`): its ``status`` (ok,
suspect, failed) and warnings go to the report and stderr; a failed result is
still written but exits 1 with a one-line reason.

Settings come from the ``selfcal`` section of ``--config`` parameter files (see
:class:`~uav_camera_array.calibration.selfcal.SelfCalParams`); the options below
override them.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

from ..calibration.extrinsics import read_control_points
from ..calibration.io import EXTRINSICS_FILE, save_extrinsics
from ..calibration.report import load_intrinsics, plot_rig_and_flight, write_json
from ..calibration.selfcal import (
    BaselineScale,
    SelfCalError,
    SelfCalParams,
    SelfCalResult,
    SurveyScale,
    self_calibrate,
)
from ..config import (
    from_parameters,
    load_parameter_files,
    load_parameters,
    to_parameters,
    unflatten,
)
from ..csvio import read_detections
from ..progress import StageProgress
from .calibrate_extrinsics import add_output_options, output_folder, write_intrinsics

REPORT_FILE = "selfcal_report.json"
PLOT_FILE = "selfcal.png"
NODE = "selfcal"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "selfcal",
        help="self-calibrate the array's extrinsics (and clocks) from a UAV flight",
        description="Pair sightings across free-running cameras by stamp, estimate relative "
        "poses (essential matrix, PnP), each camera's clock offset and rate, and bundle-adjust "
        "poses, clocks and the flight. Scale from one measured baseline or >= 3 surveyed "
        "camera positions. Writes OUT/extrinsics.yaml, OUT/selfcal_report.json, OUT/selfcal.png.",
    )
    parser.add_argument("detections", type=Path, metavar="DETECTIONS.csv", help="detections CSV")
    parser.add_argument(
        "--calib",
        type=Path,
        required=True,
        metavar="DIR",
        help="folder with <camera>.yaml intrinsics",
    )
    scale = parser.add_mutually_exclusive_group(required=True)
    scale.add_argument(
        "--baseline",
        nargs=3,
        metavar=("CAM_A", "CAM_B", "METRES"),
        help="measured distance between two cameras' optical centres (sets the scale); "
        "the poses are then in a local frame selfcal_<CAM_A>, not map: origin at CAM_A, "
        "z up the cameras' ground plane, x towards CAM_B",
    )
    scale.add_argument(
        "--survey",
        type=Path,
        metavar="CSV",
        help="surveyed camera positions name,x,y,z of >= 3 cameras (scale and world frame)",
    )
    add_output_options(parser)
    parser.add_argument(
        "--refine-intrinsics",
        action="store_true",
        help="also refine focal length and principal point",
    )
    parser.add_argument(
        "--max-offset", type=float, default=None, metavar="S",
        help="largest clock offset between cameras searched (s)",
    )  # fmt: skip
    parser.add_argument(
        "--config", type=Path, action="append", default=[], metavar="FILE|DIR",
        help=f"ROS 2 parameter file or folder (e.g. config/) with a '{NODE}' section; its "
        "shared '/**' names that selfcal does not use are ignored (repeatable)",
    )  # fmt: skip
    parser.add_argument(
        "--frame-id",
        default=None,
        help="frame_id written to extrinsics.yaml (default: map with --survey; with "
        "--baseline selfcal_<CAM_A>, the local frame it defines, which is not map)",
    )
    parser.set_defaults(func=run)


def config_parameters(paths: Sequence[Path]) -> dict[str, Any]:
    """The ``selfcal`` parameters of these files (folders: their ``*.yaml``).

    ``/**`` applies first, then the ``selfcal`` section. ``/**``
    (``config/pipeline.yaml``) also carries what only the pipeline's nodes declare
    (``calib_dir``, ``cameras``, ``use_sim_time``), so names that come from it and
    that selfcal does not know are dropped, as the ROS nodes ignore undeclared
    overrides. The ``selfcal`` section of each file is checked strictly, the error
    naming that file.

    Raises:
        ConfigError: an unreadable file, or an unknown name or bad value in a
            ``selfcal`` section.
    """
    files = load_parameter_files(paths)
    known = {f.name for f in dataclasses.fields(SelfCalParams)}
    own = unflatten(files.get(NODE, {}))
    foreign = set(unflatten(files.get("**", {}))) - known - set(own)
    for path in _yaml_files(paths):
        section = load_parameter_files([path]).get(NODE)
        if section:
            from_parameters(SelfCalParams, section, f"{path}: {NODE}")
    params = unflatten(load_parameters(paths, NODE))
    return {k: v for k, v in params.items() if k not in foreign}


def _yaml_files(paths: Sequence[Path]) -> list[Path]:
    """The files :func:`~uav_camera_array.config.load_parameter_files` reads, in order."""
    out: list[Path] = []
    for p in map(Path, paths):
        out.extend(sorted(p.glob("*.yaml")) if p.is_dir() else [p])
    return out


def build_params(args: argparse.Namespace) -> SelfCalParams:
    """Settings from ``--config`` files, then the command-line overrides.

    Raises:
        ConfigError: a bad parameter file or value.
    """
    raw = config_parameters(args.config) if args.config else {}
    source = ", ".join(map(str, args.config)) if args.config else NODE
    params = from_parameters(SelfCalParams, raw, source)
    if args.refine_intrinsics:
        params = dataclasses.replace(params, refine_intrinsics=True)
    if args.max_offset is not None:
        params = from_parameters(
            SelfCalParams, {**to_parameters(params), "max_offset": args.max_offset}, "--max-offset"
        )
    return params


def parse_scale(args: argparse.Namespace) -> BaselineScale | SurveyScale:
    """The scale input.

    Raises:
        SelfCalError: a non-positive or non-numeric baseline.
        ExtrinsicsError: an unreadable survey CSV.
    """
    if args.baseline is not None:
        a, b, m = args.baseline
        try:
            metres = float(m)
        except ValueError:
            raise SelfCalError(f"--baseline: METRES: expected a number, got {m!r}") from None
        if not metres > 0 or a == b:
            raise SelfCalError(
                f"--baseline: expected two different cameras and a positive distance, got {a} {b} {m}"
            )
        return BaselineScale(a, b, metres)
    pts = read_control_points(args.survey)
    return SurveyScale({n: pts.xyz[i] for i, n in enumerate(pts.names)})


def frame_id(args: argparse.Namespace) -> str:
    """The frame_id to write: ``--frame-id``, else ``map`` for a survey (its
    positions are in the world frame) and ``selfcal_<CAM_A>`` for a baseline,
    whose frame is the local one it defines: calling it ``map`` would let a replay
    compare it with map-frame truth and silently score nonsense."""
    if args.frame_id is not None:
        return args.frame_id
    return f"selfcal_{args.baseline[0]}" if args.baseline is not None else "map"


def local_frame_note(args: argparse.Namespace, frame: str) -> str | None:
    """The one line telling a ``--baseline`` user what frame the poses are in."""
    if args.baseline is None:
        return None
    a, b, _ = args.baseline
    return (
        f"poses in a local frame (origin {a}, x towards {b}, z up the cameras' ground plane), "
        f"frame_id {frame}: not the world frame map, which --survey of >= 3 camera "
        "positions in map gives"
    )


def report_document(
    result: SelfCalResult, params: SelfCalParams, inputs: dict, seconds: float
) -> dict:
    """The JSON report of a run."""
    cams = {}
    for name, cam in result.cameras.items():
        r = result.reports[name]
        cams[name] = {
            "position": cam.center,
            "orientation": cam.pose.quaternion(),
            "focal_px": [cam.intrinsics.fx, cam.intrinsics.fy],
            "principal_point": [cam.intrinsics.cx, cam.intrinsics.cy],
            "sightings": r.n_sightings,
            "inliers": r.n_inliers,
            "rms_px": r.rms_px,
            "median_px": r.median_px,
            "clock_offset_s": r.offset,
            "clock_rate": r.rate,
        }
    return {
        "inputs": inputs,
        "clock_model": "t_true = t + offset + rate * (t - t0), reference camera offset = rate = 0",
        "status": result.status,
        "warnings": result.warnings,
        "reference_camera": result.reference,
        "t0": result.t0,
        "cameras": cams,
        "excluded": result.excluded,
        "trajectory_points": int(result.trajectory.shape[0]),
        "stats": result.stats,
        "parameters": to_parameters(params),
        "seconds": seconds,
    }


def format_report(result: SelfCalResult) -> str:
    """The printed per-camera table."""
    lines = [
        f"{'camera':<10} {'sightings':>9} {'inliers':>8} {'rms px':>7} {'offset s':>9} "
        f"{'rate ppm':>9}  {'position x, y, z (m)':>30}"
    ]
    for name, cam in result.cameras.items():
        r = result.reports[name]
        # round(x, 3) + 0.0: a coordinate that is 0 up to rounding prints 0.000, not -0.000
        pos = ", ".join(f"{round(float(x), 3) + 0.0:9.3f}" for x in cam.center)
        lines.append(
            f"{name:<10} {r.n_sightings:>9} {r.n_inliers:>8} {r.rms_px:7.3f} {r.offset:+9.4f} "
            f"{1e6 * r.rate:+9.1f}  {pos:>30}"
        )
    lines.append(f"reference clock: {result.reference}")
    lines.append(
        f"status: {result.status}"
        + (f": {len(result.warnings)} warning(s) on stderr" if result.warnings else "")
    )
    rounds = result.stats.get("adjustment_rounds", [])
    if rounds:
        # the rms alone can rise over a round: it is only the reprojection part of
        # what the round minimises, which also holds the flight's acceleration prior
        lines.append(
            "adjustment rounds: rms = reprojection error over all the round's sightings, "
            "unweighted, before -> after; each round minimises it (Huber-weighted) plus the "
            "flight's acceleration prior, so it can rise while the fit improves"
        )
    for info in rounds:
        limit = " (stopped at the iteration limit)" if _stopped_at_limit(info) else ""
        lines.append(
            f"adjustment {'+'.join(info['cameras'])}: {info['n_sightings']} sightings, "
            f"{info['n_parameters']} parameters, rms {info['initial_rms_px']:.3f} -> "
            f"{info['final_rms_px']:.3f} px{limit} in {info['seconds']:.2f} s"
        )
    return "\n".join(lines)


def _stopped_at_limit(info: dict) -> bool:
    """Whether an adjustment round ended at ``max_nfev`` rather than converging (the
    LM solver says ``converged``; SciPy's trf ``status`` 0 is the evaluation limit)."""
    if "converged" in info:
        return not info["converged"]
    return info.get("status") == 0


def run(
    args: argparse.Namespace,
    out: TextIO | None = None,
    err: TextIO | None = None,
    progress: bool | None = None,
) -> int:
    """Self-calibrate and write the calibration and the report; 0, or 1 if a camera
    could not be placed or the result was judged failed (still written).

    Progress (detection frames read, then each stage of the calibration) goes to
    ``err`` (stderr) when it is a terminal; ``progress`` True/False forces it on/off.

    Raises:
        SelfCalError / CsvError / ConfigError / CalibrationError: unusable input or
            output (the CLI prints the one line and exits 2).
    """
    out = out if out is not None else sys.stdout
    err = err if err is not None else sys.stderr
    t0 = time.perf_counter()
    out_dir = output_folder(args.calib, args.out, getattr(args, "force", False), SelfCalError)
    params = build_params(args)
    scale = parse_scale(args)
    with StageProgress("selfcal", stream=err, force=bool(progress)) as bar:
        report = bar if progress is not False else None
        frames = []
        for frame in read_detections(args.detections):
            frames.append(frame)
            if report is not None:
                report("read", len(frames), None, "frames")
        if not frames:
            raise SelfCalError(f"{args.detections}: no detections")
        names = list(dict.fromkeys(f.camera for f in frames))
        intrinsics, missing = load_intrinsics(args.calib, names)
        result = self_calibrate(
            frames, intrinsics, scale, params, excluded=missing, progress=report
        )
    frame_name = frame_id(args)
    save_extrinsics(
        out_dir / EXTRINSICS_FILE, {n: c.pose for n, c in result.cameras.items()}, frame_name
    )
    refined = {n: c.intrinsics for n, c in result.cameras.items()}
    infos = write_intrinsics(
        args.calib, out_dir, result.cameras, refined if params.refine_intrinsics else None
    )
    inputs = {
        "detections": str(args.detections),
        "calib": str(args.calib),
        "baseline": args.baseline,
        "survey": str(args.survey) if args.survey else None,
        "frame_id": frame_name,
    }
    write_json(
        out_dir / REPORT_FILE, report_document(result, params, inputs, time.perf_counter() - t0)
    )
    plot_rig_and_flight(
        out_dir / PLOT_FILE, result.cameras, result.trajectory,
        f"self-calibration from {args.detections.name}",
    )  # fmt: skip
    out.write(format_report(result) + "\n")
    out.write(
        f"wrote {out_dir / EXTRINSICS_FILE}, {out_dir / REPORT_FILE}, {out_dir / PLOT_FILE}"
        + "".join(f", {p}" for p in infos)
        + "\n"
    )
    note = local_frame_note(args, frame_name)
    if note is not None:
        out.write(note + "\n")
    for reason in result.excluded.values():
        err.write(f"not placed: {reason}\n")
    for warning in result.warnings:
        err.write(f"warning: {warning}\n")
    if result.status == "failed":
        # written anyway (never lose what was computed: the report and plot show
        # what went wrong), but a script must not take it for a calibration
        err.write(
            f"selfcal: the calibration is unusable ({result.warnings[0]}); written to "
            f"{out_dir} for inspection only, see {REPORT_FILE} status\n"
        )
        return 1
    return 1 if result.excluded else 0
