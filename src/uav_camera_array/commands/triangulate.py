"""``uav-camera-array triangulate DETECTIONS.csv --calib DIR -o TRACKS.csv``.

Association, triangulation and tracking from a detections log (CONTRACTS
layouts): frames are grouped into frame sets by stamp, associated across
cameras, triangulated and tracked with the same stage objects the
``associator`` and ``tracker`` nodes run, with their parameters read from the
same YAML files. ``--raw`` writes the per-frame-set triangulations instead of
the filtered tracks.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from ..config import load_parameter_files, located
from ..csvio import CsvError, RawWriter, ReadStats, TrackWriter, read_detections
from ..progress import Progress

ASSOCIATOR_NODE = "associator"
TRACKER_NODE = "tracker"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "triangulate",
        help="association, triangulation and tracking from a detections CSV",
        description="Group a detections CSV (stamp,camera,u,v[,area,intensity]) into frame sets "
        "by stamp, associate detections across cameras, triangulate and track them; writes a "
        "tracks CSV (stamp,track_id,x,y,z,vx,vy,vz,sigma) or, with --raw, the per-frame-set "
        "triangulations (stamp,group,x,y,z,reproj_rms,n_views).",
    )
    parser.add_argument("detections", type=Path, metavar="DETECTIONS.csv", help="detections CSV")
    parser.add_argument(
        "--calib", type=Path, required=True, metavar="DIR", help="calib/ folder of the rig"
    )
    parser.add_argument(
        "-o", "--out", type=Path, required=True, metavar="TRACKS.csv", help="output CSV"
    )
    parser.add_argument(
        "--raw", action="store_true", help="write per-frame-set triangulations, no tracking filter"
    )
    parser.add_argument(
        "--config",
        type=Path,
        action="append",
        metavar="FILE|DIR",
        help="ROS 2 parameter file(s) or folder with the associator and tracker sections "
        "(repeatable; default: the package's config/)",
    )
    parser.add_argument(
        "--max-bad-rows",
        type=int,
        default=10,
        metavar="N",
        help="skip and count up to N unusable rows with a warning; one more is an error (default 10; 0: strict)",
    )
    parser.add_argument("--tentative", action="store_true", help="also write tentative tracks")
    parser.set_defaults(func=run)


def load_stage_parameters(config: list[Path] | None) -> tuple[dict, dict]:
    """The associator and tracker nodes' parameters from ``config`` (default: the package's config/)."""
    if config is None:
        from ..pipeline import default_config_paths

        config = default_config_paths()
    if not config:
        return {}, {}
    # The node sections only: `/**` carries what every node shares (calib_dir,
    # cameras), which the command takes from its own arguments.
    files = load_parameter_files(config)
    return files.get(ASSOCIATOR_NODE, {}), files.get(TRACKER_NODE, {})


def read_frames(path: Path, cameras, max_bad_rows: int) -> tuple[list, ReadStats]:
    """All detection frames of ``path`` in stamp order (cameras interleaved), and what was skipped.

    Raises CsvError (``file:line: reason``) for a bad row when ``max_bad_rows`` is
    0, or for the row that makes the skipped count exceed it.
    """
    stats = ReadStats()
    frames = []
    for frame in read_detections(path, cameras=cameras, strict=max_bad_rows <= 0, stats=stats):
        frames.append(frame)
        if stats.skipped > max_bad_rows:
            break
    if stats.skipped > max_bad_rows:
        raise CsvError(
            f"{stats.warnings[0]} (and {stats.skipped - 1} more bad rows; limit --max-bad-rows {max_bad_rows})"
        )
    # Cameras are free-running: order by exposure, never by file position or frame index.
    frames.sort(key=lambda f: f.stamp)
    return frames, stats


def run(args: argparse.Namespace) -> int:
    """Run the command; returns 0. Bad input raises a one-line UserError."""
    from ..association import AssociatorStage
    from ..calibration.io import load_rig
    from ..config import ConfigError
    from ..tracking import TrackerStage

    if args.max_bad_rows < 0:
        raise ConfigError(f"--max-bad-rows: expected 0 or more, got {args.max_bad_rows}")
    rig = load_rig(args.calib)
    assoc_params, tracker_params = load_stage_parameters(args.config)
    if args.config is None:
        from ..pipeline import default_config_paths

        paths = default_config_paths()
    else:
        paths = list(args.config)
    try:
        tracker = TrackerStage(rig, tracker_params)
    except ConfigError as exc:  # the file that set the bad value, in front
        raise located(exc, paths, TRACKER_NODE) from exc
    try:
        associator = AssociatorStage(
            rig, assoc_params, predictor=None if args.raw else tracker.predict
        )
    except ConfigError as exc:
        raise located(exc, paths, ASSOCIATOR_NODE) from exc
    frames, stats = read_frames(args.detections, rig.names, args.max_bad_rows)
    for w in stats.warnings[:3]:
        print(f"uav-camera-array: warning: skipped {w}", file=sys.stderr)
    if stats.skipped:
        print(
            f"uav-camera-array: warning: skipped {stats.skipped} bad row(s) of {stats.rows}",
            file=sys.stderr,
        )

    t0 = time.perf_counter()
    track_ids: set[int] = set()
    rms_sum, n_points = 0.0, 0
    writer = RawWriter(args.out) if args.raw else TrackWriter(args.out, tentative=args.tentative)
    with writer, Progress("triangulate", total=len(frames), unit="frames") as bar:

        def handle(obs) -> None:
            nonlocal rms_sum, n_points
            if args.raw:
                tri = tracker.triangulate(obs)
                if tri is None:
                    return
                ok = tracker.accepted(tri)
                for g, X, rms, nv in zip(
                    tracker.last_groups[ok], tri.points[ok], tri.rms[ok], tri.n_views[ok]
                ):
                    writer.write(obs.stamp, int(g), X, float(rms), int(nv))
                rms_sum += float(np.sum(tri.rms[ok]))
                n_points += int(ok.sum())
                return
            tracks = tracker.push(obs)
            writer.write(tracks)
            track_ids.update(t.track_id for t in tracks.tracks if t.confirmed or args.tentative)

        for frame in frames:
            for obs in associator.push(frame):
                handle(obs)
            bar.update(1, sim_time=frame.stamp)
        for obs in associator.flush():
            handle(obs)
    if not args.raw:
        rms_sum, n_points = tracker.rms_sum, tracker.points
    wall = time.perf_counter() - t0
    span = frames[-1].stamp - frames[0].stamp if frames else 0.0
    mean_rms = f"{rms_sum / n_points:.3f} px" if n_points else "n/a"
    what = f"{n_points} points" if args.raw else f"{len(track_ids)} tracks"
    speed = f", {span / wall:.1f}x real time" if wall > 0 and span > 0 else ""
    print(
        f"triangulate: {associator.framesets} frame sets, {associator.groups} groups, {what}, "
        f"mean reprojection error {mean_rms} -> {args.out} ({wall:.2f} s{speed})"
    )
    late = associator.builder.late
    if late:
        print(
            f"uav-camera-array: warning: {late} frame(s) arrived too late for their frame set",
            file=sys.stderr,
        )
    return 0
