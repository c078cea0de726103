"""N-view triangulation: normalised DLT, then Levenberg–Marquardt batched over points.

Input is a flat list of sightings (``point[i]`` seen by ``camera[i]`` at raw pixel
``uv[i]``), so one call solves many points with 2..16 views each. Every step is
vectorised over all points at once; the only Python loops run over cameras (to
call each camera model once) and over LM iterations / robust rounds. A frame
set's few points cost the number of NumPy calls rather than their size, so the
small-batch paths keep that number low: on a rig of distortion-free pinhole
cameras the LM projects through a projector whose per-sighting constants
(``K R^T``) are gathered once per solve (camera.PinholeProjector).

1. Initial value: the DLT of Yang et al. 2016 (NIR landing paper, eqs. 8-10),
   written on unit bearings instead of pixels so that distorted and fisheye
   cameras (rays beyond 90 degrees off axis included) are undistorted first.
   Each view contributes the rows of ``d x ([I | -C] X) = 0`` (the bearing ``d``
   in the world frame, ``C`` the optical centre), the homogeneous system is
   Hartley-normalised (camera centres moved to their centroid and scaled to
   unit RMS spread) and ``min ||A X|| s.t. ||X|| = 1`` (eq. 10), the smallest
   eigenvector of ``A^T A``, is found from its secular equation with two
   batched 3x3 solves.
2. Refinement: Levenberg–Marquardt on the pixel reprojection error of the
   fisheye paper (eq. 3), with per-point 3x3 normal equations, per-point
   Marquardt damping and per-point convergence (converged points leave the
   batch).
3. Robustness: points whose residuals are too large for their noise (and
   points whose solve failed) are solved again without each of their views in
   turn; the view whose removal leaves the others agreeing best is dropped if
   its residual against them exceeds ``max(robust_sigma * sigma_px,
   robust_gate_px)`` (one per point per round, only while 3 or more views
   remain), so one false sighting does not drag the point.
4. Checks: fewer than ``min_views`` cameras, rays within ``min_parallax_deg`` of
   each other, a solution behind a camera (no projection: negative depth for
   pinhole models; or opposite to an observed ray, for any model) and
   non-convergence give a status code and NaN instead of numbers.

The covariance is the Gauss–Newton one, ``sigma_px^2 (J^T J)^-1`` at the solution
over the inlier views. Wherever the range uncertainty is a few per cent of the
range or less, the solution's error reaches the Cramér–Rao bound and this
covariance describes it (benchmarks/triangulation_accuracy.py measures both).
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import scipy.sparse

try:
    # numpy.linalg's own batched LAPACK kernels, what np.linalg.solve and inv call
    # (numpy 1.26 and 2.x alike); see _lapack_solve.
    from numpy.linalg import _umath_linalg as _LAPACK
except ImportError:  # (a numpy that moved them: the public wrappers instead)
    _LAPACK = None
if not (hasattr(_LAPACK, "solve1") and hasattr(_LAPACK, "inv")):
    _LAPACK = None  # (or renamed them)

from .camera import CameraBank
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
# A point has not diverged if its last LM step moved its projections by less than
# this (px) even when it has not met the (much tighter) step tolerance by
# max_iterations: it is then within a hundredth of a pixel of the optimum.
_LOOSE_STEP_PX = 1e-2


class TriangulationError(UserError, ValueError):
    """Unusable triangulation input; the message names the argument."""


@dataclass(frozen=True)
class TriangulationParams:
    """Settings of :func:`triangulate` (ROS parameters under ``triangulation.``)."""

    max_iterations: int = param(
        20, "Levenberg-Marquardt iterations at most per solve", min=1, max=500
    )
    step_tolerance_px: float = param(
        1e-4,
        "LM stops for a point when its next step would move its projections by less than "
        "this, sqrt(dX^T J^T J dX) in px",
        min=1e-12,
        max=1.0,
    )
    initial_damping: float = param(
        1e-6, "initial Marquardt damping, relative to diag(J^T J)", min=0.0, max=1e6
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
    # carry no ray and cannot be used; nor, on any lens, can a pixel so far off the
    # image that its ray overflows (CameraBank.rays: NaN).
    inlier = np.all(np.isfinite(prob.ray), axis=1)
    use = slice(None) if inlier.all() else inlier  # (a view instead of a masked copy)
    status[prob.n_cameras(use) < params.min_views] = FEW_VIEWS
    status[(status == OK) & prob.parallel(use, params.min_parallax_deg)] = PARALLEL

    todo = status == OK
    X, status = prob.solve(todo, inlier, X, status, params)

    if robust:
        thr = max(params.robust_sigma * prob.sigma_px, params.robust_gate_px)
        for _ in range(int(prob.views_per_point.max(initial=0))):
            # The points false_views would test are among these; none, the usual
            # frame set, ends the search before its bookkeeping.
            with np.errstate(invalid="ignore"):
                suspect = (status == OK) & (prob.cost > thr * thr)
            by_status = np.bincount(status, minlength=len(STATUS_NAMES))
            if not (suspect.any() or by_status[BEHIND] or by_status[DIVERGED]):
                break
            counts = np.bincount(prob.point[inlier], minlength=P)
            enough = counts >= 3
            candidates = (status == OK) & enough
            failed = ((status == BEHIND) | (status == DIVERGED)) & enough
            if not (candidates.any() or failed.any()):
                break
            drop = prob.false_views(candidates, failed, inlier, thr, params)
            if drop.size == 0:
                break
            inlier[drop] = False
            resolve = np.zeros(P, dtype=bool)
            resolve[prob.point[drop]] = True
            status[resolve] = OK
            status[resolve & prob.parallel(inlier, params.min_parallax_deg)] = PARALLEL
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
    robust view rejection as :func:`triangulate`, without its
    per-camera projection calls: for rigs whose frame rate leaves no time for
    Levenberg-Marquardt. Residuals are on the tangent plane of each observed
    ray, in pixels along the camera's x and y axes.

    Raises:
        TriangulationError: on the same bad inputs as :func:`triangulate`.
    """
    p = params or TriangulationParams()
    cameras, point, camera, uv, P = _checked(cameras, point, camera, uv, n_points, sigma_px)
    point = point.astype(np.int64, copy=False)
    camera = camera.astype(np.int64, copy=False)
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
        # (A point whose last solve failed has NaN ranges, so NaN weights: zero
        # weights instead leave its sums zero and its solve failed, without a NaN
        # determinant's RuntimeWarning.)
        w = np.where(inlier & (w < np.inf), w, 0.0)
        Mi = np.eye(3)[None] - d[:, :, None] * d[:, None, :]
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
    # A singular last solve (views left only from one optical centre, their weights
    # huge at the ranges near zero it gave) has no point: not converged, not OK.
    status[(status == OK) & ~np.isfinite(X).all(axis=1)] = DIVERGED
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


