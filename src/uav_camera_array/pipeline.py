"""Offline replay of a rosbag2 through the whole pipeline, with the nodes' own code.

The ROS nodes are thin rclpy wrappers around plain logic classes
(:mod:`.ros.logic`): a message comes in, :mod:`.messages` turns it into plain
data, a stage object (one detector per camera from
:func:`.detection.make_detector`, :class:`.association.AssociatorStage`,
:class:`.tracking.TrackerStage`, :class:`.selection.TargetSelector`) does the
work, and :mod:`.messages` turns the result back into messages. :func:`replay`
drives exactly those logic classes, with the nodes' parameters split as the
nodes split them, over a recorded bag, and writes what they publish into an
output bag (plus CSVs and a JSON report), so a replay exercises what runs on
the robot.

Streaming and memory: :class:`.bagio.BagReader` yields one raw record at a time
in log-time order; images go to bounded worker lanes and come back in
submission order, so at most :data:`MAX_INFLIGHT` images are held whatever the
bag length. All outputs are written incrementally and closed in ``finally``
blocks: a message that does not deserialise is skipped and counted, a fatal
error still leaves the CSVs, the output bag and ``report.json`` of everything
processed before it.

Parallelism: deserialising, decoding (PNG) and detection of different cameras
run in parallel lanes. A camera always goes to the same lane, so its detector
(ViBe is stateful) sees its frames in order. Results are consumed strictly in
submission order and only when the lanes are full, which fixes the
interleaving with association and tracking (and the ``/uav/tracks`` fed back
to the detectors' ROI mode and the associator): the output does not depend on
scheduling or on the number of workers. ``executor="thread"`` shares memory
(cv2 releases the GIL in ``imdecode`` and its image kernels);
``executor="process"`` also runs the Python parts of detection in parallel, at
the cost of pickling each raw image record to its worker.
"""

from __future__ import annotations

import collections
import concurrent.futures as cf
import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from . import config as config_mod
from .errors import UserError
from .progress import Progress

log = logging.getLogger(__name__)

PACKAGE = "uav_camera_array"

# Topic suffixes of CONTRACTS.md ("ROS 2 graph" and "Bags").
IMAGE_SUFFIX = "/image_raw"
COMPRESSED_SUFFIX = "/image_raw/compressed"
DETECTIONS_SUFFIX = "/detections"
CAMERA_INFO_SUFFIX = "/camera_info"
TRUTH_TOPIC = "/ground_truth/tracks"
PASSIVE_TOPICS = frozenset(
    {
        "/tf",
        "/tf_static",
        "/rosout",
        "/parameter_events",
        "/clock",
        "/diagnostics",
        "/events/write_split",
    }
)

IMAGE_TYPE = "sensor_msgs/msg/Image"
COMPRESSED_TYPE = "sensor_msgs/msg/CompressedImage"
CLOUD_TYPE = "sensor_msgs/msg/PointCloud2"

# What the output bag holds: the topics the nodes publish (CONTRACTS.md).
OUTPUT_TOPICS = {
    "/uav/observations": CLOUD_TYPE,
    "/uav/tracks": CLOUD_TYPE,
    "/uav/pose": "geometry_msgs/msg/PoseStamped",
    "/uav/pose_cov": "geometry_msgs/msg/PoseWithCovarianceStamped",
    "/uav/odom": "nav_msgs/msg/Odometry",
    "/uav/markers": "visualization_msgs/msg/MarkerArray",
    "/diagnostics": "diagnostic_msgs/msg/DiagnosticArray",
    "/tf_static": "tf2_msgs/msg/TFMessage",
}

# Node sections of config/*.yaml the replay reads (the nodes' own settings).
DETECTOR_NODE = "detector"
ASSOCIATOR_NODE = "associator"
TRACKER_NODE = "tracker"


EXECUTORS = ("thread", "process", "inline")
# Frames in flight between reading and association. Fixed (not per worker) because
# it sets how old the /uav/tracks fed back to the detectors and the associator are,
# so results do not depend on --workers; 8 keeps two cores busy and memory small.
MAX_INFLIGHT = 8
# Raw records read ahead of the replay (bounded: at most this many held).
PREFETCH = 16
# GIL switch interval while thread lanes run (see DetectionLanes), s.
SWITCH_INTERVAL = 0.0005


class ReplayError(UserError):
    """The replay cannot run on this input; the message names the bag, topic or file."""


# --------------------------------------------------------------------------- locating data


def share_dirs() -> list[Path]:
    """Where the package's data folders (config/, calib/, bags/) may be, best first.

    A source checkout or editable install keeps them at the repository root, two
    levels above the package; ``pip install .`` and colcon put them under
    ``<prefix>/share/uav_camera_array`` (setup.py ``data_files``), where
    ``<prefix>`` is three levels above ``site-packages/uav_camera_array``, or
    ``sys.prefix`` / the user base.
    """
    pkg = Path(__file__).resolve().parent
    out = [pkg.parents[1]]
    candidates = [pkg.parents[3] if len(pkg.parents) > 3 else None, Path(sys.prefix)]
    try:
        import site

        candidates.append(Path(site.getuserbase()))
    except (ImportError, AttributeError):
        pass
    for prefix in candidates:
        if prefix is not None:
            out.append(prefix / "share" / PACKAGE)
    seen: list[Path] = []
    for p in out:
        if p not in seen:
            seen.append(p)
    return seen


def find_data(*parts: str, marker: str | None = None) -> Path | None:
    """The first ``share_dirs()/parts`` that exists (and contains ``marker`` if given)."""
    for base in share_dirs():
        path = base.joinpath(*parts)
        if path.exists() and (marker is None or (path / marker).exists()):
            return path
    return None


def default_config_paths() -> list[Path]:
    """The package's ``config/`` folder, or nothing (every stage then uses its defaults)."""
    path = find_data("config")
    return [path] if path is not None and any(path.glob("*.yaml")) else []


# --------------------------------------------------------------------------- report


@dataclass
class StageTimer:
    """Wall time spent in one stage and how many items it handled."""

    seconds: float = 0.0
    items: int = 0

    def add(self, seconds: float, items: int = 1) -> None:
        self.seconds += seconds
        self.items += items

    def to_dict(self) -> dict[str, float]:
        return {"wall_s": round(self.seconds, 6), "items": self.items}


