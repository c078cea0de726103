"""``uav-camera-array calibrate intrinsics SOURCE --camera NAME -o DIR``: chessboard/ChArUco.

Thin action over :mod:`uav_camera_array.calibration.intrinsics`: samples frames
from an image folder or a video, rejects blurred frames and repeated views,
detects the board, calibrates the chosen model, and writes ``DIR/<camera>.yaml``
(ROS camera_info), ``DIR/<camera>_intrinsics_report.json`` (RMS, per-image
errors, worst images, rejected frames and why) and ``DIR/<camera>_coverage.png``
(board corners over the image). Prints the result and the worst images.
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TextIO

import cv2
import numpy as np

from ..calibration.intrinsics import (
    IMAGE_SUFFIXES,
    BoardSpec,
    IntrinsicsParams,
    calibrate,
    collect_views,
    coverage,
    frames_from,
)
from ..calibration.io import save_camera_info
from ..calibration.report import plot_coverage, write_json
from ..camera import MODELS
from ..config import from_parameters, to_parameters
from ..progress import StageCallback, StageProgress


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "intrinsics",
        help="intrinsics from chessboard or ChArUco views (image folder or video)",
        description="Calibrate a camera's intrinsics from views of a chessboard (inner corners "
        "COLS x ROWS) or a ChArUco board (squares COLS x ROWS). Writes OUT/<camera>.yaml, "
        "OUT/<camera>_intrinsics_report.json and OUT/<camera>_coverage.png.",
    )
    parser.add_argument("source", type=Path, metavar="SOURCE", help="image folder or video file")
    parser.add_argument("--camera", required=True, help="camera name (file name and camera_name)")
    parser.add_argument("-o", "--out", type=Path, required=True, metavar="DIR", help="calib folder")
    parser.add_argument("--board", choices=("chessboard", "charuco"), default="chessboard")
    parser.add_argument(
        "--cols", type=int, default=9, help="chessboard inner corners / ChArUco squares across"
    )
    parser.add_argument(
        "--rows", type=int, default=6, help="chessboard inner corners / ChArUco squares down"
    )
    parser.add_argument("--square", type=float, default=0.025, metavar="M", help="square size (m)")
    parser.add_argument(
        "--marker", type=float, default=0.0, metavar="M", help="ChArUco marker size (m)"
    )
    parser.add_argument("--dictionary", default="DICT_4X4_50", help="ChArUco ArUco dictionary")
    parser.add_argument("--model", choices=MODELS, default="plumb_bob", help="distortion model")
    parser.add_argument("--stride", type=int, default=15, help="video: use every N-th frame")
    parser.add_argument("--max-views", type=int, default=60, help="most views used")
    parser.set_defaults(func=run)


def run(
    args: argparse.Namespace,
    out: TextIO | None = None,
    err: TextIO | None = None,
    progress: bool | None = None,
) -> int:
    """Calibrate and write the camera_info YAML, report and coverage plot; returns 0.

    Progress (frames read, frames searched for the board) goes to ``err`` (stderr)
    when it is a terminal; ``progress`` True/False forces it on/off.

    Raises:
        IntrinsicsError: unusable source, board or too few views (the CLI prints it, exits 2).
        ConfigError: an out-of-range --stride / --max-views.
        CalibrationError: unwritable output.
    """
    out = out if out is not None else sys.stdout
    t0 = time.perf_counter()
    board = BoardSpec(args.board, args.cols, args.rows, args.square, args.marker, args.dictionary)
    params = from_parameters(
        IntrinsicsParams,
        {"stride": args.stride, "max_views": args.max_views},
        "calibrate intrinsics",
    )
    err = err if err is not None else sys.stderr
    with StageProgress("intrinsics", stream=err, force=bool(progress)) as bar:
        report = bar if progress is not False else None
        frames = frames_from(args.source, params.stride)
        if report is not None:
            frames = _reading(frames, expected_frames(args.source, params.stride), report)
        views, size, rejected = collect_views(frames, board, params, report)
    result = calibrate(views, size, args.model, args.camera)
    result.rejected = rejected
    out_dir: Path = args.out
    info = out_dir / f"{args.camera}.yaml"
    save_camera_info(info, result.intrinsics)
    cover = coverage(views, size)
    worst = result.worst(params.worst)
    intr = result.intrinsics
    report = {
        "source": str(args.source),
        "board": to_parameters(board),
        "model": args.model,
        "image_size": list(size),
        "camera_matrix": intr.K,
        "distortion_coefficients": intr.D,
        "rms_px": result.rms_px,
        "views_used": len(views),
        "per_image_rms_px": result.per_view_px,
        "worst_images": [{"image": n, "rms_px": e} for n, e in worst],
        "rejected": rejected,
        "coverage": cover,
        "parameters": to_parameters(params),
        "seconds": time.perf_counter() - t0,
    }
    report_path = out_dir / f"{args.camera}_intrinsics_report.json"
    write_json(report_path, report)
    plot_path = out_dir / f"{args.camera}_coverage.png"
    plot_coverage(plot_path, size, views, result.per_view_px,
                  f"{args.camera}: {len(views)} views, rms {result.rms_px:.3f} px, coverage {100 * cover:.0f} %")  # fmt: skip
    out.write(
        f"{args.camera}: {args.model} {size[0]}x{size[1]} from {len(views)} views "
        f"({len(rejected)} frames rejected)\n"
        f"  fx {intr.fx:.3f}  fy {intr.fy:.3f}  cx {intr.cx:.3f}  cy {intr.cy:.3f}\n"
        f"  D [{', '.join(f'{d:.6g}' for d in intr.D)}]\n"
        f"  rms {result.rms_px:.4f} px, image coverage {100 * cover:.0f} % of an 8x8 grid\n"
    )
    if worst:
        out.write("  worst images: " + ", ".join(f"{n} {e:.3f} px" for n, e in worst) + "\n")
    out.write(f"wrote {info}, {report_path}, {plot_path}\n")
    return 0


def expected_frames(source: Path, stride: int) -> int | None:
    """How many frames :func:`frames_from` will yield, for the progress total: the
    images of a folder, or a video's frame count (its container's, which may be
    approximate) over ``stride``; None when it is not known (the read then raises)."""
    if source.is_dir():
        return sum(1 for p in source.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
    if not source.is_file():
        return None
    cap = cv2.VideoCapture(str(source))
    try:
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) if cap.isOpened() else 0
    finally:
        cap.release()
    return math.ceil(n / stride) if n > 0 else None


def _reading(
    frames: Iterator[tuple[str, np.ndarray]], total: int | None, report: StageCallback
) -> Iterator[tuple[str, np.ndarray]]:
    report("read", 0, total, "frames")
    for i, frame in enumerate(frames, 1):
        report("read", i, total, "frames")
        yield frame
