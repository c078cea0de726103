"""``uav-camera-array evaluate TRACKS.csv --truth TRUTH [-o PLOTDIR]``: accuracy against truth.

Thin action over :mod:`uav_camera_array.evaluation`: reads the tracks CSV and the
truth (a truth CSV, or a rosbag2 with ``/ground_truth/tracks``), prints per-axis
RMSE, MOTA, identity switches and false tracks, and writes the PNG plots.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from ..csvio import read_tracks, read_truth
from ..evaluation import EvaluationError, evaluate, plot, track_rows

TRUTH_TOPIC = "/ground_truth/tracks"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="error of a tracks CSV against ground truth, printed and plotted",
        description="Match tracks to ground truth per step (Hungarian on distance, CLEAR-MOT; "
        "ids need not agree) and print per-axis RMSE, MOTA, identity switches and false tracks. "
        "TRUTH is a CSV (stamp,track_id,x,y,z[,vx,vy,vz]) or a rosbag2 with /ground_truth/tracks.",
    )
    parser.add_argument("tracks", type=Path, metavar="TRACKS.csv", help="tracks CSV")
    parser.add_argument(
        "--truth", type=Path, required=True, metavar="TRUTH", help="truth CSV or rosbag2"
    )
    parser.add_argument(
        "-o", "--out", type=Path, default=None, metavar="PLOTDIR", help="write PNG plots here"
    )
    parser.add_argument(
        "--max-distance",
        type=float,
        default=1.0,
        metavar="M",
        help="match gate between track and truth (m, default 1)",
    )
    parser.add_argument(
        "--separation",
        type=float,
        default=2.0,
        metavar="M",
        help="identity switches are also counted while UAVs stay farther apart than this (m, default 2)",
    )
    parser.set_defaults(func=run)


def load_truth(path: Path) -> np.ndarray:
    """Truth rows from a CSV or from a bag's ``/ground_truth/tracks`` (structured array).

    Raises CsvError / BagError for unreadable input, EvaluationError for a bag without truth.
    """
    if path.suffix.lower() == ".csv" or (path.is_file() and path.suffix.lower() != ".mcap"):
        # read_truth names a missing CSV as such, rather than as a missing bag.
        return read_truth(path)
    from .. import messages
    from ..bagio import BagReader

    rows = []
    with BagReader(path, topics=[TRUTH_TOPIC]) as reader:
        for m in reader.messages():
            ts = messages.tracks_from_msg(m.msg, TRUTH_TOPIC)
            rows.extend((t.stamp, t.track_id, *t.position, *t.velocity) for t in ts.tracks)
    if not rows:
        raise EvaluationError(f"{path}: no {TRUTH_TOPIC} messages (is this the simulated bag?)")
    names = ["stamp", "track_id", "x", "y", "z", "vx", "vy", "vz"]
    return np.array(rows, dtype=[(n, np.int64 if n == "track_id" else np.float64) for n in names])


def run(args: argparse.Namespace) -> int:
    """Print the evaluation (and write plots); returns 0."""
    if not args.max_distance > 0:
        raise EvaluationError(
            f"--max-distance: expected a positive distance, got {args.max_distance}"
        )
    truth = load_truth(args.truth)
    rows = track_rows(list(read_tracks(args.tracks)))
    result = evaluate(rows, truth, max_distance=args.max_distance, separation=args.separation)
    print(f"evaluate: {args.tracks} against {args.truth}")
    print(result.summary())
    if args.out is not None:
        for p in plot(result, args.out):
            print(f"  plot: {p}")
    return 0
