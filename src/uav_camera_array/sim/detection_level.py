"""Detection-level simulation: what the detectors of a camera array would report.

Truth trajectories are projected through real :class:`~..camera.Camera` models
at each camera's own frame times (free-running cameras: own rate, own phase,
optional jitter), then corrupted the way real detectors are: Gaussian pixel
noise, missed detections, blobs of two UAVs merging when their images are
closer than ``merge_px``, Poisson-distributed false alarms spread over the
image, and cameras that go dark (empty frames) or silent (no frames at all) for
a while. No images are rendered, so long multi-UAV scenarios run in seconds;
this is what the association and tracking benchmarks and tests run on.

The small trajectory generators here (:class:`LinearTrajectory`,
:class:`CircleTrajectory`, :func:`crossing_circles`) cover what those need;
anything with ``position(t)`` and ``velocity(t)`` for a (T,) array of stamps works,
including the scenario trajectories of :mod:`.trajectory` (waypoints, glide
slopes, circles), whose ``active(t)`` is honoured: a UAV not yet or no longer in
the scene is neither detected nor in the truth.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from ..camera import Camera, Intrinsics, Pose
from ..errors import UserError
from ..types import DetectionFrame, Detections

TRUTH_DTYPE = [
    ("stamp", np.float64),
    ("track_id", np.int64),
    ("x", np.float64),
    ("y", np.float64),
    ("z", np.float64),
    ("vx", np.float64),
    ("vy", np.float64),
    ("vz", np.float64),
]


class DetectionSimError(UserError, ValueError):
    """A detection-level scenario that cannot be simulated (bad rates, unknown camera)."""


class Trajectory(Protocol):
    def position(self, t: np.ndarray) -> np.ndarray: ...  # (T,) -> (T, 3)

    def velocity(self, t: np.ndarray) -> np.ndarray: ...  # (T,) -> (T, 3)


@dataclass(frozen=True)
class LinearTrajectory:
    """Straight flight at constant velocity: ``start + velocity * (t - t0)``."""

    start: tuple[float, float, float]
    velocity_mps: tuple[float, float, float]
    t0: float = 0.0

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float).reshape(-1, 1)
        return np.asarray(self.start) + np.asarray(self.velocity_mps) * (t - self.t0)

    def velocity(self, t: np.ndarray) -> np.ndarray:
        return np.tile(np.asarray(self.velocity_mps, float), (np.asarray(t).size, 1))


@dataclass(frozen=True)
class CircleTrajectory:
    """Level circle (with an optional vertical oscillation) at angular rate ``omega``.

    ``position = center + radius (cos(phase + omega t), sin(...), 0) + (0, 0, bob sin(bob_omega t))``.
    """

    center: tuple[float, float, float]
    radius: float
    omega: float
    phase: float = 0.0
    bob: float = 0.0
    bob_omega: float = 0.0

    def position(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float).reshape(-1)
        a = self.phase + self.omega * t
        c = np.asarray(self.center, float)
        return np.stack(
            [
                c[0] + self.radius * np.cos(a),
                c[1] + self.radius * np.sin(a),
                c[2] + self.bob * np.sin(self.bob_omega * t),
            ],
            axis=1,
        )

    def velocity(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, float).reshape(-1)
        a = self.phase + self.omega * t
        w = self.omega * self.radius
        return np.stack(
            [-w * np.sin(a), w * np.cos(a), self.bob * self.bob_omega * np.cos(self.bob_omega * t)],
            axis=1,
        )


def crossing_circles(
    n: int,
    center: Sequence[float] = (0.0, 0.0, 25.0),
    radius: float = 15.0,
    speed: float = 8.0,
    altitude_step: float = 1.5,
    stagger: float = 0.0,
) -> list[CircleTrajectory]:
    """``n`` UAVs on circles that all pass through ``center``'s vertical: crossing paths.

    Circle ``k`` is centred ``radius`` away from ``center`` at azimuth ``2 pi k / n`` and
    flown at ``speed`` m/s at altitude ``center.z + k * altitude_step``; with
    ``stagger = 0`` all pass over the common point together, stacked
    ``altitude_step`` apart, once per lap.
    """
    out = []
    omega = speed / radius
    for k in range(n):
        az = 2.0 * math.pi * k / n
        c = (
            center[0] + radius * math.cos(az),
            center[1] + radius * math.sin(az),
            center[2] + k * altitude_step,
        )
        # The circle passes through `center` at angle az + pi (seen from its centre).
        out.append(
            CircleTrajectory(
                c,
                radius,
                omega,
                phase=az + math.pi - omega * stagger * k,
                bob=0.5,
                bob_omega=0.7 + 0.1 * k,
            )
        )
    return out


def ring_rig(
    n: int = 4,
    radius: float = 60.0,
    height: float = 1.5,
    target: Sequence[float] = (0.0, 0.0, 25.0),
    width: int = 1920,
    height_px: int = 1080,
    hfov_deg: float = 70.0,
    model: str = "plumb_bob",
    distortion: Sequence[float] | None = None,
    prefix: str = "cam",
) -> list[Camera]:
    """``n`` cameras on a ground circle of ``radius`` m, all looking at ``target``.

    ``hfov_deg`` is the horizontal field of view across ``width`` for the lens ``model``.
    """
    half = math.radians(hfov_deg) / 2.0
    # Pinhole: the edge is at f tan(half); equidistant fisheye: at f * half.
    f = 0.5 * width / (half if model == "equidistant" else math.tan(half))
    cams = []
    for k in range(n):
        az = 2.0 * math.pi * k / n + math.pi / n
        pos = (radius * math.cos(az), radius * math.sin(az), height)
        intr = Intrinsics.create(
            width, height_px, f, model=model, D=distortion, name=f"{prefix}{k}"
        )
        cams.append(Camera(f"{prefix}{k}", intr, Pose.look_at(pos, target)))
    return cams


@dataclass(frozen=True)
class Dropout:
    """Camera ``camera`` delivers nothing useful from ``start`` to ``end`` (s).

    ``silent``: no frames at all (cable pulled); otherwise frames keep coming, empty
    (lens covered, sun glare).
    """

    camera: str
    start: float
    end: float
    silent: bool = True


@dataclass(frozen=True)
class DetectorModel:
    """How detections depart from the truth (defaults: the issue's benchmark conditions)."""

    sigma_px: float = 0.5
    p_miss: float = 0.05
    false_per_frame: float = 20.0
    merge_px: float = 2.0
    margin_px: float = 2.0


@dataclass(frozen=True)
class CameraTiming:
    """A free-running camera's clock: ``rate_hz``, first exposure at ``offset`` s, stamp jitter (s)."""

    rate_hz: float = 30.0
    offset: float = 0.0
    jitter: float = 0.0


@dataclass
class DetectionLevelSim:
    """The simulated run: frames in stamp order, their truth labels and the ground truth.

    ``labels[i]`` (N_i,) gives for each detection of ``frames[i]`` the truth id of
    the UAV it came from (-1: false alarm); ``truth`` is a structured array with
    ``stamp, track_id, x, y, z, vx, vy, vz`` at ``truth_rate`` Hz.
    """

    cameras: list[Camera]
    frames: list[DetectionFrame]
    labels: list[np.ndarray]
    truth: np.ndarray
    trajectories: list = field(default_factory=list)

    @property
    def duration(self) -> float:
        return (
            float(self.truth["stamp"].max() - self.truth["stamp"].min()) if self.truth.size else 0.0
        )


def simulate_detections(
    cameras: Sequence[Camera],
    trajectories: Sequence[Trajectory],
    duration: float,
    detector: DetectorModel | None = None,
    timing: Sequence[CameraTiming] | CameraTiming | None = None,
    dropouts: Sequence[Dropout] = (),
    truth_rate: float = 100.0,
    seed: int = 0,
    start: float = 0.0,
) -> DetectionLevelSim:
    """Simulate ``duration`` s of detections from ``cameras`` watching ``trajectories``.

    Truth ids are ``1..len(trajectories)``. Raises DetectionSimError for a
    non-positive rate or duration, or a dropout naming an unknown camera.
    """
    det = detector or DetectorModel()
    if not duration > 0:
        raise DetectionSimError(
            f"duration: expected a positive number of seconds, got {duration!r}"
        )
    cams = list(cameras)
    if timing is None or isinstance(timing, CameraTiming):
        timings = [timing or CameraTiming()] * len(cams)
    else:
        timings = list(timing)
        if len(timings) != len(cams):
            raise DetectionSimError(f"timing: {len(timings)} entries for {len(cams)} cameras")
    names = {c.name for c in cams}
    for d in dropouts:
        if d.camera not in names:
            raise DetectionSimError(
                f"dropout: unknown camera {d.camera!r} (cameras: {', '.join(sorted(names))})"
            )
    rng = np.random.default_rng(seed)
    frames: list[DetectionFrame] = []
    labels: list[np.ndarray] = []
    for cam, tm in zip(cams, timings):
        if not tm.rate_hz > 0:
            raise DetectionSimError(
                f"{cam.name}: rate_hz: expected a positive rate, got {tm.rate_hz!r}"
            )
        stamps = start + tm.offset + np.arange(0.0, duration - tm.offset, 1.0 / tm.rate_hz)
        if tm.jitter > 0:
            stamps = stamps + rng.uniform(-tm.jitter, tm.jitter, stamps.size)
            stamps = np.maximum.accumulate(stamps)
        _camera_frames(cam, stamps, trajectories, det, dropouts, rng, frames, labels)
    order = sorted(range(len(frames)), key=lambda i: (frames[i].stamp, frames[i].camera))
    frames = [frames[i] for i in order]
    labels = [labels[i] for i in order]
    tt = start + np.arange(0.0, duration, 1.0 / truth_rate)
    rows = np.zeros(tt.size * len(trajectories), dtype=TRUTH_DTYPE)
    for k, traj in enumerate(trajectories):
        sl = slice(k, None, len(trajectories))
        p, v = traj.position(tt), traj.velocity(tt)
        rows["stamp"][sl] = tt
        rows["track_id"][sl] = k + 1
        for j, ax in enumerate("xyz"):
            rows[ax][sl] = p[:, j]
            rows["v" + ax][sl] = v[:, j]
    if len(trajectories):
        # Rows of UAVs not in the scene (before take-off, after leaving) are not truth.
        rows = rows[_active(trajectories, tt).reshape(-1)]
    return DetectionLevelSim(cams, frames, labels, rows, list(trajectories))


def _active(trajectories: Sequence[Trajectory], t: np.ndarray) -> np.ndarray:
    """(T, U) whether each UAV is in the scene; trajectories without ``active(t)`` always are."""
    cols = [
        np.asarray(tr.active(t), bool).reshape(-1)
        if hasattr(tr, "active")
        else np.ones(t.size, bool)
        for tr in trajectories
    ]
    return np.stack(cols, axis=1)


def _camera_frames(
    cam, stamps, trajectories, det: DetectorModel, dropouts, rng, frames, labels
) -> None:
    n_uav = len(trajectories)
    T = stamps.size
    if n_uav:
        P = np.stack([traj.position(stamps) for traj in trajectories], axis=1)  # (T, U, 3)
        uv = cam.project(P.reshape(-1, 3)).reshape(T, n_uav, 2)
        depth = cam.world_to_camera(P.reshape(-1, 3))[:, 2].reshape(T, n_uav)
        seen = cam.in_image(
            np.nan_to_num(uv.reshape(-1, 2), nan=-1e9), margin=det.margin_px
        ).reshape(T, n_uav)
        seen &= depth > 0
        seen &= _active(trajectories, stamps)
        seen &= rng.random((T, n_uav)) >= det.p_miss
        uv = uv + rng.normal(0.0, det.sigma_px, uv.shape)
    w, h = cam.intrinsics.width, cam.intrinsics.height
    n_false = rng.poisson(det.false_per_frame, T) if det.false_per_frame > 0 else np.zeros(T, int)
    mine = [d for d in dropouts if d.camera == cam.name]
    for i, t in enumerate(stamps):
        off = [d for d in mine if d.start <= t < d.end]
        if any(d.silent for d in off):
            continue
        if off:
            frames.append(DetectionFrame(cam.name, float(t), Detections.empty()))
            labels.append(np.zeros(0, np.int64))
            continue
        pts = np.zeros((0, 2))
        lab = np.zeros(0, np.int64)
        if n_uav:
            idx = np.flatnonzero(seen[i])
            pts, lab = _merge(uv[i, idx], idx + 1, det.merge_px)
        fa = np.column_stack(
            [rng.uniform(-0.5, w - 0.5, n_false[i]), rng.uniform(-0.5, h - 0.5, n_false[i])]
        )
        all_uv = np.concatenate([pts, fa])
        all_lab = np.concatenate([lab, np.full(n_false[i], -1, np.int64)])
        area = np.concatenate(
            [rng.uniform(15.0, 40.0, len(pts)), rng.uniform(1.0, 40.0, n_false[i])]
        )
        inten = np.concatenate(
            [rng.uniform(80.0, 200.0, len(pts)), rng.uniform(10.0, 200.0, n_false[i])]
        )
        perm = rng.permutation(all_uv.shape[0])
        frames.append(
            DetectionFrame(cam.name, float(t), Detections(all_uv[perm], area[perm], inten[perm]))
        )
        labels.append(all_lab[perm])


def _merge(uv: np.ndarray, ids: np.ndarray, merge_px: float) -> tuple[np.ndarray, np.ndarray]:
    """Blobs closer than ``merge_px`` become one detection at their mean, labelled by the first."""
    if uv.shape[0] < 2 or merge_px <= 0:
        return uv, ids
    keep = np.ones(uv.shape[0], bool)
    out = uv.copy()
    d = np.linalg.norm(uv[:, None] - uv[None], axis=2)
    for i in range(uv.shape[0]):
        if not keep[i]:
            continue
        close = np.flatnonzero((d[i] < merge_px) & keep)
        if close.size > 1:
            out[i] = uv[close].mean(axis=0)
            keep[close[close != i]] = False
    return out[keep], ids[keep]


def write_csv(
    sim: DetectionLevelSim, detections: str | Path, truth: str | Path | None = None
) -> None:
    """Write the frames as a detections CSV and the truth as a truth CSV (CONTRACTS layouts)."""
    from ..csvio import DetectionWriter, TruthWriter

    with DetectionWriter(detections) as w:
        for frame in sim.frames:
            w.write(frame)
    if truth is not None:
        with TruthWriter(truth) as tw:
            for r in sim.truth:
                tw.write(
                    r["stamp"], r["track_id"], (r["x"], r["y"], r["z"]), (r["vx"], r["vy"], r["vz"])
                )
