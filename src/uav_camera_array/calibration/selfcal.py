"""Self-calibration of the camera array from a UAV flight (fisheye anti-UAV paper, 3.1).

The UAV is the calibration target. From the detections of a flight and each
camera's intrinsics:

1. **2D tracks** per camera: detections linked frame to frame (constant-velocity
   prediction, Hungarian assignment inside a gate); short tracks (clutter, false
   detections, gross outliers) are dropped. Tracks are sampled at any time by
   interpolating their bearings, since free-running cameras expose at different
   instants and rates (CONTRACTS: pair by stamp, never by frame index).
2. **Initial pair**: the reference camera (most sightings; its clock defines
   time) and a partner. The partner's clock offset is searched on a grid, each
   candidate scored by the inliers of an essential matrix (RANSAC on normalised
   coordinates of the undistorted bearings, so distorted and fisheye lenses go
   the same way; paper 3.1: fundamental/essential matrix from epipolar inliers,
   then SVD pose recovery with ``cv2.recoverPose``). With several UAVs in view
   every sighting pairs with each of them (ghost pairs); only sightings of
   *corresponding* 2D tracks are fitted: hypotheses of one-to-one track
   correspondence (among tracks overlapping in time), each seeded by a track pair
   and extended by the pairs a joint fit takes in, scored by their inliers. The
   clock-rate error is the slope of the best offset found in time windows of the
   flight.
3. **Registration** of every other camera by PnP RANSAC against the
   triangulated trajectory, again over a grid of clock offsets, rate from windows.
4. **Bundle adjustment** over all poses, all trajectory points, every camera's
   clock offset and rate (and optionally focal length and principal point):
   Levenberg-Marquardt with IRLS Huber weights on an analytic sparse Jacobian,
   the normal equations solved by banded Cholesky of the trajectory block and a
   dense Schur complement for the cameras (``solver: trf`` runs
   ``scipy.optimize.least_squares`` instead: trf, soft-L1, lsmr, ``x_scale='jac'``).
   The trajectory is a piecewise-linear curve in time through nodes on a uniform
   ``node_rate`` grid, so a sighting at ``tau = t + offset + rate (t - t0)`` lands
   between two nodes and timing enters the residual (nodes at every exposure
   would overfit the pixel noise and bias the clocks). A weak acceleration prior
   keeps nodes seen by few cameras well-posed; surveyed camera positions and, when
   refined, the given intrinsics enter as priors.
5. **Scale and frame**: one measured baseline (origin at the first camera, z up
   the normal of the cameras' ground plane on the flight's side, x towards the
   second camera), or surveyed positions of >= 3 cameras (similarity fit, which
   also fixes the world frame).

6. **Judgement** (:func:`judge`): an adjustment converges even from a wrong clock
   lock or pairing, so the result gets a status (``ok``, ``suspect``, ``failed``)
   and warnings that name the measured figure: final rms against the pair
   stage's and ``ransac_px``, implausible clock rates, the share of sightings
   that fit, camera position 1-sigma from the adjustment's covariance against
   the scale length, and a flight that maps onto itself under a time shift
   (one UAV on a constant-speed circle: offsets trade against poses).

A camera that cannot be placed (no intrinsics, too few sightings shared with the
placed cameras, sightings that fit no clock offset, a degenerate flight) is
recorded with a one-line reason; the others are still calibrated.

Clock model (per camera ``i``, stamps ``t`` in its own clock, ``t0`` the first
stamp of the flight): ``t_true = t + offset_i + rate_i (t - t0)``, i.e. the issue's
``(1 + rate_i) t + offset_i`` with time counted from ``t0`` so that offset and
rate are not confounded by the epoch. The reference camera has offset = rate = 0.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.sparse
from scipy.optimize import least_squares, linear_sum_assignment

from ..camera import Camera, Intrinsics, Pose
from ..config import param
from ..errors import UserError
from ..geometry import rotvec_to_matrix, unit
from ..progress import StageCallback
from ..types import DetectionFrame

log = logging.getLogger(__name__)

# Bearings more than this far off a camera's axis are not put on a virtual pinhole
# plane (their normalised coordinates blow up); they still enter the adjustment.
_MAX_PLANE_ANGLE_DEG = 75.0
# RANSAC hypotheses per step of a clock-offset search (the score is an inlier count:
# it needs a good model, not the best one)
_SEARCH_ITERS = 300
# OpenCV's USAC (graph-cut local optimisation, PROSAC order) where the build has it:
# same inliers as plain RANSAC at a tenth of the time on half-outlier ghost pairs
_E_METHOD = getattr(cv2, "USAC_FAST", cv2.RANSAC)


class SelfCalError(UserError, ValueError):
    """The flight cannot calibrate the array (no usable pair, bad scale input, ...)."""


@dataclass(frozen=True)
class SelfCalParams:
    """Settings of the self-calibration (ROS-style parameters, node ``selfcal``)."""

    max_offset: float = param(1.0, "largest clock offset searched between two cameras (s)", min=0.0)
    offset_step: float = param(0.02, "coarse offset search step (s)", min=1e-4)
    search_span: float = param(
        60.0, "length of flight searched for each camera's clock offset (s)", min=1.0
    )
    rate_window: float = param(
        10.0, "window over which the offset is re-estimated to find the clock rate (s)", min=0.5
    )
    estimate_rate: bool = param(True, "estimate a clock-rate error per camera")
    link_gate_px: float = param(
        25.0, "2D track linking gate around the predicted position (px)", min=0.5
    )
    max_gap: float = param(0.25, "longest gap inside a 2D track (s)", min=0.0)
    min_track_length: int = param(8, "shortest 2D track kept (detections)", min=2)
    min_common: int = param(
        30, "fewest common sightings to place a camera against the others", min=8
    )
    ransac_px: float = param(2.0, "RANSAC inlier threshold (px)", min=0.1)
    coarse_px: float = param(
        6.0, "inlier threshold during the offset search (px; absorbs clock drift)", min=0.1
    )
    min_inlier_ratio: float = param(
        0.3, "a camera whose sightings fit less than this fraction is excluded", min=0.0, max=1.0
    )
    loss_px: float = param(2.0, "soft-L1 loss scale of the bundle adjustment (px)", min=0.01)
    outlier_px: float = param(
        5.0, "sightings with a larger residual are outliers after adjustment (px)", min=0.1
    )
    accel_sigma: float = param(
        10.0, "1-sigma acceleration of the trajectory prior (m/s^2)", min=1e-3
    )
    node_rate: float = param(
        10.0, "trajectory nodes per second (piecewise-linear flight path)", min=0.5
    )
    max_nfev: int = param(60, "most function evaluations per adjustment round", min=1)
    rounds: int = param(3, "adjustment rounds (re-assignment and outlier removal between)", min=1)
    sample: int = param(
        500, "most sightings per camera used in one step of the clock-offset search", min=50
    )
    refine_intrinsics: bool = param(False, "refine focal length and principal point")
    focal_sigma: float = param(
        0.03, "with refine_intrinsics: 1-sigma prior on the focal length (fraction)", min=1e-6
    )
    principal_sigma: float = param(
        0.02,
        "with refine_intrinsics: 1-sigma prior on the principal point (image widths)",
        min=1e-6,
    )
    survey_sigma: float = param(0.02, "1-sigma of surveyed camera positions (m)", min=1e-6)
    solver: str = param(
        "lm",
        "bundle adjustment solver: lm (IRLS Huber, sparse direct normal equations) or trf "
        "(scipy least_squares, soft-L1, lsmr)",
        choices=("lm", "trf"),
    )
    seed: int = param(0, "RANSAC subsampling seed", min=0)
    max_clock_rate: float = param(
        2e-3,
        "clock-rate error against the reference camera above which the result is flagged "
        "suspect (5x: failed); two quartz clocks differ by ~1e-4",
        min=1e-6,
    )


@dataclass(frozen=True)
class BaselineScale:
    """Scale from one measured distance between two cameras' optical centres (m)."""

    camera_a: str
    camera_b: str
    metres: float


@dataclass(frozen=True)
class SurveyScale:
    """Surveyed optical-centre positions of >= 3 cameras in the world frame (m)."""

    positions: Mapping[str, np.ndarray]


@dataclass
class CameraReport:
    """How one placed camera fits: sightings used, inliers, residual rms, clock."""

    n_sightings: int
    n_inliers: int
    rms_px: float
    median_px: float
    offset: float
    rate: float


@dataclass
class SelfCalResult:
    """Calibrated cameras (world frame), their fit and clocks, and the cameras not placed.

    ``trajectory``: (P, 3) reconstructed flight points (world frame) at
    ``trajectory_times`` (reference clock) with segment ids ``trajectory_segment``.
    """

    cameras: dict[str, Camera]
    reports: dict[str, CameraReport]
    excluded: dict[str, str]
    reference: str
    t0: float
    trajectory: np.ndarray
    trajectory_times: np.ndarray
    trajectory_segment: np.ndarray
    stats: dict = field(default_factory=dict)
    status: str = "ok"  # "ok", "suspect" or "failed": see :func:`judge`
    warnings: list[str] = field(default_factory=list)


# ------------------------------------------------------------------ 2D tracks


@dataclass
class CameraTracks:
    """One camera's 2D tracks: rows sorted by (track, t); ``t`` local stamps minus ``t0``."""

    name: str
    camera: Camera  # identity pose: only the intrinsics matter here
    t: np.ndarray
    uv: np.ndarray
    bearing: np.ndarray
    track: np.ndarray
    bounds: np.ndarray  # (K + 1,) row offsets of each track

    @property
    def n_tracks(self) -> int:
        return int(self.bounds.size - 1)

    def __len__(self) -> int:
        return int(self.t.size)


def link_tracks(
    name: str, intr: Intrinsics, frames: Sequence[DetectionFrame], t0: float, params: SelfCalParams
) -> CameraTracks:
    """Link one camera's detections into 2D tracks (constant-velocity gating, Hungarian).

    A frame loop (thousands of frames), each step vectorised over the few
    detections and open tracks.
    """
    rows_t: list[np.ndarray] = []
    rows_uv: list[np.ndarray] = []
    rows_id: list[np.ndarray] = []
    last_uv = np.zeros((0, 2))
    vel = np.zeros((0, 2))
    last_t = np.zeros(0)
    n_hits = np.zeros(0, dtype=np.int64)
    ids = np.zeros(0, dtype=np.int64)
    next_id = 0
    gate = params.link_gate_px
    for fr in frames:
        uv = fr.uv
        t = fr.stamp - t0
        alive = (t - last_t) <= params.max_gap
        last_uv, vel, last_t, n_hits, ids = (
            last_uv[alive],
            vel[alive],
            last_t[alive],
            n_hits[alive],
            ids[alive],
        )
        if uv.shape[0] == 0:
            continue
        assigned = np.full(uv.shape[0], -1, dtype=np.int64)
        if ids.size:
            pred = last_uv + vel * (t - last_t)[:, None]
            d = np.linalg.norm(pred[:, None, :] - uv[None, :, :], axis=2)
            # a track with one hit has no velocity yet: a wider gate
            g = np.where(n_hits >= 2, gate, 2.0 * gate)[:, None]
            cost = np.where(d <= g, d, 1e9)
            r, c = linear_sum_assignment(cost)
            ok = cost[r, c] < 1e9
            r, c = r[ok], c[ok]
            dt = np.maximum(t - last_t[r], 1e-6)
            new_vel = (uv[c] - last_uv[r]) / dt[:, None]
            vel[r] = np.where((n_hits[r] >= 2)[:, None], 0.5 * vel[r] + 0.5 * new_vel, new_vel)
            last_uv[r] = uv[c]
            last_t[r] = t
            n_hits[r] += 1
            assigned[c] = ids[r]
        fresh = assigned < 0
        k = int(fresh.sum())
        if k:
            new_ids = np.arange(next_id, next_id + k)
            next_id += k
            assigned[fresh] = new_ids
            last_uv = np.vstack([last_uv, uv[fresh]])
            vel = np.vstack([vel, np.zeros((k, 2))])
            last_t = np.concatenate([last_t, np.full(k, t)])
            n_hits = np.concatenate([n_hits, np.ones(k, dtype=np.int64)])
            ids = np.concatenate([ids, new_ids])
        rows_t.append(np.full(uv.shape[0], t))
        rows_uv.append(uv)
        rows_id.append(assigned)
    cam = Camera(name, intr, Pose(np.zeros(3), np.eye(3)))
    if not rows_t:
        return _empty_tracks(name, cam)
    t = np.concatenate(rows_t)
    uv = np.vstack(rows_uv)
    tid = np.concatenate(rows_id)
    counts = np.bincount(tid)
    keep = counts[tid] >= params.min_track_length
    t, uv, tid = t[keep], uv[keep], tid[keep]
    b = cam.bearings(uv)
    good = np.all(np.isfinite(b), axis=1)
    t, uv, tid, b = t[good], uv[good], tid[good], b[good]
    order = np.lexsort((t, tid))
    t, uv, tid, b = t[order], uv[order], tid[order], b[order]
    _, dense = np.unique(tid, return_inverse=True)
    bounds = (
        np.concatenate([[0], np.cumsum(np.bincount(dense))])
        if dense.size
        else np.zeros(1, np.int64)
    )
    return CameraTracks(name, cam, t, uv, b, dense.astype(np.int64), bounds.astype(np.int64))


