"""N-view triangulation: normalised DLT, then Levenberg–Marquardt batched over points.

Input is a flat list of sightings (``point[i]`` seen by ``camera[i]`` at raw pixel
``uv[i]``), so one call solves many points with 2..16 views each. Every step is
vectorised over all points at once; the only Python loops run over cameras (to
call each camera model once) and over LM iterations / robust rounds.

1. Initial value: the DLT of Yang et al. 2016 (NIR landing paper, eqs. 8-10),
   written on unit bearings instead of pixels so that distorted and fisheye
   cameras (rays beyond 90 degrees off axis included) are undistorted first.
   Each view contributes the rows of ``d x ([I | -C] X) = 0`` (the bearing ``d``
   in the world frame, ``C`` the optical centre), the homogeneous system is
   Hartley-normalised per point (camera centres moved to their centroid and
   scaled to unit RMS spread) and ``min ||A X|| s.t. ||X|| = 1`` (eq. 10) is
   solved as the smallest eigenvector of ``A^T A``.
2. Refinement: Levenberg–Marquardt on the pixel reprojection error of the
   fisheye paper (eq. 3), with per-point 3x3 normal equations, per-point
   Marquardt damping and per-point convergence (converged points leave the
   batch).
3. Robustness: a view whose leave-one-out residual exceeds
   ``max(robust_sigma * sigma_px, robust_gate_px)`` is dropped (worst first, one
   per point per round, only while 3 or more views remain) and the point solved
   again, so one false sighting does not drag the point.
4. Checks: fewer than ``min_views`` cameras, rays within ``min_parallax_deg`` of
   each other, a solution behind a camera (negative depth for pinhole models,
   opposite to the observed ray for any model) and non-convergence give a status
   code and NaN instead of numbers.

The covariance is the Gauss–Newton one, ``sigma_px^2 (J^T J)^-1`` at the solution
over the inlier views, which at this noise level equals the Cramér–Rao bound
(benchmarks/triangulation_accuracy.py measures it).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .config import param
from .errors import UserError

if TYPE_CHECKING:
    from .camera import Camera

OK = 0
FEW_VIEWS = 1
BEHIND = 2
PARALLEL = 3
DIVERGED = 4
STATUS_NAMES = ("OK", "FEW_VIEWS", "BEHIND", "PARALLEL", "DIVERGED")

# Marquardt damping stays in [_LAMBDA_MIN, _LAMBDA_MAX] (relative to diag(J^T J)).
_LAMBDA_MIN = 1e-12
_LAMBDA_MAX = 1e12
# A point has not diverged if its last LM step is below this fraction of its range
# even when it has not met the (much tighter) step tolerance by max_iterations.
_LOOSE_STEP = 1e-6


class TriangulationError(UserError, ValueError):
    """Unusable triangulation input; the message names the argument."""


@dataclass(frozen=True)
class TriangulationParams:
    """Settings of :func:`triangulate` (ROS parameters under ``triangulation.``)."""

    max_iterations: int = param(
        20, "Levenberg-Marquardt iterations at most per solve", min=1, max=500
    )
    step_tolerance: float = param(
        1e-10,
        "LM stops for a point when its step is below this fraction of its distance to its cameras",
        min=1e-16,
        max=1e-3,
    )
    initial_damping: float = param(
        1e-3, "initial Marquardt damping, relative to diag(J^T J)", min=0.0, max=1e6
    )
    min_views: int = param(
        2, "fewest distinct cameras a point needs (status FEW_VIEWS below)", min=2, max=64
    )
    min_parallax_deg: float = param(
        0.05,
        "rays closer than this to parallel (twice the largest angle from their mean direction) "
        "are flagged PARALLEL",
        min=0.0,
        max=90.0,
    )
    robust_sigma: float = param(
        5.0,
        "a view is an outlier when its leave-one-out residual exceeds this many sigma_px ...",
        min=1.0,
        max=1e3,
    )
    robust_gate_px: float = param(
        3.0, "... and this many pixels (allowance for calibration error)", min=0.0, max=1e4
    )


@dataclass(frozen=True)
class Triangulation:
    """Result of :func:`triangulate` for ``P`` points from ``M`` sightings.

    ``points`` (P, 3) world frame, m; ``covariance`` (P, 3, 3) m^2,
    ``sigma_px^2 (J^T J)^-1`` over the inlier views; ``rms`` (P,) px, the root
    mean square over inlier views of the reprojection error norm;
    ``residuals`` (M, 2) px, projected minus observed pixel of every sighting
    (rejected ones included); ``inlier`` (M,) whether the sighting was used;
    ``n_views`` (P,) number of inlier sightings; ``status`` (P,) one of
    :data:`OK`, :data:`FEW_VIEWS`, :data:`BEHIND`, :data:`PARALLEL`,
    :data:`DIVERGED`. Points that are not OK hold NaN in ``points``,
    ``covariance``, ``rms`` and their ``residuals``.
    """

    points: np.ndarray
    covariance: np.ndarray
    rms: np.ndarray
    residuals: np.ndarray
    inlier: np.ndarray
    n_views: np.ndarray
    status: np.ndarray

    @property
    def valid(self) -> np.ndarray:
        """(P,) bool, ``status == OK``."""
        return self.status == OK

    def __len__(self) -> int:
        return int(self.points.shape[0])

    def status_counts(self) -> dict[str, int]:
        """How many points ended in each status, by name (for diagnostics)."""
        counts = np.bincount(self.status, minlength=len(STATUS_NAMES))
        return {name: int(counts[i]) for i, name in enumerate(STATUS_NAMES)}


def triangulate(
    cameras: Sequence[Camera],
    point: np.ndarray,
    camera: np.ndarray,
    uv: np.ndarray,
    n_points: int | None = None,
    sigma_px: float = 1.0,
    robust: bool = True,
    params: TriangulationParams | None = None,
) -> Triangulation:
    """Triangulate ``P`` points from ``M`` sightings; see the module docstring.

    Args:
        cameras: the calibrated cameras; ``camera`` indexes into this list.
        point: (M,) int, which point each sighting belongs to (0..P-1).
        camera: (M,) int, which camera made each sighting.
        uv: (M, 2) raw (distorted) pixel coordinates.
        n_points: P; default ``point.max() + 1``. Points without sightings come
            back FEW_VIEWS.
        sigma_px: 1-sigma pixel noise of a sighting, scales the covariance and
            the outlier gate.
        robust: drop views with outlying residuals (needs 3 or more views).
        params: solver settings; defaults when None.

    Raises:
        TriangulationError: on mismatched shapes, indices out of range, non-finite
            pixels or a non-positive ``sigma_px``.
    """
    params = params or TriangulationParams()
    prob = _Problem(cameras, point, camera, uv, n_points, sigma_px)
    P = prob.n_points

    X = np.full((P, 3), np.nan)
    status = np.full(P, OK, dtype=np.int64)
    # Sightings whose pixel does not undistort (outside a fisheye's image circle)
    # carry no ray and cannot be used.
    inlier = np.all(np.isfinite(prob.ray), axis=1)
    status[prob.n_cameras(inlier) < params.min_views] = FEW_VIEWS
    status[(status == OK) & (prob.parallax_deg(inlier) < params.min_parallax_deg)] = PARALLEL

    todo = status == OK
    X, status = prob.solve(todo, inlier, X, status, params)

    if robust:
        thr = max(params.robust_sigma * prob.sigma_px, params.robust_gate_px)
        for _ in range(int(prob.views_per_point.max(initial=0))):
            counts = np.bincount(prob.point[inlier], minlength=P)
            candidates = (status == OK) & (counts >= 3)
            if not candidates.any():
                break
            drop = prob.worst_outlier(candidates, inlier, X, thr)
            if drop.size == 0:
                break
            inlier[drop] = False
            resolve = np.zeros(P, dtype=bool)
            resolve[prob.point[drop]] = True
            status[resolve & (prob.parallax_deg(inlier) < params.min_parallax_deg)] = PARALLEL
            resolve &= status == OK
            X, status = prob.solve(resolve, inlier, X, status, params)

    return prob.finish(X, status, inlier)


def triangulate_dlt(
    cameras: Sequence[Camera],
    point: np.ndarray,
    camera: np.ndarray,
    uv: np.ndarray,
    n_points: int | None = None,
) -> np.ndarray:
    """The linear initial value alone: normalised DLT on bearings (eqs. 8-10), (P, 3).

    No refinement and no checks beyond NaN for points with fewer than two usable
    sightings or a solution at infinity; exact on noise-free sightings.

    Raises:
        TriangulationError: on the same bad inputs as :func:`triangulate`.
    """
    prob = _Problem(cameras, point, camera, uv, n_points, 1.0)
    use = np.all(np.isfinite(prob.ray), axis=1)
    todo = prob.n_cameras(use) >= 2
    X = np.full((prob.n_points, 3), np.nan)
    pts = np.flatnonzero(todo)
    if pts.size:
        pos = np.full(prob.n_points, -1)
        pos[pts] = np.arange(pts.size)
        obs = np.flatnonzero(todo[prob.point] & use)
        X[pts] = prob.dlt(pts, obs, pos[prob.point[obs]])
    return X


# --------------------------------------------------------------------------- internals


def _segment_sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum the rows of ``values`` (L, ...) into ``n`` bins by ``index`` (L,)."""
    flat = values.reshape(values.shape[0], -1)
    out = np.empty((n, flat.shape[1]))
    for k in range(flat.shape[1]):  # over matrix entries, not points
        out[:, k] = np.bincount(index, weights=flat[:, k], minlength=n)
    return out.reshape((n,) + values.shape[1:])


