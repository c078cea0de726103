"""The multi-UAV tracker: associate, update, predict the rest, delete, initiate.

Each step is a named component (Stone Soup's separation): the
:class:`~.predictor.ConstantVelocityPredictor`, the
:class:`~.dataassociator.GNNAssociator` (NIR landing paper eqs. 11-12), the
:class:`~.updater.KalmanUpdater`, the :class:`~.initiator.MofNInitiator` and the
:class:`~.deleter.MissDeleter` (with the :class:`~.deleter.StaticClutterMap` of
ground lights). :class:`Tracker` is only the loop that calls them; swapping a
policy is a constructor argument.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config import param
from ..errors import UserError
from ..types import TrackSet
from .dataassociator import METRICS, GNNAssociator
from .deleter import MissDeleter, StaticClutterMap
from .initiator import MofNInitiator, MotionValidator
from .predictor import ConstantVelocityPredictor
from .track import Track
from .updater import KalmanUpdater


class TrackingError(UserError, ValueError):
    """The tracker was fed something it cannot use (time going back, bad shapes)."""


@dataclass(frozen=True)
class TrackingParams:
    """Motion limits, gating and track-life rules of the 3D tracker (node ``tracker``)."""

    max_speed: float = param(
        40.0, "fastest UAV to track (m/s); faster candidates are false targets", min=0.1
    )
    max_acceleration: float = param(
        20.0, "largest UAV acceleration (m/s^2); sets the process noise (sigma = max / 2)", min=0.01
    )
    max_turn_deg: float = param(
        60.0, "largest heading change within one confirmation window (deg)", min=0.0, max=180.0
    )
    metric: str = param(
        "mahalanobis", "3D association distance: mahalanobis or euclidean (eq. 11)", choices=METRICS
    )
    gate_mahalanobis: float = param(
        16.27,
        "gate on the squared Mahalanobis distance (chi-square, 3 dof; 16.27 = 99.9 %)",
        min=0.1,
    )
    gate_euclidean: float = param(
        1.0, "gate on the Euclidean distance (m) when metric = euclidean", min=0.0
    )
    confirm_hits: int = param(3, "M: hits needed to confirm a tentative track", min=1)
    confirm_window: int = param(5, "N: steps within which the M hits must come", min=1)
    max_misses: int = param(
        30, "K: a confirmed track is deleted at its K-th consecutive miss", min=1
    )
    max_coast_time: float = param(
        1.0, "longest time (s) a confirmed track coasts without a hit", min=0.0
    )
    max_sigma: float = param(
        3.0, "delete a track whose 1-sigma position uncertainty exceeds this (m)", min=0.0
    )
    birth_exclusion: float = param(
        0.5,
        "no new track within this distance (m) of an existing one; of two confirmed tracks "
        "this close, the younger is dropped",
        min=0.0,
    )
    initial_speed_sigma: float = param(
        0.0, "1-sigma speed of a newborn track (m/s); 0 = max_speed / 2", min=0.0
    )
    min_measurement_sigma: float = param(
        0.002,
        "floor on the per-axis measurement sigma (m), for triangulations that claim too much",
        min=0.0,
    )
    report_tentative: bool = param(
        False, "include tentative tracks in the output (confirmed flag False)"
    )
    static_speed: float = param(
        0.3,
        "a confirmed track slower than this (m/s) for static_time below static_max_z is a "
        "ground light, deleted and ignored from then on (0 = off, for UAVs hovering low)",
        min=0.0,
    )
    static_time: float = param(
        1.0, "how long (s) a ground light must stand still to be recognised", min=0.0
    )
    static_max_z: float = param(2.0, "static lights are looked for below this world z (m)")
    static_radius: float = param(
        1.0, "no track is born within this distance (m) of a known ground light", min=0.0
    )


class Tracker:
    """Multi-target tracker over triangulated points, one :meth:`step` per frame set."""

    def __init__(
        self,
        params: TrackingParams | None = None,
        *,
        predictor: ConstantVelocityPredictor | None = None,
        associator: GNNAssociator | None = None,
        updater: KalmanUpdater | None = None,
        initiator: MofNInitiator | None = None,
        deleter: MissDeleter | None = None,
        clutter: StaticClutterMap | None = None,
    ) -> None:
        """Raises TrackingError when the parameters contradict each other (M > N)."""
        p = params or TrackingParams()
        if p.confirm_hits > p.confirm_window:
            raise TrackingError(
                f"tracker: confirm_hits ({p.confirm_hits}) exceeds confirm_window ({p.confirm_window})"
            )
        self.params = p
        self.predictor = predictor or ConstantVelocityPredictor(p.max_acceleration)
        gate = p.gate_mahalanobis if p.metric == "mahalanobis" else p.gate_euclidean
        self.associator = associator or GNNAssociator(p.metric, gate)
        self.updater = updater or KalmanUpdater()
        self.initiator = initiator or MofNInitiator(
            p.confirm_hits,
            p.confirm_window,
            p.initial_speed_sigma or p.max_speed / 2.0,
            p.birth_exclusion,
            MotionValidator(p.max_speed, p.max_acceleration, p.max_turn_deg),
        )
        self.deleter = deleter or MissDeleter(
            p.max_misses,
            p.max_coast_time,
            p.max_sigma,
            p.max_speed,
            p.confirm_hits,
            p.confirm_window,
        )
        self.clutter = clutter or StaticClutterMap(
            p.static_speed, p.static_time, p.static_max_z, p.static_radius
        )
        self.tracks: list[Track] = []
        self.stamp: float | None = None
        # The per-axis floor on the measurement covariance, added to every R.
        floor = p.min_measurement_sigma**2
        self._floor = np.eye(3) * floor if floor > 0 else None
        self.deleted = 0

    # ------------------------------------------------------------------ the loop

    def step(self, stamp: float, points: np.ndarray, covariances: np.ndarray) -> TrackSet:
        """Advance every track to ``stamp`` with this frame set's points.

        ``points`` (P, 3) world positions, ``covariances`` (P, 3, 3); rows with
        NaN, and rows whose covariance (with the ``min_measurement_sigma`` floor)
        is not positive definite, are ignored. Returns the tracks after the step
        (confirmed only unless ``report_tentative``). Raises TrackingError if
        ``stamp`` is not finite or earlier than the previous step, or the shapes
        disagree.
        """
        z, R = self._measurements(stamp, points, covariances)
        tracks = self.tracks
        x, P = self._predict(tracks, stamp)

        # 1. associate (confirmed tracks choose first)
        tier = np.array([0 if t.confirmed else 1 for t in tracks], np.int64)
        ti, pi, _ = self.associator.associate(x, P, z, R, tier)
        # 2. update the associated tracks
        if ti.size == len(tracks) and (ti == np.arange(ti.size)).all():
            # Every track hit, in order (the usual frame set): no gather and scatter.
            x, P = self.updater.update(x, P, z[pi], R[pi])
        else:
            xu, Pu = self.updater.update(x[ti], P[ti], z[pi], R[pi])
            x[ti], P[ti] = xu, Pu
        assigned = [-1] * len(tracks)
        for k, j in zip(ti.tolist(), pi.tolist()):
            assigned[k] = j
        # The hits' points (rows of one copy, shared by a track's two records) and
        # their noise diagonals as floats (cheaper than per-row NumPy calls here).
        points = z.copy()
        diag = np.einsum("kii->ki", R).tolist()
        # 3. the rest keep their prediction (coast)
        for track, xk, Pk, j in zip(tracks, x, P, assigned):
            track.x, track.P, track.stamp = xk, Pk, stamp
            track.window.append(j >= 0)
            if j >= 0:
                track.hits += 1
                track.misses = 0
                track.last_hit = stamp
                rx, ry, rz = diag[j]
                track.history.append((stamp, points[j], math.sqrt((rx + ry + rz) / 3.0)))
                if self.clutter.enabled:
                    track.recent.append((stamp, points[j]))
            else:
                track.misses += 1
            while track.recent and track.recent[0][0] < stamp - self.clutter.static_time:
                track.recent.popleft()
        # Near the ground a new track is judged on a longer record (ground lights).
        waiting = {id(t) for t in tracks if self.clutter.waiting(t)}
        static = {id(t) for t in tracks if self.clutter.is_static(t)}
        self.initiator.confirm([t for t in tracks if id(t) not in waiting and id(t) not in static])
        # 4. delete (ground lights first, so their place is remembered)
        for t in tracks:
            if id(t) in static:
                self.clutter.add(t.x[:3])
        live = [t for t in tracks if id(t) not in static]
        kept, dead = self.deleter.delete(live, patient=lambda t: id(t) in waiting)
        kept = [t for t in kept if not self.initiator.implausible(t)]
        kept = self._drop_duplicates(kept)
        self.deleted += len(tracks) - len(kept)
        # 5. initiate from what no track explained
        if pi.size < z.shape[0]:  # (every point explained: nothing to start from)
            free = np.ones(z.shape[0], bool)
            free[pi] = False
            occupied = np.array([t.x[:3] for t in kept]).reshape(-1, 3)
            kept.extend(
                self.initiator.initiate(
                    stamp, z[free], R[free], occupied, self.clutter.array(), self.clutter.radius
                )
            )
        self.tracks = kept
        self.stamp = stamp
        return self.track_set()

    # ------------------------------------------------------------------ queries

    def track_set(self) -> TrackSet:
        """The current tracks as a :class:`TrackSet` (at the last step's stamp)."""
        report = self.params.report_tentative
        out = tuple(t.estimate() for t in self.tracks if t.confirmed or report)
        return TrackSet(float(self.stamp if self.stamp is not None else 0.0), out)

    def predict(self, stamp: float) -> tuple[np.ndarray, np.ndarray]:
        """Ids (K,) and positions (K, 3) of the confirmed tracks extrapolated to ``stamp``.

        For the associator's ghost resolution; does not change the tracker.
        """
        live = [t for t in self.tracks if t.confirmed]
        if not live:
            return np.zeros(0, np.int64), np.zeros((0, 3))
        ids = np.array([t.track_id for t in live], np.int64)
        x = np.array([t.x for t in live])
        dt = np.array([stamp - t.stamp for t in live])
        return ids, x[:, :3] + x[:, 3:] * dt[:, None]

    # ------------------------------------------------------------------ internals

    def _measurements(self, stamp: float, points, covariances) -> tuple[np.ndarray, np.ndarray]:
        if not math.isfinite(stamp):
            # (NaN compares False with everything: it would pass the test below and
            # turn every track's state into NaN.)
            raise TrackingError(f"tracker: stamp {stamp!r} is not a finite time")
        if self.stamp is not None and stamp < self.stamp:
            raise TrackingError(f"tracker: stamp {stamp!r} goes back from {self.stamp!r}")
        z = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        R = np.asarray(covariances, dtype=np.float64).reshape(-1, 3, 3)
        if R.shape[0] != z.shape[0]:
            raise TrackingError(f"tracker: {z.shape[0]} points but {R.shape[0]} covariances")
        ok = np.isfinite(z).all(axis=1) & np.isfinite(R).all(axis=(1, 2))
        z, R = z[ok], R[ok]
        if self._floor is not None and z.shape[0]:
            R = R + self._floor
        if z.shape[0]:
            # Positive definite: a zero, negative or singular covariance would make the
            # innovation covariance of a track as certain singular, and the
            # association's and update's solves fail. One batched Cholesky
            # factorisation proves it for the usual all-valid frame set (a third of
            # the cost of the minors); only when it fails are the rows told apart
            # (Sylvester: the leading minors positive).
            try:
                np.linalg.cholesky(R)
            except np.linalg.LinAlgError:
                a, b, d = R[:, 0, 0], R[:, 0, 1], R[:, 1, 1]
                with np.errstate(invalid="ignore", over="ignore"):
                    pd = (a > 0) & (a * d - b * R[:, 1, 0] > 0) & (np.linalg.det(R) > 0)
                z, R = z[pd], R[pd]
        return z, R

    def _drop_duplicates(self, tracks: list[Track]) -> list[Track]:
        """Of two confirmed tracks closer than ``birth_exclusion``, keep the one with more hits.

        Two tracks can end up on one UAV when its views split into two groups
        (each near one track's prediction); both would then live on partial groups.
        """
        conf = [t for t in tracks if t.confirmed]
        if len(conf) < 2:
            return tracks
        # Plain floats over the few pairs (NumPy calls cost more than the arithmetic
        # here), each pair once in row-major order; the distance summed as
        # np.linalg.norm sums it.
        pos = [t.x[:3].tolist() for t in conf]
        limit = self.params.birth_exclusion
        drop = set()
        for a in range(len(conf)):
            xa, ya, za = pos[a]
            for b in range(a + 1, len(conf)):
                dx, dy, dz = xa - pos[b][0], ya - pos[b][1], za - pos[b][2]
                if math.sqrt(dx * dx + dy * dy + dz * dz) < limit:
                    drop.add(id(conf[b] if conf[a].hits >= conf[b].hits else conf[a]))
        if not drop:
            return tracks
        return [t for t in tracks if id(t) not in drop]

    def _predict(self, tracks: list[Track], stamp: float) -> tuple[np.ndarray, np.ndarray]:
        if not tracks:
            return np.zeros((0, 6)), np.zeros((0, 6, 6))
        x = np.array([t.x for t in tracks])
        P = np.array([t.P for t in tracks])
        dt = np.array([stamp - t.stamp for t in tracks])
        return self.predictor.predict(x, P, dt)
