"""``uav-camera-array uplink TRACKS.csv --connection URL``: replay tracks to an autopilot.

Streams a recorded tracks CSV over MAVLink at its recorded rate (``--speed``
scales it), for bench and hardware-in-the-loop tests of the autopilot's
estimator without flying. The estimates are re-stamped to the moment they are
sent (the recording's time line shifted to now, divided by ``--speed``), so
the autopilot sees a live sensor; at ``--speed X`` velocities (and their
variances) are scaled by X so position and velocity stay consistent. The
uplink settings come from node ``mavlink_uplink`` in ``--config`` (default: the
package's ``config/``); ``--connection`` overrides ``link.connection``. Unlike the
ROS node, which keeps retrying, the command exits 2 at once if the connection
cannot be opened (no serial device, TCP refused).
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from .. import config, csvio
from ..errors import UserError
from ..mavlink import NODE_NAME, Uplink, UplinkParams
from ..mavlink import link as link_module
from ..mavlink.link import LinkError, parse_connection
from ..pipeline import default_config_paths
from ..progress import Progress
from ..types import TrackEstimate


class UplinkCommandError(UserError):
    """Bad input to the uplink command; names the file or option."""


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "uplink",
        help="stream a recorded tracks CSV to an autopilot over MAVLink at its recorded rate",
        description=__doc__.split("\n\n", 1)[1].replace("``", "") if __doc__ else None,
    )
    parser.add_argument(
        "tracks", type=Path, metavar="TRACKS.csv", help="tracks CSV (stamp,track_id,x,y,z,...)"
    )
    parser.add_argument(
        "--connection",
        required=True,
        help="pymavlink connection: udpout:HOST:PORT, udpin:HOST:PORT, tcp:HOST:PORT, /dev/ttyUSB0,57600",
    )
    parser.add_argument(
        "--track", type=int, default=None, help="track id to send (default: the one with most rows)"
    )
    parser.add_argument(
        "--config",
        action="append",
        type=Path,
        default=None,
        metavar="FILE|DIR",
        help="ROS parameter file(s) or folder with node mavlink_uplink (repeatable; default: package config/)",
    )
    parser.add_argument(
        "--speed", type=float, default=1.0, help="replay speed factor (default 1.0)"
    )
    parser.add_argument(
        "--wait",
        type=float,
        default=0.0,
        help="s to wait for the autopilot's heartbeat before streaming",
    )
    parser.set_defaults(func=run)


def _choose_track(path: Path, track: int | None) -> tuple[int, int]:
    """``(track, rows)``: the given track or the one with most rows, and its row count.

    Raises :class:`UplinkCommandError` if the file has no rows or none of ``track``
    (before any link is opened), or what :func:`csvio.read_tracks` raises.
    """
    counts: Counter[int] = Counter()
    for tracks in csvio.read_tracks(path):
        counts.update(t.track_id for t in tracks.tracks)
    if not counts:
        raise UplinkCommandError(f"{path}: no track rows")
    if track is None:
        return counts.most_common(1)[0]
    if counts[track] == 0:
        raise UplinkCommandError(f"{path}: track {track} has no rows")
    return track, counts[track]


def _node_parameters(paths: list[Path]) -> dict[str, Any]:
    """The ``mavlink_uplink`` parameters of these files, as the ROS node would take them.

    ``/**`` (``config/pipeline.yaml``) also carries what only the other nodes declare
    (``calib_dir``, ``cameras``, ``use_sim_time``); the node ignores those undeclared
    overrides, so they are dropped here too. Names under the node's own section stay
    checked strictly. Raises :class:`~uav_camera_array.config.ConfigError` for a
    file that cannot be read or parsed.
    """
    files = config.load_parameter_files(paths)
    known = {f.name for f in dataclasses.fields(UplinkParams)}
    own = config.unflatten(files.get(NODE_NAME.lstrip("/"), {}))
    foreign = set(config.unflatten(files.get("**", {}))) - known - set(own)
    params = config.unflatten(config.load_parameters(paths, NODE_NAME))
    return {k: v for k, v in params.items() if k not in foreign}


def run(args: argparse.Namespace) -> int:
    if not args.speed > 0 or not np.isfinite(args.speed):
        raise UplinkCommandError(f"--speed: must be a positive number, got {args.speed}")
    if not args.wait >= 0 or not np.isfinite(args.wait):
        raise UplinkCommandError(f"--wait: must be a number of seconds >= 0, got {args.wait}")
    try:
        parse_connection(args.connection)
    except LinkError as exc:
        # The string came from the command line, not from a config file: say so.
        raise UplinkCommandError(
            "--connection: " + str(exc).removeprefix("link.connection: ")
        ) from exc
    paths = args.config
    if paths is None:
        paths = default_config_paths()
    params = _node_parameters(paths) if paths else {}
    params.setdefault("link", {})["connection"] = args.connection
    source = ", ".join(map(str, paths)) if paths else NODE_NAME
    settings = config.from_parameters(UplinkParams, params, source)

    track, rows = _choose_track(args.tracks, args.track)

    uplink = Uplink(settings)
    # The ROS node retries a connection that will not open; a bench replay fails at
    # once instead, the link's own warning folded into the one-line error.
    link_log = logging.getLogger(link_module.__name__)
    level = link_log.level
    link_log.setLevel(logging.ERROR)
    try:
        uplink.start()
    finally:
        link_log.setLevel(level)
    if not uplink.link.is_open:
        uplink.close()
        raise UplinkCommandError(f"--connection: {uplink.link.last_error or 'cannot open'}")
    # Said once the link is open: a refusal above is then the only line printed.
    print(f"uplink: sending track {track} ({rows} rows) from {args.tracks}", file=sys.stderr)
    try:
        if args.wait > 0:
            deadline = time.monotonic() + args.wait
            while time.monotonic() < deadline and not uplink.link.alive():
                uplink.poll()
                time.sleep(0.01)
        _stream(uplink, args.tracks, track, args.speed, rows)
        status = uplink.status()
    finally:
        uplink.close()
    c = uplink.counters
    v = status["values"]
    sent = ", ".join(f"{k[5:]} {n}" for k, n in v.items() if k.startswith("sent_")) or "nothing"
    print(
        f"uplink: {c.received} estimates of track {track}: {c.sent} sent, {c.dropped_stale} stale, "
        f"{c.dropped_sigma} above max_sigma, {c.dropped_nonfinite} non-finite, {c.superseded} over "
        f"max_rate; messages: {sent}; autopilot: {v['autopilot'] or 'never heard'}",
        file=sys.stderr,
    )
    if c.received == 0:
        raise UplinkCommandError(f"{args.tracks}: track {track} has no rows")
    return 0


def _stream(uplink: Uplink, path: Path, track: int, speed: float, rows: int) -> None:
    start_wall = time.time()
    start_mono = time.monotonic()
    first: float | None = None
    with Progress("uplink", total=rows, unit="estimates") as progress:
        for tracks in csvio.read_tracks(path):
            chosen = [t for t in tracks.tracks if t.track_id == track]
            if not chosen:
                continue
            est = chosen[0]
            if first is None:
                first = est.stamp
            offset = (est.stamp - first) / speed
            # Wait for the recorded moment, servicing the link meanwhile.
            while True:
                uplink.poll()
                remaining = start_mono + offset - time.monotonic()
                if remaining <= 0:
                    break
                time.sleep(min(remaining, 0.01))
            uplink.submit(_restamp(est, start_wall + offset, speed))
            progress.update(1, sim_time=est.stamp)
        uplink.flush()


def _restamp(est: TrackEstimate, stamp: float, speed: float) -> TrackEstimate:
    scale = np.ones(6)
    scale[3:] = speed
    return TrackEstimate(
        stamp,
        est.track_id,
        est.position,
        est.velocity * speed,
        est.covariance * np.outer(scale, scale),
        est.confirmed,
    )
