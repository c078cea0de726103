"""Which track goes to ``/uav/pose``: the target-selection policy.

``/uav/tracks`` carries every track; ``/uav/pose`` (and the autopilot bridges
fed from it) needs exactly one. :class:`TargetSelector` picks it from each
:class:`~uav_camera_array.types.TrackSet` under one of three documented
policies (``selection.policy``):

``id``
    The track whose id is ``selection.target_id``; nothing while it is absent.
    For an operator who has identified the aircraft (e.g. from ``/uav/markers``).
``longest``
    The confirmed track that has been confirmed the longest. A long-lived track
    is the least likely to be clutter or a ghost triangulation.
``approach``
    The confirmed track closest to the configured approach path: a ray from the
    touchdown point, rising at ``approach.glide_slope_deg`` towards
    ``approach.azimuth_deg`` (the direction the aircraft comes *from*, degrees
    counter-clockwise from east in ``map``/ENU). Tracks farther than
    ``approach.max_distance`` from the path are not candidates. For a landing
    aid that must follow the aircraft on final and ignore others in the circuit.

Under ``longest`` and ``approach`` a track is a candidate only once it has
moved ``min_travel`` metres from where it was confirmed: a runway light or a
reflection triangulates as consistently as a UAV, and is older than any
arriving aircraft, but it never moves. (A UAV already hovering when tracking
starts needs ``min_travel: 0`` or the ``id`` policy.)

Hysteresis keeps the choice from flapping between two tracks:

* the current target is kept while it is present, and for ``hold_time``
  seconds after it drops out of the confirmed set (a missed frame set or a
  brief loss does not hand ``/uav/pose`` to another aircraft);
* under ``approach``, a challenger replaces a present target only if it is
  closer to the path by more than ``switch_margin`` metres continuously for
  ``switch_delay`` seconds;
* under ``longest``, a present target is never replaced (its age only grows).

The selector is plain Python (no ROS); the tracker node calls
:meth:`TargetSelector.select` on every track set it publishes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .config import param
from .errors import UserError
from .types import TrackEstimate, TrackSet

POLICIES = ("id", "longest", "approach")


class SelectionError(UserError, ValueError):
    """The selection settings are unusable; the message names the parameter."""


@dataclass(frozen=True)
class ApproachPath:
    """The glide path the ``approach`` policy measures distances to."""

    touchdown: tuple[float, ...] = param(
        [0.0, 0.0, 0.0], "touchdown point [x, y, z] of the approach path in map (ENU), m"
    )
    azimuth_deg: float = param(
        -90.0,
        "direction the aircraft approaches from, seen from the touchdown point, degrees "
        "counter-clockwise from east (map/ENU); -90 = from the south (the sample rig)",
        min=-360.0,
        max=360.0,
        dynamic=True,
    )
    glide_slope_deg: float = param(
        4.0, "glide-slope angle above the horizontal, degrees", min=0.0, max=89.0, dynamic=True
    )
    max_distance: float = param(
        30.0,
        "tracks farther than this from the approach path are not candidates, m",
        min=0.0,
        dynamic=True,
    )

    def __post_init__(self) -> None:
        if len(self.touchdown) != 3:
            raise SelectionError(
                f"selection.approach.touchdown: expected 3 numbers [x, y, z], got {len(self.touchdown)}"
            )


@dataclass(frozen=True)
class SelectionParams:
    """ROS parameters ``selection.*`` of the tracker node."""

    policy: str = param("longest", "which track goes to /uav/pose", choices=POLICIES, dynamic=True)
    target_id: int = param(
        -1, "track id published under policy 'id' (-1: none)", min=-1, dynamic=True
    )
    min_travel: float = param(
        2.0,
        "policies longest/approach: a track becomes a candidate once it has moved this far "
        "from where it was confirmed, m (0: at once); keeps static lights and reflections "
        "off /uav/pose",
        min=0.0,
        dynamic=True,
    )
    hold_time: float = param(
        1.0,
        "keep the current target this long after it leaves the confirmed set, s",
        min=0.0,
        dynamic=True,
    )
    switch_margin: float = param(
        3.0,
        "approach policy: a challenger must be this much closer to the path to take over, m",
        min=0.0,
        dynamic=True,
    )
    switch_delay: float = param(
        0.5,
        "approach policy: ... continuously for this long, s",
        min=0.0,
        dynamic=True,
    )
    approach: ApproachPath = param(ApproachPath(), "the approach path for policy 'approach'")

    def __post_init__(self) -> None:
        if self.policy == "id" and self.target_id < 0:
            raise SelectionError("selection.target_id: policy 'id' needs a track id >= 0")


def approach_distance(positions: np.ndarray, path: ApproachPath) -> np.ndarray:
    """Distance (m) of each of ``positions`` (N, 3) from the approach ray of ``path``.

    The ray starts at the touchdown point and climbs outwards; a point behind the
    touchdown point (past it, on the runway side) is measured to the point itself.
    """
    positions = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
    az = math.radians(path.azimuth_deg)
    gs = math.radians(path.glide_slope_deg)
    direction = np.array([math.cos(gs) * math.cos(az), math.cos(gs) * math.sin(az), math.sin(gs)])
    rel = positions - np.asarray(path.touchdown, dtype=np.float64)
    along = np.clip(rel @ direction, 0.0, None)
    return np.linalg.norm(rel - along[:, None] * direction, axis=1)


class TargetSelector:
    """Stateful target choice with hysteresis (see the module docstring).

    ``select`` must see the track sets in stamp order; :meth:`reset` forgets the
    history (e.g. after the tracker was reset or time jumped back).
    """

    def __init__(self, params: SelectionParams | None = None) -> None:
        self.params = params or SelectionParams()
        self.target_id: int | None = None
        self._first_confirmed: dict[int, float] = {}
        self._last_seen: dict[int, float] = {}
        self._origin: dict[int, np.ndarray] = {}  # position where each track was first confirmed
        self._moved: set[int] = set()  # tracks that have travelled min_travel
        self._challenger: tuple[int, float] | None = None  # (id, since stamp)
        self._last_stamp: float | None = None
        self.switches = 0

    def configure(self, params: SelectionParams) -> None:
        """Apply new settings (a dynamic parameter change); a new policy starts afresh."""
        policy_changed = (
            params.policy != self.params.policy or params.target_id != self.params.target_id
        )
        self.params = params
        self._challenger = None
        if policy_changed:
            self.target_id = None

    def reset(self) -> None:
        """Forget targets and track ages."""
        self.target_id = None
        self._first_confirmed.clear()
        self._last_seen.clear()
        self._origin.clear()
        self._moved.clear()
        self._challenger = None
        self._last_stamp = None

    def select(self, tracks: TrackSet) -> TrackEstimate | None:
        """The track to publish on ``/uav/pose`` at ``tracks.stamp``, or None.

        Only confirmed tracks are candidates. While the current target is within
        its ``hold_time`` but absent from this set, None is returned (nothing is
        published rather than another aircraft's position).
        """
        stamp = float(tracks.stamp)
        if self._last_stamp is not None and stamp < self._last_stamp:
            self.reset()  # time jumped back (bag loop, sim restart)
        self._last_stamp = stamp
        confirmed = {t.track_id: t for t in tracks.confirmed()}
        for tid, t in confirmed.items():
            self._first_confirmed.setdefault(tid, stamp)
            self._last_seen[tid] = stamp
            origin = self._origin.setdefault(tid, t.position)
            if (
                tid not in self._moved
                and np.linalg.norm(t.position - origin) >= self.params.min_travel
            ):
                self._moved.add(tid)
        self._forget_old(stamp)

        p = self.params
        if p.policy == "id":
            self.target_id = p.target_id if p.target_id in confirmed else None
            return confirmed.get(p.target_id)
        # A ground light or a reflection triangulates as well as a UAV but never moves.
        confirmed = {tid: t for tid, t in confirmed.items() if tid in self._moved}

        current = self.target_id
        if current is not None and current not in confirmed:
            if stamp - self._last_seen.get(current, -math.inf) <= p.hold_time:
                return None
            current = None
        if not confirmed:
            self.target_id = current
            return None

        if p.policy == "longest":
            if current is None:
                current = min(confirmed, key=lambda tid: (self._first_confirmed[tid], tid))
            self._set(current)
            return confirmed[current]

        ids = np.fromiter(confirmed, dtype=np.int64, count=len(confirmed))
        dist = approach_distance(np.stack([confirmed[i].position for i in ids]), p.approach)
        eligible = dist <= p.approach.max_distance
        if current is None:
            if not eligible.any():
                self.target_id = None
                return None
            self._set(int(ids[np.argmin(np.where(eligible, dist, np.inf))]))
            return confirmed[self.target_id]
        cur_dist = float(dist[ids == current][0])
        if cur_dist > p.approach.max_distance:
            # The target left the approach path: hand over at once to the best
            # candidate on it (or to nobody).
            self._challenger = None
            if not eligible.any():
                self.target_id = None
                return None
            self._set(int(ids[np.argmin(np.where(eligible, dist, np.inf))]))
            return confirmed[self.target_id]
        best = int(np.argmin(np.where(eligible, dist, np.inf)))
        best_id = int(ids[best])
        if best_id != current and dist[best] < cur_dist - p.switch_margin:
            if self._challenger is None or self._challenger[0] != best_id:
                self._challenger = (best_id, stamp)
            if stamp - self._challenger[1] >= p.switch_delay:
                self._set(best_id)
                return confirmed[best_id]
        else:
            self._challenger = None
        self._set(current)
        return confirmed[current]

    def _set(self, tid: int) -> None:
        if self.target_id is not None and tid != self.target_id:
            self.switches += 1
        self.target_id = tid
        if self._challenger is not None and self._challenger[0] == tid:
            self._challenger = None

    def _forget_old(self, stamp: float) -> None:
        # Ages of tracks gone for longer than the hold time are no longer needed;
        # keeping them would let a re-used id inherit an old age.
        horizon = max(self.params.hold_time, 1.0) * 2.0
        for tid in [t for t, last in self._last_seen.items() if stamp - last > horizon]:
            self._last_seen.pop(tid, None)
            self._first_confirmed.pop(tid, None)
            self._origin.pop(tid, None)
            self._moved.discard(tid)
