"""Initiation: tentative tracks from unexplained points, confirmation by M of N.

A point no track explains starts a tentative track at rest with a velocity
uncertainty that covers any speed up to ``max_speed``. The track is confirmed
once it has been hit M times in its last N steps *and* its hits move like an
aircraft: the NIR landing paper (sec. 3.5) and the fisheye paper (sec. 4.2)
remove false targets "by analysing the motion directions and velocities of the
candidate targets"; :class:`MotionValidator` is that test, made explicit.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Iterable

import numpy as np

from .track import Track


class MotionValidator:
    """Is a short run of measured points the flight of one UAV?

    Three physical limits, each with the measurement noise allowed for:
    speed (a least-squares constant-velocity fit must not exceed ``max_speed``),
    acceleration (the points must stay within the deviation from a straight line
    that ``max_acceleration`` can produce over the run) and direction (the first
    and second halves of the run must head the same way within ``max_turn_deg``
    whenever both move clearly above the noise).
    """

    def __init__(self, max_speed: float, max_acceleration: float, max_turn_deg: float) -> None:
        self.max_speed = float(max_speed)
        self.max_acceleration = float(max_acceleration)
        self.cos_turn = float(np.cos(np.radians(max_turn_deg)))

    @staticmethod
    def _fit(t: np.ndarray, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
        tm = t.mean()
        dt = t - tm
        sxx = float(dt @ dt)
        v = (dt @ (p - p.mean(axis=0))) / sxx if sxx > 0 else np.zeros(3)
        resid = p - (p.mean(axis=0) + dt[:, None] * v)
        return v, resid, sxx

    def reason(self, stamps: np.ndarray, points: np.ndarray, sigma: np.ndarray) -> str | None:
        """Why these hits are not a UAV (``None`` if they are).

        ``stamps`` (n,), ``points`` (n, 3), ``sigma`` (n,) 1-sigma per-axis noise (m).
        """
        n = stamps.shape[0]
        if n < 2:
            return None
        v, resid, sxx = self._fit(stamps, points)
        s = float(np.sqrt(np.mean(sigma**2)))
        span = float(stamps[-1] - stamps[0])
        sigma_v = s / np.sqrt(sxx) if sxx > 0 else np.inf
        if np.linalg.norm(v) > self.max_speed + 3.0 * sigma_v:
            return f"speed {np.linalg.norm(v):.1f} m/s above {self.max_speed:g}"
        # A constant acceleration a over the run bends the path away from its
        # best straight line by at most a * span^2 / 8 (chord sag); 4 sigma of noise on top.
        bound = self.max_acceleration * span**2 / 8.0 + 4.0 * s
        worst = float(np.max(np.linalg.norm(resid, axis=1)))
        if worst > bound * np.sqrt(3.0):
            return f"off a feasible path by {worst:.2f} m (bound {bound * np.sqrt(3.0):.2f})"
        if n >= 4:
            h = n // 2
            v1, _, s1 = self._fit(stamps[:h], points[:h])
            v2, _, s2 = self._fit(stamps[h:], points[h:])
            n1, n2 = np.linalg.norm(v1), np.linalg.norm(v2)
            noise1 = 3.0 * s / np.sqrt(s1) if s1 > 0 else np.inf
            noise2 = 3.0 * s / np.sqrt(s2) if s2 > 0 else np.inf
            if n1 > noise1 and n2 > noise2 and (v1 @ v2) < self.cos_turn * n1 * n2:
                return "direction not consistent"
        return None


class MofNInitiator:
    """Births tentative tracks and promotes them after M hits in N steps."""

    def __init__(
        self,
        confirm_hits: int,
        confirm_window: int,
        initial_speed_sigma: float,
        birth_exclusion: float,
        validator: MotionValidator,
    ) -> None:
        """Raises ValueError when ``confirm_hits`` exceeds ``confirm_window``."""
        if confirm_hits > confirm_window:
            raise ValueError(
                f"confirm_hits ({confirm_hits}) exceeds confirm_window ({confirm_window})"
            )
        self.m = int(confirm_hits)
        self.n = int(confirm_window)
        self.initial_speed_sigma = float(initial_speed_sigma)
        self.birth_exclusion = float(birth_exclusion)
        self.validator = validator
        self._next_id = 1

    def initiate(
        self,
        stamp: float,
        points: np.ndarray,
        covariances: np.ndarray,
        occupied: np.ndarray,
        forbidden: np.ndarray | None = None,
        forbidden_radius: float = 0.0,
    ) -> list[Track]:
        """New tentative tracks for ``points`` (M, 3) not within ``birth_exclusion`` of ``occupied`` (K, 3).

        ``forbidden`` (L, 3): places no track may be born within ``forbidden_radius``
        of (the static clutter map).

        The exclusion keeps a second sighting group of an already tracked UAV
        (e.g. a split association) from growing into a duplicate track.
        """
        if points.shape[0] == 0:
            return []
        keep = np.ones(points.shape[0], bool)
        if occupied.shape[0]:
            d = np.linalg.norm(points[:, None, :] - occupied[None, :, :], axis=2)
            keep = d.min(axis=1) > self.birth_exclusion
        if forbidden is not None and forbidden.shape[0]:
            d = np.linalg.norm(points[:, None, :] - forbidden[None, :, :], axis=2)
            keep &= d.min(axis=1) > forbidden_radius
        born = []
        for z, R in zip(points[keep], covariances[keep]):
            P = np.zeros((6, 6))
            P[:3, :3] = R
            P[3:, 3:] = np.eye(3) * self.initial_speed_sigma**2
            track = Track(self._next_id, np.concatenate([z, np.zeros(3)]), P, stamp, last_hit=stamp)
            track.window = deque([True], maxlen=self.n)
            track.history = deque(
                [(stamp, z.copy(), float(np.sqrt(np.trace(R) / 3.0)))], maxlen=self.n
            )
            self._next_id += 1
            born.append(track)
        return born

    def confirm(self, tracks: Iterable[Track]) -> list[Track]:
        """Promote tentative tracks meeting M of N and the motion test; returns the promoted."""
        promoted = []
        for track in tracks:
            if track.confirmed or sum(track.window) < self.m:
                continue
            stamps = np.array([h[0] for h in track.history])
            points = np.array([h[1] for h in track.history])
            sigma = np.array([h[2] for h in track.history])
            if self.validator.reason(stamps, points, sigma) is None:
                track.confirmed = True
                promoted.append(track)
        return promoted

    def implausible(self, track: Track) -> bool:
        """A tentative track whose hits already break the motion limits (a false target)."""
        if track.confirmed or len(track.history) < 3:
            return False
        stamps = np.array([h[0] for h in track.history])
        points = np.array([h[1] for h in track.history])
        sigma = np.array([h[2] for h in track.history])
        return self.validator.reason(stamps, points, sigma) is not None
