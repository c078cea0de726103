"""Run a scenario into a rosbag2 with ground truth and the matching ``calib/`` folder.

Output layout (``BAG`` is the ``-o`` directory)::

    BAG/metadata.yaml, BAG/BAG.mcap      the rosbag2 (``ros2 bag info BAG``)
    BAG/calib/<camera>.yaml, extrinsics.yaml   the calibration (the truth, or with the
                                         scenario's calibration_error; then the truth
                                         is in BAG/calib_true/)
    BAG/truth.csv                        stamp,track_id,x,y,z,vx,vy,vz
    BAG/truth_pixels.csv                 stamp,camera,track_id,u,v: each frame's true image
                                         positions (stamp: the image's header stamp)
    BAG/scenario.yaml                    the scenario it was made from

Topics: ``/<camera>/image_raw/compressed`` (``CompressedImage``, PNG) or
``/<camera>/image_raw`` (``Image``, ``raw_images=True``), ``/<camera>/camera_info``
with every frame, ``/ground_truth/tracks`` (``PointCloud2`` in the ``/uav/tracks``
layout) at the scenario's truth rate and ``/tf_static`` (``map`` ->
``<camera>_optical``). Log times are true exposure times; header stamps add the
camera's clock offset, as a camera with its own clock would.
"""

from __future__ import annotations

import csv
import shutil
import time
from collections import deque
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from .. import messages as M
from ..bagio import BagError, BagWriter
from ..calibration.io import Rig, save_rig
from ..camera import Camera, Intrinsics
from ..csvio import TruthWriter
from ..progress import Progress
from ..types import TrackEstimate, TrackSet
from .render import CameraRenderer
from .scenario import CalibrationError, CameraSpec, Scenario, ScenarioError
from .trajectory import sample

TRUTH_TOPIC = "/ground_truth/tracks"


@dataclass
class SimulationResult:
    """What a simulation wrote: counts per camera, truth samples, sizes and wall time."""

    path: Path
    frames: dict[str, int] = field(default_factory=dict)
    dropped: dict[str, int] = field(default_factory=dict)
    dark: dict[str, int] = field(default_factory=dict)
    truth_samples: int = 0
    duration: float = 0.0
    wall_time: float = 0.0
    bag_bytes: int = 0


@dataclass(frozen=True)
class FrameSchedule:
    """One camera's frames: true exposure times (s since start), stamps and flags."""

    exposure: np.ndarray  # (N,) s since scenario start
    delivered: np.ndarray  # (N,) bool: not dropped and not in an outage
    dark: np.ndarray  # (N,) bool
    stamp_error: np.ndarray  # (N,) s: stamp - exposure (clock offset + stamp noise)


def frame_schedule(spec: CameraSpec, duration: float, rng: np.random.Generator) -> FrameSchedule:
    """Exposure times ``phase + k / rate`` with Gaussian ``jitter`` (clipped to 0.4 of a
    period so frames keep their order), random drops, outage / dark intervals and the
    stamp errors (clock offset, stamp noise)."""
    period = 1.0 / spec.rate
    n = (
        int(np.floor((duration - spec.phase) * spec.rate - 1e-9)) + 1
        if duration > spec.phase
        else 0
    )
    nominal = spec.phase + np.arange(n) * period
    jitter = (
        np.clip(spec.jitter * rng.standard_normal(n), -0.4 * period, 0.4 * period)
        if spec.jitter
        else 0.0
    )
    exposure = np.clip(nominal + jitter, 0.0, None)
    delivered = rng.random(n) >= spec.drop_rate
    for a, b in spec.outages:
        delivered &= ~((exposure >= a) & (exposure < b))
    dark = np.zeros(n, dtype=bool)
    for a, b in spec.dark:
        dark |= (exposure >= a) & (exposure < b)
    error = np.full(n, spec.clock_offset)
    if spec.stamp_noise:
        error += spec.stamp_noise * rng.standard_normal(n)
    return FrameSchedule(exposure, delivered, dark, error)


def perturbed_rig(rig: Rig, error: CalibrationError, rng: np.random.Generator) -> Rig:
    """``rig`` with Gaussian calibration errors (``error`` gives the 1-sigma sizes)."""
    if not error.any:
        return rig
    cams = []
    for cam in rig.cameras:
        intr = cam.intrinsics
        K = intr.K.copy()
        scale = 1.0 + error.focal * rng.standard_normal()
        K[0, 0] *= scale
        K[1, 1] *= scale
        K[:2, 2] += error.principal_point * rng.standard_normal(2)
        delta = np.concatenate(
            [
                np.radians(error.rotation_deg) * rng.standard_normal(3),
                error.position * rng.standard_normal(3),
            ]
        )
        cams.append(
            Camera(
                cam.name,
                Intrinsics(intr.width, intr.height, K, intr.model, intr.D, intr.name),
                cam.pose.perturbed(delta),
            )
        )
    return Rig(cams, rig.frame_id, rig.source)