# --------------------------------------------------------------------------- internals


_SPARSE_SUM_ROWS = 2048  # above this many sightings the sparse product wins
# Above this many sightings, per-camera model calls on slices beat CameraBank's
# per-row gathers (a frame set has tens; an offline log tens of thousands).
_PER_CAMERA_ROWS = 2048
# Up to this many points per batch, the 3x3 solves, inverses and quadratic forms go
# to LAPACK / einsum: one call each, against the ~40 elementwise calls of the closed
# forms, which only win once their per-call cost is spread over hundreds of points.
_SMALL_BATCH = 64


def _segment_sum(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum the rows of ``values`` (L, ...) into ``n`` bins by ``index`` (L,).

    One ``np.bincount`` over all columns at once (bin ``n * column + index``):
    no Python loop over points or columns, no sparse-matrix construction (which
    cost more than the sums at a frame set's few dozen sightings), and the same
    sums in the same order as the indicator-matrix product it replaces.
    """
    L = index.shape[0]
    tail = values.shape[1:]
    k = math.prod(tail)
    if L == 0:
        return np.zeros((n,) + tail)
    if L > _SPARSE_SUM_ROWS:
        # Large batches (offline triangulation of whole logs): one sparse indicator
        # product is 3-10x faster than the bincount once building it is amortised.
        S = scipy.sparse.csc_matrix((np.ones(L), index, np.arange(L + 1)), shape=(n, L))
        return np.asarray(S @ values.reshape(L, k)).reshape((n,) + tail)
    # (k, L) layout: the callers' column arrays are usually that already (a transposed view).
    cols = values.reshape(L, k).T
    out = np.bincount(_bins(index, n, k), cols.reshape(-1), minlength=n * k)
    return out.reshape(k, n).T.reshape((n,) + tail)


_EYE3 = np.eye(3)
_EYE3.setflags(write=False)
_UPPER = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))
# The same pairs as index arrays (rows i and j of each product), where on the
# diagonal among the six, and which of the six fills each entry of a 3x3 matrix:
# whole blocks of rows in one call each instead of one call per entry.
_UI = np.array([i for i, _ in _UPPER])
_UJ = np.array([j for _, j in _UPPER])
_UEYE = np.array([[1.0 if i == j else 0.0] for i, j in _UPPER])  # the identity's six, a column
_SYM = np.array([0, 1, 2, 1, 3, 4, 2, 4, 5])


def _normal_equations(
    local: np.ndarray, J: np.ndarray, r: np.ndarray | None, n: int, bins: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Per-point ``J^T J`` (n, 3, 3) and ``J^T r`` (n, 3) summed over sightings.

    Only the six distinct entries of the symmetric matrix are formed and summed
    (elementwise products; batched small matmuls are much slower in NumPy).
    ``bins``: :func:`_bins` of ``local`` for the nine sums with ``r`` (six
    without), when the caller reuses them over iterations.
    """
    # Work on (2, 3, L) and (2, L) copies: products of strided columns of the
    # (L, 2, 3) layout are several times slower than of contiguous rows.
    Jt = np.ascontiguousarray(J.transpose(1, 2, 0))
    a, b = Jt[0], Jt[1]
    L = J.shape[0]
    cols = np.empty((6 if r is None else 9, L))
    if L <= _PER_CAMERA_ROWS:
        # Few sightings: both pixel rows' six products in one call on gathered rows,
        # then their sum (the same a a + b b as below).
        np.add.reduce(Jt[:, _UI] * Jt[:, _UJ], axis=0, out=cols[:6])
        if r is not None:
            np.add.reduce(Jt * r.T[:, None, :], axis=0, out=cols[6:])
    else:
        # Many: row by row, without the gathers' copies.
        for m, (i, j) in enumerate(_UPPER):
            np.multiply(a[i], a[j], out=cols[m])
            cols[m] += b[i] * b[j]
        if r is not None:
            rt = np.ascontiguousarray(r.T)
            np.multiply(a, rt[0], out=cols[6:])
            cols[6:] += b * rt[1]
    if bins is None:
        u = _segment_sum(local, cols.T, n)
    else:
        u = np.bincount(bins, cols.reshape(-1), minlength=cols.size // L * n).reshape(-1, n).T
    H = _symmetric(u, n)
    g = u[:, 6:9] if r is not None else None
    return H, g


# Row pairs of _normal_equations_joint's nine products: the six of J^T J, then J^T r.
_UI9 = np.array([i for i, _ in _UPPER] + [0, 1, 2])
_UJ9 = np.array([j for _, j in _UPPER] + [3, 3, 3])


def _normal_equations_joint(
    Jr: np.ndarray, n: int, bins: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """:func:`_normal_equations` of a (2, 4, L) Jacobian-and-residual array (see
    ``_Problem.projector``) with its nine-column ``bins``: the same products and
    sums, all nine per sighting in one product and one reduce."""
    cols = np.add.reduce(Jr.take(_UI9, axis=1) * Jr.take(_UJ9, axis=1), axis=0)
    u = np.bincount(bins, cols.reshape(-1), minlength=9 * n).reshape(9, n).T
    return _symmetric(u, n), u[:, 6:9]


def _sq_residuals(Jr: np.ndarray) -> np.ndarray:
    """(L,) squared residual norms of a (2, 4, L) Jacobian-and-residual array."""
    r = Jr[:, 3]
    return np.einsum("il,il->l", r, r)


def _symmetric(u: np.ndarray, n: int) -> np.ndarray:
    """(n, 3, 3) symmetric matrices, C order, from the six upper entries in the first
    columns of ``u`` (n, k), in :data:`_UPPER` order."""
    if n <= _SMALL_BATCH:
        # One gather (C order, as the stores below make it: einsum's sums depend on it;
        # take's result is C-contiguous).
        return u.take(_SYM, axis=1).reshape(n, 3, 3)
    # Many matrices: per-entry stores are faster than the gather and copy.
    H = np.empty((n, 3, 3))
    for m, (i, j) in enumerate(_UPPER):
        H[:, i, j] = u[:, m]
        H[:, j, i] = u[:, m]
    return H


def _bins(index: np.ndarray, n: int, k: int) -> np.ndarray:
    """Bins of :func:`_segment_sum`'s bincount for ``k`` columns of rows ``index`` into ``n``."""
    return (index[None, :] + n * np.arange(k)[:, None]).reshape(-1)


def _rowdot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot products of two (L, k) arrays."""
    return np.einsum("ij,ij->i", a, b)


def _quadratic(x: np.ndarray, H: np.ndarray) -> np.ndarray:
    """Batched ``x^T H x`` for (K, 3) and (K, 3, 3), written out (faster than einsum
    for large batches; einsum's single call is faster for a frame set's few points)."""
    if x.shape[0] <= _SMALL_BATCH:
        return np.einsum("ki,kij,kj->k", x, H, x)
    Hx = H[:, :, 0] * x[:, 0, None] + H[:, :, 1] * x[:, 1, None] + H[:, :, 2] * x[:, 2, None]
    return _rowdot(Hx, x)


def _lapack_solve(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.linalg.solve(H, b[..., None])[..., 0]`` for float64 (K, 3, 3) and (K, 3).

    The same LAPACK kernel with the same results, called directly: the public
    wrapper's type checks and error-callback setup cost several times the solves
    of a frame set's few 3x3 systems. Raises np.linalg.LinAlgError on an exactly
    singular system, as the wrapper does (the kernel flags it as an invalid value).
    """
    if _LAPACK is None:
        return np.linalg.solve(H, b[..., None])[..., 0]
    try:
        with np.errstate(invalid="raise"):
            return _LAPACK.solve1(H, b)
    except FloatingPointError:
        raise np.linalg.LinAlgError("Singular matrix") from None


def _lapack_inv(H: np.ndarray) -> np.ndarray:
    """``np.linalg.inv(H)`` for float64 (K, 3, 3), as :func:`_lapack_solve` calls it."""
    if _LAPACK is None:
        return np.linalg.inv(H)
    try:
        with np.errstate(invalid="raise"):
            return _LAPACK.inv(H)
    except FloatingPointError:
        raise np.linalg.LinAlgError("Singular matrix") from None


def _solve_spd(H: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Batched ``H x = b`` for symmetric positive (semi)definite (K, 3, 3) matrices.

    Well-conditioned systems (determinant above 1e-10 of the product of the
    diagonal) are solved in closed form by the adjugate, elementwise over the
    batch and several times faster than LAPACK on 3x3 stacks; the rest go to
    ``np.linalg.solve``, with the pseudo-inverse if one of them is exactly
    singular. Batches of at most ``_SMALL_BATCH`` systems all go to
    ``np.linalg.solve`` (LU with partial pivoting, at least as accurate as the
    adjugate), which there costs less than the closed form's elementwise calls.
    Non-finite systems give NaN rows (from LAPACK: rows with a NaN; the callers
    test whole rows).
    """
    if H.shape[0] <= _SMALL_BATCH:
        try:
            return _lapack_solve(H, b)
        except np.linalg.LinAlgError:
            pass  # an exactly singular system: the general path below handles it
    inv, det = _adjugate_3x3(H)
    with np.errstate(invalid="ignore"):
        easy = det > 1e-10 * np.abs(H[:, 0, 0] * H[:, 1, 1] * H[:, 2, 2])
    x = inv[:, :, 0] * b[:, 0, None] + inv[:, :, 1] * b[:, 1, None] + inv[:, :, 2] * b[:, 2, None]
    with np.errstate(invalid="ignore", divide="ignore"):
        x /= det[:, None]
    hard = np.flatnonzero(~easy)
    if hard.size:
        Hh, bh = H[hard], b[hard]
        try:
            x[hard] = np.linalg.solve(Hh, bh[..., None])[..., 0]
        except np.linalg.LinAlgError:
            good = np.all(np.isfinite(Hh), axis=(1, 2)) & np.all(np.isfinite(bh), axis=1)
            Hs = np.where(good[:, None, None], Hh, np.eye(3))
            xh = (np.linalg.pinv(Hs) @ np.where(good[:, None], bh, 0.0)[..., None])[..., 0]
            xh[~good] = np.nan
            x[hard] = xh
    return x


def _adjugate_3x3(H: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Adjugate (K, 3, 3) and determinant (K,) of symmetric 3x3 matrices, elementwise."""
    a, b, c = H[:, 0, 0], H[:, 0, 1], H[:, 0, 2]
    d, e, f = H[:, 1, 1], H[:, 1, 2], H[:, 2, 2]
    A = d * f - e * e
    B = c * e - b * f
    C = b * e - c * d
    adj = np.empty_like(H)
    adj[:, 0, 0] = A
    adj[:, 0, 1] = adj[:, 1, 0] = B
    adj[:, 0, 2] = adj[:, 2, 0] = C
    adj[:, 1, 1] = a * f - c * c
    adj[:, 1, 2] = adj[:, 2, 1] = b * c - a * e
    adj[:, 2, 2] = a * d - b * b
    return adj, a * A + b * B + c * C


def _inverse_3x3(H: np.ndarray) -> np.ndarray:
    """Batched inverse of symmetric (K, 3, 3) matrices by the adjugate; NaN where singular.

    Written out elementwise: an order of magnitude faster than ``np.linalg.inv`` on
    stacks of 3x3 matrices, and accurate to ``cond(H) * eps`` like it. Up to
    ``_SMALL_BATCH`` matrices, ``np.linalg.inv`` itself is the cheaper call.
    """
    if H.shape[0] <= _SMALL_BATCH:
        try:
            return _lapack_inv(H)
        except np.linalg.LinAlgError:
            pass  # an exactly singular matrix: NaN for it from the adjugate below
    adj, det = _adjugate_3x3(H)
    with np.errstate(invalid="ignore", divide="ignore"):
        return adj * np.where(det != 0, 1.0 / det, np.nan)[:, None, None]


_HARTLEY: dict[int, tuple[CameraBank, np.ndarray, float, np.ndarray]] = {}


def _hartley(bank: CameraBank) -> tuple[np.ndarray, float, np.ndarray]:
    """The DLT's normalisation of a rig: centroid, RMS spread, normalised centres (3, n).

    Depends on the cameras only, so it is kept per camera bank (which are cached).
    """
    hit = _HARTLEY.get(id(bank))
    if hit is None or hit[0] is not bank:
        c_bar = bank.C.mean(axis=0)
        spread = np.sqrt(np.mean(np.sum((bank.C - c_bar) ** 2, axis=1)))
        c_scale = float(spread) if spread > 0 else 1.0
        centre_n = np.ascontiguousarray(((bank.C - c_bar) / c_scale).T)
        if len(_HARTLEY) >= 16:
            _HARTLEY.pop(next(iter(_HARTLEY)))
        hit = _HARTLEY[id(bank)] = (bank, c_bar, c_scale, centre_n)
    return hit[1], hit[2], hit[3]


def _checked(
    cameras: Sequence[Camera],
    point: np.ndarray,
    camera: np.ndarray,
    uv: np.ndarray,
    n_points: int | None,
    sigma_px: float,
) -> tuple[list[Camera], np.ndarray, np.ndarray, np.ndarray, int]:
    """The sightings as arrays, checked: ``(cameras, point, camera, uv, P)``.

    Raises TriangulationError on the bad inputs :func:`triangulate` names.
    """
    cameras = list(cameras)
    if not cameras:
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
        if M and arr.dtype.kind not in "iu":  # np.issubdtype(integer), without its cost
            raise TriangulationError(f"triangulate: {name}: expected integers, got {arr.dtype}")
    # (Each extreme computed once: these reductions are a good part of a small call.)
    cmin, cmax = (int(camera.min()), int(camera.max())) if M else (0, 0)
    if cmin < 0 or cmax >= len(cameras):
        raise TriangulationError(
            f"triangulate: camera: index {cmax if cmax >= len(cameras) else cmin} "
            f"outside the {len(cameras)} cameras"
        )
    pmin, pmax = (int(point.min()), int(point.max())) if M else (0, -1)
    if pmin < 0:
        raise TriangulationError(f"triangulate: point: negative index {pmin}")
    P = pmax + 1 if n_points is None else int(n_points)
    if pmax >= P:
        raise TriangulationError(f"triangulate: point: index {pmax} but n_points is {P}")
    if not np.isfinite(uv).all():
        raise TriangulationError(
            f"triangulate: uv: {int((~np.isfinite(uv)).any(axis=1).sum())} non-finite pixels"
        )
    if not (math.isfinite(sigma_px) and sigma_px > 0):
        raise TriangulationError(f"triangulate: sigma_px: must be positive, got {sigma_px}")
    return cameras, point, camera, uv, P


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
        self.cameras, point, camera, uv, P = _checked(
            cameras, point, camera, uv, n_points, sigma_px
        )
        M = point.shape[0]
        # (Not copied when already int64: the problem only reads them.)
        self.point = point.astype(np.int64, copy=False)
        self.camera = camera.astype(np.int64, copy=False)
        self.uv = uv
        self.n_points = P
        self.n_obs = M
        self.sigma_px = float(sigma_px)
        # One batched camera model for all sightings (camera.CameraBank): the per-camera
        # calls cost more in overhead than in arithmetic at a few dozen sightings.
        self.bank = CameraBank.of(self.cameras)
        self.R = self.bank.R
        self.C = self.bank.C
        self.centre = self.C.take(self.camera, axis=0)
        # Hartley normalisation for the DLT: the cameras' centroid at the origin and
        # their RMS distance from it 1, so that A^T A is well conditioned. (The
        # inhomogeneous part of the solution does not depend on it; eq. 10's
        # unit-norm constraint does, mildly.)
        self.c_bar, self.c_scale, self.centre_n = _hartley(self.bank)
        # Sum bins of every sighting for ten columns (the DLT's; their first columns
        # serve the parallax and LM sums), kept for frame-set sizes where the first
        # solve takes every sighting in order.
        self.bins = None
        if M > _PER_CAMERA_ROWS:
            # Sightings in camera order: every subset taken from it in order keeps each
            # camera's rows together, as the per-camera slices need.
            self.by_camera = np.argsort(self.camera, kind="stable")
            # Large batches: per-camera slices beat the bank's per-row gathers.
            self.ray = np.empty((M, 3))
            bounds = np.searchsorted(self.camera[self.by_camera], np.arange(len(self.cameras) + 1))
            for c in range(len(self.cameras)):  # over cameras
                sel = self.by_camera[bounds[c] : bounds[c + 1]]
                if sel.size:
                    self.ray[sel] = self.cameras[c].bearings(uv[sel]) @ self.R[c].T
        else:
            # The bank's per-row model takes the sightings in any order: they keep theirs.
            self.by_camera = np.arange(M)
            self.ray = self.bank.rays(self.camera, uv)
            if M and P <= _SMALL_BATCH:
                self.bins = _bins(self.point, P, 10)
        self.views_per_point = np.bincount(self.point, minlength=P)
        # Residuals at the current solution, where ``fresh``.
        self.res = np.full((M, 2), np.nan)
        self.fresh = np.zeros(M, dtype=bool)
        # Per-point J^T J over the inlier views at the current solution, where
        # ``h_fresh``: the last LM iteration's, reused for the covariance.
        self.H = np.full((P, 3, 3), np.nan)
        self.h_fresh = np.zeros(P, dtype=bool)
        # Sum of squared inlier residuals (px^2) at the current solution.
        self.cost = np.full(P, np.nan)

    def select(self, mask: np.ndarray) -> np.ndarray:
        """Indices of the sightings in ``mask`` (M,), in camera order (large batches) or
        in their own."""
        return self.by_camera[mask[self.by_camera]]

    # ------------------------------------------------------------ per-point tests

    def n_cameras(self, use: np.ndarray | slice) -> np.ndarray:
        """(P,) number of distinct cameras among the used sightings (mask or slice) of each point."""
        n_cam = len(self.cameras)
        seen = np.bincount(
            self.point[use] * n_cam + self.camera[use], minlength=self.n_points * n_cam
        )
        return (seen.reshape(self.n_points, n_cam) > 0).sum(axis=1)

    def parallel(self, use: np.ndarray | slice, min_deg: float) -> np.ndarray:
        """(P,) whether a point's parallax is below ``min_deg``: twice the largest angle
        between a used ray (mask or slice) and the rays' mean direction.

        For two views this is the angle between the rays; it is 0 for parallel rays.
        Tested on the cosines (the smallest against ``cos(min_deg / 2)``, the same test
        to rounding) without the angles themselves.
        """
        idx = self.point[use]
        d = self.ray[use]
        P = self.n_points
        if self.bins is not None and isinstance(use, slice):  # every sighting: the same sums
            mean = np.bincount(self.bins[: 3 * d.shape[0]], d.T.reshape(-1), minlength=3 * P)
            mean = mean.reshape(3, P).T
        else:
            mean = _segment_sum(idx, d, P)
        norm = np.sqrt(np.add.reduce(mean * mean, axis=1))  # np.linalg.norm's sum, sans wrapper
        # (A zero mean, no sightings or exactly opposite rays, is the only 0 / 0.)
        with (
            contextlib.nullcontext()
            if norm.all()
            else np.errstate(invalid="ignore", divide="ignore")
        ):
            mean /= norm[:, None]
        cos = np.einsum("ij,ij->i", d, mean.take(idx, axis=0))
        worst = np.ones(self.n_points)
        np.minimum.at(worst, idx, cos)
        return worst > math.cos(math.radians(min_deg) / 2.0)

    # ------------------------------------------------------------------ projection

    def projector(self, obs: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
        """``X_obs -> (2, 4, L)`` residuals and Jacobians of sightings ``obs`` (in camera
        order) in one component-major array: ``[a, :3, l]`` is ``d uv_a / d X`` and
        ``[a, 3, l]`` the residual ``uv_a`` of sighting ``l`` (what :meth:`project` gives,
        laid out for :func:`_normal_equations_joint`).

        For a solver that projects the same sightings many times: on a
        distortion-free pinhole rig the sightings' camera constants are gathered
        once (camera.PinholeProjector) and every call is a few NumPy operations.
        """
        if self.bank.linear and obs.size <= _PER_CAMERA_ROWS:
            pinhole = self.bank.pinhole_projector(self.camera.take(obs))
            observed = np.ascontiguousarray(self.uv.take(obs, axis=0).T)
            return lambda X_obs: pinhole.residuals_jacobian(X_obs, observed)

        def project(X_obs: np.ndarray) -> np.ndarray:
            r, J = self.project(obs, X_obs)
            out = np.empty((2, 4, obs.size))
            out[:, :3] = J.transpose(1, 2, 0)
            out[:, 3] = r.T
            return out

        return project

    def project(self, obs: np.ndarray, X_obs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Residuals (L, 2) px and d uv / d X (L, 2, 3) of sightings ``obs`` at ``X_obs``.

        ``obs`` must be in camera order (from :meth:`select`).
        """
        if self.bank.linear and obs.size <= _PER_CAMERA_ROWS:
            out = self.projector(obs)(X_obs)
            return out[:, 3].T, out[:, :3].transpose(2, 0, 1)
        if obs.size <= _PER_CAMERA_ROWS:
            uv, J = self.bank.project_jacobian(self.camera[obs], X_obs)
            return uv - self.uv[obs], J
        # Large batches: one camera model call per camera on contiguous slices.
        r = np.empty((obs.size, 2))
        J = np.empty((obs.size, 2, 3))
        bounds = np.searchsorted(self.camera[obs], np.arange(len(self.cameras) + 1))
        for c in range(len(self.cameras)):  # over cameras
            if bounds[c] == bounds[c + 1]:
                continue
            sel = slice(bounds[c], bounds[c + 1])
            R = self.R[c]
            uv_c, J_c = self.cameras[c].project_camera_jacobian((X_obs[sel] - self.C[c]) @ R)
            r[sel] = uv_c - self.uv[obs[sel]]
            J[sel] = (J_c.reshape(-1, 3) @ R.T).reshape(-1, 2, 3)
        return r, J

    # ------------------------------------------------------------------- solving

    def dlt(
        self, pts: np.ndarray, obs: np.ndarray, local: np.ndarray, bins: np.ndarray | None = None
    ) -> np.ndarray:
        """Normalised DLT (Yang et al. 2016, eqs. 8-10, on bearings) of points ``pts``.

        ``obs`` are their usable sightings and ``local`` the position of each
        sighting's point in ``pts``. Returns (K, 3), NaN for points at infinity.
        ``bins``: :func:`_bins` of ``local`` for ten columns, when the caller has them.
        """
        K = pts.size
        # (3, L) component rows: elementwise products of contiguous rows are much
        # faster than of the strided columns of an (L, 3) array.
        c = self.centre_n.take(self.camera.take(obs), axis=1)
        d = np.ascontiguousarray(self.ray.take(obs, axis=0).T)
        # Rows u^T [I | -C] for the two unit vectors u orthogonal to d: their
        # outer products sum to the projector I - d d^T, so the view's block of
        # A^T A is [I, -C]^T (I - d d^T) [I, -C] = [[Pp, -Pp C], [-C^T Pp, C^T Pp C]].
        cols = np.empty((10, obs.size))
        np.subtract(_UEYE, d.take(_UI, axis=0) * d.take(_UJ, axis=0), out=cols[:6])  # Pp's six
        dc = np.add.reduce(d * c, axis=0)  # d . C, summed over the rows in order
        np.subtract(c, d * dc, out=cols[6:9])  # rows of Pp C
        np.add.reduce(c * cols[6:9], axis=0, out=cols[9])  # C^T Pp C
        if bins is None:
            sums = _segment_sum(local, cols.T, K)
        else:  # (the same sums)
            sums = np.bincount(bins, cols.reshape(-1), minlength=10 * K).reshape(10, K).T
        M11 = _symmetric(sums, K)
        b = sums[:, 6:9]  # -m12, with m12 the upper right column of A^T A
        m22 = sums[:, 9]
        # Eq. 10, min ||A X|| with ||X|| = 1, is the eigenvector of the smallest
        # eigenvalue lam of A^T A. Writing X = (x, 1) / ||(x, 1)||, its first three
        # rows give x = (M11 - lam I)^-1 b and lam is the Rayleigh quotient of
        # (x, 1): iterate from lam = 0 (the inhomogeneous solution). lam is far
        # below M11's eigenvalues unless the rays are parallel, so one correction
        # lands on the eigenvector to far below the noise (and exactly on
        # noise-free data, where lam = 0), at a fraction of the cost of a batched
        # 4x4 eigendecomposition.
        x = _solve_spd(M11, b)  # lam = 0
        quad = _quadratic(x, M11) - 2.0 * _rowdot(x, b) + m22
        lam = np.maximum(quad, 0.0) / (1.0 + _rowdot(x, x))
        x = _solve_spd(M11 - lam[:, None, None] * _EYE3, b)
        # A point at infinity (parallel rays) has no finite x.
        far = ~(np.sqrt(np.add.reduce(x * x, axis=1)) < 1e12)  # np.linalg.norm's sum
        if far.any():
            x[far] = np.nan
        return self.c_bar + self.c_scale * x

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
        every = K == self.n_points
        if every:
            self.fresh.fill(False)
            self.h_fresh.fill(False)
        else:
            self.fresh[todo[self.point]] = False
            self.h_fresh[todo] = False
        bins = None
        if every and inlier.all() and self.bins is not None:
            # Every sighting in its own order: the problem's own indices and bins.
            obs, local, bins = self.by_camera, self.point, self.bins
        elif every:  # every point (the first solve): local is global
            obs = self.by_camera if inlier.all() else self.select(inlier)
            local = self.point[obs]
        else:
            obs = self.select(todo[self.point] & inlier)
            pos = np.full(self.n_points, -1)
            pos[pts] = np.arange(K)
            local = pos[self.point[obs]]

        # Frame-set sizes: one set of sum bins for the DLT's ten columns, whose first
        # nine columns' bins are the LM's.
        if bins is None and K <= _SMALL_BATCH and obs.size <= _SPARSE_SUM_ROWS:
            bins = _bins(local, K, 10)
        X0 = self.dlt(pts, obs, local, bins)
        start = np.all(np.isfinite(X0), axis=1)
        Xs, converged, behind, H, h_fresh, cost = self._levenberg_marquardt(
            obs, local, X0, start, params, bins
        )
        if every:  # (the LM's own arrays, not used by it after it returns)
            self.H, self.h_fresh, self.cost = H, h_fresh & converged, cost
        else:
            self.H[pts] = H
            self.h_fresh[pts] = h_fresh & converged
            self.cost[pts] = cost

        if converged.all():  # (converged implies a start and not behind: statuses stay OK)
            if every:
                return Xs, status  # (the LM's own array)
            X[pts] = Xs
            return X, status
        status[pts[~start]] = PARALLEL
        status[pts[behind]] = BEHIND
        status[pts[start & ~behind & ~converged]] = DIVERGED
        X[pts] = np.where(converged[:, None], Xs, np.nan)
        return X, status

    def _levenberg_marquardt(
        self,
        obs: np.ndarray,
        local: np.ndarray,
        X0: np.ndarray,
        start: np.ndarray,
        params: TriangulationParams,
        bins: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Batched LM on the reprojection error (fisheye paper eq. 3) from ``X0``.

        Only points with ``start`` are solved. Returns the refined points, whether
        each converged, whether it started behind a pinhole camera, each point's
        last ``J^T J`` (K, 3, 3) with whether that is at the returned point (it is
        for points that stopped on the step test), and the sum of squared
        residuals (px^2) at the returned point. Converged: its next step would move its projections by less
        than ``step_tolerance_px`` (measured as ``sqrt(dX^T J^T J dX)``, which
        divided by sigma_px is the step in units of the point's own standard
        deviation), with the damping too small to be what keeps the step short.

        Up to ``_SMALL_BATCH`` points (a frame set) this is
        :meth:`_levenberg_marquardt_masked`, the same iteration with the same
        results, else :meth:`_levenberg_marquardt_compacting`.
        """
        if X0.shape[0] <= _SMALL_BATCH:
            return self._levenberg_marquardt_masked(obs, local, X0, start, params, bins)
        return self._levenberg_marquardt_compacting(obs, local, X0, start, params)

    def _levenberg_marquardt_compacting(
        self,
        obs: np.ndarray,
        local: np.ndarray,
        X0: np.ndarray,
        start: np.ndarray,
        params: TriangulationParams,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_levenberg_marquardt` for large batches: points leave the arrays as they
        converge, so that the many iterations of a few slow points cost little."""
        K = X0.shape[0]
        X = X0.copy()
        converged = np.zeros(K, dtype=bool)
        loose = np.zeros(K, dtype=bool)
        lam = np.full(K, params.initial_damping)
        H_out = np.full((K, 3, 3), np.nan)
        h_fresh = np.zeros(K, dtype=bool)
        if not start.all():
            keep = start[local]
            obs, local = obs[keep], local[keep]
        r, J = self.project(obs, X[local])
        cost = np.bincount(local, _rowdot(r, r), minlength=K)
        # The DLT solves for a line through each ray, not a half-line: a point it
        # puts behind a pinhole camera has no projection there to refine from.
        behind = start & ~np.isfinite(cost)
        active = np.flatnonzero(start & ~behind)
        if behind.any():
            keep = ~behind[local]
            obs, local, r, J = obs[keep], local[keep], r[keep], J[keep]
        # The bookkeeping takes shortcuts (no gathers or masked copies) while every
        # point is still active and every step accepted, the usual first iteration.
        for _ in range(params.max_iterations):
            if active.size == 0:
                break
            H, g = _normal_equations(local, J, r, K)
            every = active.size == K
            if every:
                la = lam
            else:
                H, g, la = H[active], g[active], lam[active]
            diag = np.einsum("kii->ki", H)
            step_x = _solve_spd(H + (la[:, None] * diag)[:, :, None] * np.eye(3), -g)
            step = np.sqrt(np.maximum(_quadratic(step_x, H), 0.0))
            done = (step <= params.step_tolerance_px) & (la <= 1.0)
            stuck = ~np.isfinite(step) | (la >= _LAMBDA_MAX)
            loose[active] = (step <= _LOOSE_STEP_PX) & (la <= 1.0)
            converged[active[done]] = True
            if every:
                H_out = H
            else:
                H_out[active] = H
            h_fresh[active[done]] = True
            leave = done | stuck
            if leave.any():
                gone = np.zeros(K, dtype=bool)
                gone[active[leave]] = True
                out = gone[local]
                self._store(obs[out], r[out])
                obs, local, r, J = obs[~out], local[~out], r[~out], J[~out]
                active, step_x = active[~leave], step_x[~leave]
                if active.size == 0:
                    break
            if active.size == K:
                delta = step_x
            else:
                delta = np.zeros((K, 3))
                delta[active] = step_x
            r_new, J_new = self.project(obs, X[local] + delta[local])
            cost_new = np.bincount(local, _rowdot(r_new, r_new), minlength=K)
            # A NaN cost (a step behind a pinhole camera) is never accepted.
            accept = np.zeros(K, dtype=bool)
            accept[active] = cost_new[active] <= cost[active]
            X[accept] += delta[accept]
            cost[accept] = cost_new[accept]
            if accept[active].all():
                r, J = r_new, J_new
            else:
                take = accept[local]
                np.copyto(r, r_new, where=take[:, None])
                np.copyto(J, J_new, where=take[:, None, None])
            lam[active] = np.where(
                accept[active],
                np.maximum(lam[active] * 0.1, _LAMBDA_MIN),
                np.minimum(lam[active] * 10.0, _LAMBDA_MAX),
            )
        self._store(obs, r)
        converged |= loose & start & ~behind
        converged &= np.all(np.isfinite(X), axis=1)
        return X, converged, behind, H_out, h_fresh, cost

    def _levenberg_marquardt_masked(
        self,
        obs: np.ndarray,
        local: np.ndarray,
        X0: np.ndarray,
        start: np.ndarray,
        params: TriangulationParams,
        bins: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`_levenberg_marquardt` for small batches, with the same results.

        At a frame set's few points the iteration costs the number of NumPy
        calls, not their size: every point stays in the arrays, a point that has
        left takes zero steps (its projections, hence its residuals, stay
        exactly what they were), and the per-point decisions (converged, stuck,
        damping) are plain Python over lists, with the same comparisons and
        products as the compacting version's arrays.
        """
        K = X0.shape[0]
        X = X0.copy()
        if not start.all():
            keep = start[local]
            obs, local, bins = obs[keep], local[keep], None
        # The same sightings on every iteration: one projector, and each sighting's
        # Jacobian and residual in one (2, 4, L) array ``Jr`` (see projector).
        project = self.projector(obs)
        Jr = project(X.take(local, axis=0))
        cost = np.bincount(local, _sq_residuals(Jr), minlength=K)
        # As in the compacting version: a DLT point behind a pinhole camera is not refined.
        behind = start & ~np.isfinite(cost)
        if behind.any():
            keep = ~behind[local]
            obs, local, Jr, bins = obs[keep], local[keep], Jr[:, :, keep], None
            project = self.projector(obs)
        active = (start & ~behind).tolist()
        n_active = sum(active)
        converged = [False] * K
        loose = [False] * K
        lam = [params.initial_damping] * K
        H_out = np.full((K, 3, 3), np.nan) if n_active < K else None
        tol = params.step_tolerance_px
        # The sightings stay the same: one set of sum bins (the first nine columns' of
        # the caller's, which come in the same layout).
        bins = _bins(local, K, 9) if bins is None else bins[: 9 * local.size]
        for _ in range(params.max_iterations):
            if n_active == 0:
                break
            every = n_active == K  # all points still iterating: no mask needed
            H, g = _normal_equations_joint(Jr, K, bins)
            # H + lam diag(H): each diagonal entry plus lam times itself, in place on a copy
            # (the flat view's every fourth entry is the diagonal).
            damped = H.copy()
            diag = damped.reshape(K, 9)[:, ::4]
            diag += np.array(lam)[:, None] * diag
            if every:
                H_out = H
            else:
                mask = np.array(active)
                # Points that have left (or never started) solve a harmless identity system.
                damped = np.where(mask[:, None, None], damped, _EYE3)
                np.copyto(H_out, H, where=mask[:, None, None])
            step_x = _solve_spd(damped, -g)
            quad = _quadratic(step_x, H).tolist()
            for k in range(K):
                if not active[k]:
                    continue
                # (max keeps a NaN as np.maximum does; both square roots are exact IEEE.)
                s, small = math.sqrt(max(quad[k], 0.0)), lam[k] <= 1.0
                loose[k] = s <= _LOOSE_STEP_PX and small
                if s <= tol and small:  # done (NaN compares False: stuck below)
                    converged[k] = True
                    active[k] = False
                    n_active -= 1
                elif not math.isfinite(s) or lam[k] >= _LAMBDA_MAX:  # stuck
                    active[k] = False
                    n_active -= 1
            if n_active == 0:
                break
            mask = np.array(active)
            if n_active < K:
                step_x[~mask] = 0.0  # a point that has left stays where it is
            Jr_new = project((X + step_x).take(local, axis=0))
            cost_new = np.bincount(local, _sq_residuals(Jr_new), minlength=K)
            # A NaN cost (a step behind a pinhole camera) is never accepted.
            accept = cost_new <= cost
            if n_active == K and accept.all():
                X += step_x
                cost, Jr = cost_new, Jr_new
                lam = [max(v * 0.1, _LAMBDA_MIN) for v in lam]
                continue
            accept &= mask
            np.add(X, step_x, out=X, where=accept[:, None])
            np.copyto(cost, cost_new, where=accept)
            np.copyto(Jr, Jr_new, where=accept[local])
            lam = [
                max(v * 0.1, _LAMBDA_MIN) if ok else (min(v * 10.0, _LAMBDA_MAX) if act else v)
                for v, ok, act in zip(lam, accept.tolist(), active)
            ]
        self._store(obs, Jr[:, 3].T)
        if H_out is None:  # every point left before its first iteration
            H_out = np.full((K, 3, 3), np.nan)
        # Converged on the step test (its J^T J is at the point), or loosely.
        h_fresh = np.array(converged)
        converged = (h_fresh | np.array(loose)) & np.all(np.isfinite(X), axis=1)
        return X, converged, behind, H_out, h_fresh, cost

    def _store(self, obs: np.ndarray, r: np.ndarray) -> None:
        self.res[obs] = r
        self.fresh[obs] = True

    # ----------------------------------------------------------------- robustness

    def false_views(
        self,
        candidates: np.ndarray,
        failed: np.ndarray,
        inlier: np.ndarray,
        thr_px: float,
        params: TriangulationParams,
    ) -> np.ndarray:
        """Sightings to drop, at most one per point: the view without which the rest
        agree best, if it disagrees with them by more than ``thr_px``.

        ``candidates`` are solved points, ``failed`` points whose solve failed
        (behind a camera or diverged: a far-off false view can do that to the
        DLT), all with 3 or more inlier views. A solved point is tested only if its
        total squared residual exceeds ``thr_px^2``: leaving view i out lowers the
        total by (to first order, exactly for a linear model)
        ``r_i^T (I - J_i H^-1 J_i^T)^-1 r_i``, the squared leave-one-out residual,
        which can therefore not exceed the total. The test itself is exact: every
        point is solved once without each of its views (all in one batched call),
        the view whose removal leaves the smallest reprojection cost is the
        suspect, and it is dropped if its residual against the solution of the
        others exceeds ``thr_px`` (or, for a failed point, if the others solve).
        """
        with np.errstate(invalid="ignore"):
            test = (candidates & (self.cost > thr_px * thr_px)) | failed
        o = np.flatnonzero(test[self.point] & inlier)
        if o.size == 0:
            return o
        o = o[np.argsort(self.point[o], kind="stable")]
        pt = self.point[o]
        # One virtual point per left-out sighting j, seen by the other sightings of
        # j's point: its block of the (sorted) list minus j itself.
        first = np.flatnonzero(np.r_[True, pt[1:] != pt[:-1]])
        size = np.diff(np.r_[first, o.size])
        seg = np.repeat(np.arange(first.size), size)
        n_of = size[seg]
        virt = np.repeat(np.arange(o.size), n_of)
        within = np.arange(virt.size) - np.repeat(np.cumsum(n_of) - n_of, n_of)
        member = first[seg][virt] + within
        keep = member != virt
        sub = o[member[keep]]
        loo = triangulate(
            self.cameras,
            virt[keep],
            self.camera[sub],
            self.uv[sub],
            n_points=o.size,
            sigma_px=self.sigma_px,
            robust=False,
            params=params,
        )
        cost = np.where(loo.valid, loo.rms**2 * loo.n_views, np.inf)
        # Per point, the left-out sighting whose removal leaves the lowest cost.
        order = np.lexsort((cost, pt))
        best = order[np.r_[True, pt[order[1:]] != pt[order[:-1]]]]
        best = best[np.isfinite(cost[best])]
        if best.size == 0:
            return best
        suspect = o[best]
        by_cam = np.argsort(self.camera[suspect], kind="stable")
        suspect, best = suspect[by_cam], best[by_cam]
        r, _ = self.project(suspect, loo.points[best])
        with np.errstate(invalid="ignore"):
            far = ~(np.hypot(r[:, 0], r[:, 1]) <= thr_px)
        return suspect[far | failed[self.point[suspect]]]

    # -------------------------------------------------------------------- output

    def finish(self, X: np.ndarray, status: np.ndarray, inlier: np.ndarray) -> Triangulation:
        """Final checks (cheirality, a usable normal matrix) and the result arrays."""
        P = self.n_points
        # Every point solved from every sighting (the usual frame set): no masks.
        simple = bool(inlier.all()) and bool(np.isfinite(X).all())
        valid_obs = True if simple else np.all(np.isfinite(X), axis=1)[self.point]
        # Rejected sightings (and any left stale) still get a residual at the solution.
        if not (simple and self.fresh.all()):
            stale = self.select(valid_obs & ~self.fresh)
            if stale.size:
                self._store(stale, self.project(stale, X[self.point[stale]])[0])
        if simple:
            residuals = self.res  # this call's own array, every row at the solution
            pt, centre, ray, res_u = self.point, self.centre, self.ray, residuals[:, 0]
        else:
            residuals = np.where(valid_obs[:, None], self.res, np.nan)
            obs = np.flatnonzero(inlier & valid_obs)
            pt, centre, ray, res_u = (
                self.point[obs],
                self.centre[obs],
                self.ray[obs],
                residuals[obs, 0],
            )
        # Behind: against an observed ray (any model), or no projection (pinhole
        # models project NaN at zero or negative depth). (All finite but the residuals
        # when simple: no error-state switch needed.)
        with contextlib.nullcontext() if simple else np.errstate(invalid="ignore"):
            bad = (_rowdot(X.take(pt, axis=0) - centre, ray) <= 0) | ~np.isfinite(res_u)
        if bad.any():
            status[(status == OK) & (np.bincount(pt[bad], minlength=P) > 0)] = BEHIND

        n_views = self.views_per_point if simple else np.bincount(self.point[inlier], minlength=P)
        H = self.H
        need = None if self.h_fresh.all() else (status == OK) & ~self.h_fresh
        if need is not None and need.any():
            o = self.select(need[self.point] & inlier)
            H_need, _ = _normal_equations(
                self.point[o], self.project(o, X[self.point[o]])[1], None, P
            )
            H = H.copy()
            H[need] = H_need[need]
        ok = status == OK
        every = ok.all()
        inv = _inverse_3x3(H if every else H[ok])
        diag = np.einsum("kii->ki", inv)
        # All usable (the usual case) is one whole-array test; per point otherwise.
        usable = every and np.isfinite(inv).all() and (diag > 0).all()
        if usable:
            cov = self.sigma_px**2 * inv
        else:
            good = np.all(np.isfinite(inv), axis=(1, 2)) & np.all(diag > 0, axis=1)
            ok = np.flatnonzero(ok)
            cov = np.full((P, 3, 3), np.nan)
            cov[ok[good]] = self.sigma_px**2 * inv[good]
            status[ok[~good]] = PARALLEL
            ok = status == OK
        # (Every cost is a finite sum when all points are usable: no error-state switch.)
        with contextlib.nullcontext() if usable else np.errstate(invalid="ignore", divide="ignore"):
            rms = np.sqrt(self.cost / np.maximum(n_views, 1))
        # The masking is only needed where some point failed (X and rms are this
        # call's own arrays: returned as they are otherwise).
        if not usable:
            residuals[~ok[self.point]] = np.nan
            X = np.where(ok[:, None], X, np.nan)
            rms = np.where(ok, rms, np.nan)
        return Triangulation(
            points=X,
            covariance=cov,
            rms=rms,
            residuals=residuals,
            inlier=inlier,  # (the caller's own array, not used after this)
            n_views=n_views,
            status=status,
        )
