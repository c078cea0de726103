"""UAV flight paths of a simulated scenario: position and velocity at any times.

Every trajectory is vectorised over time: ``state(t)`` takes a (N,) array of
seconds since the scenario start and returns ``(position (N, 3), velocity (N, 3))``
in the world frame ``map`` (ENU, m and m/s); ``active(t)`` says when the UAV is in
the air (or on the runway) and should be rendered. Velocities are the analytic
derivatives of the positions, so ground truth carries exact velocities.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..errors import UserError


class TrajectoryError(UserError, ValueError):
    """A trajectory's parameters are unusable; the message names the parameter."""


def _times(t: float | np.ndarray) -> np.ndarray:
    return np.atleast_1d(np.asarray(t, dtype=np.float64))


class Trajectory(ABC):
    """Base: a path defined on ``[start, end]`` (s since scenario start).

    Subclasses implement :meth:`_state` for times relative to ``start``; outside the
    interval the UAV holds its end states (position at the ends, zero velocity).
    """

    start: float = 0.0
    end: float = float("inf")

    def state(self, t: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(position (N, 3), velocity (N, 3))`` at times ``t`` (s since scenario start)."""
        t = _times(t)
        local = np.clip(t - self.start, 0.0, max(self.end - self.start, 0.0))
        pos, vel = self._state(local)
        outside = (t < self.start) | (t > self.end)
        vel = np.where(outside[:, None], 0.0, vel)
        return pos, vel

    def position(self, t: float | np.ndarray) -> np.ndarray:
        """Positions (N, 3) at times ``t``."""
        return self.state(t)[0]

    def velocity(self, t: float | np.ndarray) -> np.ndarray:
        """Velocities (N, 3) at times ``t``."""
        return self.state(t)[1]

    def active(self, t: float | np.ndarray) -> np.ndarray:
        """(N,) bool: the UAV exists (is flying or rolling) at ``t``."""
        t = _times(t)
        return (t >= self.start) & (t <= self.end)

    @abstractmethod
    def _state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Position and velocity at ``tau`` (N,) seconds after ``start``."""


@dataclass(frozen=True)
class Waypoints(Trajectory):
    """Straight legs between waypoints (K, 3) flown at constant ``speeds`` (K-1,) m/s.

    After the last waypoint the UAV hovers there; ``loop``: fly back to the first
    waypoint and repeat instead. ``end``: when the UAV leaves the scene (default:
    never); :attr:`period` is the time to fly the legs once.
    """

    points: np.ndarray
    speeds: np.ndarray
    start: float = 0.0
    end: float = float("nan")
    loop: bool = False

    def __post_init__(self) -> None:
        pts = np.asarray(self.points, dtype=np.float64)
        if pts.ndim != 2 or pts.shape[1] != 3 or pts.shape[0] < 2:
            raise TrajectoryError(
                f"waypoints: expected at least 2 points [x, y, z], got shape {pts.shape}"
            )
        if self.loop:
            pts = np.vstack([pts, pts[:1]])
        legs = pts.shape[0] - 1
        speeds = np.broadcast_to(np.asarray(self.speeds, dtype=np.float64).reshape(-1), (legs,)).copy() \
            if np.size(self.speeds) in (1, legs) else None  # fmt: skip
        if speeds is None:
            raise TrajectoryError(
                f"waypoints: speed: expected 1 or {legs} values, got {np.size(self.speeds)}"
            )
        if not np.all(speeds > 0) or not np.all(np.isfinite(speeds)):
            raise TrajectoryError(f"waypoints: speed: must be positive, got {speeds.tolist()}")
        lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
        if np.any(lengths == 0):
            raise TrajectoryError("waypoints: two consecutive points coincide")
        durations = lengths / speeds
        knots = np.concatenate([[0.0], np.cumsum(durations)])
        object.__setattr__(self, "points", pts)
        object.__setattr__(self, "speeds", speeds)
        object.__setattr__(self, "_knots", knots)
        if np.isnan(self.end):
            object.__setattr__(self, "end", float("inf"))

    @property
    def period(self) -> float:
        """Time (s) to fly all legs once."""
        return float(self._knots[-1])  # type: ignore[attr-defined]

    def _state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        knots = self._knots  # type: ignore[attr-defined]
        total = knots[-1]
        tt = np.mod(tau, total) if self.loop else np.minimum(tau, total)
        leg = np.clip(np.searchsorted(knots, tt, side="right") - 1, 0, len(knots) - 2)
        frac = (tt - knots[leg]) / (knots[leg + 1] - knots[leg])
        a, b = self.points[leg], self.points[leg + 1]
        pos = a + (b - a) * frac[:, None]
        direction = (b - a) / np.linalg.norm(b - a, axis=1, keepdims=True)
        vel = direction * self.speeds[leg][:, None]
        if not self.loop:
            vel = np.where((tau >= total)[:, None], 0.0, vel)  # hovering at the last point
        return pos, vel


@dataclass(frozen=True)
class GlideSlope(Trajectory):
    """A landing approach: a straight descent on a glide slope onto a runway, then roll-out.

    ``threshold``: (3,) the runway threshold (m, world); ``heading_deg``: landing
    direction, compass style (0 = north/+y, 90 = east/+x); ``angle_deg``: glide
    slope angle; ``aim_distance``: touchdown point past the threshold along the
    runway (m); ``start_distance``: horizontal distance from the touchdown point at
    ``start`` (m); ``speed``: ground speed on the approach (m/s); ``rollout_decel``:
    braking after touchdown (m/s^2; the UAV stops and ``end`` is when it has).
    ``lateral_offset``: constant cross-track error (m, right of centreline positive);
    ``wobble``/``wobble_period``: sinusoidal cross-track and vertical deviations (m, s)
    that fade out at touchdown, so the path is not a perfect line.
    """

    threshold: np.ndarray
    heading_deg: float
    angle_deg: float = 6.0
    start_distance: float = 500.0
    speed: float = 16.0
    aim_distance: float = 30.0
    rollout_decel: float = 3.0
    lateral_offset: float = 0.0
    wobble: float = 0.0
    wobble_period: float = 8.0
    start: float = 0.0
    end: float = float("nan")

    def __post_init__(self) -> None:
        thr = np.asarray(self.threshold, dtype=np.float64).reshape(-1)
        if thr.shape != (3,):
            raise TrajectoryError(f"glide_slope: threshold: expected [x, y, z], got {thr.tolist()}")
        if not 0.0 < self.angle_deg < 45.0:
            raise TrajectoryError(f"glide_slope: angle_deg: {self.angle_deg} is not in (0, 45)")
        for name in ("start_distance", "speed", "rollout_decel", "wobble_period"):
            if not getattr(self, name) > 0:
                raise TrajectoryError(
                    f"glide_slope: {name}: must be positive, got {getattr(self, name)}"
                )
        object.__setattr__(self, "threshold", thr)
        h = np.radians(self.heading_deg)
        along = np.array([np.sin(h), np.cos(h), 0.0])
        right = np.array([np.cos(h), -np.sin(h), 0.0])
        object.__setattr__(self, "_along", along)
        object.__setattr__(self, "_right", right)
        t_touch = self.start_distance / self.speed
        t_stop = self.speed / self.rollout_decel
        object.__setattr__(self, "touchdown_time", float(self.start + t_touch))
        if not np.isfinite(self.end):
            object.__setattr__(self, "end", float(self.start + t_touch + t_stop))

    def _state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        v, a = self.speed, self.rollout_decel
        t_touch = self.start_distance / v
        t_roll = np.clip(tau - t_touch, 0.0, v / a)
        airborne = tau < t_touch
        # s: along-track distance past the touchdown point (negative on approach)
        s = np.where(airborne, -self.start_distance + v * tau, v * t_roll - 0.5 * a * t_roll**2)
        ds = np.where(airborne, v, v - a * t_roll)
        slope = np.tan(np.radians(self.angle_deg))
        height = np.where(airborne, -s * slope, 0.0)
        dheight = np.where(airborne, -v * slope, 0.0)
        # Deviations fade linearly to zero at touchdown (the autopilot converges).
        fade = np.clip(-s / self.start_distance, 0.0, 1.0)
        dfade = np.where(airborne, v / self.start_distance, 0.0)
        w = 2.0 * np.pi / self.wobble_period
        lat = self.lateral_offset * fade + self.wobble * fade * np.sin(w * tau)
        dlat = self.lateral_offset * -dfade + self.wobble * (
            -dfade * np.sin(w * tau) + fade * w * np.cos(w * tau)
        )
        vert = 0.3 * self.wobble * fade * np.sin(0.7 * w * tau + 1.0)
        dvert = (
            0.3
            * self.wobble
            * (-dfade * np.sin(0.7 * w * tau + 1.0) + fade * 0.7 * w * np.cos(0.7 * w * tau + 1.0))
        )
        touch = self.threshold + self._along * self.aim_distance  # type: ignore[attr-defined]
        pos = (
            touch
            + self._along * s[:, None]  # type: ignore[attr-defined]
            + self._right * lat[:, None]  # type: ignore[attr-defined]
            + np.array([0.0, 0.0, 1.0]) * (height + vert)[:, None]
        )
        vel = (
            self._along * ds[:, None]  # type: ignore[attr-defined]
            + self._right * dlat[:, None]  # type: ignore[attr-defined]
            + np.array([0.0, 0.0, 1.0]) * (dheight + dvert)[:, None]
        )
        return pos, vel


@dataclass(frozen=True)
class Circle(Trajectory):
    """Circling (loitering) at ``speed`` m/s around ``center`` (3,) with ``radius`` m.

    ``clockwise`` seen from above; ``phase_deg``: start angle, compass style (0 =
    north of the centre); ``climb_rate``: vertical speed (m/s) for a helix.
    """

    center: np.ndarray
    radius: float
    speed: float
    clockwise: bool = False
    phase_deg: float = 0.0
    climb_rate: float = 0.0
    start: float = 0.0
    end: float = float("inf")

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=np.float64).reshape(-1)
        if c.shape != (3,):
            raise TrajectoryError(f"circle: center: expected [x, y, z], got {c.tolist()}")
        if not self.radius > 0 or not self.speed > 0:
            raise TrajectoryError(
                f"circle: radius and speed must be positive, got {self.radius}, {self.speed}"
            )
        object.__setattr__(self, "center", c)

    def _state(self, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        omega = self.speed / self.radius * (1.0 if self.clockwise else -1.0)
        # compass angle psi: position = centre + r (sin psi, cos psi); clockwise = psi grows
        psi = np.radians(self.phase_deg) + omega * tau
        pos = np.column_stack(
            [
                self.center[0] + self.radius * np.sin(psi),
                self.center[1] + self.radius * np.cos(psi),
                self.center[2] + self.climb_rate * tau,
            ]
        )
        vel = np.column_stack(
            [
                self.radius * omega * np.cos(psi),
                -self.radius * omega * np.sin(psi),
                np.full_like(tau, self.climb_rate),
            ]
        )
        return pos, vel


def sample(
    trajectories: Sequence[Trajectory], times: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """States of several UAVs at common ``times`` (N,).

    Returns ``positions (U, N, 3)``, ``velocities (U, N, 3)``, ``active (U, N)``.
    """
    times = _times(times)
    pos = np.empty((len(trajectories), times.size, 3))
    vel = np.empty_like(pos)
    act = np.empty((len(trajectories), times.size), dtype=bool)
    for i, traj in enumerate(trajectories):  # a handful of UAVs; each call is vectorised
        pos[i], vel[i] = traj.state(times)
        act[i] = traj.active(times)
    return pos, vel, act
