"""``uav-camera-array replay BAG --calib DIR -o OUT``: the whole pipeline over a recorded bag.

Thin action over :func:`uav_camera_array.pipeline.replay`: parse, run, print
where the outputs went and, when the bag had ground truth, the accuracy.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from ..pipeline import ReplayError, ReplayResult, replay


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "replay",
        help="run the pipeline over a recorded rosbag2 (images or detections); "
        "writes OUT/ tracks, detections, an output bag and a report",
        description="Stream a rosbag2 in stamp order through detection, association and "
        "triangulation/tracking with the ROS nodes' own logic and stage objects. Images on "
        "/<camera>/image_raw[/compressed] are re-detected; bags holding /<camera>/detections "
        "skip detection. OUT/ gets tracks.csv, detections.csv, bag/ (every /uav/* topic), "
        "report.json and, with ground truth, the evaluation and its plots.",
    )
    parser.add_argument(
        "bag",
        type=Path,
        metavar="BAG",
        help="rosbag2 folder (with metadata.yaml) or ROS 1 .bag file",
    )
    parser.add_argument(
        "--calib", type=Path, required=True, metavar="DIR", help="calib/ folder of the rig"
    )
    parser.add_argument(
        "-o",
        "--out",
        type=Path,
        required=True,
        metavar="OUT",
        help="output folder: new, empty or an earlier replay's (whose outputs are replaced); "
        "never the bag's own folder",
    )
    parser.add_argument(
        "--config",
        type=Path,
        action="append",
        metavar="FILE|DIR",
        help="ROS 2 parameter file(s) or folder (repeatable; default: the package's config/)",
    )
    parser.add_argument(
        "--workers",
        type=int,
        default=None,
        metavar="N",
        help="parallel decode + detection lanes (default: CPU count)",
    )
    parser.add_argument(
        "--executor",
        choices=("thread", "process"),
        default="thread",
        help="run the lanes in threads (default; cv2 releases the GIL) or processes",
    )
    add_force_option(parser)
    parser.add_argument("--no-bag", action="store_true", help="do not write the output rosbag2")
    parser.add_argument("--no-plots", action="store_true", help="do not draw the evaluation plots")
    parser.add_argument(
        "--truth",
        type=Path,
        default=None,
        metavar="FILE",
        help="ground-truth CSV (default: the bag's /ground_truth/tracks or a truth.csv beside it)",
    )
    parser.set_defaults(func=run)


def add_force_option(parser: argparse.ArgumentParser) -> None:
    """``--force`` of ``replay`` and ``demo``: write into a non-empty folder of other files."""
    parser.add_argument(
        "--force",
        action="store_true",
        help="write into OUT even if it is a non-empty folder that holds no earlier replay "
        "output (the replay's own file names in it are overwritten, other files left alone)",
    )


def check_workers(workers: int | None) -> None:
    """The ``--workers`` check of ``replay`` and ``demo``.

    Raises:
        ReplayError: ``workers`` is given and not positive (0 or -2 would
            otherwise be clamped to one lane without a word).
    """
    if workers is not None and workers < 1:
        raise ReplayError(f"--workers: expected a positive number, got {workers}")


def run(args: argparse.Namespace) -> int:
    """Run the replay; returns 0 (errors are raised as one-line UserErrors)."""
    check_workers(args.workers)
    result = replay(
        args.bag,
        args.calib,
        args.out,
        config=args.config,
        workers=args.workers,
        executor=args.executor,
        write_bag=not args.no_bag,
        truth=args.truth,
        plots=not args.no_plots,
        force=args.force,
    )
    print_summary(result, sys.stdout)
    return 0


def print_summary(result: ReplayResult, stream) -> None:
    """What was done and where it went, then the evaluation if there was truth."""
    r = result.report
    counts = r["counts"]
    rt = r.get("realtime_factor")
    speed = f", {rt:.2f}x real time" if rt else ""
    print(
        # The cameras that had a stream; calibrated ones without one are a warning.
        f"replayed {r['duration_s']:.2f} s of {', '.join(r.get('streams', r['cameras']))} "
        f"in {r['wall_s']:.2f} s{speed}: "
        f"{sum(counts['frames'].values())} frames, {counts['detections']} detections, "
        f"{counts['track_ids']} track(s)",
        file=stream,
    )
    drops = r["drops"]
    dropped = {
        "undeserialisable messages": drops["undeserializable_messages"],
        "frames with the wrong image size": sum(drops["image_size_mismatch"].values()),
        "frames that did not decode": sum(drops["image_decode_failed"].values()),
        "messages on ignored topics": sum(drops["unknown_topics"].values()),
    }
    for what, n in dropped.items():
        if n:
            print(f"  skipped {n} {what}", file=stream)
    if result.evaluation is not None:
        print(f"accuracy against {r['evaluation'].get('truth')}:", file=stream)
        print(_indent(result.evaluation.summary()), file=stream)
    for key in ("tracks", "detections", "bag", "report"):
        if key in result.files:
            print(f"  {key + ':':<11} {result.files[key]}", file=stream)
    for p in r.get("plots", []):
        print(f"  {'plot:':<11} {p}", file=stream)


def _indent(text: str) -> str:
    return "\n".join("  " + line for line in str(text).splitlines())
