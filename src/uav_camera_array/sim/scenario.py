"""Scenario files: what a simulated flight has in it (``config/scenarios/*.yaml``).

A scenario names the cameras (lens model, intrinsics or field of view, resolution,
frame rate, pose or look-at target, trigger phase, clock offset, timing jitter,
dropped frames and outages), the UAVs (waypoints, a glide-slope landing or circling,
each with a NIR lamp and a physical size) and the scene (``nir``: dark background,
read and shot noise, lamp intensity falling with range, saturation, glints;
``visible``: sky gradient, drifting clouds, dark silhouettes). Every field is
checked; :class:`ScenarioError` names the file and the dotted field.

The layout (all lengths m, times s, angles deg, world frame ENU)::

    name: runway_landing_2cam
    duration: 30.0
    seed: 1
    start_time: 1700000000.0     # ROS time of scenario t = 0
    truth_rate: 100.0            # Hz of /ground_truth/tracks
    calibration_error: {position: 0.02, rotation_deg: 0.05, focal: 0.002, principal_point: 1.0}
                                 # 1-sigma errors of the written calib/ (default: exact)
    scene:                       # see SceneSpec for every field and default
      mode: nir                  # or visible (sky_zenith, sky_horizon, cloud_cover, ...)
      background: 0.5            # DN
      read_noise: 0.5            # DN
      gain: 0.05                 # DN per photo-electron (shot noise)
      psf_sigma: 0.9             # px
      glints:
        - {position: [-15, 0, 0.3], flux: 1200, flicker: 0.05}       # world-fixed light
        - {camera: cam0, uv: [900, 700], velocity: [-60, 2], flux: 3000, start: 5, end: 25}
    cameras:
      - name: cam0
        model: plumb_bob          # or rational_polynomial, equidistant (fisheye)
        resolution: [1280, 1024]
        fov_deg: 30               # horizontal; or focal_px, or intrinsics {fx, fy, cx, cy},
                                  # or camera_info: calib/cam0.yaml (a real calibration)
        distortion: [k1, k2, p1, p2, k3]
        rate: 30
        position: [-10, 0, 1.5]
        look_at: [0, 300, 30]     # or orientation: [qx, qy, qz, qw]
        phase: 0.0, clock_offset: 0.0, jitter: 0.0, stamp_noise: 0.0, drop_rate: 0.0
        outages: [[12.0, 15.0]]   # no frames at all
        dark: [[20.0, 22.0]]      # frames arrive but show nothing (lens covered)
    uavs:
      - id: 1
        glide_slope: {threshold: [0, 0, 0], heading_deg: 0, angle_deg: 6, start_distance: 500, speed: 18}
        # or waypoints: {points: [[x, y, z], ...], speed: 12, loop: false}
        # or circle: {center: [x, y, z], radius: 60, speed: 14, clockwise: true}
        lamp: 20000               # NIR: integrated spot signal (DN) at scene.reference_range
        size: 1.5                 # visible: silhouette span
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ..camera import MODELS, N_COEFFS, Camera, Intrinsics, Pose
from ..config import load_yaml, yaml_problem
from ..errors import UserError
from .trajectory import Circle, GlideSlope, Trajectory, TrajectoryError, Waypoints


class ScenarioError(UserError, ValueError):
    """A scenario file is unusable; the message is ``file: field: what is wrong``."""


# --------------------------------------------------------------------------- specs


@dataclass(frozen=True)
class CameraSpec:
    """One simulated camera: its true calibration and its timing behaviour.

    Frames are exposed at ``phase + k / rate (+ jitter)`` seconds; the stamp a frame
    carries is its exposure time plus ``clock_offset`` (an unsynchronised clock) plus
    Gaussian ``stamp_noise`` (s, a driver stamping on arrival).
    ``drop_rate``: probability that a frame is lost; ``outages``: intervals without
    frames; ``dark``: intervals whose frames show only sensor noise.
    """

    name: str
    intrinsics: Intrinsics
    pose: Pose
    rate: float
    phase: float = 0.0
    clock_offset: float = 0.0
    jitter: float = 0.0
    stamp_noise: float = 0.0
    drop_rate: float = 0.0
    outages: tuple[tuple[float, float], ...] = ()
    dark: tuple[tuple[float, float], ...] = ()

    @property
    def camera(self) -> Camera:
        return Camera(self.name, self.intrinsics, self.pose)


@dataclass(frozen=True)
class UavSpec:
    """One UAV: its path, its NIR lamp (DN at the reference range) and its size (m)."""

    id: int
    trajectory: Trajectory
    lamp: float = 20000.0
    size: float = 1.5


@dataclass(frozen=True)
class Glint:
    """A bright spot that is not a UAV: a ground light (static) or a moving reflection.

    Either fixed in the world (``position`` (3,) m, ``velocity`` m/s; seen by every
    camera through its lens, its flux falling with range like a lamp's, so it makes
    consistent clutter across views) or fixed in one camera's image (``uv`` px,
    ``velocity`` px/s, ``camera``; a reflection or a lens artefact). ``flux``:
    integrated DN (at the scene's reference range for world glints); ``flicker``:
    relative per-frame standard deviation of the flux.
    """

    flux: float
    uv: tuple[float, float] | None = None
    position: tuple[float, float, float] | None = None
    velocity: tuple[float, ...] = (0.0, 0.0)
    flicker: float = 0.0
    sigma: float = 1.0
    start: float = 0.0
    end: float = math.inf
    camera: str | None = None


@dataclass(frozen=True)
class SceneSpec:
    """How the images look. NIR: ``background`` DN + ``read_noise`` + shot noise
    (``gain`` DN per photo-electron), lamp spots of ``psf_sigma`` px whose signal falls
    as ``(reference_range / R)^2 * exp(-extinction (R - reference_range))``, clipped at
    ``saturation``. Visible: sky from ``sky_horizon`` to ``sky_zenith`` DN, ground at
    ``ground`` DN, clouds covering ``cloud_cover`` of the sky with ``cloud_contrast``
    DN, ``cloud_scale`` px large, drifting ``cloud_drift`` px/s; UAVs are dark
    silhouettes attenuating the sky by ``uav_contrast`` (0..1).
    """

    mode: str = "nir"
    bits: int = 8
    saturation: float = 255.0
    psf_sigma: float = 0.8
    read_noise: float = 0.5
    gain: float = 0.1
    background: float = 0.0
    reference_range: float = 100.0
    extinction: float = 0.0
    glints: tuple[Glint, ...] = ()
    sky_zenith: float = 150.0
    sky_horizon: float = 210.0
    ground: float = 60.0
    cloud_cover: float = 0.3
    cloud_contrast: float = 40.0
    cloud_scale: float = 60.0
    cloud_drift: tuple[float, float] = (4.0, 1.0)
    uav_contrast: float = 0.7


@dataclass(frozen=True)
class CalibrationError:
    """How wrong the written ``calib/`` is (1-sigma, independent per camera and axis).

    ``position`` m and ``rotation_deg`` on the extrinsics; ``focal`` relative and
    ``principal_point`` px on the intrinsics. The images stay rendered with the true
    cameras (also written, to ``calib_true/``), as a real rig is never calibrated
    perfectly.
    """

    position: float = 0.0
    rotation_deg: float = 0.0
    focal: float = 0.0
    principal_point: float = 0.0

    @property
    def any(self) -> bool:
        return any((self.position, self.rotation_deg, self.focal, self.principal_point))


@dataclass(frozen=True)
class Scenario:
    """A whole simulated flight; ``source`` is the file it came from."""

    name: str
    duration: float
    cameras: tuple[CameraSpec, ...]
    uavs: tuple[UavSpec, ...]
    scene: SceneSpec = field(default_factory=SceneSpec)
    seed: int = 0
    start_time: float = 1_700_000_000.0
    truth_rate: float = 100.0
    calibration_error: CalibrationError = field(default_factory=CalibrationError)
    description: str = ""
    source: str = ""

    def camera(self, name: str) -> CameraSpec:
        """The camera called ``name``. Raises :class:`ScenarioError`."""
        for cam in self.cameras:
            if cam.name == name:
                return cam
        raise ScenarioError(f"{self.source or self.name}: no camera {name!r}")


# --------------------------------------------------------------------------- parsing


class _Node:
    """A mapping in the scenario document with its dotted path, for error messages."""

    def __init__(self, doc: Any, where: str, source: str) -> None:
        if not isinstance(doc, Mapping):
            raise ScenarioError(
                f"{source}: {where or 'document'}: expected a mapping, got {type(doc).__name__}"
            )
        self.doc, self.where, self.source = doc, where, source
        self.used: set[str] = set()

    def path(self, key: str) -> str:
        return f"{self.where}.{key}" if self.where else key

    def fail(self, key: str, message: str) -> ScenarioError:
        return ScenarioError(f"{self.source}: {self.path(key)}: {message}")

    def has(self, key: str) -> bool:
        return key in self.doc

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.doc:
            if default is ...:
                raise ScenarioError(f"{self.source}: {self.path(key)}: missing")
            return default
        return self.doc[key]

    def number(self, key: str, default: Any = ..., lo: float | None = None, hi: float | None = None,
               open_lo: bool = False) -> float:  # fmt: skip
        value = self.raw(key, default)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not math.isfinite(value)
        ):
            raise self.fail(key, f"expected a finite number, got {value!r}")
        if lo is not None and (value < lo or (open_lo and value == lo)):
            raise self.fail(key, f"{value} must be {'>' if open_lo else '>='} {lo}")
        if hi is not None and value > hi:
            raise self.fail(key, f"{value} must be <= {hi}")
        return float(value)

    def integer(self, key: str, default: Any = ...) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.fail(key, f"expected an integer, got {value!r}")
        return int(value)

    def boolean(self, key: str, default: Any = ...) -> bool:
        value = self.raw(key, default)
        if not isinstance(value, bool):
            raise self.fail(key, f"expected true or false, got {value!r}")
        return value

    def text(self, key: str, default: Any = ..., choices: Sequence[str] | None = None) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str):
            raise self.fail(key, f"expected a string, got {value!r}")
        if choices is not None and value not in choices:
            raise self.fail(key, f"{value!r} is not one of {', '.join(choices)}")
        return value

    def vector(self, key: str, n: int | None, default: Any = ...) -> np.ndarray:
        value = self.raw(key, default)
        arr = _numbers(value)
        if arr is None or arr.ndim != 1 or (n is not None and arr.size != n):
            want = f"{n} numbers" if n is not None else "a list of numbers"
            raise self.fail(key, f"expected {want}, got {value!r}")
        return arr

    def points(self, key: str) -> np.ndarray:
        value = self.raw(key)
        arr = _numbers(value)
        if arr is None or arr.ndim != 2 or arr.shape[1] != 3:
            raise self.fail(key, f"expected a list of [x, y, z] points, got {value!r}")
        return arr

    def intervals(self, key: str) -> tuple[tuple[float, float], ...]:
        value = self.raw(key, [])
        arr = _numbers(value) if value else np.zeros((0, 2))
        if arr is None or arr.ndim != 2 or arr.shape[1] != 2 or np.any(arr[:, 1] <= arr[:, 0]):
            raise self.fail(
                key, f"expected a list of [start, end] intervals with end > start, got {value!r}"
            )
        return tuple((float(a), float(b)) for a, b in arr)

    def child(self, key: str) -> _Node:
        return _Node(self.raw(key), self.path(key), self.source)

    def check_unknown(self) -> None:
        unknown = sorted(set(map(str, self.doc)) - self.used)
        if unknown:
            raise self.fail(
                unknown[0], f"unknown field (known here: {', '.join(sorted(self.used))})"
            )


def _numbers(value: Any) -> np.ndarray | None:
    if isinstance(value, str | bytes | Mapping) or value is None:
        return None
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        return None
    return arr if np.all(np.isfinite(arr)) else None


def _intrinsics(node: _Node, name: str) -> Intrinsics:
    if node.has("camera_info"):
        # a real calibration (camera_info YAML), relative to the scenario file
        for key in ("model", "resolution", "distortion", "fov_deg", "focal_px", "intrinsics"):
            if node.has(key):
                raise node.fail(key, "camera_info already gives the lens; drop this field")
        from ..calibration.io import load_camera_info

        path = Path(node.text("camera_info"))
        if not path.is_absolute():
            path = Path(node.source).parent / path
        try:
            intr = load_camera_info(path)
        except UserError as exc:
            raise node.fail("camera_info", str(exc)) from exc
        return Intrinsics(intr.width, intr.height, intr.K, intr.model, intr.D, name)
    model = node.text("model", "plumb_bob", choices=MODELS)
    res = node.vector("resolution", 2)
    if np.any(res <= 0) or np.any(res != np.round(res)):
        raise node.fail(
            "resolution", f"expected [width, height] positive integers, got {res.tolist()}"
        )
    width, height = int(res[0]), int(res[1])
    D = node.vector("distortion", N_COEFFS[model], default=[0.0] * N_COEFFS[model])
    ways = [k for k in ("fov_deg", "focal_px", "intrinsics") if node.has(k)]
    if len(ways) != 1:
        raise node.fail(
            "fov_deg", "give exactly one of fov_deg, focal_px or intrinsics {fx, fy, cx, cy}"
        )
    cx, cy = (width - 1) / 2.0, (height - 1) / 2.0
    if ways[0] == "fov_deg":
        fov = math.radians(node.number("fov_deg", lo=1.0, hi=360.0))
        if model == "equidistant":
            fx = (width / 2.0) / (fov / 2.0)  # r = f * theta
        else:
            if fov >= math.pi:
                raise node.fail("fov_deg", "a pinhole lens needs a field of view below 180 deg")
            fx = (width / 2.0) / math.tan(fov / 2.0)
        fy = fx
    elif ways[0] == "focal_px":
        fx = fy = node.number("focal_px", lo=0.0, open_lo=True)
    else:
        k = node.child("intrinsics")
        fx = k.number("fx", lo=0.0, open_lo=True)
        fy = k.number("fy", fx, lo=0.0, open_lo=True)
        cx = k.number("cx", cx)
        cy = k.number("cy", cy)
        k.check_unknown()
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    try:
        return Intrinsics(width, height, K, model, D, name)
    except ValueError as exc:
        raise node.fail("intrinsics", str(exc)) from exc


def _pose(node: _Node) -> Pose:
    position = node.vector("position", 3)
    if node.has("look_at") == node.has("orientation"):
        raise node.fail(
            "look_at", "give exactly one of look_at [x, y, z] or orientation [qx, qy, qz, qw]"
        )
    try:
        if node.has("look_at"):
            up = node.vector("up", 3, default=[0.0, 0.0, 1.0])
            return Pose.look_at(position, node.vector("look_at", 3), up)
        return Pose.from_quaternion(position, node.vector("orientation", 4))
    except ValueError as exc:
        raise node.fail("look_at" if node.has("look_at") else "orientation", str(exc)) from exc


def _camera(node: _Node) -> CameraSpec:
    name = node.text("name")
    if not name or not name.replace("_", "").isalnum() or name[0].isdigit():
        raise node.fail(
            "name", f"{name!r} must be a ROS name (letters, digits, _; not starting with a digit)"
        )
    spec = CameraSpec(
        name=name,
        intrinsics=_intrinsics(node, name),
        pose=_pose(node),
        rate=node.number("rate", lo=0.0, open_lo=True),
        phase=node.number("phase", 0.0, lo=0.0),
        clock_offset=node.number("clock_offset", 0.0),
        jitter=node.number("jitter", 0.0, lo=0.0),
        stamp_noise=node.number("stamp_noise", 0.0, lo=0.0),
        drop_rate=node.number("drop_rate", 0.0, lo=0.0, hi=1.0),
        outages=node.intervals("outages"),
        dark=node.intervals("dark"),
    )
    node.check_unknown()
    return spec


def _trajectory(node: _Node) -> Trajectory:
    kinds = [k for k in ("waypoints", "glide_slope", "circle") if node.has(k)]
    if len(kinds) != 1:
        raise node.fail("waypoints", "give exactly one of waypoints, glide_slope or circle")
    kind = kinds[0]
    sub = node.child(kind)
    try:
        if kind == "waypoints":
            speeds = (
                sub.vector("speeds", None)
                if sub.has("speeds")
                else [sub.number("speed", lo=0.0, open_lo=True)]
            )
            traj: Trajectory = Waypoints(
                sub.points("points"),
                np.asarray(speeds),
                start=sub.number("start", 0.0),
                end=sub.number("end", math.nan) if sub.has("end") else math.nan,
                loop=sub.boolean("loop", False),
            )
        elif kind == "glide_slope":
            traj = GlideSlope(
                sub.vector("threshold", 3),
                heading_deg=sub.number("heading_deg"),
                angle_deg=sub.number("angle_deg", 6.0),
                start_distance=sub.number("start_distance", 500.0),
                speed=sub.number("speed", 16.0),
                aim_distance=sub.number("aim_distance", 30.0),
                rollout_decel=sub.number("rollout_decel", 3.0),
                lateral_offset=sub.number("lateral_offset", 0.0),
                wobble=sub.number("wobble", 0.0, lo=0.0),
                wobble_period=sub.number("wobble_period", 8.0),
                start=sub.number("start", 0.0),
            )
        else:
            traj = Circle(
                sub.vector("center", 3),
                radius=sub.number("radius"),
                speed=sub.number("speed"),
                clockwise=sub.boolean("clockwise", False),
                phase_deg=sub.number("phase_deg", 0.0),
                climb_rate=sub.number("climb_rate", 0.0),
                start=sub.number("start", 0.0),
                end=sub.number("end") if sub.has("end") else math.inf,
            )
    except TrajectoryError as exc:
        raise ScenarioError(f"{node.source}: {node.path(kind)}: {exc}") from exc
    sub.check_unknown()
    return traj


def _uav(node: _Node) -> UavSpec:
    spec = UavSpec(
        id=node.integer("id"),
        trajectory=_trajectory(node),
        lamp=node.number("lamp", 20000.0, lo=0.0),
        size=node.number("size", 1.5, lo=0.0, open_lo=True),
    )
    node.check_unknown()
    return spec


def _glint(node: _Node) -> Glint:
    if node.has("uv") == node.has("position"):
        raise node.fail(
            "uv", "give exactly one of uv [u, v] (image-fixed) or position [x, y, z] (world-fixed)"
        )
    world = node.has("position")
    if not world and not node.has("camera"):
        raise node.fail("camera", "an image-fixed glint (uv) needs the camera it appears in")
    n = 3 if world else 2
    g = Glint(
        uv=tuple(node.vector("uv", 2)) if not world else None,  # type: ignore[arg-type]
        position=tuple(node.vector("position", 3)) if world else None,  # type: ignore[arg-type]
        flux=node.number("flux", lo=0.0),
        velocity=tuple(node.vector("velocity", n, default=[0.0] * n)),
        flicker=node.number("flicker", 0.0, lo=0.0),
        sigma=node.number("sigma", 1.0, lo=0.0, open_lo=True),
        start=node.number("start", 0.0),
        end=node.number("end", math.inf) if node.has("end") else math.inf,
        camera=node.text("camera") if node.has("camera") else None,
    )
    node.check_unknown()
    return g


def _scene(node: _Node) -> SceneSpec:
    mode = node.text("mode", "nir", choices=("nir", "visible"))
    bits = node.integer("bits", 8)
    if bits not in (8, 16):
        raise node.fail("bits", f"{bits} is not 8 (mono8) or 16 (mono16)")
    full = 255.0 if bits == 8 else 65535.0
    d = SceneSpec()
    glints_raw = node.raw("glints", [])
    if not isinstance(glints_raw, list):
        raise node.fail("glints", "expected a list")
    glints = tuple(
        _glint(_Node(g, node.path(f"glints[{i}]"), node.source)) for i, g in enumerate(glints_raw)
    )
    scene = SceneSpec(
        mode=mode,
        bits=bits,
        saturation=node.number("saturation", full, lo=1.0, hi=full),
        psf_sigma=node.number("psf_sigma", d.psf_sigma, lo=0.0, open_lo=True),
        read_noise=node.number("read_noise", d.read_noise, lo=0.0),
        gain=node.number("gain", d.gain, lo=0.0),
        background=node.number("background", d.background, lo=0.0),
        reference_range=node.number("reference_range", d.reference_range, lo=0.0, open_lo=True),
        extinction=node.number("extinction", d.extinction, lo=0.0),
        glints=glints,
        sky_zenith=node.number("sky_zenith", d.sky_zenith, lo=0.0),
        sky_horizon=node.number("sky_horizon", d.sky_horizon, lo=0.0),
        ground=node.number("ground", d.ground, lo=0.0),
        cloud_cover=node.number("cloud_cover", d.cloud_cover, lo=0.0, hi=1.0),
        cloud_contrast=node.number("cloud_contrast", d.cloud_contrast),
        cloud_scale=node.number("cloud_scale", d.cloud_scale, lo=1.0),
        cloud_drift=tuple(node.vector("cloud_drift", 2, default=list(d.cloud_drift))),  # type: ignore[arg-type]
        uav_contrast=node.number("uav_contrast", d.uav_contrast, lo=0.0, hi=1.0),
    )
    node.check_unknown()
    return scene


def _calibration_error(node: _Node) -> CalibrationError:
    err = CalibrationError(
        position=node.number("position", 0.0, lo=0.0),
        rotation_deg=node.number("rotation_deg", 0.0, lo=0.0),
        focal=node.number("focal", 0.0, lo=0.0, hi=0.5),
        principal_point=node.number("principal_point", 0.0, lo=0.0),
    )
    node.check_unknown()
    return err


def parse_scenario(doc: Any, source: str = "scenario") -> Scenario:
    """Build a :class:`Scenario` from a parsed YAML document. Raises :class:`ScenarioError`."""
    root = _Node(doc, "", source)
    cams_raw = root.raw("cameras")
    if not isinstance(cams_raw, list) or not cams_raw:
        raise root.fail("cameras", "expected a non-empty list of cameras")
    cameras = tuple(_camera(_Node(c, f"cameras[{i}]", source)) for i, c in enumerate(cams_raw))
    names = [c.name for c in cameras]
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise root.fail("cameras", f"camera name {dup[0]!r} appears more than once")
    uavs_raw = root.raw("uavs")
    if not isinstance(uavs_raw, list) or not uavs_raw:
        raise root.fail("uavs", "expected a non-empty list of UAVs")
    uavs = tuple(_uav(_Node(u, f"uavs[{i}]", source)) for i, u in enumerate(uavs_raw))
    ids = [u.id for u in uavs]
    if len(set(ids)) != len(ids):
        raise root.fail("uavs", f"UAV ids must be unique, got {ids}")
    scene = _scene(root.child("scene")) if root.has("scene") else SceneSpec()
    for i, g in enumerate(scene.glints):
        if g.camera is not None and g.camera not in names:
            raise root.fail(
                f"scene.glints[{i}].camera", f"no camera {g.camera!r} (cameras: {', '.join(names)})"
            )
    scenario = Scenario(
        name=root.text("name", Path(source).stem),
        description=root.text("description", ""),
        duration=root.number("duration", lo=0.0, open_lo=True),
        cameras=cameras,
        uavs=uavs,
        scene=scene,
        seed=root.integer("seed", 0),
        start_time=root.number("start_time", 1_700_000_000.0, lo=0.0),
        truth_rate=root.number("truth_rate", 100.0, lo=0.0, open_lo=True),
        calibration_error=_calibration_error(root.child("calibration_error"))
        if root.has("calibration_error")
        else CalibrationError(),
        source=source,
    )
    root.check_unknown()
    return scenario


def load_scenario(path: str | Path) -> Scenario:
    """Read and check a scenario YAML file. Raises :class:`ScenarioError` naming the file."""
    path = Path(path)
    try:
        doc = load_yaml(path.read_text())
    except OSError as exc:
        raise ScenarioError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    except yaml.YAMLError as exc:
        raise ScenarioError(f"{path}: not valid YAML{yaml_problem(exc)}") from exc
    return parse_scenario(doc, str(path))
