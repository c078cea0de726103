"""Plain data passed between pipeline stages.

Every stage takes and returns these frozen dataclasses of NumPy arrays, so a stage
can be tested alone and the ROS message conversions (:mod:`uav_camera_array.messages`)
have one shape to convert to and from. Units are SI, pixels follow OpenCV
(centre of the top-left pixel is (0, 0)), detections are in raw (distorted) image
coordinates and the world frame is ``map`` (ENU).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _as_array(value, shape_tail: tuple[int, ...], name: str, dtype=np.float64) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype)
    if arr.ndim == 1 and shape_tail and arr.size == 0:
        arr = arr.reshape((0, *shape_tail))
    if arr.shape[1:] != shape_tail:
        raise ValueError(
            f"{name}: expected shape (N, {', '.join(map(str, shape_tail))}), got {arr.shape}"
        )
    arr.setflags(write=False)
    return arr


def _as_vector(value, n: int | None, name: str, dtype=np.float64) -> np.ndarray:
    arr = np.asarray(value, dtype=dtype).reshape(-1)
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name}: expected {n} values, got {arr.shape[0]}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Detections:
    """Candidate targets found in one image.

    ``uv``: (N, 2) raw pixel coordinates; ``area``: (N,) pixels above threshold;
    ``intensity``: (N,) detector-specific brightness (spot: integrated intensity above
    the local background; ViBe: mean absolute difference from the background model).
    """

    uv: np.ndarray
    area: np.ndarray
    intensity: np.ndarray

    def __post_init__(self) -> None:
        uv = _as_array(self.uv, (2,), "uv")
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "area", _as_vector(self.area, uv.shape[0], "area"))
        object.__setattr__(self, "intensity", _as_vector(self.intensity, uv.shape[0], "intensity"))

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @classmethod
    def empty(cls) -> Detections:
        return cls(np.zeros((0, 2)), np.zeros(0), np.zeros(0))

    @classmethod
    def _trusted(cls, uv: np.ndarray, area: np.ndarray, intensity: np.ndarray) -> Detections:
        """A detector's own result, without the checks: ``uv`` (N, 2), ``area`` and
        ``intensity`` (N,), all float64 arrays the caller owns and will not change.

        The same object :class:`Detections` would build from them (read-only
        arrays), for a detector's per-frame path where the validation costs
        more than the detection's own arithmetic on a few spots.
        """
        self = object.__new__(cls)
        for name, arr in (("uv", uv), ("area", area), ("intensity", intensity)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        return self

    def select(self, mask_or_index) -> Detections:
        return Detections(
            self.uv[mask_or_index], self.area[mask_or_index], self.intensity[mask_or_index]
        )


@dataclass(frozen=True)
class DetectionFrame:
    """The detections of one camera's frame; ``stamp`` is the exposure time (s)."""

    camera: str
    stamp: float
    detections: Detections = field(default_factory=Detections.empty)

    def __len__(self) -> int:
        return len(self.detections)

    @property
    def uv(self) -> np.ndarray:
        return self.detections.uv


@dataclass(frozen=True)
class Observations:
    """Multi-view groups of one frame set (the ``/uav/observations`` layout).

    Row ``i`` says: detection ``uv[i]`` in camera ``camera[i]`` belongs to UAV
    candidate ``group[i]``. ``camera`` indexes the camera list configured in
    ``calib/extrinsics.yaml``, in its order, whatever subset of it a node runs (so
    an associator and a tracker on different computers agree). All rows refer to
    the frame set's common ``stamp`` (s).
    """

    stamp: float
    group: np.ndarray
    camera: np.ndarray
    uv: np.ndarray

    def __post_init__(self) -> None:
        uv = _as_array(self.uv, (2,), "uv")
        object.__setattr__(self, "uv", uv)
        object.__setattr__(self, "group", _as_vector(self.group, uv.shape[0], "group", np.int64))
        object.__setattr__(self, "camera", _as_vector(self.camera, uv.shape[0], "camera", np.int64))

    def __len__(self) -> int:
        return int(self.uv.shape[0])

    @property
    def n_groups(self) -> int:
        return int(np.unique(self.group).size)

    @classmethod
    def empty(cls, stamp: float) -> Observations:
        return cls(stamp, np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 2)))


@dataclass(frozen=True)
class TrackEstimate:
    """One track's filtered state at ``stamp``, world frame ``map`` (ENU).

    ``covariance`` is the 6x6 covariance of (x, y, z, vx, vy, vz); ``sigma`` the
    1-sigma position uncertainty in metres, defined as sqrt(trace(P_pos) / 3).
    """

    stamp: float
    track_id: int
    position: np.ndarray
    velocity: np.ndarray
    covariance: np.ndarray
    confirmed: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "position", _as_vector(self.position, 3, "position"))
        object.__setattr__(self, "velocity", _as_vector(self.velocity, 3, "velocity"))
        cov = np.asarray(self.covariance, dtype=np.float64)
        if cov.shape != (6, 6):
            raise ValueError(f"covariance: expected shape (6, 6), got {cov.shape}")
        cov.setflags(write=False)
        object.__setattr__(self, "covariance", cov)

    @property
    def sigma(self) -> float:
        return float(np.sqrt(max(np.trace(self.covariance[:3, :3]), 0.0) / 3.0))


@dataclass(frozen=True)
class TrackSet:
    """All tracks reported at one stamp (confirmed and, if asked for, tentative)."""

    stamp: float
    tracks: tuple[TrackEstimate, ...] = ()

    def __len__(self) -> int:
        return len(self.tracks)

    def confirmed(self) -> tuple[TrackEstimate, ...]:
        return tuple(t for t in self.tracks if t.confirmed)
