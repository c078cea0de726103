"""Deletion: when a track has stopped being a UAV we can see.

Confirmed tracks coast through short gaps (a missed detection, a camera going
dark, two UAVs crossing in one view) and die after ``max_misses`` consecutive
misses or ``max_coast_time`` seconds without a hit, or when their position
uncertainty passes ``max_sigma``. Tentative tracks die when their first N steps
did not confirm them, or as soon as M hits in those steps are out of reach. Either dies when its filtered speed breaks the speed limit
beyond its own uncertainty (a false target, NIR landing paper sec. 3.5).
"""

from __future__ import annotations

import math

import numpy as np

from .track import Track


class MissDeleter:
    """Decides which tracks to drop after a step."""

    def __init__(
        self,
        max_misses: int,
        max_coast_time: float,
        max_sigma: float,
        max_speed: float,
        confirm_hits: int,
        confirm_window: int,
    ) -> None:
        self.max_misses = int(max_misses)
        self.max_coast_time = float(max_coast_time)
        self.max_sigma = float(max_sigma)
        self.max_speed = float(max_speed)
        self.m = int(confirm_hits)
        self.n = int(confirm_window)

    def reason(self, track: Track, patient: bool = False) -> str | None:
        """Why ``track`` should be deleted now (``None`` to keep it).

        ``patient``: a tentative track that is still being watched for longer than
        N steps (near the ground, see :class:`StaticClutterMap`); it dies only
        when it misses more than N - M times in a row.
        """
        # Plain floats: this runs per track and step, where NumPy calls on
        # 3-vectors cost more than the arithmetic.
        vx, vy, vz = track.x[3:].tolist()
        speed = math.sqrt(vx * vx + vy * vy + vz * vz)
        _, _, _, pvx, pvy, pvz = track.P.diagonal().tolist()
        sigma_v = math.sqrt(max(pvx + pvy + pvz, 0.0) / 3.0)
        if track.hits >= 2 and speed > self.max_speed + 3.0 * sigma_v:
            return f"speed {speed:.1f} m/s above the limit"
        if track.confirmed:
            if track.misses >= self.max_misses:
                return f"{track.misses} consecutive misses"
            if track.stamp - track.last_hit > self.max_coast_time:
                return f"coasted {track.stamp - track.last_hit:.2f} s"
            if track.sigma > self.max_sigma:
                return f"uncertainty {track.sigma:.2f} m"
            return None
        if patient:
            return "lost while on probation" if track.misses > self.n - self.m else None
        # Tentative: it has its first N steps to collect M hits that move like a UAV.
        if len(track.window) >= self.n:
            return "not confirmed within N steps"
        if sum(track.window) + (self.n - len(track.window)) < self.m:
            return "cannot reach M of N"
        return None

    def delete(self, tracks: list[Track], patient=None) -> tuple[list[Track], list[Track]]:
        """Split ``tracks`` into (kept, deleted); ``patient(track) -> bool`` marks tracks on probation."""
        kept, dead = [], []
        for track in tracks:
            wait = bool(patient(track)) if patient is not None else False
            (dead if self.reason(track, wait) is not None else kept).append(track)
        return kept, dead


class StaticClutterMap:
    """World-fixed lights near the ground (runway edge lights, reflections): found, then ignored.

    A track whose hits over the last ``static_time`` seconds fit a velocity below
    ``static_speed`` while it stays below ``max_z`` (world z, m) is not a flying
    UAV: it is deleted and its position remembered, and no track is born within
    ``radius`` of a remembered position again. A new track below ``max_z`` is
    therefore held on probation (:meth:`waiting`) until it has ``static_time`` of
    hits to tell, so a ground light is never reported; a UAV taking off is
    confirmed once it has shown it moves (or has climbed above ``max_z``). The speed comes from a
    straight-line fit to the measured points, which over a second is precise to
    centimetres per second (the filtered velocity, tuned for manoeuvres, is not).
    ``static_speed = 0`` turns this off (for UAVs that hover near the ground).
    """

    def __init__(
        self, static_speed: float, static_time: float, max_z: float, radius: float
    ) -> None:
        self.static_speed = float(static_speed)
        self.static_time = float(static_time)
        self.max_z = float(max_z)
        self.radius = float(radius)
        self.points: list[np.ndarray] = []

    @property
    def enabled(self) -> bool:
        return self.static_speed > 0 and self.static_time > 0

    def low(self, track: Track) -> bool:
        return self.enabled and float(track.x[2]) <= self.max_z

    def decided(self, track: Track) -> bool:
        """Whether ``track`` has hits spanning ``static_time`` to judge it by."""
        return (
            len(track.recent) >= 3
            and track.recent[-1][0] - track.recent[0][0] >= 0.9 * self.static_time
        )

    def waiting(self, track: Track) -> bool:
        """A tentative track near the ground that cannot be judged yet (not to be confirmed)."""
        return not track.confirmed and self.low(track) and not self.decided(track)

    def is_static(self, track: Track) -> bool:
        """Whether ``track``'s recent hits are a light standing still near the ground."""
        if not self.enabled or track.x[2] > self.max_z + 1.0 or not self.decided(track):
            return False  # flying, or too short a record to tell
        t = np.array([r[0] for r in track.recent])
        p = np.array([r[1] for r in track.recent])
        if p[:, 2].mean() > self.max_z:
            return False
        dt = t - t.mean()
        v = (dt @ (p - p.mean(axis=0))) / float(dt @ dt)
        return float(np.linalg.norm(v)) < self.static_speed

    def add(self, position: np.ndarray) -> None:
        self.points.append(np.asarray(position, float).copy())

    def array(self) -> np.ndarray:
        """(L, 3) remembered static positions."""
        return np.array(self.points).reshape(-1, 3)