def _solve_spd(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``H x = b`` for (K, 3, 3) matrices; NaN rows where H is unusable."""
    good = np.all(np.isfinite(H), axis=(1, 2)) & np.all(np.isfinite(b), axis=1)
    Hs = np.where(good[:, None, None], H, np.eye(3))
    bs = np.where(good[:, None], b, 0.0)
    try:
        x = np.linalg.solve(Hs, bs[..., None])[..., 0]
    except np.linalg.LinAlgError:
        # An exactly singular matrix somewhere in the batch; the pseudo-inverse
        # gives every other point its ordinary solution.
        x = (np.linalg.pinv(Hs) @ bs[..., None])[..., 0]
    x[~good] = np.nan
    return x


class _Problem:
    """The sightings of one :func:`triangulate` call with per-sighting geometry."""

    def __init__(
        self,
        cameras: Sequence[Camera],
        point: np.ndarray,
        camera: np.ndarray,
        uv: np.ndarray,
        n_points: int | None,
        sigma_px: float,
    ) -> None:
        self.cameras = list(cameras)
        if not self.cameras:
            raise TriangulationError("triangulate: cameras: empty camera list")
        point = np.asarray(point)
        camera = np.asarray(camera)
        uv = np.asarray(uv, dtype=np.float64)
        if point.ndim != 1:
            raise TriangulationError(f"triangulate: point: expected shape (M,), got {point.shape}")
        M = point.shape[0]
        if camera.shape != (M,):
            raise TriangulationError(
                f"triangulate: camera: expected shape ({M},) like point, got {camera.shape}"
            )
        if uv.shape != (M, 2):
            raise TriangulationError(f"triangulate: uv: expected shape ({M}, 2), got {uv.shape}")
        for name, arr in (("point", point), ("camera", camera)):
            if M and not np.issubdtype(arr.dtype, np.integer):
                raise TriangulationError(f"triangulate: {name}: expected integers, got {arr.dtype}")
        if M and (camera.min() < 0 or camera.max() >= len(self.cameras)):
            raise TriangulationError(
                f"triangulate: camera: index {int(camera.max() if camera.max() >= len(self.cameras) else camera.min())} "
                f"outside the {len(self.cameras)} cameras"
            )
        if M and point.min() < 0:
            raise TriangulationError(f"triangulate: point: negative index {int(point.min())}")
        P = int(point.max()) + 1 if (n_points is None and M) else int(n_points or 0)
        if M and point.max() >= P:
            raise TriangulationError(
                f"triangulate: point: index {int(point.max())} but n_points is {P}"
            )
        if not np.all(np.isfinite(uv)):
            raise TriangulationError(
                f"triangulate: uv: {int((~np.isfinite(uv)).any(axis=1).sum())} non-finite pixels"
            )
        if not (np.isfinite(sigma_px) and sigma_px > 0):
            raise TriangulationError(f"triangulate: sigma_px: must be positive, got {sigma_px}")

        self.point = point.astype(np.int64)
        self.camera = camera.astype(np.int64)
        self.uv = uv
        self.n_points = P
        self.n_obs = M
        self.sigma_px = float(sigma_px)
        self.R = np.stack([c.pose.rotation for c in self.cameras])
        self.C = np.stack([c.pose.position for c in self.cameras])
        self.centre = self.C[self.camera]
        self.pinhole = np.array([not c.intrinsics.is_fisheye for c in self.cameras])[self.camera]
        self.ray = np.empty((M, 3))
        for c in np.unique(self.camera):  # over cameras
            sel = np.flatnonzero(self.camera == c)
            self.ray[sel] = self.cameras[c].bearings(uv[sel]) @ self.R[c].T
        self.views_per_point = np.bincount(self.point, minlength=P)

    # ------------------------------------------------------------ per-point tests

    def n_cameras(self, use: np.ndarray) -> np.ndarray:
        """(P,) number of distinct cameras among the used sightings of each point."""
        n_cam = len(self.cameras)
        pairs = np.unique(self.point[use] * n_cam + self.camera[use])
        return np.bincount(pairs // n_cam, minlength=self.n_points)

    def parallax_deg(self, use: np.ndarray) -> np.ndarray:
        """(P,) twice the largest angle between a used ray and the rays' mean direction.

        For two views this is the angle between the rays; it is 0 for parallel rays.
        """
        idx = self.point[use]
        d = self.ray[use]
        mean = _segment_sum(idx, d, self.n_points)
        norm = np.linalg.norm(mean, axis=1)
        with np.errstate(invalid="ignore", divide="ignore"):
            mean /= norm[:, None]
        cos = np.einsum("ij,ij->i", d, mean[idx])
        worst = np.ones(self.n_points)
        np.minimum.at(worst, idx, cos)
        return 2.0 * np.degrees(np.arccos(np.clip(worst, -1.0, 1.0)))

    # ------------------------------------------------------------------ projection

    def project(self, obs: np.ndarray, X_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (L, 2) px and d uv / d X (L, 2, 3) of sightings ``obs`` at ``X_obs``."""
        r = np.empty((obs.size, 2))
        J = np.empty((obs.size, 2, 3))
        cam = self.camera[obs]
        for c in np.unique(cam):  # over cameras
            sel = np.flatnonzero(cam == c)
            R = self.R[c]
            uv_c, J_c = self.cameras[c].project_camera_jacobian((X_obs[sel] - self.C[c]) @ R)
            r[sel] = uv_c - self.uv[obs[sel]]
            J[sel] = J_c @ R.T
        return r, J

    # ------------------------------------------------------------------- solving

    def dlt(self, pts: np.ndarray, obs: np.ndarray, local: np.ndarray) -> np.ndarray:
        """Normalised DLT (Yang et al. 2016, eqs. 8-10, on bearings) of points ``pts``.

        ``obs`` are their usable sightings and ``local`` the position of each
        sighting's point in ``pts``. Returns (K, 3), NaN for points at infinity.
        """
        K = pts.size
        C = self.centre[obs]
        d = self.ray[obs]
        n = np.bincount(local, minlength=K).astype(np.float64)
        # Hartley normalisation: centroid of the point's cameras at the origin and
        # their RMS distance from it 1, so that A^T A is well conditioned.
        cbar = _segment_sum(local, C, K) / n[:, None]
        Cc = C - cbar[local]
        s = np.sqrt(np.bincount(local, np.einsum("ij,ij->i", Cc, Cc), minlength=K) / n)
        s = np.where(s > 0, s, 1.0)
        Cn = Cc / s[local, None]
        # Rows u^T [I | -C] for the two unit vectors u orthogonal to d: their
        # outer products sum to the projector I - d d^T, so the view's block of
        # A^T A is [I, -C]^T (I - d d^T) [I, -C].
        Pp = np.eye(3) - d[:, :, None] * d[:, None, :]
        PC = np.einsum("nij,nj->ni", Pp, Cn)
        blocks = np.empty((obs.size, 4, 4))
        blocks[:, :3, :3] = Pp
        blocks[:, :3, 3] = -PC
        blocks[:, 3, :3] = -PC
        blocks[:, 3, 3] = np.einsum("ij,ij->i", Cn, PC)
        AtA = _segment_sum(local, blocks, K)
        _, vec = np.linalg.eigh(AtA)
        v = vec[:, :, 0]  # eq. 10: the unit X minimising ||A X||
        with np.errstate(invalid="ignore", divide="ignore"):
            w = np.where(
                np.abs(v[:, 3]) > 1e-15 * np.linalg.norm(v[:, :3], axis=1), v[:, 3], np.nan
            )
            return cbar + s[:, None] * v[:, :3] / w[:, None]

    def solve(
        self,
        todo: np.ndarray,
        inlier: np.ndarray,
        X: np.ndarray,
        status: np.ndarray,
        params: TriangulationParams,
    ) -> tuple[np.ndarray, np.ndarray]:
        """DLT then LM for the points in mask ``todo``; updates ``X`` and ``status``."""
        pts = np.flatnonzero(todo)
        if pts.size == 0:
            return X, status
        K = pts.size
        pos = np.full(self.n_points, -1)
        pos[pts] = np.arange(K)
        obs = np.flatnonzero(todo[self.point] & inlier)
        local = pos[self.point[obs]]

        X0 = self.dlt(pts, obs, local)
        at_infinity = ~np.all(np.isfinite(X0), axis=1)
        behind = self._behind(obs, local, X0, K)
        start = ~at_infinity & ~behind
        Xs, converged = self._levenberg_marquardt(obs, local, X0, start, params)

        status[pts[at_infinity]] = PARALLEL
        status[pts[behind & ~at_infinity]] = BEHIND
        status[pts[start & ~converged]] = DIVERGED
        X[pts] = np.where((start & converged)[:, None], Xs, np.nan)
        return X, status

    def _behind(self, obs: np.ndarray, local: np.ndarray, X: np.ndarray, K: int) -> np.ndarray:
        """(K,) whether a point lies behind a pinhole camera or against an observed ray."""
        with np.errstate(invalid="ignore"):
            v = X[local] - self.centre[obs]
            along = np.einsum("ij,ij->i", v, self.ray[obs]) > 0
            depth = np.einsum("ij,ij->i", v, self.R[self.camera[obs], :, 2]) > 0
            bad = ~along | (self.pinhole[obs] & ~depth)
        return np.bincount(local[bad], minlength=K) > 0

    def _levenberg_marquardt(
        self,
        obs: np.ndarray,
        local: np.ndarray,
        X0: np.ndarray,
        start: np.ndarray,
        params: TriangulationParams,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Batched LM on the reprojection error (fisheye paper eq. 3) from ``X0``.

        Only points with ``start`` are solved. Returns the refined points and
        whether each converged (step below ``step_tolerance`` times its range).
        """
        K = X0.shape[0]
        X = X0.copy()
        keep = start[local]
        obs, local = obs[keep], local[keep]
        converged = np.zeros(K, dtype=bool)
        loose = np.zeros(K, dtype=bool)
        rng = np.bincount(
            local, np.linalg.norm(X[local] - self.centre[obs], axis=1), minlength=K
        ) / np.maximum(np.bincount(local, minlength=K), 1)
        lam = np.full(K, params.initial_damping)
        active = np.flatnonzero(start)

        r, J = self.project(obs, X[local])
        cost = np.bincount(local, np.einsum("ij,ij->i", r, r), minlength=K)
        cost[~np.isfinite(cost)] = np.inf
        for _ in range(params.max_iterations):
            if active.size == 0:
                break
            JtJ = np.einsum("nki,nkj->nij", J, J)
            Jtr = np.einsum("nki,nk->ni", J, r)
            H = _segment_sum(local, JtJ, K)[active]
            g = _segment_sum(local, Jtr, K)[active]
            diag = np.einsum("kii->ki", H)
            Hd = H + (lam[active, None] * diag)[:, :, None] * np.eye(3)
            delta = np.zeros((K, 3))
            delta[active] = _solve_spd(Hd, -g)
            r_new, J_new = self.project(obs, X[local] + delta[local])
            cost_new = np.bincount(local, np.einsum("ij,ij->i", r_new, r_new), minlength=K)
            # A NaN cost (a step behind a pinhole camera) is never accepted.
            accept = np.zeros(K, dtype=bool)
            accept[active] = cost_new[active] <= cost[active]
            X[accept] += delta[accept]
            cost[accept] = cost_new[accept]
            take = accept[local]
            r[take] = r_new[take]
            J[take] = J_new[take]
            lam[active] = np.where(
                accept[active],
                np.maximum(lam[active] * 0.1, _LAMBDA_MIN),
                np.minimum(lam[active] * 10.0, _LAMBDA_MAX),
            )
            step = np.linalg.norm(delta[active], axis=1)
            done = step <= params.step_tolerance * rng[active]
            loose[active] = step <= _LOOSE_STEP * rng[active]
            converged[active[done]] = True
            active = active[~done]
            still = ~converged[local]
            obs, local, r, J = obs[still], local[still], r[still], J[still]
        converged |= loose & start
        converged &= np.all(np.isfinite(X), axis=1)
        return X, converged

    # ----------------------------------------------------------------- robustness

    def worst_outlier(
        self, candidates: np.ndarray, inlier: np.ndarray, X: np.ndarray, thr_px: float
    ) -> np.ndarray:
        """Sightings to drop: per candidate point, the view with the largest leave-one-out
        residual if that exceeds ``thr_px``.

        The leave-one-out residual of view i is ``(I - J_i H^-1 J_i^T)^-1 r_i``: to
        first order the residual view i would have against the point solved
        without it, so a false view cannot hide by dragging the point towards it.
        Its squared Mahalanobis norm ``r_i^T (I - J_i H^-1 J_i^T)^-1 r_i`` is
        sigma_px^2 times a chi-square with 2 degrees of freedom for a good view.
        """
        obs = np.flatnonzero(candidates[self.point] & inlier)
        if obs.size == 0:
            return obs
        pt = self.point[obs]
        r, J = self.project(obs, X[pt])
        H = _segment_sum(pt, np.einsum("nki,nkj->nij", J, J), self.n_points)
        Hinv = np.full_like(H, np.nan)
        sel = np.flatnonzero(candidates)
        Hinv[sel] = np.linalg.pinv(H[sel], hermitian=True)
        lev = J @ Hinv[pt] @ J.transpose(0, 2, 1)  # (L, 2, 2) hat-matrix block
        a = 1.0 - lev[:, 0, 0]
        b = -lev[:, 0, 1]
        c = -lev[:, 1, 0]
        dd = 1.0 - lev[:, 1, 1]
        det = a * dd - b * c
        with np.errstate(invalid="ignore", divide="ignore"):
            # r^T (I - lev)^-1 r with the 2x2 inverse written out
            stat = (
                r[:, 0] * (dd * r[:, 0] - b * r[:, 1]) + r[:, 1] * (-c * r[:, 0] + a * r[:, 1])
            ) / det
        # A view the point cannot be solved without (det ~ 0) cannot be tested.
        stat = np.where((det > 1e-9) & np.isfinite(stat), stat, 0.0)
        order = np.lexsort((-stat, pt))
        first = np.ones(order.size, dtype=bool)
        first[1:] = pt[order[1:]] != pt[order[:-1]]
        worst = order[first]
        return obs[worst[stat[worst] > thr_px * thr_px]]

    # -------------------------------------------------------------------- output

    def finish(self, X: np.ndarray, status: np.ndarray, inlier: np.ndarray) -> Triangulation:
        """Final checks (cheirality, parallax) and the result arrays."""
        P, M = self.n_points, self.n_obs
        valid_obs = np.all(np.isfinite(X[self.point]), axis=1)
        obs_all = np.flatnonzero(valid_obs)
        residuals = np.full((M, 2), np.nan)
        J = np.full((M, 2, 3), np.nan)
        if obs_all.size:
            residuals[obs_all], J[obs_all] = self.project(obs_all, X[self.point[obs_all]])

        use = inlier & valid_obs
        obs = np.flatnonzero(use)
        behind = self._behind(obs, self.point[obs], X, P)
        status[(status == OK) & behind] = BEHIND

        n_views = np.bincount(self.point[inlier], minlength=P)
        H = _segment_sum(self.point[obs], np.einsum("nki,nkj->nij", J[obs], J[obs]), P)
        sq = np.bincount(
            self.point[obs], np.einsum("ij,ij->i", residuals[obs], residuals[obs]), minlength=P
        )
        ok = status == OK
        cov = np.full((P, 3, 3), np.nan)
        if ok.any():
            Hok = H[ok]
            good = np.all(np.isfinite(Hok), axis=(1, 2)) & (np.linalg.det(Hok) > 0)
            inv = np.full_like(Hok, np.nan)
            if good.any():
                inv[good] = np.linalg.inv(Hok[good])
            cov[ok] = self.sigma_px**2 * inv
            bad = np.flatnonzero(ok)[~good]
            status[bad] = PARALLEL
            cov[bad] = np.nan
            ok = status == OK
        with np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(sq / np.maximum(n_views, 1))
        points = np.where(ok[:, None], X, np.nan)
        rms = np.where(ok, rms, np.nan)
        residuals[~ok[self.point]] = np.nan
        return Triangulation(
            points=points,
            covariance=cov,
            rms=rms,
            residuals=residuals,
            inlier=inlier.copy(),
            n_views=n_views,
            status=status,
        )