def _encode(
    img: np.ndarray, stamp: float, frame_id: str, raw: bool, png_level: int, params: tuple
) -> Any:
    types = M.rosbags_types()
    if raw:
        return types.serialize(M.image_to_msg(img, stamp, frame_id, types))
    msg = M.compressed_image_to_msg(
        img, stamp, frame_id, types, png_level=png_level, png_params=params
    )
    return types.serialize(msg)


def simulate(
    scenario: Scenario,
    out: str | Path,
    storage: str = "mcap",
    raw_images: bool = False,
    duration: float | None = None,
    seed: int | None = None,
    png_level: int = 3,
    workers: int = 2,
    show_progress: bool = True,
) -> SimulationResult:
    """Render ``scenario`` into the bag directory ``out`` (which must not exist).

    ``duration``/``seed`` override the scenario's. PNG encoding runs on ``workers``
    threads (OpenCV releases the GIL) while the next frame renders.

    Raises:
        BagError: ``out`` exists or the bag cannot be written.
        ScenarioError: the scenario is inconsistent.
    """
    out = Path(out)
    if out.exists():
        raise BagError(f"{out}: exists already; remove it or choose another output path")
    # The truth cloud's id field is uint32 (the /uav/tracks layout): refuse an id it
    # cannot hold now, not with a half-written bag at the first truth sample.
    for i, uav in enumerate(scenario.uavs):
        if not 0 <= uav.id < 2**32:
            raise ScenarioError(
                f"{scenario.source or scenario.name}: uavs[{i}].id: {uav.id} is outside "
                f"0 .. {2**32 - 1} (the uint32 id field of {TRUTH_TOPIC})"
            )
    if duration is not None:
        scenario = replace(scenario, duration=float(duration))
    if seed is not None:
        scenario = replace(scenario, seed=int(seed))
    t_wall = time.perf_counter()
    types = M.rosbags_types()
    t0 = scenario.start_time
    trajs = [u.trajectory for u in scenario.uavs]
    ids = [u.id for u in scenario.uavs]

    # Independent streams per camera: adding a camera leaves the others' images alone.
    seeds = np.random.SeedSequence(scenario.seed).spawn(2 * len(scenario.cameras) + 1)
    schedules = [frame_schedule(c, scenario.duration, np.random.default_rng(seeds[2 * i]))
                 for i, c in enumerate(scenario.cameras)]  # fmt: skip
    renderers = [CameraRenderer(c, scenario.scene, np.random.default_rng(seeds[2 * i + 1]))
                 for i, c in enumerate(scenario.cameras)]  # fmt: skip

    # Every event in log-time order: (time, kind, camera index, frame index); truth kind 0
    # sorts before frames at the same instant.
    events: list[tuple[float, int, int, int]] = []
    for ci, sched in enumerate(schedules):
        events.extend(
            (float(t), 1, ci, k) for k, t in enumerate(sched.exposure) if sched.delivered[k]
        )
    n_truth = int(np.floor(scenario.duration * scenario.truth_rate - 1e-9)) + 1
    truth_t = np.arange(n_truth) / scenario.truth_rate
    events.extend((float(t), 0, -1, k) for k, t in enumerate(truth_t))
    events.sort()
    truth_pos, truth_vel, truth_act = sample(trajs, truth_t)
    frame_states = [sample(trajs, s.exposure) for s in schedules]

    result = SimulationResult(out, duration=scenario.duration)
    for c, s in zip(scenario.cameras, schedules):
        result.frames[c.name] = int(s.delivered.sum())
        result.dropped[c.name] = int((~s.delivered).sum())
        result.dark[c.name] = int((s.dark & s.delivered).sum())
    n_frames = sum(result.frames.values())

    # Dark NIR frames are sparse: run-length PNG without row filters is smaller and faster.
    png_params = M.PNG_SPARSE if scenario.scene.mode == "nir" else ()
    true_rig = Rig([c.camera for c in scenario.cameras])
    # What the user's calibration says: the truth, or the truth with calibration error.
    # The bag's CameraInfo and /tf_static carry it too, as a real driver's would.
    rig = perturbed_rig(true_rig, scenario.calibration_error, np.random.default_rng(seeds[-1]))
    image_topic = "image_raw" if raw_images else "image_raw/compressed"
    with BagWriter(out, storage=storage) as bag:
        for c in scenario.cameras:
            bag.add_topic(f"/{c.name}/{image_topic}",
                          "sensor_msgs/msg/Image" if raw_images else "sensor_msgs/msg/CompressedImage")  # fmt: skip
            bag.add_topic(f"/{c.name}/camera_info", "sensor_msgs/msg/CameraInfo")
        bag.add_topic(TRUTH_TOPIC, "sensor_msgs/msg/PointCloud2")
        bag.add_topic("/tf_static", "tf2_msgs/msg/TFMessage")
        bag.write("/tf_static", M.tf_message(M.static_transforms(rig, t0, types), types), t0)
        infos = [
            M.camera_info_to_msg(c.intrinsics, t0, f"{c.name}_optical", types) for c in rig.cameras
        ]

        save_rig(out / "calib", rig)
        if scenario.calibration_error.any:
            save_rig(out / "calib_true", true_rig)
        if scenario.source and Path(scenario.source).is_file():
            shutil.copyfile(scenario.source, out / "scenario.yaml")

        # Messages wait here in log-time order until their (threaded) encoding is done.
        pending: deque[tuple[float, str, Future | bytes | memoryview]] = deque()
        in_flight = 2 * max(1, workers)

        def drain(limit: int) -> None:
            """Write the head of the queue while it is ready, or while more than
            ``limit`` encodings are outstanding (then wait for the oldest)."""
            while pending:
                head = pending[0][2]
                if isinstance(head, Future) and not head.done():
                    if sum(isinstance(p[2], Future) for p in pending) <= limit:
                        return
                log_t, topic, item = pending.popleft()
                bag.write(topic, item.result() if isinstance(item, Future) else item, log_t)

        with open(out / "truth_pixels.csv", "w", newline="") as pixel_file, \
                TruthWriter(out / "truth.csv") as truth, ThreadPoolExecutor(max(1, workers)) as pool, \
                Progress("simulate", total=n_frames, unit="frames", force=False) as bar:  # fmt: skip
            pixels = csv.writer(pixel_file, lineterminator="\n")
            pixels.writerow(("stamp", "camera", "track_id", "u", "v"))
            if not show_progress:
                bar.live = False
            try:
                for t, kind, ci, k in events:
                    log_t = t0 + t
                    if kind == 0:
                        alive = truth_act[:, k]
                        tracks = tuple(
                            TrackEstimate(
                                log_t, ids[u], truth_pos[u, k], truth_vel[u, k], np.zeros((6, 6))
                            )
                            for u in np.flatnonzero(alive)
                        )
                        pending.append(
                            (
                                log_t,
                                TRUTH_TOPIC,
                                types.serialize(M.tracks_to_msg(TrackSet(log_t, tracks), types)),
                            )
                        )
                        for tr in tracks:
                            truth.write(log_t, tr.track_id, tr.position, tr.velocity)
                        result.truth_samples += 1
                        continue
                    spec, sched = scenario.cameras[ci], schedules[ci]
                    pos, _, act = frame_states[ci]
                    img, uv = renderers[ci].render(
                        t, pos[:, k], act[:, k], scenario.uavs, dark=bool(sched.dark[k])
                    )
                    stamp = t0 + t + float(sched.stamp_error[k])
                    frame_id = f"{spec.name}_optical"
                    drain(in_flight)
                    info = infos[ci]
                    info.header = M.header_to_msg(stamp, frame_id, types)
                    pending.append((log_t, f"/{spec.name}/camera_info", types.serialize(info)))
                    pending.append((log_t, f"/{spec.name}/{image_topic}",
                                    pool.submit(_encode, img, stamp, frame_id, raw_images, png_level, png_params)))  # fmt: skip
                    for u in np.flatnonzero(np.isfinite(uv[:, 0])):
                        pixels.writerow(
                            (
                                f"{stamp:.9f}",
                                spec.name,
                                ids[u],
                                f"{uv[u, 0]:.4f}",
                                f"{uv[u, 1]:.4f}",
                            )
                        )
                    bar.update(1, sim_time=t)
            finally:
                # also on errors and Ctrl-C: what was rendered is written, then finalised
                drain(0)
    result.wall_time = time.perf_counter() - t_wall
    result.bag_bytes = sum(
        p.stat().st_size for p in out.iterdir() if p.is_file() and p.suffix in (".mcap", ".db3")
    )
    return result