def _empty_tracks(name: str, cam: Camera) -> CameraTracks:
    return CameraTracks(
        name, cam, np.zeros(0), np.zeros((0, 2)), np.zeros((0, 3)), np.zeros(0, np.int64),
        np.zeros(1, np.int64),
    )  # fmt: skip


def interpolate_tracks(
    ct: CameraTracks, tq: np.ndarray, max_gap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample every track of ``ct`` at local times ``tq`` (bearing interpolation).

    Returns ``(query_index, track, bearing)`` for each (query, track) pair where the
    track has samples on both sides no more than ``max_gap`` apart.
    """
    qs, ks, bs = [], [], []
    for k in range(ct.n_tracks):  # a handful of tracks, each lookup vectorised
        lo, hi = ct.bounds[k], ct.bounds[k + 1]
        tt = ct.t[lo:hi]
        i = np.searchsorted(tt, tq, side="right") - 1
        inside = (i >= 0) & (i < tt.size - 1)
        i = np.clip(i, 0, max(tt.size - 2, 0))
        if tt.size < 2:
            continue
        span = tt[i + 1] - tt[i]
        inside &= span <= max_gap
        q = np.flatnonzero(inside)
        if q.size == 0:
            continue
        j = i[q] + lo
        w = ((tq[q] - ct.t[j]) / (ct.t[j + 1] - ct.t[j]))[:, None]
        qs.append(q)
        ks.append(np.full(q.size, k))
        bs.append(unit((1 - w) * ct.bearing[j] + w * ct.bearing[j + 1]))
    if not qs:
        return np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros((0, 3))
    return np.concatenate(qs), np.concatenate(ks), np.vstack(bs)


# ------------------------------------------------------------ geometry helpers


def _plane(b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Normalised coordinates of bearings near enough the axis, and which they are."""
    ok = b[:, 2] > math.cos(math.radians(_MAX_PLANE_ANGLE_DEG))
    return b[ok, :2] / b[ok, 2:3], ok


def triangulate_rays(
    ca: np.ndarray, da: np.ndarray, cb: np.ndarray, db: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Midpoint of closest approach of ray pairs (N, 3); returns points and ray angles (rad).

    ``ca``/``cb`` are (3,) or (N, 3) origins, ``da``/``db`` (N, 3) unit directions.
    """
    w = ca - cb
    a = np.sum(da * da, axis=1)
    b = np.sum(da * db, axis=1)
    c = np.sum(db * db, axis=1)
    d = np.sum(da * w, axis=-1)
    e = np.sum(db * w, axis=-1)
    den = a * c - b * b
    den = np.where(np.abs(den) < 1e-12, 1e-12, den)
    s = (b * e - c * d) / den
    u = (a * e - b * d) / den
    X = 0.5 * (ca + s[:, None] * da + cb + u[:, None] * db)
    ang = np.arccos(np.clip(b / np.sqrt(a * c), -1.0, 1.0))
    bad = (s <= 0) | (u <= 0)
    X[bad] = np.nan
    return X, ang


def _epipolar_angle(E: np.ndarray, ba: np.ndarray, bb: np.ndarray) -> np.ndarray:
    """Symmetric distance (rad) of each bearing from the other's epipolar plane."""
    la = ba @ E.T  # epipolar plane normals in camera b
    lb = bb @ E
    num = np.abs(np.sum(bb * la, axis=1))
    return 0.5 * num * (1.0 / np.linalg.norm(la, axis=1) + 1.0 / np.linalg.norm(lb, axis=1))


def _focal(ct: CameraTracks) -> float:
    return float(ct.camera.focal_px)


def _timing_fit(
    centres: np.ndarray, best: np.ndarray, weight: np.ndarray, estimate_rate: bool
) -> tuple[float, float]:
    """Robust line ``delta(t) = a + b t`` through per-window best offsets."""
    ok = np.isfinite(best) & (weight > 0)
    if ok.sum() == 0:
        return float("nan"), 0.0
    t, d, w = centres[ok], best[ok], weight[ok]
    if not estimate_rate or ok.sum() < 3:
        return float(np.average(d, weights=w)), 0.0
    keep = np.ones(t.size, dtype=bool)
    a = b = 0.0
    for _ in range(3):  # two passes of 3-MAD rejection of windows that locked wrongly
        A = np.c_[np.ones(keep.sum()), t[keep]]
        sw = np.sqrt(w[keep])
        a, b = np.linalg.lstsq(A * sw[:, None], d[keep] * sw, rcond=None)[0]
        r = d - (a + b * t)
        mad = np.median(np.abs(r[keep])) + 1e-4
        keep = np.abs(r) <= 3.0 * 1.4826 * mad
        if keep.sum() < 3:
            break
    return float(a), float(b)


# --------------------------------------------------------------- initial pair


@dataclass
class _Pair:
    R: np.ndarray  # x_b = R x_a + t
    t: np.ndarray
    delta: float  # local_b - local_a at tau = 0 (a's clock)
    slope: float  # d delta / d tau
    n_inliers: int
    n_rows: int
    X: np.ndarray  # (N, 3) triangulated at a's rows
    a_rows: np.ndarray  # rows of a's tracks with a point


def _pair_rows(
    a: CameraTracks,
    b: CameraTracks,
    rows: np.ndarray,
    delta: float,
    slope: float,
    gap: float,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(a-row, a bearing, b bearing) of every (a-row, b-track) pairing at this clock;
    with ``allowed`` ((Ka, Kb) bool) only those of corresponding track pairs."""
    r, _, ba, bb = _pair_rows_tracks(a, b, rows, delta, slope, gap, allowed)
    return r, ba, bb


def _pair_rows_tracks(
    a: CameraTracks,
    b: CameraTracks,
    rows: np.ndarray,
    delta: float,
    slope: float,
    gap: float,
    allowed: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """As :func:`_pair_rows`, returning the b-track of each pairing too."""
    ta = a.t[rows]
    q, kb, bb = interpolate_tracks(b, ta + delta + slope * ta, gap)
    if allowed is not None and q.size:
        keep = allowed[a.track[rows[q]], kb]
        q, kb, bb = q[keep], kb[keep], bb[keep]
    return rows[q], kb, a.bearing[rows[q]], bb


def _track_span(ct: CameraTracks) -> np.ndarray:
    """(K, 2) first and last local stamp of each track."""
    if ct.n_tracks == 0:
        return np.zeros((0, 2))
    return np.stack([ct.t[ct.bounds[:-1]], ct.t[ct.bounds[1:] - 1]], axis=1)


def _overlaps(span: np.ndarray, k: int, others: np.ndarray) -> bool:
    """Whether track ``k`` overlaps in time any of ``others`` (rows of ``span``)."""
    return bool(np.any((span[others, 0] < span[k, 1]) & (span[others, 1] > span[k, 0])))


# track pairs tried as seeds of a correspondence hypothesis, and as its extensions
_SEEDS = 4
_EXTENSIONS = 8


def _corresponding_fit(
    a: CameraTracks,
    b: CameraTracks,
    rows: np.ndarray,
    delta: float,
    slope: float,
    thr: float,
    params: SelfCalParams,
    iters: int,
    extend: bool = False,
) -> tuple[np.ndarray | None, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Essential matrix of ``a`` and ``b`` at this clock, fitted to the sightings of
    corresponding 2D tracks only, and which tracks correspond.

    Several UAVs in view at once pair every sighting in ``a`` with every UAV in
    ``b``: with two UAVs half the pairings are ghosts, and a geometry that takes in
    part of the true and part of the ghost pairings counts more inliers than the
    true one (a near-parallel baseline constrains only one image direction), so
    RANSAC over all pairings locks onto wrong clocks. A UAV is one track at a time
    in each camera, so a hypothesis is a set of track pairs, one-to-one among tracks
    that overlap in time (a track broken in one camera may pair with several in
    sequence). Each of the ``_SEEDS`` track pairs with most common sightings seeds
    one; the others extend it when a joint fit takes in at least half of their
    sightings (a straight track alone fits a whole family of geometries, so a
    pair is judged by a joint fit, not against the seed's). The hypothesis with the
    most inliers wins.

    With ``extend`` (the final fit of the pair), every other track pair over all of
    ``a``'s sightings, not only those ``rows`` meet and not only the
    ``_EXTENSIONS`` largest, then joins when at least half of its pairings fit the
    winner's E (same one-to-one rule): a long flight whose UAV track breaks into
    many pieces keeps all of them for the triangulation and the adjustment.

    Returns ``(E, inlier mask, allowed (Ka, Kb) bool, a-rows, a bearings,
    b bearings)`` over the rows of the winning track pairs (E None: no fit).
    """
    r, kb, ba, bb = _pair_rows_tracks(a, b, rows, delta, slope, params.max_gap)
    ka = a.track[r]
    nb = max(b.n_tracks, 1)
    key = ka * nb + kb
    pairs, counts = np.unique(key, return_counts=True)
    ok = counts >= max(params.min_track_length, 5)
    pairs, counts = pairs[ok], counts[ok]
    order = np.argsort(-counts, kind="stable")[:_EXTENSIONS]
    pairs, counts = pairs[order], counts[order]
    span_a = _track_span(a)
    span_b = _track_span(b) - delta  # in a's clock
    best: tuple[int, np.ndarray, np.ndarray, np.ndarray] | None = None
    for seed in pairs[:_SEEDS]:
        acc = [int(seed)]
        sel = key == seed
        E, inl = _essential(ba[sel], bb[sel], thr, params.seed, iters)
        if E is None:
            continue
        for c, n_c in zip(pairs, counts):
            i, j = divmod(int(c), nb)
            acc_a = np.array([p // nb for p in acc if p % nb == j], dtype=np.int64)
            acc_b = np.array([p % nb for p in acc if p // nb == i], dtype=np.int64)
            if c in acc or _overlaps(span_a, i, acc_a) or _overlaps(span_b, j, acc_b):
                continue
            trial = np.isin(key, acc + [int(c)])
            E2, inl2 = _essential(ba[trial], bb[trial], thr, params.seed, iters)
            if E2 is not None and inl2.sum() - inl.sum() >= 0.5 * n_c:
                acc.append(int(c))
                sel, E, inl = trial, E2, inl2
        if best is None or inl.sum() > best[0]:
            best = (int(inl.sum()), E, sel, inl)
    allowed = np.zeros((a.n_tracks, b.n_tracks), dtype=bool)
    if best is None:
        return None, np.zeros(0, bool), allowed, r[:0], ba[:0], bb[:0]
    _, E, sel, inl = best
    allowed[ka[sel], kb[sel]] = True
    if extend:
        # Over every sighting of a, not only ``rows`` (a sample): track pairs the
        # sample never met, or beyond the _EXTENSIONS largest, join when at least
        # half of their pairings fit E, one-to-one as above.
        r2, kb2, ba2, bb2 = _pair_rows_tracks(
            a, b, np.arange(a.t.size), delta, slope, params.max_gap
        )
        key2 = a.track[r2] * nb + kb2
        pairs2, counts2 = np.unique(key2, return_counts=True)
        acc = [int(i) * nb + int(j) for i, j in np.argwhere(allowed)]
        for c in pairs2[np.argsort(-counts2, kind="stable")]:
            if int(c) in acc:
                continue
            i, j = divmod(int(c), nb)
            acc_a = np.array([p // nb for p in acc if p % nb == j], dtype=np.int64)
            acc_b = np.array([p % nb for p in acc if p // nb == i], dtype=np.int64)
            if _overlaps(span_a, i, acc_a) or _overlaps(span_b, j, acc_b):
                continue
            m = key2 == c
            if np.mean(_epipolar_angle(E, ba2[m], bb2[m]) < thr) >= 0.5:
                acc.append(int(c))
                allowed[i, j] = True
    return E, inl, allowed, r[sel], ba[sel], bb[sel]


def _plateau_centre(grid: np.ndarray, scores: np.ndarray) -> float:
    """The middle of the run of offsets around the best score that score within 1 %
    of it. Along a smooth flight a small clock shift is partly absorbed by the
    geometry, so the inlier count has a flat top rather than a peak; its middle is
    the unbiased pick and the adjustment refines it."""
    i = int(np.argmax(scores))
    top = scores >= scores[i] - max(2.0, 0.01 * scores[i])
    lo = i
    while lo > 0 and top[lo - 1]:
        lo -= 1
    hi = i
    while hi < grid.size - 1 and top[hi + 1]:
        hi += 1
    return float(0.5 * (grid[lo] + grid[hi]))


def _search_rows(
    t: np.ndarray, usable: np.ndarray, params: SelfCalParams, rng: np.random.Generator
) -> np.ndarray:
    """Sightings for a clock-offset search: those of the ``search_span`` s window with
    the most usable sightings (a constant offset fits a short stretch even when the
    clock drifts), at most ``sample`` of them."""
    idx = np.flatnonzero(usable)
    if idx.size == 0:
        return idx
    ts = np.sort(t[idx])
    if ts[-1] - ts[0] > params.search_span:
        counts = np.searchsorted(ts, ts + params.search_span, side="right") - np.arange(ts.size)
        lo = ts[int(np.argmax(counts))]
        idx = idx[(t[idx] >= lo) & (t[idx] <= lo + params.search_span)]
    if idx.size > params.sample:
        idx = np.sort(rng.choice(idx, params.sample, replace=False))
    return idx


def _essential(
    ba: np.ndarray, bb: np.ndarray, thr: float, seed: int, iters: int = 2000
) -> tuple[np.ndarray | None, np.ndarray]:
    xa, oka = _plane(ba)
    xb, okb = _plane(bb)
    ok = oka & okb
    idx = np.flatnonzero(ok)
    if idx.size < 8:
        return None, np.zeros(ba.shape[0], dtype=bool)
    xa = ba[idx, :2] / ba[idx, 2:3]
    xb = bb[idx, :2] / bb[idx, 2:3]
    cv2.setRNGSeed(seed)
    E, mask = cv2.findEssentialMat(
        xa, xb, np.eye(3), method=_E_METHOD, prob=0.999, threshold=thr, maxIters=iters
    )
    inl = np.zeros(ba.shape[0], dtype=bool)
    if E is None or E.shape != (3, 3):
        if E is not None and E.shape[0] > 3:  # several solutions: take the first
            E = E[:3]
        else:
            return None, inl
    inl[idx[mask.ravel() > 0]] = True
    return E, inl


def initial_pair(
    a: CameraTracks, b: CameraTracks, params: SelfCalParams, rng: np.random.Generator
) -> _Pair:
    """Relative pose and clock of ``b`` against the reference ``a``.

    Raises:
        SelfCalError: too few common sightings, a degenerate flight, or no clock
            offset that makes the sightings fit an epipolar geometry.
    """
    f = min(_focal(a), _focal(b))
    n = len(a)
    # search where b saw something within the offset range of a's sightings
    tb = np.sort(b.t)
    if tb.size:
        j = np.clip(np.searchsorted(tb, a.t), 1, max(tb.size - 1, 1))
        gap = np.minimum(np.abs(a.t - tb[j - 1]), np.abs(tb[np.minimum(j, tb.size - 1)] - a.t))
        near = gap <= params.max_offset + params.max_gap
    else:
        near = np.zeros(n, dtype=bool)
    rows = _search_rows(a.t, near, params, rng)
    # Offset search: E-RANSAC inliers at a coarse threshold that absorbs the drift
    # of an unknown clock rate and the grid step.
    grid = np.arange(-params.max_offset, params.max_offset + 1e-9, params.offset_step)
    scores = np.zeros(grid.size, dtype=np.int64)
    for i, d in enumerate(grid):
        if _pair_rows(a, b, rows, d, 0.0, params.max_gap)[0].size < params.min_common:
            continue
        # a few hundred hypotheses score an offset; the final fit below takes more.
        # Only sightings of corresponding tracks count: with several UAVs in view the
        # ghost pairings would otherwise outvote the true geometry at wrong offsets.
        _, inl, *_ = _corresponding_fit(
            a, b, rows, d, 0.0, params.coarse_px / f, params, _SEARCH_ITERS
        )
        scores[i] = int(inl.sum())
    if scores.max(initial=0) < params.min_common:
        best_rows = 0
        for d in grid:
            best_rows = max(best_rows, _pair_rows(a, b, rows, d, 0.0, params.max_gap)[0].size)
        if best_rows < params.min_common:
            raise SelfCalError(
                f"{b.name}: {best_rows} sightings in common with {a.name} at any clock offset "
                f"within +-{params.max_offset:g} s, need {params.min_common}"
            )
        raise SelfCalError(
            f"{b.name}: its sightings fit no epipolar geometry with {a.name} at any clock "
            f"offset within +-{params.max_offset:g} s (best {int(scores.max(initial=0))} inliers)"
        )
    delta = _plateau_centre(grid, scores)
    E, inl, allowed, _, ba, _ = _corresponding_fit(
        a, b, rows, delta, 0.0, params.coarse_px / f, params, 2000, extend=True
    )
    _check_not_degenerate(a.name, b.name, ba, int(rows.size), "pair up")
    assert E is not None
    # Clock rate: the offset that best fits E in windows of the flight.
    delta, slope = _refine_timing_pair(a, b, E, delta, params, allowed)
    all_rows, ba, bb = _pair_rows(a, b, np.arange(n), delta, slope, params.max_gap, allowed)
    sub = np.arange(all_rows.size)
    if sub.size > 4 * params.sample:
        sub = np.sort(rng.choice(sub.size, 4 * params.sample, replace=False))
    E, inl = _essential(ba[sub], bb[sub], params.ransac_px / f, params.seed)
    if E is None or inl.sum() < params.min_common:
        raise SelfCalError(
            f"{b.name}: only {int(inl.sum())} sightings fit an epipolar geometry with {a.name}, "
            f"need {params.min_common}"
        )
    xa = ba[sub][inl, :2] / ba[sub][inl, 2:3]
    xb = bb[sub][inl, :2] / bb[sub][inl, 2:3]
    _, R, t, _ = cv2.recoverPose(E, xa, xb, np.eye(3))
    t = t.ravel() / np.linalg.norm(t)
    # triangulate every row that fits the final geometry
    E_full = _skew3(t) @ R
    ok = _epipolar_angle(E_full, ba, bb) < 2.0 * params.ransac_px / f
    C_b = -R.T @ t
    X, ang = triangulate_rays(np.zeros(3), ba[ok], C_b, bb[ok] @ R)
    good = np.all(np.isfinite(X), axis=1) & (ang > math.radians(0.5))
    X = X[good]
    a_rows = all_rows[ok][good]
    # one point per a-row: several b tracks may fit one a-row (ghosts); keep the first
    a_rows, first = np.unique(a_rows, return_index=True)
    X = X[first]
    if a_rows.size < params.min_common:
        raise SelfCalError(
            f"{b.name}: only {a_rows.size} sightings shared with {a.name} triangulate "
            "(cameras too close together for the flight's range?)"
        )
    _check_not_degenerate(
        a.name, b.name, a.bearing[a_rows], int(np.unique(all_rows).size), "triangulate"
    )
    return _Pair(R, t, delta, slope, int(inl.sum()), int(sub.size), X, a_rows)


def _skew3(v: np.ndarray) -> np.ndarray:
    return np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])


def _check_not_degenerate(
    name: str, partner: str, bearings: np.ndarray, n_of: int, what: str
) -> None:
    """Refuse a pair whose sightings in ``name`` span (almost) only a plane.

    A straight flight and the camera centre span a plane: its bearings have no
    third dimension, and the epipolar geometry is not determined by them. The
    measure is the smallest singular value of the bearings against the largest
    (1 % needed). When most of the ``n_of`` sightings were used that is the
    flight's shape ("degenerate flight"); when only a few of them ``what`` (a weak
    pair fit, most sightings rejected), it is blamed on the pair, so that another
    partner is tried.

    Raises:
        SelfCalError: the bearings span less than 1 % out of one plane.
    """
    sv = np.linalg.svd(bearings, compute_uv=False)
    ratio = float(sv[2] / sv[0]) if sv.size >= 3 and sv[0] > 0 else 0.0
    if ratio >= 0.01:
        return
    k = int(bearings.shape[0])
    spread = f"spanning {100 * ratio:.2f} % out of one plane through {name} (need 1 %)"
    if k >= 0.5 * n_of:
        raise SelfCalError(
            f"degenerate flight: {k} of {n_of} {name} sightings {what} with {partner}, "
            f"{spread}: seen from {name} the flight is one straight line "
            "(fly a curved, climbing path)"
        )
    raise SelfCalError(
        f"{partner}: only {k} of {n_of} {name} sightings {what} with {partner}, {spread}: "
        "too weak a pair fit to place the pair"
    )


def _window_grid(params: SelfCalParams) -> np.ndarray:
    half = max(3.0 * params.offset_step, 0.05)
    return np.linspace(-half, half, 61)


def _track_offsets(
    t: np.ndarray,
    start: float,
    cost: Callable[[np.ndarray, float], tuple[float, int]],
    cap: float,
    params: SelfCalParams,
) -> tuple[float, float]:
    """Clock offset as a line in time, ``offset(t) = a + b t``.

    The best offset of each ``rate_window`` s window (the lowest mean capped error,
    ``cost(rows, offset)``) is searched around the line predicted by the windows
    already fitted, outward from the window that fits ``start`` best: a 0.1 % rate
    error drifts only 10 ms per 10 s window but most of a second over a
    quarter-hour flight, far outside any single window's search. Windows whose best
    error is not well below ``cap`` (no fit) are left out of the line.
    """
    if t.size == 0:
        return start, 0.0
    span = float(t.max() - t.min())
    n_win = max(1, int(span // params.rate_window))
    edges = np.linspace(t.min(), t.max() + 1e-9, n_win + 1)
    rows = []
    for w in range(n_win):
        r = np.flatnonzero((t >= edges[w]) & (t < edges[w + 1]))
        rows.append(r[:: r.size // 300 + 1] if r.size > 300 else r)
    centres_all = 0.5 * (edges[:-1] + edges[1:])
    seed = [cost(r, start)[0] if r.size else np.inf for r in rows]
    w0 = int(np.argmin(seed))
    order = [w0]
    for k in range(1, n_win):
        order += [w for w in (w0 + k, w0 - k) if 0 <= w < n_win]
    grid = _window_grid(params)
    centres: list[float] = []
    best: list[float] = []
    weight: list[float] = []
    for w in order:
        if rows[w].size == 0:
            continue
        if len(centres) >= 2:
            a0, b0 = _timing_fit(
                np.array(centres), np.array(best), np.array(weight), params.estimate_rate
            )
            pred = a0 + b0 * centres_all[w]
        elif centres:
            pred = best[0]
        else:
            pred = start
        costs = np.full(grid.size, np.inf)
        counts = np.zeros(grid.size)
        for i, g in enumerate(grid):
            costs[i], counts[i] = cost(rows[w], pred + g)
        i = int(np.argmin(costs))
        if costs[i] < 0.5 * cap:
            centres.append(float(centres_all[w]))
            best.append(float(pred + grid[i]))
            weight.append(float(counts[i]))
    if not centres:
        return start, 0.0
    return _timing_fit(np.array(centres), np.array(best), np.array(weight), params.estimate_rate)


def _refine_timing_pair(
    a: CameraTracks,
    b: CameraTracks,
    E: np.ndarray,
    delta: float,
    params: SelfCalParams,
    allowed: np.ndarray | None = None,
) -> tuple[float, float]:
    """Offset of ``b``'s clock against ``a``'s as a line in time, against a fixed E
    (with ``allowed``: over the sightings of corresponding tracks only)."""
    cap = 3 * params.coarse_px / _focal(a)

    def cost(rows: np.ndarray, d: float) -> tuple[float, int]:
        r, ba, bb = _pair_rows(a, b, rows, d, 0.0, params.max_gap, allowed)
        if r.size < 10:
            return np.inf, 0
        err = _epipolar_angle(E, ba, bb)
        # per a-row the best b track (ghost pairs of several UAVs)
        best_err = np.full(rows.size, np.inf)
        np.minimum.at(best_err, np.searchsorted(rows, r), err)
        e = best_err[np.isfinite(best_err)]
        return float(np.mean(np.minimum(e, cap))), int(e.size)

    return _track_offsets(a.t, delta, cost, cap, params)


# --------------------------------------------------------------- trajectory


@dataclass
class _Nodes:
    """Piecewise-linear trajectory: nodes sorted by (segment, time)."""

    T: np.ndarray
    P: np.ndarray
    seg: np.ndarray
    bounds: np.ndarray

    @classmethod
    def build(cls, T: np.ndarray, P: np.ndarray, seg: np.ndarray) -> _Nodes:
        order = np.lexsort((T, seg))
        T, P, seg = T[order], P[order], seg[order]
        _, dense = np.unique(seg, return_inverse=True)
        bounds = np.concatenate([[0], np.cumsum(np.bincount(dense))]).astype(np.int64)
        return cls(T, P, dense.astype(np.int64), bounds)

    @property
    def n_segments(self) -> int:
        return int(self.bounds.size - 1)

    def brackets(self, tau: np.ndarray, max_gap: float) -> tuple[np.ndarray, np.ndarray]:
        """(query, k0) pairs: node k0 and k0 + 1 of one segment bracket ``tau[query]``."""
        qs, ks = [], []
        for s in range(self.n_segments):
            lo, hi = self.bounds[s], self.bounds[s + 1]
            if hi - lo < 2:
                continue
            tt = self.T[lo:hi]
            i = np.searchsorted(tt, tau, side="right") - 1
            # a sample exactly on the last node belongs to the last interval
            i = np.where((i == tt.size - 1) & (tau == tt[-1]), tt.size - 2, i)
            inside = (i >= 0) & (i < tt.size - 1)
            i = np.clip(i, 0, tt.size - 2)
            q = np.flatnonzero(inside)
            qs.append(q)
            ks.append(i[q] + lo)
        if not qs:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(qs), np.concatenate(ks)

    def at(self, k0: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Points at ``tau`` between nodes k0, k0+1: (X, weight w of k0+1, velocity)."""
        dt = self.T[k0 + 1] - self.T[k0]
        w = (tau - self.T[k0]) / dt
        V = (self.P[k0 + 1] - self.P[k0]) / dt[:, None]
        return self.P[k0] + w[:, None] * (self.P[k0 + 1] - self.P[k0]), w, V


# --------------------------------------------------------------- registration


def _angles_to(cam_R: np.ndarray, cam_C: np.ndarray, b: np.ndarray, X: np.ndarray) -> np.ndarray:
    d = unit((X - cam_C) @ cam_R)
    return np.arccos(np.clip(np.sum(d * b, axis=1), -1.0, 1.0))


def _pnp(
    b: np.ndarray, X: np.ndarray, thr: float, seed: int, iters: int = 300
) -> tuple[Pose | None, np.ndarray]:
    x, ok = _plane(b)
    idx = np.flatnonzero(ok & np.all(np.isfinite(X), axis=1))
    inl = np.zeros(b.shape[0], dtype=bool)
    if idx.size < 6:
        return None, inl
    cv2.setRNGSeed(seed)
    found, rvec, tvec, inliers = cv2.solvePnPRansac(
        X[idx].astype(np.float64),
        (b[idx, :2] / b[idx, 2:3]).astype(np.float64),
        np.eye(3),
        None,
        iterationsCount=iters,
        reprojectionError=thr,
        confidence=0.999,
        flags=cv2.SOLVEPNP_EPNP,
    )
    if not found or inliers is None or len(inliers) < 6:
        return None, inl
    Rt, _ = cv2.Rodrigues(rvec)
    inl[idx[inliers.ravel()]] = True
    return Pose(-Rt.T @ tvec.ravel(), Rt.T), inl


def register_camera(
    ct: CameraTracks, nodes: _Nodes, params: SelfCalParams, rng: np.random.Generator
) -> tuple[Pose, float, float, int]:
    """Pose, clock (offset, rate) and inliers of a camera against the trajectory.

    Raises:
        SelfCalError: too few sightings in common with the trajectory, or none that
            fit a pose at any clock offset.
    """
    f = _focal(ct)
    near = (ct.t >= nodes.T.min() - params.max_offset) & (ct.t <= nodes.T.max() + params.max_offset)
    rows = _search_rows(ct.t, near, params, rng)
    grid = np.arange(-params.max_offset, params.max_offset + 1e-9, params.offset_step)

    def rows_at(sel: np.ndarray, off: float, rate: float):
        t = ct.t[sel]
        q, k0 = nodes.brackets(t + off + rate * t, params.max_gap)
        X, _, _ = nodes.at(k0, (t + off + rate * t)[q])
        return sel[q], X

    scores = np.zeros(grid.size, dtype=np.int64)
    most = 0
    for i, off in enumerate(grid):
        r, X = rows_at(rows, off, 0.0)
        most = max(most, r.size)
        if r.size < params.min_common:
            continue
        _, inl = _pnp(ct.bearing[r], X, params.coarse_px / f, params.seed, _SEARCH_ITERS // 2)
        scores[i] = int(inl.sum())
    if most < params.min_common:
        raise SelfCalError(
            f"{ct.name}: {most} sightings in common with the reconstructed flight at any "
            f"clock offset within +-{params.max_offset:g} s, need {params.min_common}"
        )
    if scores.max() < max(params.min_common, params.min_inlier_ratio * most):
        raise SelfCalError(
            f"{ct.name}: its sightings fit no camera pose at any clock offset within "
            f"+-{params.max_offset:g} s (best {int(scores.max())} of {most} inliers)"
        )
    off = _plateau_centre(grid, scores)
    r, X = rows_at(rows, off, 0.0)
    pose, inl = _pnp(ct.bearing[r], X, params.coarse_px / f, params.seed)
    assert pose is not None
    # clock rate: the offset per window at this pose, tracked along the flight
    cap = 3 * params.coarse_px / f

    def cost(sel: np.ndarray, o: float) -> tuple[float, int]:
        t = ct.t[sel]
        q, k0 = nodes.brackets(t + o, params.max_gap)
        if q.size < 10:
            return np.inf, 0
        X, _, _ = nodes.at(k0, (t + o)[q])
        err = _angles_to(pose.rotation, pose.position, ct.bearing[sel[q]], X)
        best_err = np.full(sel.size, np.inf)
        np.minimum.at(best_err, q, err)
        e = best_err[np.isfinite(best_err)]
        return float(np.mean(np.minimum(e, cap))), int(e.size)

    off, rate = _track_offsets(ct.t, off, cost, cap, params)
    sel = np.arange(len(ct))
    if sel.size > 4 * params.sample:
        sel = np.sort(rng.choice(sel.size, 4 * params.sample, replace=False))
    r, X = rows_at(sel, off, rate)
    pose2, inl = _pnp(ct.bearing[r], X, params.ransac_px / f, params.seed)
    if pose2 is None or inl.sum() < params.min_common:
        raise SelfCalError(
            f"{ct.name}: only {int(inl.sum())} sightings fit a pose against the flight, "
            f"need {params.min_common}"
        )
    # PnP returns x_cam = R^T (X - C) in the nodes' frame: offset convention tau = t + off
    return pose2, off, rate, int(inl.sum())


# ------------------------------------------------------------ bundle adjustment


@dataclass
class _BAState:
    names: list[str]
    cams: list[Camera]  # current poses and intrinsics
    free: np.ndarray  # (n,) bool: clock adjusted (all but the reference)
    offset: np.ndarray
    rate: np.ndarray
    nodes: _Nodes
    # surveyed positions (name -> (3,)): with >= 3 of them every pose is adjusted and
    # the survey fixes the gauge; otherwise the reference pose is held
    anchors: dict = field(default_factory=dict)
    given: dict = field(default_factory=dict)  # name -> Intrinsics as given (prior centre)

    @property
    def pose_free(self) -> np.ndarray:
        if len([n for n in self.names if n in self.anchors]) >= 3:
            return np.ones(len(self.names), dtype=bool)
        return self.free.copy()

    def select(self, keep: Sequence[int]) -> _BAState:
        return _BAState(
            [self.names[i] for i in keep], [self.cams[i] for i in keep], self.free[keep],
            self.offset[keep], self.rate[keep], self.nodes, self.anchors, self.given,
        )  # fmt: skip


class _Adjustment:
    """One least-squares problem over a fixed assignment of sightings to node intervals."""

    def __init__(
        self,
        st: _BAState,
        cam: np.ndarray,
        t: np.ndarray,
        uv: np.ndarray,
        k0: np.ndarray,
        params: SelfCalParams,
        scale_pair: tuple[int, int, float] | None,
    ) -> None:
        self.st, self.cam, self.t, self.uv, self.k0, self.params = st, cam, t, uv, k0, params
        self.scale_pair = scale_pair
        n = len(st.cams)
        self.n_cam = n
        self.pose_free = st.pose_free
        self.pose_idx = np.cumsum(self.pose_free) - 1  # index among adjusted poses
        self.free_idx = np.cumsum(st.free) - 1  # index among adjusted clocks
        self.n_pose = 6 * int(self.pose_free.sum())
        self.n_time = 2 * int(st.free.sum())
        self.n_intr = 3 * n if params.refine_intrinsics else 0
        self.off_pose = 0
        self.off_time = self.n_pose
        self.off_intr = self.n_pose + self.n_time
        self.off_pts = self.off_intr + self.n_intr
        self.n_nodes = st.nodes.P.shape[0]
        self.rebase()
        # acceleration prior on consecutive node triples of one segment
        nd = st.nodes
        k = np.arange(1, self.n_nodes - 1)
        same = (nd.seg[k - 1] == nd.seg[k]) & (nd.seg[k + 1] == nd.seg[k])
        k = k[same]
        dt1 = nd.T[k] - nd.T[k - 1]
        dt2 = nd.T[k + 1] - nd.T[k]
        lim = 1.5 / params.node_rate
        ok = (dt1 > 0) & (dt2 > 0) & (dt1 <= lim) & (dt2 <= lim)
        k, dt1, dt2 = k[ok], dt1[ok], dt2[ok]
        h = 0.5 * (dt1 + dt2)
        # second divided difference: acceleration = c_m P_{k-1} + c_0 P_k + c_p P_{k+1}
        wgt = 1.0 / params.accel_sigma
        self.prior_k = k
        self.prior_c = (
            np.stack([1 / (dt1 * h), -(1 / dt1 + 1 / dt2) / h, 1 / (dt2 * h)], axis=1) * wgt
        )

    def rebase(self) -> None:
        """Take the state's current values as the origin of the parameters (so that the
        left-perturbation Jacobian of the rotations is exact at x = 0)."""
        st = self.st
        self.R0 = np.array([c.pose.rotation for c in st.cams])
        self.C0 = np.array([c.pose.position for c in st.cams])
        self.K0 = [c.intrinsics for c in st.cams]
        self.x0 = np.concatenate(
            [
                np.zeros(self.n_pose),
                np.zeros(self.n_time),
                np.zeros(self.n_intr),
                st.nodes.P.ravel(),
            ]
        )
        self.base_offset = st.offset.copy()
        self.base_rate = st.rate.copy()
        self._cache: tuple[np.ndarray, np.ndarray, scipy.sparse.csr_matrix] | None = None

    def unpack(self, x: np.ndarray):
        R = self.R0.copy()
        C = self.C0.copy()
        off = self.base_offset.copy()
        rate = self.base_rate.copy()
        pf = np.flatnonzero(self.pose_free)
        if pf.size:
            p = x[: self.n_pose].reshape(-1, 6)
            R[pf] = rotvec_to_matrix(p[:, :3]) @ self.R0[pf]
            C[pf] = self.C0[pf] + p[:, 3:]
        free = np.flatnonzero(self.st.free)
        if free.size:
            tm = x[self.off_time : self.off_intr].reshape(-1, 2)
            off[free] = self.base_offset[free] + tm[:, 0]
            rate[free] = self.base_rate[free] + tm[:, 1]
        intr = list(self.K0)
        if self.n_intr:
            q = x[self.off_intr : self.off_pts].reshape(-1, 3)
            intr = [_adjusted(k, q[i]) for i, k in enumerate(self.K0)]
        P = x[self.off_pts :].reshape(-1, 3)
        return R, C, off, rate, intr, P

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, scipy.sparse.csr_matrix]:
        if self._cache is not None and np.array_equal(self._cache[0], x):
            return self._cache[1], self._cache[2]
        R, C, off, rate, intr, P = self.unpack(x)
        cam, t, k0 = self.cam, self.t, self.k0
        nd = self.st.nodes
        tau = t + off[cam] + rate[cam] * t
        dtn = nd.T[k0 + 1] - nd.T[k0]
        w = (tau - nd.T[k0]) / dtn
        dP = P[k0 + 1] - P[k0]
        X = P[k0] + w[:, None] * dP
        V = dP / dtn[:, None]
        d = X - C[cam]
        Xc = np.einsum("nji,nj->ni", R[cam], d)  # R^T d
        m = cam.size
        proj = np.empty((m, 2))
        Jc = np.empty((m, 2, 3))
        for i in range(self.n_cam):  # a few cameras, each projection vectorised
            sel = cam == i
            if sel.any():
                c = Camera(self.st.names[i], intr[i], Pose(np.zeros(3), np.eye(3)))
                proj[sel], Jc[sel] = c.project_camera_jacobian(Xc[sel])
        res = proj - self.uv
        bad = ~np.all(np.isfinite(res), axis=1)
        res[bad] = 0.0
        Jc[bad] = 0.0
        J_pt = np.einsum("nij,nkj->nik", Jc, R[cam])  # Jc R^T
        a0, a1, a2 = J_pt[:, :, 0], J_pt[:, :, 1], J_pt[:, :, 2]
        d0, d1, d2 = d[:, 0:1], d[:, 1:2], d[:, 2:3]
        J_rot = np.stack([a1 * d2 - a2 * d1, a2 * d0 - a0 * d2, a0 * d1 - a1 * d0], axis=2)
        J_tau = np.einsum("nij,nj->ni", J_pt, V)
        rows_r, cols_r, vals_r = [], [], []

        def put(rows: np.ndarray, cols: np.ndarray, vals: np.ndarray) -> None:
            rows_r.append(np.ravel(rows))
            cols_r.append(np.ravel(cols))
            vals_r.append(np.ravel(vals))

        r2 = np.arange(2 * m).reshape(m, 2)
        if self.n_pose:
            fr = self.pose_free[cam]
            base = self.off_pose + 6 * self.pose_idx[cam]
            J6 = np.concatenate([J_rot, -J_pt], axis=2)[fr]
            rr = np.repeat(r2[fr][:, :, None], 6, axis=2)
            cc = np.broadcast_to((base[fr][:, None] + np.arange(6))[:, None, :], rr.shape)
            put(rr, cc, J6)
        if self.n_time:
            fr = self.st.free[cam]
            base_t = self.off_time + 2 * self.free_idx[cam]
            Jt = np.stack([J_tau, J_tau * t[:, None]], axis=2)[fr]
            rr = np.repeat(r2[fr][:, :, None], 2, axis=2)
            cc = np.broadcast_to((base_t[fr][:, None] + np.arange(2))[:, None, :], rr.shape)
            put(rr, cc, Jt)
        if self.n_intr:
            K = np.array([k.K for k in intr])
            cxy = K[cam][:, :2, 2]
            # fx = fx0 exp(s), fy = fy0 exp(s): d uv / d s = uv - c; d uv / d c = I
            Ji = np.zeros((m, 2, 3))
            Ji[:, :, 0] = (proj - cxy) * ~bad[:, None]
            Ji[:, 0, 1] = 1.0
            Ji[:, 1, 2] = 1.0
            rr = np.repeat(r2[:, :, None], 3, axis=2)
            cc = np.broadcast_to(
                (self.off_intr + 3 * cam[:, None] + np.arange(3))[:, None, :], rr.shape
            )
            put(rr, cc, Ji)
        for kk, wk in ((k0, 1.0 - w), (k0 + 1, w)):
            Jn = J_pt * wk[:, None, None]
            # the interval's velocity moves with the nodes too: d tau-term is in w only
            rr = np.repeat(r2[:, :, None], 3, axis=2)
            cc = np.broadcast_to(
                (self.off_pts + 3 * kk[:, None] + np.arange(3))[:, None, :], rr.shape
            )
            put(rr, cc, Jn)
        # acceleration prior
        pk = self.prior_k
        nprior = pk.size
        acc = (
            self.prior_c[:, 0:1] * P[pk - 1]
            + self.prior_c[:, 1:2] * P[pk]
            + self.prior_c[:, 2:3] * P[pk + 1]
        )
        row0 = 2 * m
        pr = row0 + np.arange(3 * nprior).reshape(nprior, 3)
        for j, dk in enumerate((-1, 0, 1)):
            cc = self.off_pts + 3 * (pk + dk)[:, None] + np.arange(3)
            put(pr, cc, np.repeat(self.prior_c[:, j], 3))
        extra = []
        nrow = row0 + 3 * nprior
        if self.scale_pair is not None:
            ia, ib, length = self.scale_pair
            diff = C[ib] - C[ia]
            dist = float(np.linalg.norm(diff))
            sigma = 1e-4 * length
            extra.append((dist - length) / sigma)
            g = diff / (dist * sigma)
            for ci, sign in ((ia, -1.0), (ib, 1.0)):
                if self.pose_free[ci]:
                    put(
                        np.full(3, nrow),
                        self.off_pose + 6 * self.pose_idx[ci] + 3 + np.arange(3),
                        sign * g,
                    )
            nrow += 1
        # surveyed camera positions
        sig = self.params.survey_sigma
        for i, name in enumerate(self.st.names):
            if name in self.st.anchors and self.pose_free[i]:
                extra.extend((C[i] - np.asarray(self.st.anchors[name], float)) / sig)
                put(
                    nrow + np.arange(3),
                    self.off_pose + 6 * self.pose_idx[i] + 3 + np.arange(3),
                    np.full(3, 1.0 / sig),
                )
                nrow += 3
        # refined intrinsics stay near the given ones (a flight constrains them weakly)
        if self.n_intr:
            sf, sc = self.params.focal_sigma, self.params.principal_sigma
            for i, name in enumerate(self.st.names):
                g0 = self.st.given.get(name, self.K0[i])
                cur = intr[i]
                w_px = sc * cur.width
                extra.extend(
                    [
                        math.log(cur.fx / g0.fx) / sf,
                        (cur.cx - g0.cx) / w_px,
                        (cur.cy - g0.cy) / w_px,
                    ]
                )
                put(
                    nrow + np.arange(3),
                    self.off_intr + 3 * i + np.arange(3),
                    np.array([1.0 / sf, 1.0 / w_px, 1.0 / w_px]),
                )
                nrow += 3
        r = np.concatenate([res.ravel(), acc.ravel(), np.array(extra)])
        J = scipy.sparse.csr_matrix(
            (np.concatenate(vals_r), (np.concatenate(rows_r), np.concatenate(cols_r))),
            shape=(nrow, self.x0.size),
        )
        self._cache = (x.copy(), r, J)
        return r, J

    def _robust(self, r: np.ndarray) -> tuple[float, np.ndarray]:
        """Huber cost of the sightings (on each 2D residual's length) plus the plain
        squares of the prior rows, and the IRLS weight of every residual row."""
        m = self.cam.size
        k = self.params.loss_px
        e = np.linalg.norm(r[: 2 * m].reshape(m, 2), axis=1)
        rho = np.where(e <= k, e * e, 2.0 * k * e - k * k)
        w = np.ones(r.size)
        w[: 2 * m] = np.repeat(np.where(e <= k, 1.0, k / np.maximum(e, 1e-12)), 2)
        return float(rho.sum() + np.sum(r[2 * m :] ** 2)), w

    def solve_lm(self) -> tuple[np.ndarray, dict]:
        """Levenberg-Marquardt with IRLS Huber weights and a sparse direct solve of the
        normal equations (the arrow-shaped J^T W J: banded trajectory block, a few
        dense camera rows, factorised by SuperLU with COLAMD ordering)."""
        tic = time.perf_counter()
        m = self.cam.size
        x = self.x0.copy()
        r, J = self.evaluate(x)
        cost, w = self._robust(r)
        initial_rms = float(np.sqrt(np.mean(r[: 2 * m] ** 2) * 2)) if m else 0.0
        lam = 1e-4
        nfev = 1
        status = 0
        it = 0
        while it < self.params.max_nfev:
            it += 1
            JW = scipy.sparse.diags(w) @ J
            H = (J.T @ JW).tocsc()
            g = JW.T @ r
            d = H.diagonal()
            dmax = float(d.max(initial=0.0))
            improved = False
            while lam < 1e10:
                A = H + scipy.sparse.diags(lam * (d + 1e-9 * dmax + 1e-12))
                step = _solve_arrow(A, -g, self.off_pts)
                if not np.all(np.isfinite(step)):
                    lam *= 10.0
                    continue
                r_t, J_t = self.evaluate(x + step)
                nfev += 1
                cost_t, w_t = self._robust(r_t)
                if cost_t < cost:
                    rel = (cost - cost_t) / max(cost, 1e-300)
                    x = x + step
                    r, J, w = r_t, J_t, w_t
                    cost = cost_t
                    lam = max(lam / 3.0, 1e-12)
                    improved = True
                    # re-linearise the rotations about the new poses
                    self.apply(x)
                    self.rebase()
                    x = self.x0.copy()
                    r, J = self.evaluate(x)
                    break
                lam *= 5.0
            if not improved:
                status = 2
                break
            if rel < 1e-7:
                status = 1
                break
        info = {
            "solver": "lm",
            "seconds": time.perf_counter() - tic,
            "iterations": it,
            "nfev": nfev,
            "n_residuals": int(r.size),
            "n_sightings": int(m),
            "n_parameters": int(x.size),
            "initial_rms_px": initial_rms,
            "final_rms_px": float(np.sqrt(np.mean(r[: 2 * m] ** 2) * 2)) if m else 0.0,
            "converged": status in (1, 2),
        }
        return x, info

    def solve(self) -> tuple[np.ndarray, dict]:
        if self.params.solver == "lm":
            return self.solve_lm()
        n_res = 2 * self.cam.size

        def fun(x):
            return self.evaluate(x)[0]

        def jac(x):
            return self.evaluate(x)[1]

        t0 = time.perf_counter()
        sol = least_squares(
            fun,
            self.x0,
            jac=jac,
            method="trf",
            loss="soft_l1",
            f_scale=self.params.loss_px,
            x_scale="jac",
            tr_solver="lsmr",
            max_nfev=self.params.max_nfev,
            ftol=1e-6,
            xtol=1e-8,
            gtol=1e-8,
        )
        info = {
            "seconds": time.perf_counter() - t0,
            "nfev": int(sol.nfev),
            "n_residuals": int(sol.fun.size),
            "n_sightings": int(self.cam.size),
            "n_parameters": int(self.x0.size),
            "initial_rms_px": float(np.sqrt(np.mean(fun(self.x0)[:n_res] ** 2) * 2)),
            "final_rms_px": float(np.sqrt(np.mean(sol.fun[:n_res] ** 2) * 2)),
            "status": int(sol.status),
            "solver": "trf",
        }
        return sol.x, info

    def apply(self, x: np.ndarray) -> None:
        R, C, off, rate, intr, P = self.unpack(x)
        st = self.st
        st.cams = [
            Camera(c.name, intr[i], Pose(C[i], _orthonormal(R[i]))) for i, c in enumerate(st.cams)
        ]
        st.offset, st.rate = off, rate
        st.nodes = _Nodes(st.nodes.T, P.copy(), st.nodes.seg, st.nodes.bounds)

    def residuals_px(self, x: np.ndarray) -> np.ndarray:
        r = self.evaluate(x)[0][: 2 * self.cam.size].reshape(-1, 2)
        return np.linalg.norm(r, axis=1)


def _solve_arrow(A: scipy.sparse.spmatrix, b: np.ndarray, n_cam: int) -> np.ndarray:
    """Solve the symmetric positive definite ``A x = b`` whose first ``n_cam`` unknowns
    (cameras, clocks, intrinsics) couple to everything and whose rest (trajectory
    nodes in time order) form a narrow band: banded Cholesky of the node block and
    a dense Schur complement on the camera block (Triggs et al. 2000, sec. 6.1)."""
    from scipy.linalg import cho_factor, cho_solve, solveh_banded

    A = A.tocsr()
    D = A[:n_cam, :n_cam].toarray()
    B = A[n_cam:, :n_cam].toarray()
    N = A[n_cam:, n_cam:].tocoo()
    n = N.shape[0]
    upper = N.row <= N.col
    r, c, v = N.row[upper], N.col[upper], N.data[upper]
    u = int((c - r).max(initial=0))
    ab = np.zeros((u + 1, n))
    np.add.at(ab, (u + r - c, c), v)
    rhs = np.hstack([B, b[n_cam:, None]])
    sol = solveh_banded(ab, rhs, check_finite=False)
    XB, xg = sol[:, :n_cam], sol[:, n_cam]
    if n_cam == 0:
        return xg
    S = D - B.T @ XB
    dc = cho_solve(cho_factor(S), b[:n_cam] - B.T @ xg)
    return np.concatenate([dc, xg - XB @ dc])


def _clock_sigmas(adj: _Adjustment, x: np.ndarray) -> dict[str, dict[str, float]]:
    """1-sigma of each adjusted camera's clock offset (s) and position (m) at ``x``.

    The camera block of the inverse Gauss-Newton matrix (Schur complement of the
    trajectory block, as in :func:`_solve_arrow`) scaled by the residual variance
    per pixel coordinate. A flight that hardly fixes a camera's clock (one smooth
    arc: a shift in time slides the sightings along it and the poses absorb the
    rest) fits at a tiny rms all the same; this is what shows it.
    """
    from scipy.linalg import solveh_banded

    m = adj.cam.size
    r, J = adj.evaluate(x)
    _, w = adj._robust(r)
    n_cam = adj.off_pts
    if n_cam == 0 or m == 0:
        return {}
    A = (J.T @ (scipy.sparse.diags(w) @ J)).tocsr()
    D = A[:n_cam, :n_cam].toarray()
    B = A[n_cam:, :n_cam].toarray()
    N = A[n_cam:, n_cam:].tocoo()
    upper = N.row <= N.col
    rr, cc, vv = N.row[upper], N.col[upper], N.data[upper]
    u = int((cc - rr).max(initial=0))
    ab = np.zeros((u + 1, N.shape[0]))
    np.add.at(ab, (u + rr - cc, cc), vv)
    try:
        XB = solveh_banded(ab, B, check_finite=False)
        cov = np.linalg.pinv(D - B.T @ XB, rcond=1e-12)
    except (np.linalg.LinAlgError, ValueError):
        return {}
    var = float(np.sum(w[: 2 * m] * r[: 2 * m] ** 2) / max(2 * m - x.size, 1))
    out: dict[str, dict[str, float]] = {}
    for i, name in enumerate(adj.st.names):
        entry: dict[str, float] = {}
        if adj.st.free[i]:
            k = adj.off_time + 2 * adj.free_idx[i]
            entry["offset_s"] = math.sqrt(max(cov[k, k], 0.0) * var)
        if adj.pose_free[i]:
            k = adj.off_pose + 6 * adj.pose_idx[i] + 3
            entry["position_m"] = math.sqrt(max(np.trace(cov[k : k + 3, k : k + 3]), 0.0) * var)
        out[name] = entry
    return out


def _orthonormal(R: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(R)
    out = U @ Vt
    return out if np.linalg.det(out) > 0 else U @ np.diag([1, 1, -1]) @ Vt


def _adjusted(intr: Intrinsics, q: np.ndarray) -> Intrinsics:
    K = intr.K.copy()
    s = math.exp(float(q[0]))
    K[0, 0] *= s
    K[1, 1] *= s
    K[0, 1] *= s
    K[0, 2] += q[1]
    K[1, 2] += q[2]
    return Intrinsics(intr.width, intr.height, K, intr.model, intr.D, intr.name)


def _assign(
    st: _BAState, tracks: Sequence[CameraTracks], gate_px: float, max_gap: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Every sighting of every camera to the node interval (of any segment) that explains
    it best; sightings farther than ``gate_px`` from every segment are left out.

    Returns camera index, local time, pixels, k0 and residual (px) per kept sighting.
    """
    cams, ts, uvs, ks, errs = [], [], [], [], []
    for i, ct in enumerate(tracks):
        if len(ct) == 0:
            continue
        tau = ct.t + st.offset[i] + st.rate[i] * ct.t
        q, k0 = st.nodes.brackets(tau, max_gap)
        if q.size == 0:
            continue
        X, _, _ = st.nodes.at(k0, tau[q])
        err = np.linalg.norm(st.cams[i].project(X) - ct.uv[q], axis=1)
        err = np.where(np.isfinite(err), err, np.inf)
        order = np.lexsort((err, q))
        q, k0, err = q[order], k0[order], err[order]
        first = np.concatenate([[True], q[1:] != q[:-1]])
        q, k0, err = q[first], k0[first], err[first]
        keep = err <= gate_px
        cams.append(np.full(int(keep.sum()), i))
        ts.append(ct.t[q[keep]])
        uvs.append(ct.uv[q[keep]])
        ks.append(k0[keep])
        errs.append(err[keep])
    if not cams:
        z = np.zeros(0)
        return z.astype(np.int64), z, np.zeros((0, 2)), z.astype(np.int64), z
    return (
        np.concatenate(cams),
        np.concatenate(ts),
        np.vstack(uvs),
        np.concatenate(ks),
        np.concatenate(errs),
    )


# -------------------------------------------------------------- scale and frame


def similarity(src: np.ndarray, dst: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
    """Umeyama (1991) least-squares similarity ``dst ~ s Q src + T`` of (N, 3) point sets."""
    ms, md = src.mean(axis=0), dst.mean(axis=0)
    a, b = src - ms, dst - md
    U, S, Vt = np.linalg.svd(b.T @ a / src.shape[0])
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    Q = U @ D @ Vt
    var = np.mean(np.sum(a * a, axis=1))
    s = float(np.trace(np.diag(S) @ D) / var) if var > 0 else 1.0
    return s, Q, md - s * Q @ ms


def baseline_frame(
    centres: np.ndarray, ia: int, ib: int, metres: float, flight: np.ndarray
) -> tuple[float, np.ndarray, np.ndarray]:
    """Similarity to the baseline world frame: origin at camera ``ia``, scale from the
    measured distance, z along the normal of the cameras' plane on the flight's side
    (the ground array is roughly level), x towards camera ``ib`` in that plane.

    Raises:
        SelfCalError: coincident cameras.
    """
    ab = centres[ib] - centres[ia]
    dist = float(np.linalg.norm(ab))
    if dist <= 0:
        raise SelfCalError("--baseline: the two cameras coincide in the reconstruction")
    s = metres / dist
    c = centres - centres.mean(axis=0)
    sv_u, sv, sv_vt = np.linalg.svd(c, full_matrices=True)
    if centres.shape[0] >= 3 and sv[1] > 1e-3 * sv[0]:
        up = sv_vt[2]
    else:
        # two (or collinear) cameras: the direction most perpendicular to the
        # baseline towards the flight
        m = flight.mean(axis=0) - centres[ia]
        up = m - (m @ ab) / (ab @ ab) * ab
    up = up / np.linalg.norm(up)
    if np.nanmean((flight - centres.mean(axis=0)) @ up) < 0:
        up = -up
    x = ab - (ab @ up) * up
    x = x / np.linalg.norm(x)
    y = np.cross(up, x)
    Q = np.stack([x, y, up])  # rows: world axes in the reconstruction frame
    return s, Q, -s * Q @ centres[ia]


# --------------------------------------------------------------------- driver


def _group_frames(
    frames: Iterable[DetectionFrame],
) -> tuple[dict[str, list[DetectionFrame]], float]:
    per: dict[str, list[DetectionFrame]] = {}
    t0 = math.inf
    for fr in frames:
        per.setdefault(fr.camera, []).append(fr)
        t0 = min(t0, fr.stamp)
    for v in per.values():
        v.sort(key=lambda f: f.stamp)
    return per, (t0 if math.isfinite(t0) else 0.0)


def _scale_length(scale: BaselineScale | SurveyScale) -> float:
    """The length the scale input fixes: the baseline, or the survey's mean distance."""
    if isinstance(scale, BaselineScale):
        return float(scale.metres)
    c = np.array([np.asarray(v, float) for v in scale.positions.values()])
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    return float(d[d > 0].mean()) if (d > 0).any() else float("nan")


def _pair_length_guess(scale: BaselineScale | SurveyScale, a: str, b: str) -> float:
    if isinstance(scale, BaselineScale):
        return float(scale.metres)
    pos = {k: np.asarray(v, float) for k, v in scale.positions.items()}
    if a in pos and b in pos:
        return float(np.linalg.norm(pos[a] - pos[b])) or 1.0
    c = np.array(list(pos.values()))
    d = np.linalg.norm(c[:, None] - c[None], axis=2)
    return float(d[d > 0].mean()) if (d > 0).any() else 1.0


def grid_nodes(T: np.ndarray, P: np.ndarray, seg: np.ndarray, params: SelfCalParams) -> _Nodes:
    """Trajectory nodes on a uniform ``node_rate`` grid through triangulated points.

    Each segment (a 2D track of the reference camera) is split where its points are
    more than ``max_gap`` apart; node positions start from a 5-point running median
    of the points (robust to the odd bad triangulation), linearly interpolated.
    """
    dt = 1.0 / params.node_rate
    Ts, Ps, Ss = [], [], []
    sid = 0
    for s_ in np.unique(seg):
        sel = np.flatnonzero(seg == s_)
        sel = sel[np.argsort(T[sel])]
        t, p = T[sel], P[sel]
        cuts = np.flatnonzero(np.diff(t) > params.max_gap) + 1
        for part_t, part_p in zip(np.split(t, cuts), np.split(p, cuts)):
            if part_t.size < 5 or part_t[-1] - part_t[0] < 2 * dt:
                continue
            win = np.lib.stride_tricks.sliding_window_view(part_p, 5, axis=0)
            med = np.vstack([part_p[:2], np.median(win, axis=2), part_p[-2:]])
            n = int(math.ceil((part_t[-1] - part_t[0]) / dt)) + 1
            g = part_t[0] + dt * np.arange(n)
            Ts.append(g)
            Ps.append(np.stack([np.interp(g, part_t, med[:, k]) for k in range(3)], axis=1))
            Ss.append(np.full(n, sid))
            sid += 1
    if not Ts:
        raise SelfCalError("the initial pair's trajectory has no stretch long enough for nodes")
    return _Nodes.build(np.concatenate(Ts), np.vstack(Ps), np.concatenate(Ss))


def _adjust_rounds(
    st: _BAState,
    ba_tracks: list[CameraTracks],
    params: SelfCalParams,
    ref: str,
    out_excl: dict[str, str],
    n_rounds: int,
    drop: bool,
    report: StageCallback,
    stage: str,
) -> tuple[_BAState, list[CameraTracks], list[dict], np.ndarray, np.ndarray]:
    """Rounds of (assign sightings to the trajectory, adjust, exclude cameras that do not
    fit); the gate tightens from the coarse search threshold to the outlier threshold.
    ``report`` is told the rounds done under ``stage``."""
    rounds: list[dict] = []
    gate = max(3.0 * params.coarse_px, 4.0 * params.outlier_px)
    inlier_err = np.zeros(0)
    cam_idx = np.zeros(0, np.int64)
    for k in range(n_rounds):
        report(stage, k, n_rounds, "rounds")
        cam_idx, t_obs, uv_obs, k0, _ = _assign(st, ba_tracks, gate, params.max_gap)
        # the adjustment's scale gauge: keep the distance of the first two cameras (the
        # final similarity to the baseline or survey sets the metric scale)
        length = float(np.linalg.norm(st.cams[1].center - st.cams[0].center))
        gauge = None if st.pose_free.all() else (0, 1, length)
        adj = _Adjustment(st, cam_idx, t_obs, uv_obs, k0, params, gauge)
        x, info = adj.solve()
        info["gate_px"] = gate
        info["cameras"] = list(st.names)
        rounds.append(info)
        adj.apply(x)
        inlier_err = adj.residuals_px(x)
        info["sigma"] = _clock_sigmas(adj, x)
        bad = []
        for i, n in enumerate(st.names):
            if not drop or n == ref:
                continue
            n_all = len(ba_tracks[i])
            frac = float(np.sum(inlier_err[cam_idx == i] <= params.outlier_px)) / max(n_all, 1)
            if frac < params.min_inlier_ratio:
                bad.append(i)
                out_excl[n] = (
                    f"{n}: only {100 * frac:.0f} % of its sightings fit the adjusted array "
                    f"at its best clock (offset {st.offset[i]:+.3f} s)"
                )
        if bad:
            keep = [i for i in range(len(st.names)) if i not in bad]
            st = st.select(keep)
            ba_tracks = [ba_tracks[i] for i in keep]
            if len(st.names) < 2:
                raise SelfCalError(
                    "fewer than two cameras fit the adjusted array: " + "; ".join(out_excl.values())
                )
            continue
        gate = max(2.0 * params.outlier_px, 3.0 * params.loss_px)
    report(stage, n_rounds, n_rounds, "rounds")
    return st, ba_tracks, rounds, cam_idx, inlier_err


def _quiet(stage: str, done: int, total: int | None, unit: str) -> None:
    """The progress callback of a caller that asked for none."""


def self_calibrate(
    frames: Iterable[DetectionFrame],
    intrinsics: Mapping[str, Intrinsics],
    scale: BaselineScale | SurveyScale,
    params: SelfCalParams | None = None,
    excluded: Mapping[str, str] | None = None,
    progress: StageCallback | None = None,
) -> SelfCalResult:
    """Calibrate the array from a flight; see the module docstring.

    ``excluded``: cameras already known to be unusable (e.g. missing intrinsics),
    carried into the result. Cameras without intrinsics are excluded here too.
    ``progress`` is told, stage by stage, the cameras tracked (``tracks``), the
    pairs tried (``initial pair``), the adjustment rounds (``pair adjustment``,
    ``bundle adjustment``) and the cameras registered (``registration``).

    Raises:
        SelfCalError: no usable initial pair, a scale that names unplaced cameras,
            or fewer than 3 surveyed cameras placed.
    """
    params = params or SelfCalParams()
    report = progress if progress is not None else _quiet
    rng = np.random.default_rng(params.seed)
    stage: dict[str, float] = {}
    tic = time.perf_counter()
    per, t0 = _group_frames(frames)
    out_excl: dict[str, str] = dict(excluded or {})
    if isinstance(scale, SurveyScale):
        seen = [n for n in scale.positions if n in per]
        if len(seen) < 3:
            raise SelfCalError(
                f"--survey: {len(seen)} of the surveyed cameras ({', '.join(scale.positions)}) "
                "have detections in the flight, need 3"
            )
    if isinstance(scale, BaselineScale):
        for n in (scale.camera_a, scale.camera_b):
            if n not in per:
                raise SelfCalError(
                    f"--baseline: camera {n} has no detections in the flight "
                    f"(cameras: {', '.join(per) or 'none'})"
                )
    for name in per:
        if name not in intrinsics and name not in out_excl:
            out_excl[name] = f"{name}: no intrinsics"
    names = [n for n in per if n in intrinsics and n not in out_excl]
    tracks: dict[str, CameraTracks] = {}
    for n in names:
        report("tracks", len(tracks), len(names), "cameras")
        tracks[n] = link_tracks(n, intrinsics[n], per[n], t0, params)
    report("tracks", len(tracks), len(names), "cameras")
    for n in list(names):
        if len(tracks[n]) < params.min_common:
            out_excl[n] = f"{n}: only {len(tracks[n])} tracked sightings, need {params.min_common}"
            names.remove(n)
    stage["tracks_s"] = time.perf_counter() - tic
    if len(names) < 2:
        raise SelfCalError(
            "fewer than two cameras with usable sightings: "
            + ("; ".join(out_excl.values()) or "no detections")
        )
    names.sort(key=lambda n: -len(tracks[n]))
    # scale cameras first as the pair when they are usable: the pair then carries the scale
    ref = names[0]
    tic = time.perf_counter()
    pair: _Pair | None = None
    partner = None
    pair_errors: dict[str, str] = {}
    for tried, cand in enumerate(names[1:]):
        report("initial pair", tried, None, "pairs")
        try:
            pair = initial_pair(tracks[ref], tracks[cand], params, rng)
            partner = cand
            break
        except SelfCalError as exc:
            if str(exc).startswith("degenerate flight"):
                raise
            pair_errors[cand] = str(exc)
    if pair is None or partner is None:
        raise SelfCalError(
            f"no camera pairs with the reference {ref}: " + "; ".join(pair_errors.values())
        )
    report("initial pair", len(pair_errors) + 1, None, "pairs")
    stage["initial_pair_s"] = time.perf_counter() - tic
    ct_ref = tracks[ref]
    poses: dict[str, Pose] = {
        ref: Pose(np.zeros(3), np.eye(3)),
        partner: Pose(-pair.R.T @ pair.t, pair.R.T),
    }
    # rough metres for the pair (the acceleration prior is in m/s^2); the exact metric
    # frame is fixed once enough cameras are placed
    guess = _pair_length_guess(scale, ref, partner)
    for n in (ref, partner):
        poses[n] = Pose(guess * poses[n].position, poses[n].rotation)
    nodes = grid_nodes(ct_ref.t[pair.a_rows], guess * pair.X, ct_ref.track[pair.a_rows], params)
    # local_b = tau + delta + slope tau  ->  tau = local_b - delta - slope local_b (1st order)
    clock: dict[str, tuple[float, float]] = {ref: (0.0, 0.0), partner: (-pair.delta, -pair.slope)}
    # two-view adjustment first: clock and trajectory of the pair good enough to
    # register the other cameras against
    st = _BAState(
        [ref, partner],
        [Camera(n, intrinsics[n], poses[n]) for n in (ref, partner)],
        np.array([False, True]),
        np.array([0.0, clock[partner][0]]),
        np.array([0.0, clock[partner][1]]),
        nodes,
    )
    tic = time.perf_counter()
    pair_params = dataclasses.replace(params, refine_intrinsics=False)
    st, _, pair_rounds, _, _ = _adjust_rounds(
        st, [tracks[ref], tracks[partner]], pair_params, ref, {}, 2, False, report,
        "pair adjustment",
    )  # fmt: skip
    stage["pair_adjustment_s"] = time.perf_counter() - tic
    nodes = st.nodes
    poses = {c.name: c.pose for c in st.cams}
    clock = {n: (float(st.offset[i]), float(st.rate[i])) for i, n in enumerate(st.names)}
    tic = time.perf_counter()
    others = [n for n in names[1:] if n not in poses]
    for k, n in enumerate(others):
        report("registration", k, len(others), "cameras")
        try:
            pose, off, rate, _ = register_camera(tracks[n], nodes, params, rng)
        except SelfCalError as exc:
            out_excl[n] = str(exc)
            continue
        poses[n] = pose
        clock[n] = (off, rate)
    report("registration", len(others), len(others), "cameras")
    stage["registration_s"] = time.perf_counter() - tic
    placed = [n for n in names if n in poses]
    if isinstance(scale, BaselineScale):
        for n in (scale.camera_a, scale.camera_b):
            if n not in placed:
                raise SelfCalError(
                    f"--baseline: camera {n} could not be placed: {out_excl.get(n, '')}"
                )
    # metric frame before adjustment, so that the acceleration prior is in m/s^2
    centres = np.array([poses[n].position for n in placed])
    s, Q, T = _frame(scale, placed, centres, nodes.P)
    for n in placed:
        p = poses[n]
        poses[n] = Pose(s * Q @ p.position + T, Q @ p.rotation)
    nodes = _Nodes(nodes.T, s * nodes.P @ Q.T + T, nodes.seg, nodes.bounds)
    st = _BAState(
        placed,
        [Camera(n, intrinsics[n], poses[n]) for n in placed],
        np.array([n != ref for n in placed]),
        np.array([clock[n][0] for n in placed]),
        np.array([clock[n][1] for n in placed]),
        nodes,
        dict(scale.positions) if isinstance(scale, SurveyScale) else {},
        {n: intrinsics[n] for n in placed},
    )
    tic = time.perf_counter()
    st, ba_tracks, rounds, cam_idx, inlier_err = _adjust_rounds(
        st, [tracks[n] for n in placed], params, ref, out_excl, params.rounds, True, report,
        "bundle adjustment",
    )  # fmt: skip
    rounds = pair_rounds + rounds
    stage["bundle_adjustment_s"] = time.perf_counter() - tic
    # final re-fix of scale and frame (the adjustment's gauge drifts a little)
    centres = np.array([c.center for c in st.cams])
    s, Q, T = _frame(scale, st.names, centres, st.nodes.P)
    cams_out: dict[str, Camera] = {}
    for c in st.cams:
        cams_out[c.name] = Camera(
            c.name, c.intrinsics, Pose(s * Q @ c.center + T, _orthonormal(Q @ c.pose.rotation))
        )
    P_out = s * st.nodes.P @ Q.T + T
    reports: dict[str, CameraReport] = {}
    for i, n in enumerate(st.names):
        sel = cam_idx == i
        e = inlier_err[sel]
        inl = e <= params.outlier_px
        reports[n] = CameraReport(
            n_sightings=len(ba_tracks[i]),
            n_inliers=int(inl.sum()),
            rms_px=float(np.sqrt(np.mean(e[inl] ** 2))) if inl.any() else float("nan"),
            median_px=float(np.median(e)) if e.size else float("nan"),
            offset=float(st.offset[i]),
            rate=float(st.rate[i]),
        )
    stats = {
        "stages_s": stage,
        "adjustment_rounds": rounds,
        "reference": ref,
        "initial_pair": [ref, partner],
        "pair_errors": pair_errors,  # partners tried before, and why they failed
        "n_trajectory_points": int(P_out.shape[0]),
        "n_segments": int(st.nodes.n_segments),
        "scale_length_m": _scale_length(scale),
        "t0": t0,
    }
    for n in per:
        if n not in cams_out and n not in out_excl:
            out_excl[n] = f"{n}: not placed"
    result = SelfCalResult(
        cams_out, reports, out_excl, ref, t0, P_out, st.nodes.T + t0, st.nodes.seg, stats
    )
    result.status, result.warnings, figures = judge(result, params)
    stats["quality"] = {"status": result.status, "warnings": result.warnings, **figures}
    return result


def time_shift_symmetry(
    T: np.ndarray, P: np.ndarray, seg: np.ndarray, shifts: np.ndarray
) -> tuple[float, float]:
    """How nearly the flight maps onto itself shifted in time: ``(best ratio, shift)``.

    For each shift ``d`` one rigid motion ``M`` is fitted (Kabsch) to all pairs
    ``(P(t), P(t + d))`` of every segment; the ratio is the fit's rms over the rms
    distance the points moved. Near zero, the flight is self-congruent under that
    shift (a constant-speed level circle, helix or straight line; several UAVs on
    different paths are not): then a camera's clock offset trades exactly against
    its pose (it sees ``P(t + d)`` from ``M^-1`` of its pose as it sees ``P(t)``),
    and only the scale input picks one of the solutions, possibly the wrong one.
    """
    best, at = math.inf, float("nan")
    for d in shifts:
        src, dst = [], []
        for k in np.unique(seg):
            sel = seg == k
            t, p = T[sel], P[sel]
            q = (t + d) <= t[-1]
            if q.sum() < 5:
                continue
            src.append(p[q])
            dst.append(np.stack([np.interp(t[q] + d, t, p[:, j]) for j in range(3)], axis=1))
        if not src:
            continue
        a, b = np.vstack(src), np.vstack(dst)
        moved = float(np.sqrt(np.mean(np.sum((b - a) ** 2, axis=1))))
        if moved <= 0:
            continue
        _, Q, Tr = similarity(a, b)  # rotation from the similarity; rigid: re-centre
        Tr = b.mean(axis=0) - Q @ a.mean(axis=0)
        rms = float(np.sqrt(np.mean(np.sum((a @ Q.T + Tr - b) ** 2, axis=1))))
        if rms / moved < best:
            best, at = rms / moved, float(d)
    return best, at


def judge(result: SelfCalResult, params: SelfCalParams) -> tuple[str, list[str], dict]:
    """Whether a finished calibration can be trusted: ``(status, warnings, figures)``.

    The adjustment always converges to *something*; a wrong clock lock or a wrong
    pairing of sightings converges too, to a confident-looking but wrong array. Its
    signs, each named with the measured figure:

    - the final rms over the sightings assigned to the flight is more than twice
      the pair adjustment's (the cameras registered later do not fit the pair's
      trajectory) and above 0.1 ``ransac_px``: suspect; three times and above
      0.25 ``ransac_px``: failed;
    - the final rms is above ``ransac_px`` (worse than the searches assumed): suspect;
    - a clock-rate error (against the reference camera) above ``max_clock_rate``
      (two quartz clocks differ by ~1e-4):
      suspect; above five times that (a wrong lock absorbing geometry): failed;
    - under half of a camera's tracked sightings fit (clutter or a wrong pose): suspect;
    - a camera's position 1-sigma (from the adjustment's covariance at the final rms,
      :func:`_clock_sigmas`) above 0.5 % of the scale length (the baseline, or
      the surveyed cameras' mean distance): suspect;
    - the reconstructed flight maps onto itself under a time shift within
      ``max_offset`` to 5 % of the distance moved (:func:`time_shift_symmetry`:
      one UAV on a constant-speed circle): the clock offsets are ambiguous, suspect.

    ``status`` is ``ok``, ``suspect`` (usable with care; the warnings say why) or
    ``failed`` (clearly unusable).
    """
    rounds = result.stats.get("adjustment_rounds", [])
    pair = [r for r in rounds if len(r.get("cameras", [])) == 2]
    final = rounds[-1]["final_rms_px"] if rounds else float("nan")
    pair_rms = pair[-1]["final_rms_px"] if pair else float("nan")
    failed: list[str] = []
    suspect: list[str] = []
    figures = {"final_rms_px": final, "pair_rms_px": pair_rms, "ransac_px": params.ransac_px}
    if rounds and pair and len(rounds) > len(pair):
        ratio = final / max(pair_rms, 1e-9)
        figures["rms_ratio_to_pair"] = ratio
        msg = (
            f"final rms {final:.3f} px is {ratio:.1f} x the pair adjustment's {pair_rms:.3f} px "
            "(the other cameras do not fit the pair's flight: wrong clock lock or pairing?)"
        )
        if ratio > 3.0 and final > 0.25 * params.ransac_px:
            failed.append(msg)
        elif ratio > 2.0 and final > 0.1 * params.ransac_px:
            suspect.append(msg)
    if final > params.ransac_px:
        suspect.append(f"final rms {final:.3f} px is above ransac_px {params.ransac_px:g} px")
    for name, rep in result.reports.items():
        if abs(rep.rate) > 5.0 * params.max_clock_rate:
            failed.append(
                f"{name}: clock rate {1e6 * rep.rate:+.0f} ppm is beyond 5 x max_clock_rate "
                f"({1e6 * params.max_clock_rate:.0f} ppm): no real clock drifts so; a wrong lock"
            )
        elif abs(rep.rate) > params.max_clock_rate:
            suspect.append(
                f"{name}: clock rate {1e6 * rep.rate:+.0f} ppm is beyond max_clock_rate "
                f"({1e6 * params.max_clock_rate:.0f} ppm)"
            )
        frac = rep.n_inliers / max(rep.n_sightings, 1)
        if frac < 0.5:
            suspect.append(
                f"{name}: only {rep.n_inliers} of {rep.n_sightings} tracked sightings "
                f"({100 * frac:.0f} %) fit within outlier_px {params.outlier_px:g} px"
            )
    if result.trajectory.shape[0] >= 10 and len(result.cameras) >= 2:
        shifts = np.arange(0.25, max(params.max_offset, 0.25) + 1e-9, 0.25)
        ratio, shift = time_shift_symmetry(
            result.trajectory_times, result.trajectory, result.trajectory_segment, shifts
        )
        figures["time_shift_symmetry"] = ratio
        if ratio < 0.05:
            suspect.append(
                f"the flight maps onto itself shifted by {shift:g} s to {100 * ratio:.2f} % of "
                "the distance moved (one UAV on a constant-speed circle?): clock offsets trade "
                "against camera poses, the result may be one of several exact fits; fly a "
                "climbing, varying path or two UAVs on different paths"
            )
    length = float(result.stats.get("scale_length_m", float("nan")))
    sigma = rounds[-1].get("sigma", {}) if rounds else {}
    for name, sg in sigma.items():
        sp = sg.get("position_m")
        if sp is None or not length > 0:
            continue
        figures.setdefault("position_sigma_m", {})[name] = sp
        if sp > 0.005 * length:
            suspect.append(
                f"{name}: position uncertain to {sp:.2f} m 1-sigma ({100 * sp / length:.1f} % "
                f"of the {length:g} m scale length): the flight hardly fixes it or its clock "
                "(fly a longer, climbing, varying path)"
            )
    status = "failed" if failed else ("suspect" if suspect else "ok")
    return status, failed + suspect, figures


def _frame(
    scale: BaselineScale | SurveyScale,
    names: Sequence[str],
    centres: np.ndarray,
    flight: np.ndarray,
) -> tuple[float, np.ndarray, np.ndarray]:
    if isinstance(scale, BaselineScale):
        for n in (scale.camera_a, scale.camera_b):
            if n not in names:
                raise SelfCalError(f"--baseline: camera {n} was not placed")
        return baseline_frame(
            centres, list(names).index(scale.camera_a), list(names).index(scale.camera_b),
            scale.metres, flight,
        )  # fmt: skip
    common = [n for n in names if n in scale.positions]
    if len(common) < 3:
        raise SelfCalError(
            f"--survey: {len(common)} surveyed cameras placed ({', '.join(common) or 'none'}), need 3"
        )
    src = np.array([centres[list(names).index(n)] for n in common])
    dst = np.array([np.asarray(scale.positions[n], float) for n in common])
    sv = np.linalg.svd(dst - dst.mean(axis=0), compute_uv=False)
    if sv[1] < 1e-3 * sv[0]:
        raise SelfCalError("--survey: the surveyed cameras lie on one line: the frame is not fixed")
    return similarity(src, dst)
