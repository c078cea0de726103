"""One track's mutable life record: state, covariance, hit/miss history."""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from ..types import TrackEstimate


@dataclass
class Track:
    """A UAV hypothesis as the tracker keeps it between steps.

    ``x`` (6,) and ``P`` (6, 6) are the state at ``stamp``; ``window`` holds the last
    N outcomes (True = a point was associated) for the M-of-N rule; ``history`` the
    measured points of the hits, for the motion-consistency test at confirmation.
    """

    track_id: int
    x: np.ndarray
    P: np.ndarray
    stamp: float
    window: deque = field(default_factory=deque)
    history: deque = field(default_factory=deque)
    recent: deque = field(default_factory=deque)  # (stamp, point) of the hits of the last seconds
    confirmed: bool = False
    hits: int = 1
    misses: int = 0
    last_hit: float = 0.0

    @property
    def position(self) -> np.ndarray:
        return self.x[:3]

    @property
    def velocity(self) -> np.ndarray:
        return self.x[3:]

    @property
    def sigma(self) -> float:
        """1-sigma position uncertainty (m), sqrt(trace(P_pos) / 3) as in TrackEstimate."""
        px, py, pz = self.P.diagonal()[:3].tolist()
        return math.sqrt(max(px + py + pz, 0.0) / 3.0)

    def estimate(self) -> TrackEstimate:
        return TrackEstimate(
            self.stamp, self.track_id, self.x[:3], self.x[3:], self.P, self.confirmed
        )
