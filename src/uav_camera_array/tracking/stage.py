"""The tracker stage as the tracker node runs it: observations in, tracks out.

It triangulates each multi-view group of an :class:`~..types.Observations`
(N-view DLT + LM with robust view rejection, :mod:`..triangulation`), keeps the
points whose reprojection error is within bounds, and steps the
:class:`~.tracker.Tracker` with them and their covariances.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

# scipy.special, not scipy.stats: the same chi-square quantile without a second of
# scipy.stats import on every node and command start.
from scipy.special import chdtri

from ..config import from_parameters, param
from ..selection import SelectionParams
from ..triangulation import OK, Triangulation, TriangulationParams, triangulate, triangulate_rays
from ..types import Observations, TrackSet
from .tracker import Tracker, TrackingError, TrackingParams

METHODS = ("lm", "rays")


@dataclass(frozen=True)
class TriangulationSettings(TriangulationParams):
    """How the tracker stage triangulates the groups (``tracker`` node, ``triangulation.*``)."""

    method: str = param(
        "lm",
        "lm: DLT + Levenberg-Marquardt on pixels (triangulation module); "
        "rays: weighted ray intersection, near-ML and several times faster for large rigs",
        choices=METHODS,
    )
    sigma_px: float = param(
        0.5, "1-sigma detection noise (px); scales the triangulation covariance", min=1e-6
    )
    robust: bool = param(True, "drop a view whose residual is far above the rest and re-solve")
    max_rms_px: float = param(
        3.0, "groups whose RMS reprojection error exceeds this (px) are dropped", min=0.0
    )
    consistency: float = param(
        0.999,
        "drop groups whose squared residuals / sigma_px^2 exceed this chi-square quantile "
        "(2 n - 3 dof): a wrong view among right ones (0 = off)",
        min=0.0,
        max=1.0,
    )


@dataclass(frozen=True)
class TrackerStageParams(TrackingParams):
    """Everything the ``tracker`` node reads: the tracking rules, triangulation and target selection."""

    triangulation: TriangulationSettings = param(
        TriangulationSettings(), "triangulation of the groups"
    )
    selection: SelectionParams = param(
        SelectionParams(), "which track goes to /uav/pose (selection module)"
    )


class TrackerStage:
    """Triangulate each frame set's groups, then :meth:`Tracker.step`."""

    Params = TrackerStageParams

    def __init__(
        self, rig: Any, params: TrackerStageParams | Mapping[str, Any] | None = None
    ) -> None:
        """``rig``: a :class:`~..calibration.io.Rig` (anything with ``cameras``).

        Raises ConfigError for bad parameters, TrackingError for contradicting ones.
        """
        if params is None:
            p = TrackerStageParams()
        elif isinstance(params, TrackerStageParams):
            p = params
        elif isinstance(params, TrackingParams):
            p = TrackerStageParams(
                **{f.name: getattr(params, f.name) for f in fields(TrackingParams)}
            )
        else:
            p = from_parameters(TrackerStageParams, params, "tracker")
        self.params = p
        self.cameras = list(rig.cameras)
        self.tracker = Tracker(p)
        self.last_triangulation = None
        self.last_groups = np.zeros(0, np.int64)
        self.framesets = 0
        self.points = 0
        self.rms_sum = 0.0
        self._chi2_cache = np.zeros(0)

    def triangulate(self, obs: Observations) -> Triangulation | None:
        """The :class:`~..triangulation.Triangulation` of ``obs``'s groups (None if there are none)."""
        if len(obs) == 0:
            return None
        g = obs.group
        n = int(g.max()) + 1
        if g.min() >= 0 and np.bincount(g, minlength=n).all():
            # Groups numbered 0..n-1 without gaps (as the associator numbers them):
            # np.unique's answer without its sort.
            groups, point = np.arange(n), g
        else:
            groups, point = np.unique(g, return_inverse=True)
        s = self.params.triangulation
        solve = triangulate if s.method == "lm" else triangulate_rays
        tri = solve(
            self.cameras,
            point.astype(np.int64),
            obs.camera.astype(np.int64),
            obs.uv,
            n_points=int(groups.size),
            sigma_px=s.sigma_px,
            robust=s.robust,
            params=s,
        )
        self.last_groups = groups
        return tri

    def accepted(self, tri: Triangulation) -> np.ndarray:
        """(P,) which triangulated points go to the tracker.

        Valid, with enough views, within ``max_rms_px``, and -- the test that
        catches a false view the gates let through -- residuals consistent with
        the pixel noise: ``n rms^2 / sigma^2`` is chi-square with ``2 n - 3``
        degrees of freedom for a group of ``n`` right views.
        """
        s = self.params.triangulation
        n = np.asarray(tri.n_views, np.int64)
        rms = np.asarray(tri.rms)
        # (rms is NaN where the status is not OK: those compare False.)
        with np.errstate(invalid="ignore"):
            ok = (rms <= s.max_rms_px) & (n >= s.min_views)
            if s.consistency > 0:
                ok &= self._consistent(n, rms)
        return ok & (np.asarray(tri.status) == OK)

    def _consistent(self, n: np.ndarray, rms: np.ndarray) -> np.ndarray:
        s = self.params.triangulation
        dof = np.maximum(2 * n - 3, 1)
        if self._chi2_cache.shape[0] <= dof.max(initial=0):
            self._chi2_cache = chdtri(np.arange(1, 2 * dof.max() + 2), 1.0 - s.consistency).astype(
                float
            )
        limit = self._chi2_cache[dof - 1]
        return n * rms**2 / s.sigma_px**2 <= limit

    def push(self, obs: Observations) -> TrackSet:
        """Track one frame set's observations; returns the tracks at ``obs.stamp``.

        Raises TrackingError when ``obs`` is older than the previous frame set or its
        stamp is not finite, TriangulationError when it has non-finite pixels or
        camera indices outside the rig; the tracker is unchanged then.
        """
        tri = self.triangulate(obs)
        # The counters and last_triangulation move only once the tracker has taken
        # the set: a stamp it refuses leaves the stage as it was, statistics included.
        if tri is None:
            tracks = self.tracker.step(obs.stamp, np.zeros((0, 3)), np.zeros((0, 3, 3)))
            self.last_triangulation = None
            self.framesets += 1
            return tracks
        ok = self.accepted(tri)
        tracks = self.tracker.step(
            obs.stamp, np.asarray(tri.points)[ok], np.asarray(tri.covariance)[ok]
        )
        self.last_triangulation = tri
        self.framesets += 1
        self.points += int(ok.sum())
        self.rms_sum += float(np.sum(np.asarray(tri.rms)[ok]))
        return tracks

    def predict(self, stamp: float) -> np.ndarray:
        """Confirmed tracks' positions (K, 3) at ``stamp``, for the associator's ghost resolution."""
        return self.tracker.predict(stamp)[1]

    @property
    def mean_rms(self) -> float:
        """Mean RMS reprojection error (px) of the points passed to the tracker so far."""
        return self.rms_sum / self.points if self.points else float("nan")


__all__ = [
    "triangulate_rays",
    "TrackerStage",
    "TrackerStageParams",
    "TriangulationSettings",
    "TrackingError",
]
