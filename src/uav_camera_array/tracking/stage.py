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

from ..camera import CameraBank
from ..config import from_parameters, param
from ..selection import SelectionParams
from ..triangulation import Triangulation, TriangulationParams, _segment_sum, triangulate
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
        groups, point = np.unique(obs.group, return_inverse=True)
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
        ok = self._consistent(tri) if s.consistency > 0 else True
        return ok & (
            np.asarray(tri.valid, bool)
            & (np.asarray(tri.rms) <= s.max_rms_px)
            & (np.asarray(tri.n_views) >= s.min_views)
        )

    def _consistent(self, tri: Triangulation) -> np.ndarray:
        s = self.params.triangulation
        n = np.asarray(tri.n_views, np.int64)
        dof = np.maximum(2 * n - 3, 1)
        if self._chi2_cache.shape[0] <= dof.max(initial=0):
            self._chi2_cache = chdtri(np.arange(1, 2 * dof.max() + 2), 1.0 - s.consistency).astype(
                float
            )
        limit = self._chi2_cache[dof - 1]
        with np.errstate(invalid="ignore"):
            return n * np.asarray(tri.rms) ** 2 / s.sigma_px**2 <= limit

    def push(self, obs: Observations) -> TrackSet:
        """Track one frame set's observations; returns the tracks at ``obs.stamp``.

        Raises TrackingError when ``obs`` is older than the previous frame set.
        """
        tri = self.triangulate(obs)
        self.last_triangulation = tri
        self.framesets += 1
        if tri is None:
            return self.tracker.step(obs.stamp, np.zeros((0, 3)), np.zeros((0, 3, 3)))
        ok = self.accepted(tri)
        self.points += int(ok.sum())
        self.rms_sum += float(np.sum(np.asarray(tri.rms)[ok]))
        return self.tracker.step(
            obs.stamp, np.asarray(tri.points)[ok], np.asarray(tri.covariance)[ok]
        )

    def predict(self, stamp: float) -> np.ndarray:
        """Confirmed tracks' positions (K, 3) at ``stamp``, for the associator's ghost resolution."""
        return self.tracker.predict(stamp)[1]

    @property
    def mean_rms(self) -> float:
        """Mean RMS reprojection error (px) of the points passed to the tracker so far."""
        return self.rms_sum / self.points if self.points else float("nan")