@dataclass
class ReplayStats:
    """Everything the replay counts; becomes ``report.json``."""

    stages: dict[str, StageTimer] = field(
        default_factory=lambda: {
            k: StageTimer()
            for k in ("read", "deserialize", "detect", "associate", "track", "write")
        }
    )
    messages: collections.Counter = field(default_factory=collections.Counter)
    frames: collections.Counter = field(default_factory=collections.Counter)
    detections: int = 0
    observations: int = 0
    groups: int = 0
    track_sets: int = 0
    track_rows: int = 0
    track_ids: set = field(default_factory=set)
    poses: int = 0
    truth_rows: int = 0
    size_mismatch: collections.Counter = field(default_factory=collections.Counter)
    delivered_size: dict[str, tuple[int, int]] = field(default_factory=dict)  # of size drops
    decode_failed: collections.Counter = field(default_factory=collections.Counter)
    unknown_topics: collections.Counter = field(default_factory=collections.Counter)
    superseded_detections: collections.Counter = field(default_factory=collections.Counter)
    undeserializable: int = 0
    late_frames: int = 0
    warnings: list[str] = field(default_factory=list)
    # Frame-size warnings held until some camera's frame is used: when none ever is,
    # the run's one-line error says it all (they still go to the report).
    held: list[str] | None = field(default_factory=list)
    first_stamp: float | None = None
    last_stamp: float | None = None
    wall_s: float = 0.0

    def warn(self, message: str, hold: bool = False) -> None:
        """Log and keep the first few warnings for the report; ``hold``: log later (:meth:`release`)."""
        if hold and self.held is not None:
            self.held.append(message)
        else:
            log.warning(message)
        if len(self.warnings) < 50:
            self.warnings.append(message)

    def release(self) -> None:
        """Log the held warnings now, and any later ones at once."""
        for message in self.held or ():
            log.warning(message)
        self.held = None

    def stamp(self, t: float) -> None:
        if self.first_stamp is None or t < self.first_stamp:
            self.first_stamp = t
        if self.last_stamp is None or t > self.last_stamp:
            self.last_stamp = t

    @property
    def duration_s(self) -> float:
        if self.first_stamp is None or self.last_stamp is None:
            return 0.0
        return self.last_stamp - self.first_stamp

    @property
    def realtime_factor(self) -> float | None:
        return self.duration_s / self.wall_s if self.wall_s > 0 and self.duration_s > 0 else None

    def to_dict(self) -> dict[str, Any]:
        rt = self.realtime_factor
        return {
            "duration_s": round(self.duration_s, 6),
            "wall_s": round(self.wall_s, 6),
            "realtime_factor": round(rt, 4) if rt is not None else None,
            "stages": {k: v.to_dict() for k, v in self.stages.items()},
            "counts": {
                "messages": dict(sorted(self.messages.items())),
                "frames": dict(sorted(self.frames.items())),
                "detections": self.detections,
                "observation_sets": self.observations,
                "groups": self.groups,
                "track_sets": self.track_sets,
                "track_rows": self.track_rows,
                "track_ids": len(self.track_ids),
                "poses": self.poses,
                "truth_rows": self.truth_rows,
            },
            "drops": {
                "undeserializable_messages": self.undeserializable,
                "late_frames_dropped_by_association": self.late_frames,
                "image_size_mismatch": dict(sorted(self.size_mismatch.items())),
                "image_decode_failed": dict(sorted(self.decode_failed.items())),
                "unknown_topics": dict(sorted(self.unknown_topics.items())),
                "superseded_detection_messages": dict(sorted(self.superseded_detections.items())),
            },
            "warnings": list(self.warnings),
        }


@dataclass
class ReplayResult:
    """What :func:`replay` produced: output paths, the report dict and the evaluation."""

    out_dir: Path
    report: dict[str, Any]
    evaluation: Any | None = None
    files: dict[str, Path] = field(default_factory=dict)


# --------------------------------------------------------------------------- workers


@dataclass(frozen=True)
class FrameResult:
    """One camera frame after the detector node's logic: its detections message, or why not.

    ``detections``: the ``/<camera>/detections`` PointCloud2 the detector node
    publishes (None when dropped); ``problem``: ``"deserialize"``, ``"decode"``,
    ``"size"`` or another drop reason of the node, with a one-line ``message``.
    """

    camera: str
    stamp: float
    detections: Any
    deserialize_s: float = 0.0
    detect_s: float = 0.0
    problem: str | None = None
    message: str = ""
    frame: Any = None  # the DetectionFrame of ``detections``, when the lane made it
    image_size: tuple[int, int] | None = None  # (width, height) of an explained size drop


class _Lane:
    """The detector node's logic for some cameras, run in one thread or process.

    :class:`~.ros.logic.DetectorLogic` is what the ``detector`` node calls per
    image: decode (:func:`.messages.image_from_msg`), size check against the
    calibration, the camera's own detector (ROI around the tracks it was given),
    and :func:`.messages.detections_to_msg`.
    """

    def __init__(self, rig, cameras: Sequence[str], detector_params: Any, node_params: Any) -> None:
        from .messages import rosbags_types
        from .ros.logic import DetectorLogic

        self.rig = rig
        self.now = 0.0
        self.typestore = rosbags_types().typestore
        self.logic = DetectorLogic(
            rig, cameras, detector_params, node_params, rosbags_types(), lambda: self.now
        )
        self._explained: set[tuple[str, str]] = set()

    def run(
        self, camera: str, stamp: float, data: Any, msgtype: str | None, tracks: Any = None
    ) -> FrameResult:
        """Deserialise ``data`` (CDR bytes of ``msgtype``; a message if ``msgtype`` is None),
        hand the latest ``/uav/tracks`` (if any) and the image to the detector logic.

        Never raises for bad data: the frame comes back with ``problem`` set.
        """
        from .messages import detections_from_msg

        t0 = time.perf_counter()
        msg = data
        if msgtype is not None:
            try:
                msg = self.typestore.deserialize_cdr(data, msgtype)
            except Exception as exc:  # noqa: BLE001 - any deserialiser failure is one bad message
                return FrameResult(
                    camera, stamp, None, time.perf_counter() - t0, 0.0, "deserialize", _reason(exc)
                )
        t1 = time.perf_counter()
        if tracks is not None:
            self.logic.on_tracks(tracks)
        self.now = stamp
        health = self.logic.health[camera]
        before = collections.Counter(health.dropped)
        published = self.logic.on_image(camera, msg)
        t2 = time.perf_counter()
        if published:
            det = published[0][1]
            # The CSV row's plain form, made here rather than on the tracking thread.
            frame = detections_from_msg(det, camera)
            return FrameResult(camera, stamp, det, t1 - t0, t2 - t1, frame=frame)
        reasons = list(collections.Counter(health.dropped) - before) or ["dropped"]
        message, size = self._explain(camera, msg, reasons[0])
        return FrameResult(
            camera,
            stamp,
            None,
            t1 - t0,
            t2 - t1,
            reasons[0],
            message,
            image_size=size,
        )

    def _explain(self, camera: str, msg: Any, reason: str) -> tuple[str, tuple[int, int] | None]:
        # The node only counts drops; the first of each kind per camera gets the
        # reason in words (decoding once more is cheap next to a dropped stream),
        # and the delivered size, for the error when no frame at all was usable.
        if (camera, reason) in self._explained:
            return "", None
        self._explained.add((camera, reason))
        from .messages import image_from_msg

        size = None
        try:
            image = image_from_msg(msg)
            size = (int(image.shape[1]), int(image.shape[0]))
            self.rig.check_image_size(camera, *size)
        except UserError as exc:
            return str(exc), size
        return f"camera {camera}: frame dropped by the detector ({reason})", size


_PROCESS_LANE: _Lane | None = None


