"""The nodes' callback logic as plain classes (no rclpy).

Each ``*_node.py`` module is a thin rclpy wrapper around one class here:
messages come in through ``on_*`` methods, which convert them with
:mod:`uav_camera_array.messages`, call the stage objects the offline replay
also uses, and return ``(topic, message)`` pairs for the wrapper to publish.
The message classes come from a :class:`~uav_camera_array.messages.MessageTypes`
(rclpy's on a robot, rosbags' in the tests), so the tests here run the nodes'
real code with real Jazzy message definitions.

Time: every logic class takes ``clock() -> float``, the node's ROS clock in
seconds, for latency and freshness; data stamps always come from the messages.
When stamps jump back by more than :data:`TIME_JUMP` seconds (a bag played in
a loop, a restarted simulation) the stateful stages are rebuilt.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from .. import messages as m
from ..capture import CameraRunner, CaptureError, CaptureParams, Frame, make_source
from ..config import ConfigError, param
from ..errors import UserError
from ..selection import SelectionParams, TargetSelector
from ..types import DetectionFrame, TrackEstimate, TrackSet
from .health import Stopwatch, StreamHealth

Publish = tuple[str, Any]  # (topic, message)
Clock = Callable[[], float]

TIME_JUMP = 1.0  # s; a stamp this far behind the last one restarts stateful stages

# Topic names of CONTRACTS.md's graph.
OBSERVATIONS = "/uav/observations"
TRACKS = "/uav/tracks"
POSE = "/uav/pose"
POSE_COV = "/uav/pose_cov"
ODOM = "/uav/odom"
MARKERS = "/uav/markers"
DIAGNOSTICS = "/diagnostics"


def image_topic(camera: str) -> str:
    return f"/{camera}/image_raw"


def compressed_topic(camera: str) -> str:
    return f"/{camera}/image_raw/compressed"


def camera_info_topic(camera: str) -> str:
    return f"/{camera}/camera_info"


def detections_topic(camera: str) -> str:
    return f"/{camera}/detections"


def optical_frame(camera: str) -> str:
    return f"{camera}_optical"


# --------------------------------------------------------------------------- node settings


@dataclass(frozen=True)
class SharedParams:
    """What every node shares (``/**`` in ``config/pipeline.yaml``)."""

    cameras: tuple[str, ...] = param(
        [],
        "cameras this node handles, by name in calib/extrinsics.yaml (empty: all of them); "
        "the observation camera index is always the extrinsics order",
    )
    calib_dir: str = param("", "calibration folder (empty: the package's calib/)")


@dataclass(frozen=True)
class DetectorNodeParams:
    """The detector node's own settings (beside the detector's ``DetectorParams``)."""

    roi_from_tracks: bool = param(
        True,
        "search around the tracker's predictions (ROI mode) when there are tracks",
        dynamic=True,
    )
    prediction_max_age: float = param(
        0.5,
        "ROI mode: ignore /uav/tracks older than this relative to the image, s",
        min=0.0,
        dynamic=True,
    )
    roi_margin: float = param(
        0.0, "ROI mode: keep predictions this far outside the image, px", min=0.0, dynamic=True
    )
    diagnostics_period: float = param(1.0, "period of /diagnostics, s", min=0.05)


@dataclass(frozen=True)
class AssociatorNodeParams:
    """The associator node's own settings (beside the association parameters)."""

    use_track_predictions: bool = param(
        True, "pass the tracker's positions to the associator to resolve ghosts", dynamic=True
    )
    diagnostics_period: float = param(1.0, "period of /diagnostics, s", min=0.05)


@dataclass(frozen=True)
class TrackerNodeParams:
    """The tracker node's own settings (beside the tracking parameters)."""

    child_frame_id: str = param("base_link", "child_frame_id of /uav/odom (the UAV's body frame)")
    include_tentative: bool = param(
        False, "also publish tentative tracks on /uav/tracks", dynamic=True
    )
    publish_tf: bool = param(
        False,
        "publish the static map -> <camera>_optical transforms (the launch file does by default)",
    )
    diagnostics_period: float = param(1.0, "period of /diagnostics, s", min=0.05)


def _selection_of(params: Any) -> SelectionParams:
    selection = getattr(params, "selection", None)
    return selection if isinstance(selection, SelectionParams) else SelectionParams()


def find_calib_dir(text: str) -> Path:
    """The calibration folder a ``calib_dir`` parameter names (empty: the package's).

    Raises :class:`ConfigError` when there is none.
    """
    if text:
        return Path(text).expanduser()
    from ..pipeline import find_data

    found = find_data("calib", marker="extrinsics.yaml")
    if found is None:
        raise ConfigError("calib_dir: empty and the package has no calib/ folder; set calib_dir")
    return found


def select_cameras(rig: Any, names: Sequence[str], node: str) -> list[str]:
    """The cameras a node handles: ``names`` (checked against the rig) or all of the rig's.

    Raises :class:`ConfigError` naming the parameter for an unknown or repeated camera.
    """
    if not names:
        return list(rig.names)
    known = list(rig.names)
    for name in names:
        if name not in known:
            raise ConfigError(
                f"{node}: cameras: {name!r} is not in the calibration ({', '.join(known)})"
            )
    if len(set(names)) != len(names):
        raise ConfigError(f"{node}: cameras: a camera is listed twice")
    return list(names)


def stage_params_class(stage_cls: type, module: Any, *names: str) -> type | None:
    """The settings dataclass a stage is built from (``Stage.Params`` or a module class)."""
    for attr in ("Params", "params_class"):
        cls = getattr(stage_cls, attr, None)
        if isinstance(cls, type):
            return cls
    for name in names:
        cls = getattr(module, name, None)
        if isinstance(cls, type):
            return cls
    return None


class _TimeGuard:
    """Notices stamps jumping back (bag loop, simulator restart)."""

    def __init__(self) -> None:
        self.last: float | None = None
        self.jumps = 0

    def jumped(self, stamp: float) -> bool:
        back = self.last is not None and stamp < self.last - TIME_JUMP
        if back:
            self.jumps += 1
            self.last = stamp
        elif self.last is None or stamp > self.last:
            self.last = stamp
        return back


def _latency(clock: Clock, stamp: float) -> float:
    return clock() - stamp


# --------------------------------------------------------------------------- capture


class CaptureLogic:
    """``camera_capture``: one :class:`~uav_camera_array.capture.CameraRunner` per camera.

    ``frame_messages(frame)`` gives the image and camera_info messages of a frame;
    ``diagnostics()`` one status per camera. The wrapper runs
    :class:`~uav_camera_array.capture.CaptureArray` over :attr:`runners`.
    """

    def __init__(
        self,
        params: CaptureParams,
        rig: Any,
        types: m.MessageTypes,
        clock: Clock,
        simulator: Callable[[str, str], Any] | None = None,
    ) -> None:
        self.params = params
        self.rig = rig
        self.types = types
        self.clock = clock
        self.publish_compressed = params.publish_compressed
        self.cameras = select_cameras(rig, params.cameras, "camera_capture")
        sources = list(params.sources) or ["sim"]
        if len(sources) == 1 and len(self.cameras) > 1 and sources[0].split(":")[0] == "sim":
            sources = sources * len(self.cameras)  # one scenario, every camera's view
        if len(sources) != len(self.cameras):
            raise ConfigError(
                f"camera_capture: sources: {len(sources)} entries for {len(self.cameras)} cameras "
                f"({', '.join(self.cameras)})"
            )
        self.runners = []
        self.health: dict[str, StreamHealth] = {}
        # Simulated cameras share scenario time 0, so their trigger phases stay the scenario's.
        self.sim_epoch = clock()
        for cam, text in zip(self.cameras, sources):
            intr = rig[cam].intrinsics
            # A V4L2 size of 0 asks for the calibrated size.
            own = dataclasses.replace(
                params,
                width=params.width or int(intr.width),
                height=params.height or int(intr.height),
            )
            source = make_source(
                cam, text, own, clock=clock, simulator=simulator, sim_epoch=self.sim_epoch
            )
            self.runners.append(
                CameraRunner(cam, source, params.reopen, validate=self._validator(cam))
            )
            self.health[cam] = StreamHealth(
                f"camera_capture: {cam}", hardware_id=source.description, expect_input=False
            )

    def _validator(self, camera: str) -> Callable[[Any], None]:
        def validate(source: Any) -> None:
            w, h = source.settings.get("width", 0), source.settings.get("height", 0)
            try:
                self.rig.check_image_size(camera, int(w), int(h))
            except UserError as exc:
                raise CaptureError(f"{camera}: {source.description}: {exc}") from exc

        return validate

    def frame_messages(self, frame: Frame) -> list[Publish]:
        """The messages of one frame: image_raw (+ compressed if asked) and camera_info.

        A frame whose size differs from the calibration is dropped (counted).
        """
        health = self.health[frame.camera]
        health.receive()
        with Stopwatch() as sw:
            h, w = frame.image.shape[:2]
            try:
                self.rig.check_image_size(frame.camera, w, h)
            except UserError:
                health.drop("size")
                return []
            fid = optical_frame(frame.camera)
            out: list[Publish] = [
                (
                    image_topic(frame.camera),
                    m.image_to_msg(frame.image, frame.stamp, fid, self.types),
                )
            ]
            if self.publish_compressed:
                out.append(
                    (
                        compressed_topic(frame.camera),
                        m.compressed_image_to_msg(frame.image, frame.stamp, fid, self.types),
                    )
                )
            intr = self.rig[frame.camera].intrinsics
            out.append(
                (
                    camera_info_topic(frame.camera),
                    m.camera_info_to_msg(intr, frame.stamp, fid, self.types),
                )
            )
        health.done(sw.seconds, _latency(self.clock, frame.stamp))
        return out

    def statuses(self) -> list[dict[str, Any]]:
        out = []
        for runner in self.runners:
            cam_health = runner.health()
            stream = self.health[runner.camera].status()
            values = dict(stream["values"])
            values.update(cam_health.values())
            for w in cam_health.warnings:
                values.setdefault("warning", w)
            out.append(
                {
                    "name": f"camera_capture: {runner.camera}",
                    "level": max(
                        cam_health.level, stream["level"] if cam_health.state == "ok" else 0
                    ),
                    "message": cam_health.message,
                    "hardware_id": cam_health.source,
                    "values": values,
                }
            )
        return out

    def diagnostics(self) -> Any:
        return m.diagnostics_to_msg(self.statuses(), max(self.clock(), 0.0), self.types)


# --------------------------------------------------------------------------- detector


class DetectorLogic:
    """``detector``: one detector object per camera (ViBe is stateful), ROI from tracks."""

    def __init__(
        self,
        rig: Any,
        cameras: Sequence[str],
        detector_params: Any,
        node_params: DetectorNodeParams,
        types: m.MessageTypes,
        clock: Clock,
    ) -> None:
        from ..detection import make_detector

        self.rig = rig
        self.cameras = list(cameras)
        self.detector_params = detector_params
        self.params = node_params
        self.types = types
        self.clock = clock
        self._make = make_detector
        self.detectors = {c: make_detector(detector_params) for c in self.cameras}
        self.health = {c: StreamHealth(f"detector: {c}", hardware_id=c) for c in self.cameras}
        self.tracks: TrackSet | None = None
        self.roi_frames = 0
        self.detections = dict.fromkeys(self.cameras, 0)  # found, per camera
        self._time = {c: _TimeGuard() for c in self.cameras}

    def configure(self, node_params: DetectorNodeParams, detector_params: Any = None) -> None:
        """Apply changed settings; new detector settings rebuild the detectors."""
        self.params = node_params
        if detector_params is not None and detector_params != self.detector_params:
            self.detector_params = detector_params
            self.detectors = {c: self._make(detector_params) for c in self.cameras}

    def on_tracks(self, msg: Any) -> None:
        """``/uav/tracks`` from the tracker: the positions ROI mode searches around."""
        self.tracks = m.tracks_from_msg(msg)

    def predictions(self, camera: str, stamp: float) -> np.ndarray | None:
        """Where the confirmed tracks will be in ``camera`` at ``stamp`` (K, 2), or None.

        Tracks are extrapolated at constant velocity from their stamp; None (a
        full-frame search) when ROI mode is off, the tracks are stale, or none of
        them falls in this camera's image.
        """
        p = self.params
        if not p.roi_from_tracks or self.tracks is None or not len(self.tracks):
            return None
        dt = stamp - self.tracks.stamp
        if abs(dt) > p.prediction_max_age:
            return None
        pos = np.array([t.position for t in self.tracks.tracks]).reshape(-1, 3)
        vel = np.array([t.velocity for t in self.tracks.tracks]).reshape(-1, 3)
        camera_model = self.rig[camera]
        uv = camera_model.project(pos + vel * dt)
        keep = np.isfinite(uv).all(axis=1)
        keep[keep] = camera_model.in_image(uv[keep], margin=-p.roi_margin)
        return uv[keep] if keep.any() else None

    def on_image(self, camera: str, msg: Any) -> list[Publish]:
        """One ``/<camera>/image_raw`` -> ``/<camera>/detections`` (or nothing if dropped)."""
        health = self.health[camera]
        health.receive()
        with Stopwatch() as sw:
            stamp = m.stamp_from_msg(msg.header)
            if not stamp >= 0.0:
                # Before time 0 no output message can carry the stamp (the builders
                # refuse it): the frame is dropped, as in the replay, not the node.
                health.drop("stamp")
                return []
            if self._time[camera].jumped(stamp):
                self.detectors[camera].reset()
            try:
                image = m.image_from_msg(msg)
            except UserError:
                health.drop("decode")
                return []
            h, w = image.shape[:2]
            try:
                self.rig.check_image_size(camera, w, h)
            except UserError:
                health.drop("size")
                return []
            predicted = self.predictions(camera, stamp)
            if predicted is not None:
                self.roi_frames += 1
            try:
                detections = self.detectors[camera].detect(image, predicted)
            except UserError:
                # An unusable frame (truncated, wrong channel count, ...) costs this
                # camera one frame, counted on /diagnostics; it never stops the node.
                health.drop("frame")
                return []
            self.detections[camera] += len(detections)
            frame = DetectionFrame(camera, stamp, detections)
            out = m.detections_to_msg(frame, optical_frame(camera), self.types)
        health.done(sw.seconds, _latency(self.clock, stamp))
        return [(detections_topic(camera), out)]

    def statuses(self) -> list[dict[str, Any]]:
        out = []
        for c in self.cameras:
            h = self.health[c]
            per_frame = self.detections[c] / h.published if h.published else 0.0
            # Many detections per frame means clutter (glints, noise) reaching the associator.
            out.append(h.status({"roi_frames": self.roi_frames, "detections_per_frame": per_frame}))
        return out

    def diagnostics(self) -> Any:
        return m.diagnostics_to_msg(self.statuses(), max(self.clock(), 0.0), self.types)


# --------------------------------------------------------------------------- associator


class AssociatorLogic:
    """``associator``: per-camera detections -> multi-view groups on ``/uav/observations``."""

    def __init__(
        self,
        rig: Any,
        cameras: Sequence[str],
        association_params: Any,
        node_params: AssociatorNodeParams,
        types: m.MessageTypes,
        clock: Clock,
    ) -> None:
        from ..association import AssociatorStage

        self.rig = rig
        self.cameras = list(cameras)
        self.association_params = association_params
        self.params = node_params
        self.types = types
        self.clock = clock
        self._stage_cls = AssociatorStage
        self.stage = AssociatorStage(rig, association_params)
        self.health = {c: StreamHealth(f"associator: {c}", hardware_id=c) for c in self.cameras}
        self.output = StreamHealth("associator: observations", expect_input=False)
        self.groups = 0
        self.last_error = ""
        self._time = _TimeGuard()
        self._last_frame: dict[str, float] = {}

    def configure(self, node_params: AssociatorNodeParams, association_params: Any = None) -> None:
        """Apply changed settings; new association settings rebuild the stage."""
        self.params = node_params
        if association_params is not None and association_params != self.association_params:
            self.association_params = association_params
            self.stage = self._stage_cls(self.rig, association_params)

    def on_tracks(self, msg: Any) -> None:
        """``/uav/tracks``: confirmed positions for ghost resolution."""
        if not self.params.use_track_predictions:
            return
        tracks = m.tracks_from_msg(msg)
        confirmed = tracks.confirmed()
        positions = np.array([t.position for t in confirmed]).reshape(-1, 3)
        velocities = np.array([t.velocity for t in confirmed]).reshape(-1, 3)
        # The stage itself ignores predictions older than its prediction_max_age.
        self.stage.set_predictions(tracks.stamp, positions, velocities)

    def on_detections(self, camera: str, msg: Any) -> list[Publish]:
        """One ``/<camera>/detections`` -> the observations of every frame set it completes."""
        health = self.health[camera]
        health.receive()
        with Stopwatch() as sw:
            try:
                frame = m.detections_from_msg(msg, camera)
            except UserError:
                health.drop("decode")
                return []
            if not frame.stamp >= 0.0:  # (see DetectorLogic.on_image)
                health.drop("stamp")
                return []
            if self._time.jumped(frame.stamp):
                self.stage = self._stage_cls(self.rig, self.association_params)
                self._last_frame.clear()
            last = self._last_frame.get(camera)
            if last is not None and frame.stamp <= last:
                health.drop("late")  # reordered or repeated: the frame sets have moved on
                return []
            self._last_frame[camera] = frame.stamp
            try:
                observations = self.stage.push(frame)
            except UserError as exc:
                health.drop("rejected")
                self.last_error = str(exc)
                return []
            out = []
            for obs in observations:
                self.groups += obs.n_groups
                out.append((OBSERVATIONS, m.observations_to_msg(obs, self.types)))
        health.done(sw.seconds, _latency(self.clock, frame.stamp), published=len(out))
        for obs in observations:
            self.output.receive()
            self.output.done(0.0, _latency(self.clock, obs.stamp))
        return out

    def flush(self) -> list[Publish]:
        """Observations of the frame sets still open (at shutdown)."""
        return [(OBSERVATIONS, m.observations_to_msg(o, self.types)) for o in self.stage.flush()]

    def statuses(self) -> list[dict[str, Any]]:
        out = [self.health[c].status() for c in self.cameras]
        out.append(self.output.status({"groups": self.groups}))
        return out

    def diagnostics(self) -> Any:
        return m.diagnostics_to_msg(self.statuses(), max(self.clock(), 0.0), self.types)


# --------------------------------------------------------------------------- tracker


class TrackerLogic:
    """``tracker``: observations -> tracks, markers and the selected target's pose/odometry."""

    def __init__(
        self,
        rig: Any,
        tracking_params: Any,
        node_params: TrackerNodeParams,
        types: m.MessageTypes,
        clock: Clock,
    ) -> None:
        from ..tracking import TrackerStage

        self.rig = rig
        self.tracking_params = tracking_params
        self.params = node_params
        self.types = types
        self.clock = clock
        self._stage_cls = TrackerStage
        self.stage = TrackerStage(rig, tracking_params)
        self.selector = TargetSelector(_selection_of(self.stage.params))
        self.health = StreamHealth("tracker: observations")
        self.poses = 0
        self.target_id: int | None = None
        self.last_error = ""
        self._time = _TimeGuard()
        self._last_obs: float | None = None

    def configure(self, node_params: TrackerNodeParams, tracking_params: Any = None) -> bool:
        """Apply changed settings. A change of ``selection.*`` only re-targets; any other
        tracking change rebuilds the tracker (its tracks restart). Returns whether it did."""
        self.params = node_params
        if tracking_params is None or tracking_params == self.tracking_params:
            return False
        old, self.tracking_params = self.tracking_params, tracking_params
        new_sel = _selection_of(tracking_params)
        self.selector.configure(new_sel)
        if (
            dataclasses.is_dataclass(old)
            and hasattr(old, "selection")
            and dataclasses.replace(tracking_params, selection=old.selection) == old
        ):
            self.stage.params = dataclasses.replace(self.stage.params, selection=new_sel)
            return False
        self.stage = self._stage_cls(self.rig, tracking_params)
        return True

    def static_transforms(self, stamp: float | None = None) -> list[Any]:
        """``map -> <camera>_optical`` for ``/tf_static`` (the calibration's world frame name)."""
        return m.static_transforms(
            self.rig,
            max(self.clock(), 0.0) if stamp is None else stamp,
            self.types,
            frame_id=self.rig.frame_id,
        )

    def on_observations(self, msg: Any) -> list[Publish]:
        """One ``/uav/observations`` -> ``/uav/tracks``, ``/uav/markers`` and, for the
        selected target, ``/uav/pose``, ``/uav/pose_cov``, ``/uav/odom``."""
        self.health.receive()
        with Stopwatch() as sw:
            try:
                obs = m.observations_from_msg(msg)
            except UserError:
                self.health.drop("decode")
                return []
            if not obs.stamp >= 0.0:  # (see DetectorLogic.on_image)
                self.health.drop("stamp")
                return []
            if self._time.jumped(obs.stamp):
                self.stage = self._stage_cls(self.rig, self.tracking_params)
                self.selector.reset()
                self._last_obs = None
            if self._last_obs is not None and obs.stamp < self._last_obs:
                self.health.drop("late")  # the filter cannot step back in time
                return []
            self._last_obs = obs.stamp
            try:
                tracks = self.stage.push(obs)
            except UserError as exc:
                self.health.drop("rejected")
                self.last_error = str(exc)
                return []
            # The world frame the calibration names (CONTRACTS.md: map), so that the
            # outputs hang on the same tf tree as the cameras whatever it is called.
            world = self.rig.frame_id
            out: list[Publish] = [
                (
                    TRACKS,
                    m.tracks_to_msg(
                        tracks,
                        self.types,
                        frame_id=world,
                        include_tentative=self.params.include_tentative,
                    ),
                ),
                (MARKERS, m.markers_to_msg(tracks, self.types, frame_id=world)),
            ]
            target = self.selector.select(tracks)
            self.target_id = None if target is None else target.track_id
            if target is not None:
                self.poses += 1
                out += [
                    (POSE, m.pose_to_msg(target, self.types, frame_id=world)),
                    (POSE_COV, m.pose_cov_to_msg(target, self.types, frame_id=world)),
                    (
                        ODOM,
                        m.odometry_to_msg(
                            target,
                            self.types,
                            frame_id=world,
                            child_frame_id=self.params.child_frame_id,
                        ),
                    ),
                ]
        self.health.done(sw.seconds, _latency(self.clock, obs.stamp), published=len(out))
        return out

    def statuses(self) -> list[dict[str, Any]]:
        extra = {
            "poses": self.poses,
            "target_id": -1 if self.target_id is None else self.target_id,
            "policy": self.selector.params.policy,
            "target_switches": self.selector.switches,
        }
        return [self.health.status(extra)]

    def diagnostics(self) -> Any:
        return m.diagnostics_to_msg(self.statuses(), max(self.clock(), 0.0), self.types)


# --------------------------------------------------------------------------- uplink


def estimate_from_pose_cov(msg: Any, track_id: int = 0) -> TrackEstimate:
    """A :class:`TrackEstimate` of a ``geometry_msgs/PoseWithCovarianceStamped``.

    Velocity is unknown: zero with :data:`~uav_camera_array.messages.UNKNOWN_VARIANCE`
    (the uplink should then run with ``send_velocity: false``). Raises
    :class:`~uav_camera_array.messages.MessageError` for a covariance that is not 6x6.
    """
    cov6 = np.asarray(list(msg.pose.covariance), dtype=np.float64)
    if cov6.size != 36:
        raise m.MessageError(
            "geometry_msgs/PoseWithCovarianceStamped: covariance: expected 36 numbers"
        )
    cov = np.zeros((6, 6))
    cov[:3, :3] = cov6.reshape(6, 6)[:3, :3]
    cov[3:, 3:] = np.eye(3) * m.UNKNOWN_VARIANCE
    p = msg.pose.pose.position
    return TrackEstimate(
        m.stamp_from_msg(msg.header), int(track_id), (p.x, p.y, p.z), (0.0, 0.0, 0.0), cov
    )


class UplinkLogic:
    """``mavlink_uplink``: estimates from ``/uav/odom`` (or ``/uav/pose_cov``) to the autopilot.

    ``clock`` is the node's ROS clock, the clock of the estimate stamps; the
    uplink measures estimate age against it.
    """

    def __init__(
        self, params: Any, types: m.MessageTypes, clock: Clock, monotonic: Clock | None = None
    ) -> None:
        import time

        from ..mavlink.uplink import Uplink

        self.params = params
        self.types = types
        self.clock = clock
        self.uplink = Uplink(params, clock=monotonic or time.monotonic, wall=clock)
        self.input_kind = (
            "pose_cov" if str(params.input_topic).rstrip("/").endswith("pose_cov") else "odom"
        )
        self.input = StreamHealth(f"mavlink_uplink: {params.input_topic}", expect_input=False)
        self.outcomes: dict[str, int] = {}

    def start(self) -> None:
        self.uplink.start()

    def close(self) -> None:
        self.uplink.close()

    def _submit(self, estimate: TrackEstimate) -> str:
        with Stopwatch() as sw:
            outcome = self.uplink.submit(estimate)
        self.outcomes[outcome] = self.outcomes.get(outcome, 0) + 1
        self.input.done(sw.seconds, _latency(self.clock, estimate.stamp))
        return outcome

    def on_odometry(self, msg: Any) -> str:
        """One ``nav_msgs/Odometry``; returns the uplink's verdict (sent, pending, dropped_...)."""
        self.input.receive()
        try:
            estimate = m.odometry_from_msg(msg)
        except UserError:
            self.input.drop("decode")
            return "decode"
        return self._submit(estimate)

    def on_pose_cov(self, msg: Any) -> str:
        """One ``geometry_msgs/PoseWithCovarianceStamped`` (position only)."""
        self.input.receive()
        try:
            estimate = estimate_from_pose_cov(msg)
        except UserError:
            self.input.drop("decode")
            return "decode"
        return self._submit(estimate)

    def poll(self) -> int:
        """Service the link (heartbeats, pending estimate, incoming messages)."""
        return self.uplink.poll()

    def statuses(self) -> list[dict[str, Any]]:
        outcomes = {f"outcome.{k}": v for k, v in sorted(self.outcomes.items())}
        return [self.uplink.status(), self.input.status(outcomes)]

    def diagnostics(self) -> Any:
        return m.diagnostics_to_msg(self.statuses(), max(self.clock(), 0.0), self.types)