def triangulate_rays(
    cameras,
    point: np.ndarray,
    camera: np.ndarray,
    uv: np.ndarray,
    n_points: int | None = None,
    sigma_px: float = 1.0,
    robust: bool = True,
    params: TriangulationParams | None = None,
) -> Triangulation:
    """Weighted least-squares intersection of the sightings' rays, as a :class:`Triangulation`.

    The maximum-likelihood point under isotropic *angular* noise ``sigma_px / f``
    per view: each view's squared distance from its ray, ``|(I - d d^T)(X - C)|^2``,
    is the squared angle times ``r^2``, so weights ``f^2 / r^2`` (refined twice
    from the current ranges) make the sum the pixel-scaled angular error; the
    normal matrix ``sum w (I - d d^T)`` over ``sigma_px^2`` is its Fisher
    information, whose inverse is the covariance. Same interface, statuses and
    robust view rejection as :func:`..triangulation.triangulate`, without its
    per-camera projection calls: for rigs whose frame rate leaves no time for
    Levenberg-Marquardt. Residuals are on the tangent plane of each observed
    ray, in pixels along the camera's x and y axes.
    """
    from ..triangulation import BEHIND, FEW_VIEWS, OK, PARALLEL

    p = params or TriangulationParams()
    point = np.asarray(point, np.int64)
    camera = np.asarray(camera, np.int64)
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    P = int(n_points if n_points is not None else (point.max() + 1 if point.size else 0))
    M = point.size
    # All sightings through one batched camera model (camera.CameraBank).
    bank = CameraBank.of(cameras)
    d = bank.rays(camera, uv)
    C = bank.C[camera]
    f = bank.focal[camera]
    axes = np.transpose(bank.R[camera], (0, 2, 1))[:, :2]  # rows of R^T: camera x, y axes
    inlier = np.isfinite(d).all(axis=1)
    d = np.where(inlier[:, None], d, 0.0)

    def solve(w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        w = w * inlier
        Mi = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
        # Per-point sums as one sparse product (np.add.at is slow on small batches).
        # Per-point sums in one call (np.add.at is slow on small batches).
        sums = _segment_sum(
            point,
            np.concatenate(
                [w[:, None] * Mi.reshape(M, 9), w[:, None] * (Mi @ C[:, :, None])[..., 0]], axis=1
            ),
            P,
        )
        A = sums[:, :9].reshape(P, 3, 3)
        b = sums[:, 9:]
        ok = np.linalg.det(A) > 1e-30
        X = np.full((P, 3), np.nan)
        X[ok] = np.linalg.solve(A[ok], b[ok][..., None])[..., 0]
        return X, A

    def errors(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        V = X[point] - C
        r = np.linalg.norm(V, axis=1)
        u = V / np.where(r > 0, r, 1.0)[:, None]
        tangent = u - np.einsum("ij,ij->i", u, d)[:, None] * d
        res = f[:, None] * np.einsum("mij,mj->mi", axes, tangent)
        return res, r

    X, _ = solve(f**2)
    for _ in range(2):
        _, r = errors(X)
        X, A = solve(f**2 / np.maximum(r, 1e-9) ** 2)
    if robust:
        thr = max(p.robust_sigma * sigma_px, p.robust_gate_px)
        res, _ = errors(X)
        e2 = np.where(inlier, np.einsum("ij,ij->i", res, res), 0.0)
        counts = np.bincount(point[inlier], minlength=P)
        # The worst view of each point with 3+ views, when it is off by more than the gate.
        order = np.lexsort((-e2, point))
        first = np.ones(M, bool)
        first[1:] = point[order[1:]] != point[order[:-1]]
        worst = order[first]
        drop = worst[(e2[worst] > thr * thr) & (counts[point[worst]] >= 3)]
        if drop.size:
            inlier[drop] = False
            _, r = errors(X)
            X, A = solve(f**2 / np.maximum(r, 1e-9) ** 2)
    res, r = errors(X)
    status = np.full(P, OK, np.int64)
    pairs = np.unique(point[inlier] * (int(camera.max(initial=0)) + 1) + camera[inlier])
    n_cams = np.bincount(pairs // (int(camera.max(initial=0)) + 1), minlength=P)
    status[n_cams < p.min_views] = FEW_VIEWS
    depth = np.einsum("ij,ij->i", X[point] - C, d)
    behind = np.bincount(point[inlier & (depth <= 0)], minlength=P) > 0
    status[(status == OK) & behind] = BEHIND
    # Parallax: the largest angle of a point's rays from their mean direction.
    mean = np.zeros((P, 3))
    np.add.at(mean, point[inlier], d[inlier])
    mean /= np.maximum(np.linalg.norm(mean, axis=1), 1e-12)[:, None]
    cosang = np.einsum("ij,ij->i", d, mean[point])
    spread = np.full(P, 1.0)
    np.minimum.at(spread, point[inlier], cosang[inlier])
    status[
        (status == OK) & (2 * np.degrees(np.arccos(np.clip(spread, -1, 1))) < p.min_parallax_deg)
    ] = PARALLEL
    ok = status == OK
    cov = np.full((P, 3, 3), np.nan)
    cov[ok] = sigma_px**2 * np.linalg.inv(A[ok])
    e2 = np.einsum("ij,ij->i", res, res)
    n = np.bincount(point[inlier], minlength=P)
    rms = np.sqrt(np.bincount(point[inlier], e2[inlier], minlength=P) / np.maximum(n, 1))
    X[~ok] = np.nan
    rms[~ok] = np.nan
    res[~ok[point]] = np.nan
    return Triangulation(X, cov, rms, res, inlier, n, status)


__all__ = [
    "triangulate_rays",
    "TrackerStage",
    "TrackerStageParams",
    "TriangulationSettings",
    "TrackingError",
]