def _process_init(rig, cameras, detector_params, node_params) -> None:
    global _PROCESS_LANE
    _PROCESS_LANE = _Lane(rig, cameras, detector_params, node_params)


def _process_run(
    camera: str, stamp: float, data: Any, msgtype: str | None, tracks: Any
) -> FrameResult:
    assert _PROCESS_LANE is not None, "worker process not initialised"
    return _PROCESS_LANE.run(camera, stamp, data, msgtype, tracks)


def _process_statuses() -> list[dict[str, Any]]:
    assert _PROCESS_LANE is not None, "worker process not initialised"
    return _PROCESS_LANE.logic.statuses()


class _Done:
    """A finished "future" so detection messages queue up in order with images."""

    def __init__(self, value: FrameResult) -> None:
        self._value = value

    def result(self) -> FrameResult:
        return self._value

    def cancel(self) -> bool:
        return False


class DetectionLanes:
    """Ordered, bounded parallel deserialise + decode + detection, one lane per worker.

    A camera always runs in the same lane (its detector is stateful). Frames
    come back strictly in submission order, and only when more than
    ``max_inflight`` are pending: the interleaving of detection with the
    association and tracking that consume it (and feed ``/uav/tracks`` back to
    the detectors for ROI mode) is then fixed by the bag alone, so the output
    does not depend on scheduling, and at most ``max_inflight`` frames are held.
    """

    def __init__(
        self,
        rig,
        cameras: Sequence[str],
        detector_params: Any,
        node_params: Any,
        workers: int,
        executor: str = "thread",
        max_inflight: int | None = None,
    ) -> None:
        if executor not in EXECUTORS:
            raise ReplayError(f"executor: expected one of {', '.join(EXECUTORS)}, got {executor!r}")
        names = list(cameras)
        self.workers = max(1, min(int(workers), len(names) or 1))
        self.executor = "inline" if self.workers == 1 and executor == "thread" else executor
        self.max_inflight = max_inflight or MAX_INFLIGHT
        self.lane_of = {name: i % self.workers for i, name in enumerate(names)}
        groups = [[n for n in names if self.lane_of[n] == i] for i in range(self.workers)]
        self._pending: collections.deque = collections.deque()
        self._lanes: list[_Lane] = []
        self._pools: list[cf.Executor] = []
        self._tracks: Any = None
        self._tracks_version = 0
        self._sent = [0] * self.workers
        if self.executor in ("inline", "thread"):
            self._lanes = [_Lane(rig, g, detector_params, node_params) for g in groups]
        self._switch_interval: float | None = None
        if self.executor == "thread":
            # Lane threads drop the GIL in every cv2 call and must win it back from
            # the thread that associates and tracks; at CPython's default 5 ms switch
            # interval they wait most of their time (4x1280x1024 raw bag: 1.1-1.4x
            # real time at 5 ms, 1.9-2.1x at 0.5 ms, with less CPU). Restored in close().
            self._switch_interval = sys.getswitchinterval()
            sys.setswitchinterval(SWITCH_INTERVAL)
            self._pools = [
                cf.ThreadPoolExecutor(1, thread_name_prefix=f"lane{i}") for i in range(self.workers)
            ]
        elif self.executor == "process":
            import multiprocessing as mp

            ctx = mp.get_context("fork") if "fork" in mp.get_all_start_methods() else None
            self._pools = [
                cf.ProcessPoolExecutor(
                    1,
                    mp_context=ctx,
                    initializer=_process_init,
                    initargs=(rig, g, detector_params, node_params),
                )
                for g in groups
            ]

    def set_tracks(self, msg: Any) -> None:
        """The latest ``/uav/tracks``; each lane gets it with its next frame (ROI mode)."""
        self._tracks = msg
        self._tracks_version += 1

    def submit(
        self, camera: str, stamp: float, data: Any, msgtype: str | None
    ) -> list[FrameResult]:
        """Queue a frame's image (CDR bytes of ``msgtype``, or a message if ``msgtype`` is None).

        Returns the frames that had to be collected to make room, in order.
        """
        lane = self.lane_of[camera]
        tracks = None
        if self._sent[lane] != self._tracks_version:
            tracks, self._sent[lane] = self._tracks, self._tracks_version
        if self.executor == "inline":
            self._pending.append(_Done(self._lanes[lane].run(camera, stamp, data, msgtype, tracks)))
        elif self.executor == "thread":
            self._pending.append(
                self._pools[lane].submit(
                    self._lanes[lane].run, camera, stamp, data, msgtype, tracks
                )
            )
        else:
            self._pending.append(
                self._pools[lane].submit(_process_run, camera, stamp, data, msgtype, tracks)
            )
        return self._overflow()

    def put(self, frame: FrameResult) -> list[FrameResult]:
        """Queue an already-detected frame (a recorded detections message) behind earlier ones."""
        self._pending.append(_Done(frame))
        return self._overflow()

    def _overflow(self) -> list[FrameResult]:
        out = []
        while len(self._pending) > self.max_inflight:
            out.append(self._pending.popleft().result())
        return out

    def drain(self) -> list[FrameResult]:
        """Wait for every pending frame, in submission order."""
        out = []
        while self._pending:
            out.append(self._pending.popleft().result())
        return out

    def statuses(self) -> list[dict[str, Any]]:
        """The detector logic's diagnostic statuses of every lane (per camera)."""
        if self.executor == "process":
            return [s for pool in self._pools for s in pool.submit(_process_statuses).result()]
        return [s for lane in self._lanes for s in lane.logic.statuses()]

    def close(self) -> None:
        """Stop the workers (pending work is cancelled)."""
        for fut in self._pending:
            fut.cancel()
        self._pending.clear()
        for pool in self._pools:
            pool.shutdown(wait=True, cancel_futures=True)
        self._pools = []
        if self._switch_interval is not None:
            sys.setswitchinterval(self._switch_interval)
            self._switch_interval = None


