"""What the ROS glue costs: the station's node logic against its bare stage objects.

The associator and tracker nodes call :class:`AssociatorStage` and
:class:`TrackerStage`; their logic classes add message conversion (PointCloud2
in and out, markers, pose, pose_cov, odometry), diagnostics counters and
target selection. This runs the same 3-camera flight (20 Hz, 0.3 px noise)
through both and prints the glue's share as a ratio of the bare stages' time
measured in the same run. Messages are rosbags' Jazzy classes; a CDR round
trip per message (what DDS costs, not the node) is timed separately.

    python benchmarks/node_glue.py [--seconds 30]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_camera_array import messages as M
from uav_camera_array.association import AssociatorStage
from uav_camera_array.calibration.io import Rig
from uav_camera_array.camera import Camera, Intrinsics, Pose
from uav_camera_array.ros.logic import (
    AssociatorLogic,
    AssociatorNodeParams,
    TrackerLogic,
    TrackerNodeParams,
)
from uav_camera_array.tracking import TrackerStage
from uav_camera_array.types import DetectionFrame, Detections

T0 = 1_700_000_000.0
RATE = 20.0


def rig() -> Rig:
    K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
    cams = [
        Camera(
            f"cam{i}",
            Intrinsics(320, 240, K, "plumb_bob", np.zeros(5)),
            Pose.look_at(p, (0, 0, 20)),
        )
        for i, p in enumerate([(-25, -20, 2), (25, -20, 2), (0, 30, 2)])
    ]
    return Rig(cams)


def frames(r: Rig, seconds: float) -> list[DetectionFrame]:
    rng = np.random.default_rng(0)
    out = []
    for k in range(int(seconds * RATE)):
        t = k / RATE
        p = np.array([-4.0 + 3.0 * t % 8, -1.0, 18.0])
        for cam in r.cameras:
            uv = cam.project(p[None]) + rng.normal(0, 0.3, (1, 2))
            out.append(DetectionFrame(cam.name, T0 + t, Detections(uv, [9.0], [500.0])))
    return out


def bare(r: Rig, fs: list[DetectionFrame]) -> float:
    assoc, tracker = AssociatorStage(r), TrackerStage(r)
    t0 = time.perf_counter()
    for f in fs:
        for obs in assoc.push(f):
            tracks = tracker.push(obs)
            confirmed = tracks.confirmed()
            assoc.set_predictions(
                tracks.stamp, np.array([t.position for t in confirmed]).reshape(-1, 3)
            )
    return time.perf_counter() - t0


def glued(r: Rig, msgs: list, types) -> tuple[float, int]:
    clock = lambda: T0  # noqa: E731
    assoc = AssociatorLogic(r, r.names, None, AssociatorNodeParams(), types, clock)
    tracker = TrackerLogic(r, None, TrackerNodeParams(), types, clock)
    published = 0
    t0 = time.perf_counter()
    for cam, msg in msgs:
        for _, obs in assoc.on_detections(cam, msg):
            for topic, out in tracker.on_observations(obs):
                published += 1
                if topic == "/uav/tracks":
                    assoc.on_tracks(out)
    return time.perf_counter() - t0, published


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=30.0, help="flight length, s")
    args = parser.parse_args()
    r = rig()
    fs = frames(r, args.seconds)
    types = M.rosbags_types()
    msgs = [(f.camera, M.detections_to_msg(f, f"{f.camera}_optical", types)) for f in fs]
    t_bare = bare(r, fs)
    t_glue, published = glued(r, msgs, types)
    t0 = time.perf_counter()
    for _, m in msgs:
        types.typestore.deserialize_cdr(types.serialize(m), m.__msgtype__)
    t_cdr = time.perf_counter() - t0
    n = len(fs)
    print(f"{n} detection messages, {published} messages published by the tracker logic")
    print(f"bare stages      : {1e6 * t_bare / n:8.1f} us/detection message (baseline 1.00)")
    print(
        f"node logic       : {1e6 * t_glue / n:8.1f} us/detection message ({t_glue / t_bare:.2f}x the stages)"
    )
    print(
        f"CDR round trip   : {1e6 * t_cdr / n:8.1f} us/detection message ({t_cdr / t_bare:.2f}x the stages)"
    )


if __name__ == "__main__":
    main()
