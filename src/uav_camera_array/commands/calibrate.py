"""``uav-camera-array calibrate {check,intrinsics,extrinsics,selfcal}``."""

from __future__ import annotations

import argparse
import importlib

SUBCOMMANDS = ("check", "intrinsics", "extrinsics", "selfcal")


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="camera calibration: check a calib/ folder; intrinsics (chessboard); "
        "extrinsics (surveyed control points); selfcal (a UAV flight)",
    )
    sub = parser.add_subparsers(dest="calibrate_command", metavar="STEP", required=True)
    for name in SUBCOMMANDS:
        importlib.import_module(f"{__package__}.calibrate_{name}").register(sub)
