"""Which detections in which cameras are the same UAV: frame sets and multi-view groups.

Two steps, each its own class:

- :class:`FrameSetBuilder` groups the per-camera detection frames of untriggered
  cameras (different rates, free-running phases) into frame sets by *stamp*,
  either taking each camera's frame nearest to a reference exposure within a
  tolerance or interpolating each camera's short 2D tracklets to that exposure.
  It streams (``push``/``flush``), waits for a slow camera at most
  ``max_latency`` and never stalls on a camera that went silent.
- :class:`Associator` finds the multi-view groups of one frame set. For each
  seeding camera pair (every pair up to four cameras; beyond, each camera with
  its ``seed_partners`` widest-baseline partners) the symmetric epipolar
  transfer error (NIR landing paper eq. 5) fills the matching matrix (eq. 6),
  solved by the Hungarian algorithm with a gate. Beyond the paper's two cameras, each pairwise match is a seed: its two
  rays are intersected, the point is looked for in every other camera, the
  views found within the reprojection gate join it, and the point is solved
  again from all of them. Seeds from the tracker's predictions join the same
  pool. Groups are then chosen greedily -- most views first, predicted before
  unpredicted, smaller error first -- so that a detection belongs to at most
  one UAV; a ghost intersection of two cameras has no third view and no track
  behind it, and loses its detections to the real UAVs.

:class:`AssociatorStage` is what the associator node and the offline replay
call: rig and parameters in, ``push(DetectionFrame) -> [Observations]`` out.

Geometry runs on unit rays in the world frame (``Camera.bearings``), so pinhole
and fisheye lenses share one code path; angles are turned into pixels with the
camera's focal length (an angle ``e`` off a ray is ``f * e`` px at the image
centre, and less than the image-plane distance towards a pinhole's corners, so a
pixel gate never rejects more there than it would on the image plane).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from .camera import CameraBank
from .config import from_parameters, param
from .errors import UserError
from .types import DetectionFrame, Detections, Observations

SYNC_MODES = ("nearest", "interpolate")
EPIPOLAR_METRICS = ("sphere", "image")


class AssociationError(UserError, ValueError):
    """Detections the association stage cannot use (unknown camera, bad parameters)."""


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True)
class FrameSetParams:
    """How per-camera frames become frame sets (``associator`` node, ``framesets.*``)."""

    mode: str = param(
        "interpolate",
        "nearest: each camera's frame nearest the reference exposure; "
        "interpolate: each camera's detections interpolated to it along 2D tracklets",
        choices=SYNC_MODES,
    )
    tolerance: float = param(
        0.003,
        "largest stamp difference (s) at which a frame joins a set as it is (nearest mode: "
        "about half the slowest frame interval; interpolate mode: only where no interpolation is possible)",
        min=0.0,
    )
    max_latency: float = param(
        0.1,
        "longest wait (s, in stamps) for a camera's frame before a set goes out without it",
        min=0.0,
    )
    reference_camera: str = param(
        "", "camera whose exposures set the frame-set stamps (empty: the first live camera)"
    )
    max_interpolation_gap: float = param(
        0.1,
        "longest gap (s) between two frames of a camera that may be interpolated across "
        "(at least one frame interval of the slowest camera, with its jitter)",
        min=0.0,
    )
    tracklet_gate_px: float = param(
        25.0, "largest image motion (px) of one detection between two frames of a camera", min=0.0
    )


@dataclass(frozen=True)
class AssociationParams:
    """Multi-view association settings (ROS node ``associator``)."""

    framesets: FrameSetParams = param(FrameSetParams(), "frame-set grouping")
    epipolar_metric: str = param(
        "sphere",
        "sphere: eq. 5 on the viewing sphere (any lens, fast); image: on undistorted pixels (epipolar module)",
        choices=EPIPOLAR_METRICS,
    )
    epipolar_gate_px: float = param(
        4.0, "largest symmetric epipolar transfer error (px, sum of both images) of a pair", min=0.0
    )
    reprojection_gate_px: float = param(
        3.0, "largest distance (px) between a detection and the group's point reprojected", min=0.0
    )
    min_views: int = param(
        3, "views needed for a group no track predicted (capped at the cameras present)", min=2
    )
    min_views_predicted: int = param(
        2, "views needed for a group next to a track's prediction", min=2
    )
    prediction_radius: float = param(
        1.0, "a group within this distance (m) of a predicted track counts as predicted", min=0.0
    )
    prediction_max_age: float = param(
        0.5, "predictions older than this (s) relative to the frame set are ignored", min=0.0
    )
    min_range: float = param(
        0.5, "nearest point (m) in front of a camera that can be a UAV", min=0.0
    )
    max_range: float = param(
        0.0, "farthest point (m) from a camera that can be a UAV (0: no limit)", min=0.0
    )
    min_parallax_deg: float = param(
        0.2, "smallest angle between two rays for their intersection to seed a group", min=0.0
    )
    seed_partners: int = param(
        3,
        "each camera seeds groups with its this many widest-baseline partners (0: every pair); "
        "the other cameras still join the groups through the reprojection search",
        min=0,
    )
    max_detections: int = param(
        400,
        "per camera and frame, the largest detections (by area) kept; the rest is clutter",
        min=1,
    )


# --------------------------------------------------------------------------- frame sets


@dataclass(frozen=True)
class FrameSet:
    """The frames of several cameras that belong to one instant ``stamp`` (s).

    ``frames``: at most one :class:`DetectionFrame` per camera name; in
    ``interpolate`` mode their stamps equal ``stamp``.
    """

    stamp: float
    frames: dict[str, DetectionFrame] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.frames)

    @property
    def n_detections(self) -> int:
        return sum(len(f) for f in self.frames.values())


class FrameSetBuilder:
    """Streams frame sets out of per-camera frames arriving in (roughly) stamp order.

    The set stamps are the exposures of a reference camera -- the configured one,
    or the first camera in the list that is alive (sent a frame within
    ``max_latency`` of the newest stamp seen), so a reference that goes silent
    is replaced and output continues. A set waits for each other camera until
    that camera's frames pass the stamp, or ``max_latency`` passes in stamps.
    Frames arriving behind what was already emitted are dropped and counted in
    ``late``.
    """

    def __init__(self, cameras: Sequence[str], params: FrameSetParams | None = None) -> None:
        """Raises AssociationError for an empty list or an unknown reference camera."""
        self.cameras = list(cameras)
        if not self.cameras:
            raise AssociationError("framesets: no cameras configured")
        self.params = params or FrameSetParams()
        ref = self.params.reference_camera
        if ref and ref not in self.cameras:
            raise AssociationError(
                f"framesets.reference_camera: {ref!r} is not a configured camera ({', '.join(self.cameras)})"
            )
        self._buf: dict[str, deque[DetectionFrame]] = {c: deque() for c in self.cameras}
        self._last_seen: dict[str, float] = {}
        self._prev: dict[str, DetectionFrame] = {}  # newest frame at or before the last set
        self._used: dict[str, float] = {}  # stamp of the newest frame that joined a set as it is
        self._watermark = -math.inf
        self._start = math.inf  # first stamp of the stream
        self._emitted = -math.inf
        self.late = 0
        self.emitted = 0

    def push(self, frame: DetectionFrame) -> list[FrameSet]:
        """Add one camera frame; returns the frame sets that became complete.

        Raises AssociationError for a camera not in the configured list.
        """
        if frame.camera not in self._buf:
            raise AssociationError(
                f"framesets: unknown camera {frame.camera!r} (configured: {', '.join(self.cameras)})"
            )
        last = self._last_seen.get(frame.camera)
        if (
            last is not None and frame.stamp <= last
        ) or frame.stamp <= self._emitted - self.params.max_latency:
            self.late += 1
            return []
        self._last_seen[frame.camera] = frame.stamp
        self._buf[frame.camera].append(frame)
        self._watermark = max(self._watermark, frame.stamp)
        self._start = min(self._start, frame.stamp)
        return self._drain(final=False)

    def flush(self) -> list[FrameSet]:
        """End of stream: every buffered reference frame becomes a set."""
        out = self._drain(final=True)
        for c in self.cameras:
            self._buf[c].clear()
        return out

    # ------------------------------------------------------------------ internals

    def _alive(self, camera: str, final: bool) -> bool:
        if final:
            return bool(self._pending(camera))
        seen = self._last_seen.get(camera)
        if seen is None:
            # Not heard from yet: waited for during the first max_latency of the stream only.
            return self._watermark <= self._start + self.params.max_latency
        return seen >= self._watermark - self.params.max_latency

    def _reference(self, final: bool) -> str | None:
        """The camera whose next pending frame anchors the next set (None: wait)."""
        if final:
            for c in [self.params.reference_camera, *self.cameras]:
                if c and self._pending(c):
                    return c
            return None
        ref = self.params.reference_camera
        if not (ref and self._alive(ref, final)):
            ref = next((c for c in self.cameras if self._alive(c, final)), None)
        # A live reference without a pending frame is waited for (bounded: it stops
        # being live after max_latency of silence).
        return ref if ref is not None and self._pending(ref) else None

    def _pending(self, camera: str) -> list[DetectionFrame]:
        """Frames that may still anchor a set: newer than the last set, not yet used."""
        after = max(self._emitted, self._used.get(camera, -math.inf))
        return [f for f in self._buf[camera] if f.stamp > after]

    def _drain(self, final: bool) -> list[FrameSet]:
        out: list[FrameSet] = []
        while True:
            ref = self._reference(final)
            if ref is None:
                break
            anchor = self._pending(ref)[0]
            t = anchor.stamp
            if not final and not self._ready(ref, t):
                break
            out.append(self._build(ref, anchor))
            self._emitted = t
            self.emitted += 1
            self._prune(t)
        return out

    def _ready(self, ref: str, t: float) -> bool:
        p = self.params
        if self._watermark > t + p.max_latency:
            return True
        wait_past = t + (p.tolerance if p.mode == "nearest" else 0.0)
        for c in self.cameras:
            if c == ref:
                continue
            if not self._alive(c, final=False):
                continue  # silent camera: do not wait for it
            if self._last_seen.get(c, -math.inf) < wait_past:
                return False
        return True

    def _build(self, ref: str, anchor: DetectionFrame) -> FrameSet:
        t = anchor.stamp
        p = self.params
        frames = {ref: anchor}
        for c in self.cameras:
            if c == ref:
                continue
            buf = self._buf[c]
            before = [f for f in buf if f.stamp <= t]
            after = [f for f in buf if f.stamp > t]
            prev = before[-1] if before else self._prev.get(c)
            nxt = after[0] if after else None
            if p.mode == "interpolate" and prev is not None and prev.stamp == t:
                frames[c] = prev
            elif (
                p.mode == "interpolate"
                and prev is not None
                and nxt is not None
                and nxt.stamp - prev.stamp <= p.max_interpolation_gap
            ):
                frames[c] = interpolate_frames(prev, nxt, t, p.tracklet_gate_px)
            else:
                # A frame joins one set only, unless it is interpolated from.
                near = [
                    f
                    for f in (prev, nxt)
                    if f is not None
                    and abs(f.stamp - t) <= p.tolerance
                    and f.stamp > self._used.get(c, -math.inf)
                ]
                if near:
                    frames[c] = min(near, key=lambda f: abs(f.stamp - t))
                    self._used[c] = frames[c].stamp
        return FrameSet(t, frames)

    def _prune(self, t: float) -> None:
        for c in self.cameras:
            buf = self._buf[c]
            # Keep the newest frame at or before t: the next set may interpolate from it.
            while buf and buf[0].stamp <= t:
                self._prev[c] = buf.popleft()


def interpolate_frames(
    a: DetectionFrame, b: DetectionFrame, t: float, gate_px: float
) -> DetectionFrame:
    """Detections of one camera moved to stamp ``t`` between its frames ``a`` and ``b``.

    Detections of the two frames are paired into 2D tracklets by the Hungarian
    algorithm on their pixel distance (pairs farther than ``gate_px`` stay
    unpaired); a pair is interpolated linearly, an unpaired detection is kept
    from whichever frame is closer to ``t`` (it appeared or vanished in between).
    """
    span = b.stamp - a.stamp
    w = 0.0 if span <= 0 else min(max((t - a.stamp) / span, 0.0), 1.0)
    da, db = a.detections, b.detections
    if len(da) == 0 or len(db) == 0:
        near = a if w < 0.5 else b
        return DetectionFrame(a.camera, t, near.detections)
    diff = da.uv[:, None, :] - db.uv[None, :, :]
    dist = np.sqrt(np.einsum("ijk,ijk->ij", diff, diff))
    ok = dist <= gate_px
    ia = np.zeros(0, np.int64)
    ib = np.zeros(0, np.int64)
    if ok.any():
        rows = np.flatnonzero(ok.any(axis=1))
        cols = np.flatnonzero(ok.any(axis=0))
        sub = dist[np.ix_(rows, cols)]
        r, c = linear_sum_assignment(np.where(ok[np.ix_(rows, cols)], sub, gate_px * 1e3 + 1.0))
        keep = ok[rows[r], cols[c]]
        ia, ib = rows[r[keep]], cols[c[keep]]
    uv = (1.0 - w) * da.uv[ia] + w * db.uv[ib]
    area = (1.0 - w) * da.area[ia] + w * db.area[ib]
    inten = (1.0 - w) * da.intensity[ia] + w * db.intensity[ib]
    lone = da if w < 0.5 else db
    paired = ia if w < 0.5 else ib
    rest = np.setdiff1d(np.arange(len(lone)), paired)
    det = Detections(
        np.concatenate([uv, lone.uv[rest]]),
        np.concatenate([area, lone.area[rest]]),
        np.concatenate([inten, lone.intensity[rest]]),
    )
    return DetectionFrame(a.camera, t, det)


# --------------------------------------------------------------------------- association


@dataclass
class AssociationStats:
    """Counts of the last :meth:`Associator.associate` call (for diagnostics and reports)."""

    cameras: int = 0
    detections: int = 0
    seeds: int = 0
    candidates: int = 0
    groups: int = 0
    predicted: int = 0


def epipolar_cost_sphere(
    center_a: np.ndarray,
    rays_a: np.ndarray,
    focal_a: float,
    center_b: np.ndarray,
    rays_b: np.ndarray,
    focal_b: float,
) -> np.ndarray:
    """Matching matrix (eq. 6) of the symmetric epipolar transfer error (eq. 5), in px.

    ``rays_a`` (Na, 3), ``rays_b`` (Nb, 3): unit world rays of the detections.
    The epipolar "line" of ray ``a`` in camera ``b`` is the plane through both
    centres and the ray; the distance of ray ``b`` from it is the sine of the
    angle, ``|t . (a x b)| / |t x a|`` with ``t`` the baseline, and the same the
    other way round. Each distance is scaled by its camera's focal length.
    """
    t = center_b - center_a
    na = np.cross(t, rays_a)  # normals of a's epipolar planes
    nb = np.cross(t, rays_b)
    triple = np.abs(na @ rays_b.T)  # |t . (a x b)| for every pair
    la = np.linalg.norm(na, axis=1)
    lb = np.linalg.norm(nb, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        sin_b = np.clip(triple / la[:, None], 0.0, 1.0)
        sin_a = np.clip(triple / lb[None, :], 0.0, 1.0)
    # Angles, as epipolar.epipolar_error measures them for fisheye lenses.
    return focal_b * np.arcsin(sin_b) + focal_a * np.arcsin(sin_a)


class Associator:
    """Multi-view groups of one frame set (see the module docstring for the method).

    All camera pairs are evaluated at once on zero-padded (cameras, detections, 3)
    ray arrays, so the cost of a frame set is a handful of NumPy calls whatever
    the number of cameras; the Hungarian algorithm runs only on the pairs where
    gated candidates compete for a detection.
    """

    def __init__(self, cameras: Sequence[Any], params: AssociationParams | None = None) -> None:
        """``cameras``: the configured :class:`~.camera.Camera` list (group camera indices refer to it)."""
        self.cameras = list(cameras)
        self.params = params or AssociationParams()
        self.index = {c.name: i for i, c in enumerate(self.cameras)}
        self.centers = np.array([c.center for c in self.cameras], dtype=np.float64).reshape(-1, 3)
        self.rotations = [np.asarray(c.pose.rotation, dtype=np.float64) for c in self.cameras]
        self.focal = np.array([c.focal_px for c in self.cameras], dtype=np.float64)
        self.stats = AssociationStats()
        self._cos_parallax = math.cos(math.radians(self.params.min_parallax_deg))
        self._pair_ok, self._partner_rank = self._seed_pair_table()
        self.bank = CameraBank.of(self.cameras)
        self._pair_cache: dict[bytes, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ public

    def associate(self, frameset: FrameSet, predictions: np.ndarray | None = None) -> Observations:
        """Groups of detections, one per UAV candidate, as :class:`Observations`.

        ``predictions`` (K, 3): where tracked UAVs are expected at this stamp.
        Raises AssociationError for a camera name the associator was not built with.
        """
        p = self.params
        view = self._rays(frameset)
        self.stats = AssociationStats(cameras=view.n, detections=int(view.count.sum()))
        if view.n < 2:
            return Observations.empty(frameset.stamp)
        seeds, seed_points = self._pair_seeds(view)
        preds = (
            np.zeros((0, 3))
            if predictions is None
            else np.asarray(predictions, float).reshape(-1, 3)
        )
        preds = preds[np.isfinite(preds).all(axis=1)]
        X = np.concatenate([seed_points, preds])
        force = np.concatenate([seeds, np.full((preds.shape[0], 4), -1, np.int64)])
        self.stats.seeds = int(X.shape[0])
        if X.shape[0] == 0:
            return Observations.empty(frameset.stamp)
        views, X, rms = self._grow(view, X, force, preds)
        n_views = (views >= 0).sum(axis=1)
        predicted = np.zeros(X.shape[0], bool)
        if preds.shape[0]:
            d = np.linalg.norm(X[:, None, :] - preds[None, :, :], axis=2)
            predicted = d.min(axis=1) <= p.prediction_radius
        need_unpredicted = min(p.min_views, view.n)
        need = np.where(predicted, min(p.min_views_predicted, need_unpredicted), need_unpredicted)
        ok = (n_views >= need) & (rms <= p.reprojection_gate_px) & np.isfinite(X).all(axis=1)
        ok &= self._in_range(view, X)
        if not ok.any():
            return Observations.empty(frameset.stamp)
        views, n_views, rms, predicted, need = (
            views[ok],
            n_views[ok],
            rms[ok],
            predicted[ok],
            need[ok],
        )
        # Seeds that grew into the same set of views are one candidate.
        first = _unique_rows(views, index=True)
        views, n_views, rms, predicted, need = (
            a[first] for a in (views, n_views, rms, predicted, need)
        )
        self.stats.candidates = int(views.shape[0])
        group, slot, det, pred = self._select(view, views, n_views, rms, predicted, need)
        self.stats.groups = len(pred)
        self.stats.predicted = int(sum(pred))
        return self._observations(frameset.stamp, view, group, slot, det)

    # ------------------------------------------------------------------ steps

    def _rays(self, frameset: FrameSet) -> _Views:
        found = []
        cap = self.params.max_detections
        for name, frame in frameset.frames.items():
            i = self.index.get(name)
            if i is None:
                raise AssociationError(
                    f"associator: unknown camera {name!r} (configured: {', '.join(self.index)})"
                )
            det = frame.detections
            n = len(det)
            if n == 0:
                continue
            if n > cap:
                det = det.select(np.argsort(-det.area, kind="stable")[:cap])
            found.append((i, det.uv))
        if not found:
            return _Views(
                np.zeros(0, np.int64),
                np.zeros(0, np.int64),
                np.zeros((0, 0, 3)),
                np.zeros((0, 0, 2)),
                np.zeros((0, 3)),
                np.zeros(0),
                np.zeros((3, 1)),
                np.zeros((1, 0), np.int64),
            )
        # In camera order; all cameras' detections undistorted in one call
        # (camera.CameraBank), then scattered into the zero-padded per-camera slots.
        found.sort(key=lambda f: f[0])
        counts = [len(u) for _, u in found]
        cam = np.repeat(np.array([i for i, _ in found], np.int64), counts)
        uv = np.concatenate([u for _, u in found]) if len(found) > 1 else found[0][1]
        rays = self.bank.rays(cam, uv)
        good = np.isfinite(rays).all(axis=1)
        if good.all():
            present = np.array([i for i, _ in found], np.int64)
            count = np.array(counts, np.int64)
            slot = np.repeat(np.arange(present.size), count)
        else:
            cam, uv, rays = cam[good], uv[good], rays[good]
            present = np.flatnonzero(np.bincount(cam, minlength=len(self.cameras)))
            slot = np.searchsorted(present, cam)
            count = np.bincount(slot, minlength=present.size)
        start = np.cumsum(count) - count
        pos = np.arange(cam.size) - start[slot]
        nmax = int(count.max()) if cam.size else 0
        R = np.zeros((present.size, nmax, 3))
        UV = np.zeros((present.size, nmax, 2))
        R[slot, pos] = rays
        UV[slot, pos] = uv
        return _Views(
            present, count, R, UV, self.centers[present], self.focal[present], *_flat_rays(R)
        )

    def _pair_seeds(self, v: _Views) -> tuple[np.ndarray, np.ndarray]:
        """Gated Hungarian matches of every camera pair: rows (slot_a, det_a, slot_b, det_b),
        and their seed points (S, 3), the midpoints of the two rays' closest approach."""
        p = self.params
        ia, ib = self._pairs(v.cams)
        if ia.size == 0:
            return np.zeros((0, 4), np.int64), np.zeros((0, 3))
        t = v.centers[ib] - v.centers[ia]  # (Q, 3) baselines
        Ra, Rb = v.rays[ia], v.rays[ib]  # (Q, N, 3) copies
        # Padding rays (zero) would have a zero triple product and pass any gate: as
        # NaN they fail every comparison below.
        slots = np.arange(v.rays.shape[1])
        Ra[slots[None, :] >= v.count[ia][:, None]] = np.nan
        Rb[slots[None, :] >= v.count[ib][:, None]] = np.nan
        na = _cross(t[:, None, :], Ra)
        nb = _cross(t[:, None, :], Rb)
        triple = na @ np.transpose(Rb, (0, 2, 1))  # (Q, N, N) t . (a x b)
        np.abs(triple, out=triple)  # in place: the (Q, N, N) arrays are the big ones
        la = np.sqrt(np.einsum("qnk,qnk->qn", na, na))
        lb = np.sqrt(np.einsum("qnk,qnk->qn", nb, nb))
        # Eq. 5 on the viewing sphere (epipolar_cost_sphere); sin = angle to 1e-5
        # relative within any usable gate, so the arcsine is left out here.
        wa = v.focal[ib][:, None] / np.where(la > 0, la, 1.0)
        wb = v.focal[ia][:, None] / np.where(lb > 0, lb, 1.0)
        gate = p.epipolar_gate_px
        N = triple.shape[2]
        if p.epipolar_metric == "image":
            cost = self._image_cost(v, ia, ib, triple.shape)
            flat = np.flatnonzero(cost <= gate)
        else:
            # The cost triple (wa_i + wb_j) is within the gate only where triple is
            # within gate / (min wa + min wb) of its pair: that one comparison over
            # the (Q, N, N) products picks the few candidates whose cost is formed
            # (loosened by 1e-9 so that rounding cannot lose one).
            bound = gate / (wa.min(axis=1) + wb.min(axis=1)) * (1.0 + 1e-9)
            flat = np.flatnonzero(triple <= bound[:, None, None])
        q, ij = np.divmod(flat, N * N)
        i, j = np.divmod(ij, N)
        if p.epipolar_metric == "image":
            c = cost[q, i, j]
        else:
            c = triple[q, i, j] * (wa[q, i] + wb[q, j])
        ok = c <= gate
        q, i, j, c = q[ok], i[ok], j[ok], c[ok]
        if q.size == 0:
            return np.zeros((0, 4), np.int64), np.zeros((0, 3))
        # Closest approach of the two rays: in front of both cameras, with enough
        # parallax; its midpoint is the seed's point.
        sa, sb = ia[q], ib[q]
        da, db = v.rays[sa, i], v.rays[sb, j]
        Ca, Cb = v.centers[sa], v.centers[sb]
        lam_a, lam_b, cos = _closest_approach(Ca, da, Cb, db)
        lo = p.min_range
        front = (lam_a > lo) & (lam_b > lo) & (np.abs(cos) < self._cos_parallax)
        if not front.any():
            return np.zeros((0, 4), np.int64), np.zeros((0, 3))
        X = 0.5 * ((Ca + lam_a[:, None] * da) + (Cb + lam_b[:, None] * db))
        q, i, j, c, X = q[front], i[front], j[front], c[front], X[front]
        keep = _hungarian_by_pair(q, i, j, c, gate)
        q, i, j, X = q[keep], i[keep], j[keep], X[keep]
        return np.stack([ia[q], i, ib[q], j], axis=1).astype(np.int64), X

    def _seed_pair_table(self) -> tuple[np.ndarray, np.ndarray]:
        """Which camera pairs seed groups, and every camera's partners by baseline (widest first).

        A wide baseline separates depths best and its epipolar lines cross the
        image at the steepest angle, so it gives the fewest ghosts per pair.
        """
        n = len(self.cameras)
        base = np.linalg.norm(self.centers[:, None, :] - self.centers[None, :, :], axis=2)
        rank = np.argsort(-base, axis=1, kind="stable")
        rank = np.array(
            [[j for j in row if j != i] for i, row in enumerate(rank)], np.int64
        ).reshape(n, -1)
        ok = np.zeros((n, n), bool)
        k = self.params.seed_partners
        for i in range(n):
            ok[i, rank[i] if k == 0 else rank[i, :k]] = True
        return ok | ok.T, rank

    def _pairs(self, cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Seeding pairs among the cameras present (slot indices), every camera in at least one."""
        key = cams.tobytes()
        hit = self._pair_cache.get(key)
        if hit is None:
            # A rig has few distinct sets of cameras present: computed once each.
            if len(self._pair_cache) >= 256:
                self._pair_cache.clear()
            hit = self._pair_cache[key] = self._pairs_of(cams)
        return hit

    def _pairs_of(self, cams: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        ia, ib = np.triu_indices(cams.size, 1)
        use = self._pair_ok[cams[ia], cams[ib]]
        slot = {int(c): s for s, c in enumerate(cams)}
        covered = np.zeros(cams.size, bool)
        covered[ia[use]] = covered[ib[use]] = True
        for s in np.flatnonzero(~covered):
            # Its chosen partners are all missing: take its widest partner present.
            partner = next(
                (slot[int(j)] for j in self._partner_rank[cams[s]] if int(j) in slot), None
            )
            if partner is not None:
                a, b = min(s, partner), max(s, partner)
                use |= (ia == a) & (ib == b)
        return ia[use], ib[use]

    def _image_cost(self, v: _Views, ia: np.ndarray, ib: np.ndarray, shape) -> np.ndarray:
        """Eq. 5 on undistorted pixels via :func:`.epipolar.epipolar_error` (pinhole exact)."""
        from .epipolar import epipolar_error

        cost = np.full(shape, np.inf)
        for q, (a, b) in enumerate(zip(ia, ib)):
            na, nb = v.count[a], v.count[b]
            e = epipolar_error(
                self.cameras[v.cams[a]], v.uv[a, :na], self.cameras[v.cams[b]], v.uv[b, :nb]
            )
            cost[q, :na, :nb] = np.where(np.isfinite(e), e, np.inf)
        return cost

    def _search(self, v: _Views, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Nearest detection to each point's reprojection in every camera: (index, error px), (S, n)."""
        V = X[None, :, :] - v.centers[:, None, :]  # (n, S, 3)
        r = np.sqrt(np.einsum("nsk,nsk->ns", V, V))
        # Dot products with the unnormalised V: the best ray per (camera, seed) is the
        # same, and only the best ones are divided by the range.
        dots = V @ np.transpose(v.rays, (0, 2, 1))  # (n, S, N); padding rays give 0
        best = np.argmax(dots, axis=2)
        N = dots.shape[2]
        bc = dots.reshape(-1)[np.arange(best.size) * N + best.reshape(-1)].reshape(best.shape)
        bc /= np.where(r > 0, r, 1.0)
        err = v.focal[:, None] * np.sqrt(np.maximum(1.0 - bc**2, 0.0))
        err[bc <= 0] = np.inf
        return best.T, err.T

    def _solve(self, v: _Views, views: np.ndarray) -> np.ndarray:
        """Least-squares intersection of each group's rays: ``sum (I - d d^T) X = sum (I - d d^T) C``."""
        m = views >= 0  # (S, n)
        # Each view's ray component by component, (S, n) each; missing views get the
        # zero ray past the end of the flat table.
        flat = np.where(m, views + v.row_start, v.rays_t.shape[1] - 1)
        d0, d1, d2 = v.rays_t[0][flat], v.rays_t[1][flat], v.rays_t[2][flat]
        # The six entries of the symmetric A and the adjugate solve, elementwise over
        # the seeds: far cheaper than batched 3x3 matmuls and LAPACK on ~100 tiny systems.
        k = m.sum(axis=1).astype(np.float64)
        a00 = k - (d0 * d0).sum(axis=1)
        a11 = k - (d1 * d1).sum(axis=1)
        a22 = k - (d2 * d2).sum(axis=1)
        a01 = -(d0 * d1).sum(axis=1)
        a02 = -(d0 * d2).sum(axis=1)
        a12 = -(d1 * d2).sum(axis=1)
        C = v.centers
        dc = d0 * C[:, 0] + d1 * C[:, 1] + d2 * C[:, 2]  # (S, n)
        mc = m.astype(np.float64) @ C  # (S, 3) sum of the views' centres
        b0 = mc[:, 0] - (d0 * dc).sum(axis=1)
        b1 = mc[:, 1] - (d1 * dc).sum(axis=1)
        b2 = mc[:, 2] - (d2 * dc).sum(axis=1)
        c00 = a11 * a22 - a12 * a12
        c01 = a02 * a12 - a01 * a22
        c02 = a01 * a12 - a02 * a11
        det = a00 * c00 + a01 * c01 + a02 * c02
        good = det > 1e-9
        inv = 1.0 / np.where(good, det, 1.0)
        c12 = a01 * a02 - a00 * a12
        X = np.empty((views.shape[0], 3))
        X[:, 0] = (c00 * b0 + c01 * b1 + c02 * b2) * inv
        X[:, 1] = (c01 * b0 + (a00 * a22 - a02 * a02) * b1 + c12 * b2) * inv
        X[:, 2] = (c02 * b0 + c12 * b1 + (a00 * a11 - a01 * a01) * b2) * inv
        X[~good] = np.nan
        return X

    def _grow(self, v: _Views, X: np.ndarray, force: np.ndarray, preds: np.ndarray):
        """Views within the reprojection gate join each seed; solve; look once more.

        Seeds that found no view beyond their own pair and have no track near
        them are dropped after the first look: solving the same two rays again
        cannot find them more, and they are most of the seeds in clutter.
        """
        p = self.params
        gate = p.reprojection_gate_px
        idx, err = self._search(v, X)
        views = np.where(err <= gate, idx, -1)
        seeded = np.flatnonzero(force[:, 0] >= 0)
        views[seeded, force[seeded, 0]] = force[seeded, 1]
        views[seeded, force[seeded, 2]] = force[seeded, 3]
        need = min(p.min_views, v.n)
        # A pair seed that found nothing beyond its own two views has, as its
        # least-squares point, the seed point itself (the midpoint of the two rays'
        # closest approach): the prediction test below is made on it now, so the
        # clutter seeds are dropped before anything is solved for them.
        n_views = (views >= 0).sum(axis=1)
        lone = (n_views < need) & (n_views == 2) & (force[:, 0] >= 0)
        if lone.any():
            keep = ~lone
            if preds.shape[0]:
                d = np.linalg.norm(X[lone, None, :] - preds[None, :, :], axis=2)
                keep[lone] = d.min(axis=1) <= p.prediction_radius
            views = views[keep]
        views = _unique_rows(views)  # the pairs of one UAV agree from here on
        X = self._solve(v, views)
        few = (views >= 0).sum(axis=1) < need
        if few.any() and preds.shape[0]:
            d = np.linalg.norm(X[few, None, :] - preds[None, :, :], axis=2)
            few[few] = ~(d.min(axis=1) <= p.prediction_radius)
        views, X = views[~few], X[~few]
        finite = np.isfinite(X).all(axis=1)
        idx, err = self._search(v, np.where(finite[:, None], X, 0.0))
        views = np.where((err <= gate) & finite[:, None], idx, -1)
        X = self._solve(v, views)
        finite = np.isfinite(X).all(axis=1)
        # Errors of the chosen views only (no search needed any more).
        m = views >= 0
        d = v.rays[np.arange(v.n)[None, :], np.where(m, views, 0)]  # (S, n, 3)
        V = np.where(finite[:, None], X, 0.0)[:, None, :] - v.centers[None, :, :]
        cos = np.einsum("snk,snk->sn", V, d) / np.maximum(np.linalg.norm(V, axis=2), 1e-12)
        err = v.focal[None, :] * np.sqrt(np.maximum(1.0 - cos**2, 0.0))
        err[cos <= 0] = np.inf
        sq = np.where(m, err, 0.0) ** 2
        rms = np.sqrt(sq.sum(axis=1) / np.maximum(m.sum(axis=1), 1))
        rms[~finite] = np.inf
        return views, X, rms

    def _in_range(self, v: _Views, X: np.ndarray) -> np.ndarray:
        p = self.params
        ok = np.ones(X.shape[0], bool)
        if p.max_range > 0:
            d = np.linalg.norm(X[:, None, :] - v.centers[None, :, :], axis=2)
            ok &= d.min(axis=1) <= p.max_range
        return ok

    def _select(self, v: _Views, views, n_views, rms, predicted, need):
        """Greedy choice: most views, then predicted, then smallest error; a detection serves one group.

        A group that shares detections with a better one keeps its other views if
        it still has enough of them (two UAVs merged into one blob in one camera).
        Returns, per chosen sighting, its group, slot and detection index (groups
        in choice order, slots ascending within a group), and each group's
        predicted flag. A plain Python loop over a few candidates of at most 16
        views: cheaper than NumPy calls on rows that short.
        """
        order = np.lexsort((rms, ~predicted, -n_views))
        offsets = (np.cumsum(v.count) - v.count).tolist()
        used: set[int] = set()
        out_g: list[int] = []
        out_s: list[int] = []
        out_d: list[int] = []
        out_pred: list[bool] = []
        for row, nd, pr in zip(
            views[order].tolist(), need[order].tolist(), predicted[order].tolist()
        ):
            members = [(s, d) for s, d in enumerate(row) if d >= 0]
            free = [(s, d) for s, d in members if offsets[s] + d not in used]
            if len(free) < len(members) and len(free) < nd:
                continue
            g = len(out_pred)
            for s, d in free:
                used.add(offsets[s] + d)
                out_g.append(g)
                out_s.append(s)
                out_d.append(d)
            out_pred.append(bool(pr))
        return (
            np.array(out_g, np.int64),
            np.array(out_s, np.int64),
            np.array(out_d, np.int64),
            out_pred,
        )

    def _observations(self, stamp: float, v: _Views, group, slot, det) -> Observations:
        if group.size == 0:
            return Observations.empty(stamp)
        return Observations(stamp, group, v.cams[slot], v.uv[slot, det])


@dataclass(frozen=True)
class _Views:
    """One frame set's detections as zero-padded arrays over the n cameras that saw something."""

    cams: np.ndarray  # (n,) index in the configured camera list
    count: np.ndarray  # (n,) detections per camera
    rays: np.ndarray  # (n, N, 3) unit world rays, zero past count
    uv: np.ndarray  # (n, N, 2) raw pixels
    centers: np.ndarray  # (n, 3)
    focal: np.ndarray  # (n,)
    rays_t: np.ndarray  # (3, n * N + 1) the rays' components, flat, a zero ray last
    row_start: np.ndarray  # (1, n) where each slot's rays start in rays_t (N apart)

    @property
    def n(self) -> int:
        return int(self.cams.shape[0])


def _flat_rays(R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``_Views.rays_t`` and ``row_start`` of zero-padded rays (n, N, 3)."""
    n, N = R.shape[0], R.shape[1]
    flat = np.zeros((3, n * N + 1))
    flat[:, : n * N] = R.reshape(n * N, 3).T
    return flat, np.arange(n, dtype=np.int64)[None, :] * N


def _unique_rows(a: np.ndarray, index: bool = False) -> np.ndarray:
    """The distinct rows of an int array (or, with ``index``, where they first occur)."""
    lo, hi = (int(a.min()), int(a.max())) if a.size else (0, 0)
    base = hi - lo + 1
    if a.shape[1] * math.log2(max(base, 2)) < 62:
        # Rows as one integer each (digits in base ``base``): sorting int64 keys is
        # several times faster than sorting raw row bytes. (The distinct rows then
        # come in another order; no caller depends on it.)
        digits = (a - lo).astype(np.int64)
        key = digits @ (base ** np.arange(a.shape[1], dtype=np.int64))
    else:
        key = (
            np.ascontiguousarray(a).view(np.dtype((np.void, a.dtype.itemsize * a.shape[1]))).ravel()
        )
    _, first = np.unique(key, return_index=True)
    return first if index else a[first]


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``np.cross`` over the last axis with broadcasting, without its axis-juggling overhead."""
    return np.stack(
        [
            a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1],
            a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2],
            a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0],
        ],
        axis=-1,
    )


