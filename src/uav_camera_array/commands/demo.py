"""``uav-camera-array demo [-o OUT]``: the bundled sample flight through the whole pipeline.

Replays ``bags/sample/`` (a simulated recording with its ``calib/`` and
ground truth, see ``bags/README.md``) exactly as ``replay`` would, then prints
the accuracy against the truth and where the outputs are. The sample is found
in the source checkout or, after ``pip install .``, under
``<prefix>/share/uav_camera_array/bags`` (setup.py ``data_files``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..errors import UserError
from ..pipeline import find_data, replay
from .replay import add_force_option, check_workers, print_summary

SAMPLE = "sample"


class DemoError(UserError):
    """The bundled sample recording cannot be found or used."""


def sample_bag() -> tuple[Path, Path]:
    """(bag folder, calib folder) of the bundled sample; raises :class:`DemoError` if absent.

    The sample is what ``uav-camera-array simulate`` writes: a rosbag2 folder
    that also holds the true calibration in ``calib/`` and ``truth.csv``.
    """
    bag = find_data("bags", SAMPLE, marker="metadata.yaml")
    if bag is None:
        raise DemoError(
            f"the sample recording bags/{SAMPLE}/ is not installed (reinstall the package, "
            "or run `uav-camera-array replay BAG --calib DIR -o OUT` on a bag of your own)"
        )
    calib = bag / "calib"
    if not (calib / "extrinsics.yaml").is_file():
        raise DemoError(f"{calib}: the sample recording has no calibration (extrinsics.yaml)")
    return bag, calib


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="replay the bundled sample bag through the whole pipeline and report accuracy "
        "against its ground truth",
        description="Replay the bundled sample recording (3 NIR cameras, a landing and a "
        "circling UAV, 20 s; see bags/README.md) exactly as `replay` would, print the "
        "accuracy against its ground truth (per-axis RMSE, MOTA, identity switches) and "
        "where the outputs are.",
    )
    parser.add_argument(
        "-o",
        "--out",
        type=Path,
        default=Path("demo_out"),
        metavar="OUT",
        help="output folder (default: ./demo_out; an earlier demo's outputs there are replaced)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="parallel decode + detection lanes (default: CPU count)",
    )
    add_force_option(parser)
    parser.add_argument("--no-plots", action="store_true", help="do not draw the evaluation plots")
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    """Replay the sample; returns 0, or 1 if the sample has no ground truth to score."""
    check_workers(args.workers)
    bag, calib = sample_bag()
    print(f"demo: replaying the sample recording {bag}", file=sys.stdout)
    result = replay(
        bag, calib, args.out, workers=args.workers, plots=not args.no_plots, force=args.force
    )
    print_summary(result, sys.stdout)
    if result.evaluation is None:
        print("demo: the sample has no ground truth; nothing to score", file=sys.stderr)
        return 1
    return 0