def _reason(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__


# --------------------------------------------------------------------------- topics


@dataclass(frozen=True)
class TopicPlan:
    """Which bag topics feed which camera, and what the rest of the bag is."""

    images: dict[str, str]  # topic -> camera
    detections: dict[str, str]  # topic -> camera
    truth: str | None
    passive: dict[str, str]  # known topics with no use here (camera_info, tf, rosout, ...)
    superseded: dict[str, str]  # detections topics ignored because images are present
    unknown: dict[str, str]  # topic -> msgtype

    @property
    def read_topics(self) -> list[str]:
        topics = list(self.images) + list(self.detections)
        return topics + ([self.truth] if self.truth else [])


def plan_topics(topics: Mapping[str, str], cameras: Sequence[str]) -> TopicPlan:
    """Sort a bag's ``{topic: msgtype}`` into inputs per calibrated camera.

    A camera's images win over its recorded detections (the replay re-detects);
    raw ``image_raw`` wins over ``image_raw/compressed`` when both were recorded.
    Raises :class:`ReplayError` when no topic feeds any calibrated camera.
    """
    known = set(cameras)
    images: dict[str, str] = {}
    dets: dict[str, str] = {}
    info: dict[str, str] = {}
    unknown: dict[str, str] = {}
    truth = None
    by_camera_img: dict[str, str] = {}
    for topic, msgtype in sorted(topics.items()):
        cam, kind = _split_topic(topic)
        if topic == TRUTH_TOPIC and msgtype == CLOUD_TYPE:
            truth = topic
        elif cam in known and kind == COMPRESSED_SUFFIX and msgtype == COMPRESSED_TYPE:
            by_camera_img.setdefault(cam, topic)
        elif cam in known and kind == IMAGE_SUFFIX and msgtype == IMAGE_TYPE:
            by_camera_img[cam] = topic  # raw wins
        elif cam in known and kind == DETECTIONS_SUFFIX and msgtype == CLOUD_TYPE:
            dets[topic] = cam
        elif kind == CAMERA_INFO_SUFFIX or topic in PASSIVE_TOPICS:
            # Known ROS topics the replay has no use for: the calibration comes
            # from --calib, the tf tree from extrinsics.yaml. Not worth a warning.
            info[topic] = cam or msgtype
        else:
            unknown[topic] = msgtype
    for cam, topic in by_camera_img.items():
        images[topic] = cam
    for topic, msgtype in topics.items():
        cam, kind = _split_topic(topic)
        if kind in (IMAGE_SUFFIX, COMPRESSED_SUFFIX) and cam in known and topic not in images:
            unknown.setdefault(topic, msgtype)  # the other image flavour of an imaged camera
    superseded = {t: c for t, c in dets.items() if c in by_camera_img}
    dets = {t: c for t, c in dets.items() if t not in superseded}
    fed = set(images.values()) | set(dets.values())
    if not fed:
        listing = ", ".join(f"{t} ({m})" for t, m in sorted(topics.items())) or "none"
        raise ReplayError(
            f"no image or detection topic for the calibrated cameras {', '.join(cameras)} "
            f"(expected /<camera>/image_raw[/compressed] or /<camera>/detections; bag has: {listing})"
        )
    return TopicPlan(images, dets, truth, info, superseded, unknown)


def _split_topic(topic: str) -> tuple[str, str]:
    for suffix in (COMPRESSED_SUFFIX, IMAGE_SUFFIX, DETECTIONS_SUFFIX, CAMERA_INFO_SUFFIX):
        if topic.endswith(suffix):
            return topic[: -len(suffix)].strip("/"), suffix
    return "", ""


# --------------------------------------------------------------------------- replay


@dataclass(frozen=True)
class NodeSettings:
    """One node's settings as the node builds them: its own and its stage's."""

    node: Any
    stage: Any
    ignored: tuple[str, ...] = ()
    shared: Any = None  # logic.SharedParams: the /** cameras and calib_dir


def node_settings(
    config_paths: Sequence[str | Path] | None, nodes: Sequence[str] | None = None
) -> dict[str, NodeSettings]:
    """The detector, associator and tracker nodes' settings from ROS 2 parameter files.

    Each node's parameters (``/**`` then its own section) are split into the
    groups the node declares (:class:`~.ros.params.SettingsGroup`: shared, the
    node's own, its stage's), exactly as the node does. A name of the node's own
    section that no group owns is a typo (CONTRACTS: bad input is refused);
    names of ``/**`` that no group owns are other nodes' (``capture``'s sources,
    say) and listed in ``ignored``. ``config_paths`` None means the package's
    ``config/``; ``nodes``: only these (default: all three).

    Raises:
        ConfigError: a file is unreadable, a value is invalid or a node section
            holds a name its node does not declare (naming the file and parameter).
    """
    from . import association, detection, tracking
    from .ros import logic
    from .ros.params import SettingsGroup

    paths = default_config_paths() if config_paths is None else [Path(p) for p in config_paths]
    spec = {
        DETECTOR_NODE: (
            logic.DetectorNodeParams,
            logic.stage_params_class(detection.make_detector, detection, "DetectorParams"),
        ),
        ASSOCIATOR_NODE: (
            logic.AssociatorNodeParams,
            logic.stage_params_class(association.AssociatorStage, association, "AssociationParams"),
        ),
        TRACKER_NODE: (
            logic.TrackerNodeParams,
            logic.stage_params_class(tracking.TrackerStage, tracking, "TrackerStageParams"),
        ),
    }
    out: dict[str, NodeSettings] = {}
    files = config_mod.load_parameter_files(paths) if paths else {}
    for node, (node_cls, stage_cls) in spec.items():
        if nodes is not None and node not in nodes:
            continue
        flat = config_mod.flatten(config_mod.node_parameters(files, node))
        groups = [SettingsGroup(logic.SharedParams, node), SettingsGroup(node_cls, node)]
        if stage_cls is not None:
            groups.append(SettingsGroup(stage_cls, node))
        try:
            for group in groups:
                group.load(flat)
        except config_mod.ConfigError as exc:
            raise config_mod.located(exc, paths, node) from exc
        own = config_mod.flatten(files.get(node, {}))
        typo = sorted(k for k in own if not any(g.owns(k) for g in groups))
        if typo:
            where = config_mod.parameter_origin(paths, node, typo[0])
            raise config_mod.ConfigError(
                f"{where}: {node}: unknown parameter {typo[0]} (the {node} node and its stage"
                " declare no such name)",
                parameter=typo[0],
            )
        ignored = tuple(sorted(k for k in flat if not any(g.owns(k) for g in groups)))
        stage = groups[2].settings if stage_cls is not None else {}
        out[node] = NodeSettings(groups[1].settings, stage, ignored, groups[0].settings)
    return out


def find_truth(bag: Path) -> Path | None:
    """A ``truth.csv`` in the bag folder or beside the bag, if there is one."""
    bag = Path(bag)
    for cand in (
        bag / "truth.csv",
        bag.parent / "truth.csv",
        bag.with_name(bag.name + ".truth.csv"),
    ):
        if cand.is_file():
            return cand
    return None


class _Outputs:
    """OUT/ files, written incrementally and closed (always) by :meth:`close`.

    Raises ReplayError when OUT/bag exists and is not a previous replay's bag,
    BagError when the bag cannot be created.
    """

    def __init__(self, out_dir: Path, write_bag: bool, topics: Iterable[tuple[str, str]]) -> None:
        from .bagio import BagWriter
        from .csvio import DetectionWriter, TrackWriter

        self.out_dir = out_dir
        self.files: dict[str, Path] = {
            "detections": out_dir / "detections.csv",
            "tracks": out_dir / "tracks.csv",
            "report": out_dir / "report.json",
        }
        self.bag = None
        self._closers: list[Callable[[], None]] = []
        if write_bag:
            path = out_dir / "bag"
            if path.exists():
                _remove_bag(path)  # before anything is opened: a refusal leaves nothing behind
            self.files["bag"] = path
        try:
            self.detections = DetectionWriter(self.files["detections"])
            self._closers.append(self.detections.close)
            self.tracks = TrackWriter(self.files["tracks"])
            self._closers.append(self.tracks.close)
            if write_bag:
                self.bag = BagWriter(self.files["bag"])
                self.bag.open()
                self._closers.append(self.bag.close)
                for topic, msgtype in topics:
                    self.bag.add_topic(topic, msgtype)
        except BaseException:
            self.close()
            raise

    def write(self, topic: str, msg: Any, stamp: float) -> None:
        if self.bag is not None:
            self.bag.write(topic, msg, stamp)

    def close(self) -> list[str]:
        problems = []
        for close in self._closers:
            try:
                close()
            except Exception as exc:  # noqa: BLE001 - every output must get its chance to close
                problems.append(f"closing output: {exc}")
        self._closers = []
        return problems


def _is_replay_bag(path: Path) -> bool:
    """Whether ``path`` looks like a previous replay's output bag (empty, or metadata.yaml)."""
    return path.is_dir() and (not any(path.iterdir()) or (path / "metadata.yaml").exists())


def _remove_bag(path: Path) -> None:
    # Only a previous replay's output bag (metadata.yaml + storage files) is removed.
    if _is_replay_bag(path):
        for child in path.iterdir():
            if child.is_file():
                child.unlink()
        path.rmdir()
    else:
        raise ReplayError(
            f"{path}: exists and is not a previous replay's output bag; choose another -o"
        )


# What a replay writes into OUT/ (report.json.tmp while the report is replaced):
# the only names it ever overwrites or removes there.
OUTPUT_NAMES = ("detections.csv", "tracks.csv", "report.json", "report.json.tmp", "bag")
REPORT_KEYS = frozenset({"status", "bag", "calib", "cameras", "counts"})


def is_replay_output(out_dir: str | Path) -> bool:
    """Whether ``out_dir`` holds the ``report.json`` of an earlier replay (or demo)."""
    try:
        doc = json.loads((Path(out_dir) / "report.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(doc, dict) and REPORT_KEYS <= doc.keys()


def _output_names() -> tuple[str, ...]:
    from .evaluation import PLOT_NAMES

    return OUTPUT_NAMES + tuple(PLOT_NAMES)


def check_output_folder(
    out_dir: Path, inputs: Sequence[tuple[str, Path | None]], force: bool = False
) -> bool:
    """Refuse an OUT/ the replay must not write into; True if it is an earlier output of ours.

    ``inputs``: (what, path) of the files the replay reads (the bag, the truth CSV).

    Raises:
        ReplayError: OUT/ is an input bag's folder or inside it (always); an
            input lies where the replay writes (OUT/bag, OUT/tracks.csv, ...);
            OUT/ is a non-empty folder without an earlier replay's report.json
            and ``force`` is false.
    """
    if out_dir.exists() and not out_dir.is_dir():
        raise ReplayError(f"{out_dir}: is a file, not a folder; -o names the output folder")
    out_r = out_dir.resolve()
    ours = {out_r / name for name in _output_names()}
    for what, path in inputs:
        if path is None:
            continue
        p = path.resolve()
        if what == "bag" and (out_r == p or p in out_r.parents):
            where = (
                "is the input bag's own folder" if out_r == p else f"is inside the input bag {path}"
            )
            raise ReplayError(
                f"{out_dir}: {where}; the replay would write into its own input: choose another -o"
            )
        if any(p == o or o in p.parents for o in ours):
            raise ReplayError(
                f"{out_dir}: the {what} {path} is where the replay writes its outputs; "
                "choose another -o"
            )
    if not out_dir.is_dir() or not any(out_dir.iterdir()):
        return False
    if is_replay_output(out_dir):
        return True
    if not force:
        raise ReplayError(
            f"{out_dir}: not empty and not an earlier replay's output (no report.json of "
            "ours); choose another -o, or --force to write into it (files of other names "
            "are left alone)"
        )
    return False


def _remove_stale_outputs(out_dir: Path, write_bag: bool, stats: ReplayStats) -> None:
    """Remove what an earlier replay wrote into OUT/ that this run may not write again.

    The plots are drawn again only with truth and matplotlib, the bag only
    without ``--no-bag``: old ones would pass for this run's. Only the replay's
    own names are touched (a bag only if it is one).
    """
    from .evaluation import PLOT_NAMES

    for name in (*PLOT_NAMES, "report.json.tmp"):
        path = out_dir / name
        if path.is_file() or path.is_symlink():
            path.unlink()
    old_bag = out_dir / "bag"
    if not write_bag and old_bag.exists():
        if _is_replay_bag(old_bag):
            _remove_bag(old_bag)
        else:
            stats.warn(f"{old_bag}: not a replay's output bag; left as it is")


def replay(
    bag: str | Path,
    calib: str | Path,
    out: str | Path,
    *,
    config: Sequence[str | Path] | None = None,
    workers: int | None = None,
    executor: str = "thread",
    write_bag: bool = True,
    truth: str | Path | None = None,
    plots: bool = True,
    progress: bool | None = None,
    stream: TextIO | None = None,
    force: bool = False,
) -> ReplayResult:
    """Run detection → association → triangulation/tracking over ``bag``; write ``out``/.

    ``out``/ gets ``detections.csv``, ``tracks.csv``, ``bag/`` (unless
    ``write_bag`` is false: every topic the nodes publish), ``report.json`` and,
    with ground truth (``truth``, else the bag's ``/ground_truth/tracks``, else a
    ``truth.csv`` in or beside the bag), the evaluation in the report and its
    plots. ``config``: ROS 2 parameter files or folders (None: the package's
    ``config/``). ``workers``: parallel detection lanes (default: the CPU
    count); ``executor``: ``thread``, ``process`` or ``inline``. ``progress``:
    None shows the bar when ``stream`` (default stderr) is a terminal.

    ``out`` must not be the bag's folder or inside it, and, unless ``force``, must
    be new, empty or an earlier replay's output (its ``report.json``); over an
    earlier output, the plots and bag of that run this one does not write again
    are removed (never files of other names, see :func:`check_output_folder`).

    Raises:
        ReplayError: a missing bag, no usable topic, an unusable or refused
            output folder, no usable frame at all, or a failure part-way (raised
            after writing what was processed).
        BagError: the bag cannot be opened.
        CalibrationError: ``calib`` is unusable.
        ConfigError: bad parameters in ``config``.
    """
    from .bagio import BagReader
    from .calibration.io import load_rig

    bag = Path(bag)
    out_dir = Path(out)
    if not bag.exists():
        raise ReplayError(f"{bag}: no such rosbag2 (a folder with metadata.yaml, or a .bag file)")
    if executor not in EXECUTORS:
        raise ReplayError(f"executor: expected one of {', '.join(EXECUTORS)}, got {executor!r}")
    from .ros.logic import select_cameras

    rig = load_rig(calib)
    settings = node_settings(config)
    # The cameras the nodes would handle (`cameras` of /**, empty = all); the
    # observation camera index stays the extrinsics order either way.
    shared = settings[DETECTOR_NODE].shared
    cameras = select_cameras(
        rig, tuple(shared.cameras) if shared is not None else (), "cameras (/**)"
    )
    if len(cameras) < 2:
        raise ReplayError(
            f"cameras (/**): {', '.join(cameras)}: association needs at least two cameras"
        )
    if truth is not None and not Path(truth).is_file():
        raise ReplayError(f"{truth}: no such ground-truth file (--truth)")
    with BagReader(bag) as probe:
        infos = probe.topics
    plan = plan_topics({t: i.msgtype for t, i in infos.items()}, cameras)
    truth_csv = Path(truth) if truth is not None else (None if plan.truth else find_truth(bag))
    earlier = check_output_folder(
        out_dir, [("bag", bag), ("ground truth", truth_csv), ("calibration", Path(calib))], force
    )
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise ReplayError(
            f"{out_dir}: cannot create the output folder: {exc.strerror or exc}"
        ) from exc
    run = _ReplayRun(
        bag, rig, settings, plan, infos, stream if stream is not None else sys.stderr, cameras
    )
    if earlier:
        try:
            _remove_stale_outputs(out_dir, write_bag, run.stats)
        except OSError as exc:
            raise ReplayError(
                f"{out_dir}: cannot remove the earlier replay's outputs: {exc.strerror or exc}"
            ) from exc
    run.execute(
        out_dir,
        workers=workers if workers is not None else (os.cpu_count() or 1),
        executor=executor,
        write_bag=write_bag,
        progress=progress,
    )
    # A run that could use no frame at all (every stream of the wrong size, say)
    # produced nothing to track or score: a failure, not an "ok" with NaN accuracy.
    unusable = run.error is None and not sum(run.stats.frames.values())
    if not unusable:
        run.stats.release()  # (a run that failed otherwise still shows them)
    if unusable:
        run.error = ReplayError(_no_usable_frames(bag, rig, run.cameras, plan, run.stats))
    report = {
        "status": "ok" if run.error is None else "failed",
        "error": None if run.error is None else _one_line(run.error),
        "bag": str(bag),
        "calib": str(calib),
        "cameras": list(cameras),
        "streams": list(run.cameras_fed),
        "inputs": {
            "images": dict(plan.images),
            "detections": dict(plan.detections),
            "truth": str(truth_csv) if truth_csv is not None else plan.truth,
            "not_needed": sorted(plan.passive),
        },
        "workers": run.workers,
        "executor": run.executor,
        "ignored_parameters": {n: list(s.ignored) for n, s in settings.items() if s.ignored},
    }
    report.update(run.stats.to_dict())
    report["nodes"] = {
        st["name"]: {"level": st["level"], "message": st["message"], **st["values"]}
        for st in run.node_statuses
    }
    result = ReplayResult(out_dir, report, files=dict(run.files))
    if run.error is None or isinstance(run.error, UserError):
        # Without a frame there is no track to draw: the scores (all misses) are
        # kept in the report, the plots would only show the truth.
        plots = plots and not unusable
        if rig.frame_id != "map" and (truth_csv is not None or run.truth_rows):
            # Ground truth is in map (the simulator's, a survey's); tracks in the
            # calibration's frame (a --baseline self-calibration's local one, say).
            run.stats.warn(
                f"{calib}: the calibration's world frame is {rig.frame_id!r}, not 'map': the "
                "tracks are in that frame, so their accuracy against the map-frame ground "
                "truth says nothing"
            )
        _evaluate_into(result, run.truth_rows, run.track_rows, truth_csv, plots, run.stats)
    report["warnings"] = list(run.stats.warnings)
    _write_report(out_dir / "report.json", report)
    result.files["report"] = out_dir / "report.json"
    if run.error is not None:
        if unusable:
            raise ReplayError(f"{run.error}; see {out_dir / 'report.json'}")
        if isinstance(run.error, UserError):
            raise ReplayError(
                f"{_one_line(run.error)} (partial outputs in {out_dir})"
            ) from run.error
        raise run.error
    return result


def _no_usable_frames(
    bag: Path, rig, cameras: Sequence[str], plan: TopicPlan, stats: ReplayStats
) -> str:
    """One line: why no frame of any camera in ``cameras`` was usable, camera by camera."""
    topic_of = {cam: t for t, cam in plan.images.items()}
    topic_of.update({cam: t for t, cam in plan.detections.items()})
    parts = []
    for cam in cameras:
        topic = topic_of.get(cam)
        if topic is None:
            parts.append(f"{cam}: no stream")
            continue
        why = []
        if stats.size_mismatch.get(cam, 0):
            intr = rig[cam].intrinsics
            got = stats.delivered_size.get(cam)
            delivered = f"{got[0]}x{got[1]}" if got else "another size"
            why.append(f"{delivered} delivered, {intr.width}x{intr.height} calibrated")
        if stats.decode_failed.get(cam, 0):
            why.append(f"{stats.decode_failed[cam]} frame(s) did not decode")
        received = stats.messages.get(topic, 0)
        if not received:
            why.append(f"no messages on {topic}")
        elif not why:
            why.append(f"{received} message(s) on {topic} skipped")
        parts.append(f"{cam}: {', '.join(why)}")
    return f"{bag}: no usable frames: every calibrated stream was skipped ({'; '.join(parts)})"


class _ReplayRun:
    """One replay: the nodes' logic objects, the outputs and the counters (see :func:`replay`).

    The associator and tracker run as :class:`~.ros.logic.AssociatorLogic` and
    :class:`~.ros.logic.TrackerLogic`, the classes their nodes wrap: detections
    messages in, observations messages out, tracks/markers/pose/odometry out,
    ``/uav/tracks`` fed back to the associator (ghost resolution) and to the
    detectors (ROI mode) as the nodes subscribe to it. Their clock is the bag's
    time (``use_sim_time``).
    """

    def __init__(self, bag: Path, rig, settings: Mapping[str, NodeSettings], plan: TopicPlan,
                 topics: Mapping[str, Any], stream, cameras: Sequence[str] | None = None) -> None:  # fmt: skip
        from . import messages
        from .ros import logic

        self.bag = bag
        self.rig = rig
        self.settings = settings
        self.plan = plan
        self.stream = stream
        self.msg = messages
        self.logic = logic
        self.types = messages.rosbags_types()
        self.stats = ReplayStats()
        self.now = 0.0
        clock = lambda: self.now  # noqa: E731 - the nodes' ROS clock: bag time
        a, t = settings[ASSOCIATOR_NODE], settings[TRACKER_NODE]
        self.cameras = list(cameras) if cameras is not None else list(rig.names)
        self.associator = logic.AssociatorLogic(
            rig, self.cameras, a.stage, a.node, self.types, clock
        )
        self.tracker = logic.TrackerLogic(rig, t.stage, t.node, self.types, clock)
        self.lanes: DetectionLanes | None = None
        self.truth_rows: list[tuple] = []
        self.track_rows: list[tuple] = []
        self.error: BaseException | None = None
        self.outputs: _Outputs | None = None
        self.files: dict[str, Path] = {}
        self.workers = 0
        self.executor = ""
        self._last_diag = -math.inf
        self._tf_written = False
        self.node_statuses: list[dict[str, Any]] = []
        self._image_topic = {cam: topic for topic, cam in plan.images.items()}
        for node, s in settings.items():
            if s.ignored:
                self.stats.warn(
                    f"{node}: parameters not used by the {node} node: {', '.join(s.ignored)}"
                )
        for topic, msgtype in plan.unknown.items():
            self.stats.unknown_topics[topic] = _count_of(topics.get(topic))
            self.stats.warn(f"{bag}: topic {topic} ({msgtype}) is not a pipeline input; ignored")
        for topic, cam in plan.superseded.items():
            self.stats.superseded_detections[topic] = _count_of(topics.get(topic))
            self.stats.warn(
                f"{bag}: {topic} ignored: camera {cam} has images, which are re-detected"
            )
        fed = set(plan.images.values()) | set(plan.detections.values())
        self.cameras_fed = [c for c in self.cameras if c in fed]
        unfed = [c for c in self.cameras if c not in fed]
        if unfed:
            self.stats.warn(
                f"{bag}: no images or detections for calibrated camera(s) {', '.join(unfed)}"
            )

    # ------------------------------------------------------------------ driver

    def execute(
        self, out_dir: Path, workers: int, executor: str, write_bag: bool, progress: bool | None
    ) -> None:
        """Stream the bag through the nodes' logic; never raises (the error is kept in ``self.error``)."""
        from .bagio import BagReader

        t_start = time.perf_counter()
        self.workers, self.executor = workers, executor
        try:
            out_topics = [(self.logic.detections_topic(c), CLOUD_TYPE) for c in self.cameras_fed]
            self.outputs = _Outputs(out_dir, write_bag, out_topics + list(OUTPUT_TOPICS.items()))
            self.files = self.outputs.files
            d = self.settings[DETECTOR_NODE]
            self.lanes = DetectionLanes(
                self.rig, list(self.plan.images.values()), d.stage, d.node, workers, executor
            )
            self.workers, self.executor = self.lanes.workers, self.lanes.executor
            with BagReader(self.bag, self.plan.read_topics) as reader:
                show = (
                    progress
                    if progress is not None
                    else bool(getattr(self.stream, "isatty", lambda: False)())
                )
                self._stream(reader, show)
        except BaseException as exc:  # noqa: BLE001 - kept, outputs closed, re-raised by replay()
            self.error = exc
        finally:
            if self.lanes is not None:
                self.lanes.close()
            for problem in self.outputs.close() if self.outputs is not None else []:
                self.stats.warn(problem)
            self.stats.wall_s = time.perf_counter() - t_start

    def _stream(self, reader, show: bool) -> None:
        plan, stats, lanes = self.plan, self.stats, self.lanes
        read = stats.stages["read"]
        with Progress(
            "replay", total=reader.message_count, unit="msg", stream=self.stream, force=show
        ) as bar:
            bar.live = show
            t_read = time.perf_counter()
            # Raw CDR: image messages are deserialised in the lane that decodes and
            # detects them; the file is read (and copied out of its chunks) by a
            # prefetch thread, so this thread mostly associates and tracks. "read" is
            # the time this thread waited for the next record.
            for m in _prefetch(reader.messages(raw=True), PREFETCH):
                read.add(time.perf_counter() - t_read)
                stats.messages[m.topic] += 1
                if not m.stamp >= 0:
                    # ROS time starts at 0; the nodes cannot stamp their outputs
                    # earlier, and a bag cannot record them (unsigned log times).
                    self._bad_message(m.topic, f"header stamp {m.stamp!r} s is before time 0")
                elif m.topic in plan.images:
                    stats.stamp(m.stamp)
                    self.now = max(self.now, m.stamp)
                    for fr in lanes.submit(plan.images[m.topic], m.stamp, m.msg, m.msgtype):
                        self._frame(fr)
                elif m.topic in plan.detections:
                    det = self._deserialize(reader, m)
                    if det is not None:
                        stamp = self.msg.stamp_from_msg(det.header.stamp)
                        stats.stamp(stamp)
                        self.now = max(self.now, stamp)
                        for fr in lanes.put(FrameResult(plan.detections[m.topic], stamp, det)):
                            self._frame(fr)
                elif m.topic == plan.truth:
                    self._truth(reader, m)
                bar.update(1, sim_time=stats.last_stamp)
                t_read = time.perf_counter()
            for fr in lanes.drain():
                self._frame(fr)
            t0 = time.perf_counter()
            final = self.associator.flush()
            stats.stages["associate"].add(time.perf_counter() - t0)
            for _, obs_msg in final:
                self._observations(obs_msg)
            if stats.last_stamp is not None:
                self._diagnostics(stats.last_stamp)
            self.node_statuses = (
                lanes.statuses() + self.associator.statuses() + self.tracker.statuses()
            )
            stats.late_frames = int(getattr(self.associator.stage.builder, "late", 0))

    def _deserialize(self, reader, m) -> Any:
        """The message of a raw record, or None (skipped and counted) if it does not deserialise."""
        try:
            return reader.deserialize(m.msg, m.msgtype)
        except UserError as exc:
            self._bad_message(m.topic, str(exc))
            return None

    def _truth(self, reader, m) -> None:
        decoded = self._deserialize(reader, m)
        if decoded is None:
            return
        try:
            ts = self.msg.tracks_from_msg(decoded, TRUTH_TOPIC)
        except UserError as exc:
            self._bad_message(m.topic, str(exc))
            return
        self.truth_rows.extend((ts.stamp, t.track_id, *t.position, *t.velocity) for t in ts.tracks)
        self.stats.truth_rows += len(ts)

    def _bad_message(self, topic: str, reason: str) -> None:
        self.stats.undeserializable += 1
        if self.stats.undeserializable <= 3:
            self.stats.warn(f"{self.bag}: {topic}: message skipped: {_one_line_text(reason)}")

    # ------------------------------------------------------------------ stages

    def _frame(self, result: FrameResult) -> None:
        """One camera frame's detections message into the associator and the outputs."""
        stats, out, msg = self.stats, self.outputs, self.msg
        if result.problem == "deserialize":
            self._bad_message(self._image_topic[result.camera], result.message)
            return
        if result.problem is not None:
            counter = stats.size_mismatch if result.problem == "size" else stats.decode_failed
            if result.problem == "size" and result.image_size is not None:
                stats.delivered_size.setdefault(result.camera, result.image_size)
            if result.message:
                # The decoder's reason names the message type, not where it came from.
                topic = self._image_topic[result.camera]
                stats.warn(
                    f"{self.bag}: {topic}: {_one_line_text(result.message)} "
                    "(such frames are skipped and counted)",
                    hold=result.problem == "size",
                )
            counter[result.camera] += 1
            return
        stats.stages["deserialize"].add(result.deserialize_s)
        stats.stages["detect"].add(result.detect_s)
        try:
            frame = result.frame
            if frame is None:
                frame = msg.detections_from_msg(result.detections, result.camera)
        except UserError as exc:
            self._bad_message(self.logic.detections_topic(result.camera), str(exc))
            return
        if stats.held is not None:
            stats.release()  # a frame is used: the size warnings are news, not the outcome
        stats.frames[frame.camera] += 1
        stats.detections += len(frame)
        t0 = time.perf_counter()
        if out.bag is not None and not self._tf_written:
            # Static transforms once, at the first data stamp (a stamp of 0 would
            # make `ros2 bag play` wait decades before the data starts).
            self._tf_written = True
            out.write(
                "/tf_static",
                msg.tf_message(self.tracker.static_transforms(frame.stamp), self.types),
                frame.stamp,
            )
        out.detections.write(frame)
        out.write(self.logic.detections_topic(frame.camera), result.detections, frame.stamp)
        t1 = time.perf_counter()
        stats.stages["write"].add(t1 - t0)
        published = self.associator.on_detections(frame.camera, result.detections)
        stats.stages["associate"].add(time.perf_counter() - t1)
        for _, obs_msg in published:
            self._observations(obs_msg)
        if frame.stamp - self._last_diag >= 1.0:
            self._diagnostics(frame.stamp)

    def _observations(self, obs_msg: Any) -> None:
        """One ``/uav/observations`` through the tracker node's logic and into the outputs."""
        stats, out, msg, logic = self.stats, self.outputs, self.msg, self.logic
        stamp = msg.stamp_from_msg(obs_msg.header.stamp)
        stats.observations += 1
        t0 = time.perf_counter()
        published = self.tracker.on_observations(obs_msg)
        t1 = time.perf_counter()
        stats.stages["track"].add(t1 - t0)
        out.write(logic.OBSERVATIONS, obs_msg, stamp)
        for topic, pub in published:
            out.write(topic, pub, stamp)
            if topic != logic.TRACKS:
                continue
            # Both subscribers of /uav/tracks: the associator and the detectors.
            self.associator.on_tracks(pub)
            self.lanes.set_tracks(pub)
            tracks = msg.tracks_from_msg(pub)
            confirmed = tracks.confirmed()
            stats.track_sets += 1
            stats.track_ids.update(t.track_id for t in confirmed)
            stats.track_rows += len(confirmed)
            self.track_rows.extend(
                (t.stamp, t.track_id, *t.position, *t.velocity, t.sigma) for t in confirmed
            )
            out.tracks.write(tracks)
        stats.groups = self.associator.groups
        stats.poses = self.tracker.poses
        stats.stages["write"].add(time.perf_counter() - t1)

    def _diagnostics(self, stamp: float) -> None:
        self._last_diag = stamp
        if self.outputs.bag is None:
            return
        statuses = _diagnostic_statuses(self.stats, self.cameras)
        statuses += self.associator.statuses() + self.tracker.statuses()
        self.outputs.write(
            "/diagnostics", self.msg.diagnostics_to_msg(statuses, stamp, self.types), stamp
        )


_END = object()


def _prefetch(items: Iterable[Any], depth: int) -> Iterable[Any]:
    """Iterate ``items`` in a background thread, at most ``depth`` ahead; same order.

    An exception in the producer is re-raised here. Leaving the loop early (an
    error downstream) stops the producer before the generator finishes, so the
    source (an open bag) can be closed right after.
    """
    import queue
    import threading

    buf: queue.Queue = queue.Queue(maxsize=depth)
    stop = threading.Event()

    def produce() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        buf.put(item, timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            buf.put(_END)
        except BaseException as exc:  # noqa: BLE001 - handed to the consumer
            buf.put(exc)

    worker = threading.Thread(target=produce, name="bag-prefetch", daemon=True)
    worker.start()
    try:
        while True:
            item = buf.get()
            if item is _END:
                return
            if isinstance(item, BaseException):
                raise item
            yield item
    finally:
        stop.set()
        while worker.is_alive():
            try:
                buf.get(timeout=0.05)
            except queue.Empty:
                pass
        worker.join()


def _count_of(info: Any) -> int:
    return int(getattr(info, "count", 0) or 0)


def _diagnostic_statuses(stats: ReplayStats, cameras: Sequence[str]) -> list[dict[str, Any]]:
    out = []
    for cam in cameras:
        frames = stats.frames.get(cam, 0)
        bad = stats.size_mismatch.get(cam, 0) + stats.decode_failed.get(cam, 0)
        level = 0 if frames and not bad else (1 if frames else 2)
        out.append(
            {
                "name": f"replay/{cam}",
                "level": level,
                "message": "ok" if level == 0 else ("frames dropped" if frames else "no frames"),
                "values": {"frames": frames, "dropped": bad},
            }
        )
    out.append(
        {
            "name": "replay/tracker",
            "level": 0,
            "message": "ok",
            "values": {"track_sets": stats.track_sets, "tracks": len(stats.track_ids)},
        }
    )
    return out


def _evaluate_into(result, truth_rows, track_rows, truth_csv, plots, stats) -> None:
    from . import evaluation
    from .csvio import read_truth

    truth = None
    source = None
    if truth_csv is not None:
        truth = read_truth(truth_csv)
        source = str(truth_csv)
    elif truth_rows:
        names = ["stamp", "track_id", "x", "y", "z", "vx", "vy", "vz"]
        dtype = [(n, np.int64 if n == "track_id" else np.float64) for n in names]
        truth = np.array(truth_rows, dtype=dtype)
        source = TRUTH_TOPIC
    if truth is None:
        return
    names = ["stamp", "track_id", "x", "y", "z", "vx", "vy", "vz", "sigma"]
    dtype = [(n, np.int64 if n == "track_id" else np.float64) for n in names]
    tracks = np.array(track_rows, dtype=dtype) if track_rows else np.zeros(0, dtype=dtype)
    try:
        ev = evaluation.evaluate(tracks, truth)
    except UserError as exc:
        stats.warn(f"evaluation against {source} failed: {exc}")
        return
    result.evaluation = ev
    result.report["evaluation"] = {"truth": source, **ev.to_dict()}
    if plots:
        try:
            paths = evaluation.plot(ev, result.out_dir)
        except UserError as exc:
            stats.warn(f"evaluation plots: {exc}")
            paths = []
        for i, p in enumerate(paths or []):
            result.files[f"plot{i}"] = Path(p)
        result.report["plots"] = [str(p) for p in paths or []]


def _write_report(path: Path, report: dict[str, Any]) -> None:
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(_json_ready(report), indent=2, allow_nan=False) + "\n")
    tmp.replace(path)


def _json_ready(obj: Any) -> Any:
    """A copy JSON can hold: NumPy values as Python ones, NaN/inf as null (JSON has no
    NaN; e.g. the RMSE of an evaluation without a single match), other objects as text."""
    if isinstance(obj, Mapping):
        return {str(k): _json_ready(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_json_ready(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_ready(obj.tolist())
    if isinstance(obj, np.generic):
        obj = obj.item()
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if obj is None or isinstance(obj, str | int | bool):
        return obj
    return str(obj)


def _one_line_text(text: str) -> str:
    lines = str(text).strip().splitlines()
    return lines[0] if lines else ""


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