def _closest_approach(Ca, da, Cb, db) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameters of the closest points of rays ``Ca + s da`` and ``Cb + t db``, and their cosine."""
    w0 = Ca - Cb
    cos = np.einsum("ij,ij->i", da, db)
    d = np.einsum("ij,ij->i", da, w0)
    e = np.einsum("ij,ij->i", db, w0)
    denom = np.maximum(1.0 - cos**2, 1e-12)
    return (cos * e - d) / denom, (e - cos * d) / denom, cos


def _dense_rank(keys: np.ndarray, size: int) -> tuple[np.ndarray, int]:
    """``np.unique(keys, return_inverse=True)``'s inverse and the count of distinct keys,
    for keys in ``[0, size)``, by a lookup table (no sort)."""
    seen = np.zeros(size, bool)
    seen[keys] = True
    rank = np.cumsum(seen) - 1
    return rank[keys], int(rank[-1]) + 1 if size else 0


def _hungarian_by_pair(
    q: np.ndarray, i: np.ndarray, j: np.ndarray, cost: np.ndarray, gate: float
) -> np.ndarray:
    """Which gated candidates (pair q, row i, column j) the per-pair Hungarian solutions keep.

    Candidates that share their row and column with no other candidate of their
    pair (the usual case) are kept as they are. The contested ones of all pairs
    go into one block-diagonal matrix -- rows are (pair, row) keys, columns
    (pair, column) keys, so blocks share nothing and one ``linear_sum_assignment``
    solves every pair's eq. 6 at once: most gated matches first, then the
    smallest total error.
    """
    keep = np.ones(q.size, bool)
    n = int(max(i.max(), j.max())) + 1
    rkey, ckey = q * n + i, q * n + j
    size = int(q.max()) * n + n
    sel = np.flatnonzero(
        (np.bincount(rkey, minlength=size)[rkey] > 1)
        | (np.bincount(ckey, minlength=size)[ckey] > 1)
    )
    if sel.size == 0:
        return keep
    # Uncontested candidates are 1x1 problems of their own: only the contested go in.
    ri, nr = _dense_rank(rkey[sel], size)
    ci, nc = _dense_rank(ckey[sel], size)
    big = gate * 1e3 + 1.0
    m = np.full((nr, nc), big)
    m[ri, ci] = cost[sel]
    r, c = linear_sum_assignment(m)
    chosen = np.zeros((nr, nc), bool)
    chosen[r, c] = m[r, c] < big
    keep[sel] = chosen[ri, ci]
    return keep


# --------------------------------------------------------------------------- stage


class AssociatorStage:
    """The association stage as the associator node runs it: frames in, observations out.

    ``predictor``: optional callable ``stamp -> (K, 3)`` positions (the offline
    tools pass the tracker's :meth:`~.tracking.Tracker.predict` directly); otherwise
    :meth:`set_predictions` feeds the latest published tracks (as the node does
    from ``/uav/tracks``).
    """

    Params = AssociationParams

    def __init__(
        self,
        rig: Any,
        params: AssociationParams | Mapping[str, Any] | None = None,
        predictor: Callable[[float], np.ndarray] | None = None,
    ) -> None:
        """``rig``: a :class:`~.calibration.io.Rig` (or any object with ``cameras`` / ``names``).

        Raises ConfigError for bad parameters, AssociationError for a reference
        camera not in the rig.
        """
        if params is None or isinstance(params, AssociationParams):
            self.params = params or AssociationParams()
        else:
            self.params = from_parameters(AssociationParams, params, "associator")
        cameras = list(rig.cameras)
        self.names = [c.name for c in cameras]
        self.builder = FrameSetBuilder(self.names, self.params.framesets)
        self.associator = Associator(cameras, self.params)
        self.predictor = predictor
        self._pred_stamp: float | None = None
        self._pred_pos = np.zeros((0, 3))
        self._pred_vel: np.ndarray | None = None
        self.framesets = 0
        self.groups = 0

    def set_predictions(
        self, stamp: float, positions: np.ndarray, velocities: np.ndarray | None = None
    ) -> None:
        """Where tracked UAVs were at ``stamp`` (K, 3), optionally moving at ``velocities`` (K, 3).

        With velocities the positions are extrapolated to each frame set's stamp
        (an additive extension of docs/architecture.md's signature).
        """
        self._pred_stamp = float(stamp)
        self._pred_pos = np.asarray(positions, dtype=np.float64).reshape(-1, 3)
        self._pred_vel = (
            None if velocities is None else np.asarray(velocities, np.float64).reshape(-1, 3)
        )

    def predictions(self, stamp: float) -> np.ndarray | None:
        """The predicted positions (K, 3) at ``stamp``, or None when there are none fresh enough."""
        if self.predictor is not None:
            return np.asarray(self.predictor(stamp), dtype=np.float64).reshape(-1, 3)
        if (
            self._pred_stamp is None
            or abs(stamp - self._pred_stamp) > self.params.prediction_max_age
        ):
            return None
        if self._pred_vel is not None and self._pred_vel.shape == self._pred_pos.shape:
            return self._pred_pos + self._pred_vel * (stamp - self._pred_stamp)
        return self._pred_pos

    def push(self, frame: DetectionFrame) -> list[Observations]:
        """Add one camera frame; returns the observations of the frame sets it completed.

        Raises AssociationError for a camera not in the rig.
        """
        return [self.process(fs) for fs in self.builder.push(frame)]

    def flush(self) -> list[Observations]:
        """End of stream: associate whatever frame sets are still buffered."""
        return [self.process(fs) for fs in self.builder.flush()]

    def process(self, frameset: FrameSet) -> Observations:
        """Associate one complete frame set (with the current predictions)."""
        obs = self.associator.associate(frameset, self.predictions(frameset.stamp))
        self.framesets += 1
        self.groups += obs.n_groups
        return obs
