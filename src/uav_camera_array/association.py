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
    full_search_period: float = param(
        0.1,
        "while every confirmed track is found, search the whole frame set (every camera pair) "
        "only this often (s, in stamps) and grow the groups from the predictions between "
        "(0: every frame set); the search also runs at once when a prediction finds no group "
        "(or one of fewer than min_views views), "
        "while the last search found a group no track predicted, and whenever no track is predicted",
        min=0.0,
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

        Raises AssociationError for a camera not in the configured list or a
        stamp that is not a finite time.
        """
        if frame.camera not in self._buf:
            raise AssociationError(
                f"framesets: unknown camera {frame.camera!r} (configured: {', '.join(self.cameras)})"
            )
        if not math.isfinite(frame.stamp):
            # (A NaN stamp compares False with everything: buffered, it would never be
            # pruned, and every later frame of the camera would pile up behind it.)
            raise AssociationError(
                f"framesets: camera {frame.camera!r}: stamp {frame.stamp!r} is not a finite time"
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
    # (A non-finite or absurdly far pixel has a NaN or infinite distance: never paired.)
    with np.errstate(invalid="ignore", over="ignore"):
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


# The pair seeds of a frame set associated without the search: none.
_NO_SEEDS = (np.zeros((0, 4), np.int64), np.zeros((0, 3)))


@dataclass
class AssociationStats:
    """Counts of the last :meth:`Associator.associate` call (for diagnostics and reports)."""

    cameras: int = 0
    detections: int = 0
    seeds: int = 0
    candidates: int = 0
    groups: int = 0
    predicted: int = 0
    predicted_full: int = 0  # predicted groups with the views an unpredicted one needs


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
        self._rot_T = np.array([R.T for R in self.rotations]).reshape(-1, 3, 3)
        self.focal = np.array([c.focal_px for c in self.cameras], dtype=np.float64)
        self.stats = AssociationStats()
        self._cos_parallax = math.cos(math.radians(self.params.min_parallax_deg))
        # A point is within the reprojection gate of a ray when f * sin(angle) <= gate.
        self._cos2_gate = np.maximum(
            1.0 - (self.params.reprojection_gate_px / self.focal) ** 2, 0.0
        )
        self._pair_ok, self._partner_rank = self._seed_pair_table()
        self.bank = CameraBank.of(self.cameras)
        self._pair_cache: dict[bytes, tuple[np.ndarray, ...]] = {}

    # ------------------------------------------------------------------ public

    def associate(
        self, frameset: FrameSet, predictions: np.ndarray | None = None, search: bool = True
    ) -> Observations:
        """Groups of detections, one per UAV candidate, as :class:`Observations`.

        ``predictions`` (K, 3): where tracked UAVs are expected at this stamp.
        ``search``: seed groups from every seeding camera pair's epipolar matches
        (the full search); without it only the predictions seed groups, which finds
        the tracked UAVs at a fraction of the cost and nothing new.
        Raises AssociationError for a camera name the associator was not built with.
        """
        p = self.params
        view = self._rays(frameset)
        self.stats = AssociationStats(cameras=view.n, detections=int(view.count.sum()))
        if view.n < 2:
            return Observations.empty(frameset.stamp)
        seeds, seed_points = self._pair_seeds(view) if search else _NO_SEEDS
        preds = (
            np.zeros((0, 3))
            if predictions is None
            else np.asarray(predictions, float).reshape(-1, 3)
        )
        preds = preds[np.isfinite(preds).all(axis=1)]
        X = np.concatenate([seed_points, preds])
        self.stats.seeds = int(X.shape[0])
        if X.shape[0] == 0:
            return Observations.empty(frameset.stamp)
        views, X, rms, n_views = self._grow(view, X, seeds, preds)
        predicted = np.zeros(X.shape[0], bool)
        if preds.shape[0]:
            predicted = _nearest_sq(X, preds) <= p.prediction_radius**2
        need_unpredicted = min(p.min_views, view.n)
        need = np.where(predicted, min(p.min_views_predicted, need_unpredicted), need_unpredicted)
        # rms is infinite where the rays fix no point.
        ok = (n_views >= need) & (rms <= p.reprojection_gate_px)
        if p.max_range > 0:
            ok &= self._in_range(view, X)
        group, place, pred, size = self._select(view, views, n_views, rms, predicted, need, ok)
        self.stats.groups = len(pred)
        self.stats.predicted = int(sum(pred))
        self.stats.predicted_full = sum(
            1 for pr, k in zip(pred, size) if pr and k >= need_unpredicted
        )
        return self._observations(frameset.stamp, view, group, place)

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
            empty = np.zeros(0, np.int64)
            return self._views(empty, empty, np.zeros((0, 0, 2)), np.zeros((0, 0, 3)))
        # In camera order, padded per camera with NaN pixels past each camera's count;
        # all cameras' detections undistorted in one call (camera.CameraBank; NaN
        # pixels give NaN bearings) and rotated to the world in one product.
        found.sort(key=lambda f: f[0])
        present = np.array([i for i, _ in found], np.int64)
        count = np.array([len(u) for _, u in found], np.int64)
        n, nmax = present.size, int(count.max())
        uv = np.full((n, nmax, 2), np.nan)
        for s, (_, u) in enumerate(found):
            uv[s, : len(u)] = u
        b = self.bank.bearings(np.repeat(present, nmax), uv.reshape(-1, 2)).reshape(n, nmax, 3)
        rays = b @ self._rot_T[present]  # (R b)^T = b^T R^T per row
        if np.count_nonzero(~np.isfinite(rays)) == 3 * (n * nmax - int(count.sum())):
            return self._views(present, count, uv, rays)  # only the padding is NaN
        # Some pixels do not undistort: they are left out (and a camera with none left).
        good = np.isfinite(rays).all(axis=2) & ~np.isnan(uv[:, :, 0])
        slot = np.nonzero(good)[0]
        live = np.unique(slot)
        present, slot = present[live], np.searchsorted(live, slot)
        count = np.bincount(slot, minlength=present.size)
        rank = np.arange(slot.size) - (np.cumsum(count) - count)[slot]  # place in its camera
        nmax = int(count.max()) if slot.size else 0
        uv2 = np.full((present.size, nmax, 2), np.nan)
        rays2 = np.full((present.size, nmax, 3), np.nan)
        uv2[slot, rank] = uv[good]
        rays2[slot, rank] = rays[good]
        return self._views(present, count, uv2, rays2)

    def _views(self, present, count, uv, rays) -> _Views:
        """The per-camera layouts of the frame set from ``uv`` (n, N, 2) and ``rays``
        (n, N, 3), NaN past each camera's ``count``."""
        n, nmax = rays.shape[0], rays.shape[1]
        table = np.zeros((n * nmax + 1, 3))  # the rays, then one zero ray for missing views
        R = table[:-1].reshape(n, nmax, 3)
        np.copyto(R, rays, where=np.arange(nmax)[None, :, None] < count[:, None, None])
        rays_T = np.empty((4, n * nmax))
        rays_T[:3] = table[:-1].T
        centers = self.centers[present]
        np.einsum("nbk,nk->nb", R, centers, out=rays_T[3].reshape(n, nmax))
        return _Views(
            present,
            count,
            R,
            uv,
            centers,
            self.focal[present],
            rays_T,
            rays,
            table,
            np.arange(n, dtype=np.int64)[None, :] * nmax,
            self._cos2_gate[present],
        )

    def _pair_seeds(self, v: _Views) -> tuple[np.ndarray, np.ndarray]:
        """Gated Hungarian matches of every camera pair: rows (slot_a, det_a, slot_b, det_b),
        and their seed points (S, 3), the midpoints of the two rays' closest approach."""
        p = self.params
        ia, ib, tx, fa, fb = self._pairs(v.cams)
        if ia.size == 0:
            return np.zeros((0, 4), np.int64), np.zeros((0, 3))
        # Padding rays are NaN: their products fail every comparison below.
        Ra, Rb = v.nan_rays[ia], v.nan_rays[ib]  # (Q, N, 3) copies
        na = Ra @ tx  # (Q, N, 3) t x a, the normals of a's epipolar planes
        nb = Rb @ tx
        la = np.sqrt(np.einsum("qnk,qnk->qn", na, na))
        lb = np.sqrt(np.einsum("qnk,qnk->qn", nb, nb))
        # Eq. 5 on the viewing sphere (epipolar_cost_sphere); sin = angle to 1e-5
        # relative within any usable gate, so the arcsine is left out here.
        la = np.where(la > 0, la, 1.0)  # padding (NaN) too: excluded by its triple
        lb = np.where(lb > 0, lb, 1.0)
        gate = p.epipolar_gate_px
        Q, N = Ra.shape[0], Ra.shape[1]
        if p.epipolar_metric == "image":
            cost = self._image_cost(v, ia, ib, (Q, N, N))
            flat = np.flatnonzero(cost <= gate)
        else:
            # The cost |t . (a x b)| (wa_i + wb_j), wa = fb / la, wb = fa / lb, is within
            # the gate only where the triple product is within gate / (min wa + min wb)
            # of its pair (min wa = fb / max la: division is monotonic). That one
            # comparison over the (Q, N, N) products picks the few candidates whose
            # cost is formed; the products are made in float32 (half the memory
            # traffic of the biggest arrays here) and the bound loosened by more than
            # their rounding (|error| < 1e-6 |t x a| |b|), so no candidate is lost.
            lmax = la.max(axis=1)
            bound = gate / (fb / lmax + fa / lb.max(axis=1)) * (1.0 + 1e-9) + 1e-6 * lmax
            triple = na.astype(np.float32) @ Rb.astype(np.float32).transpose(0, 2, 1)
            np.abs(triple, out=triple)  # in place: the (Q, N, N) arrays are the big ones
            flat = np.flatnonzero(triple <= bound.astype(np.float32)[:, None, None])
        qi, j = np.divmod(flat, N)  # qi = q * N + i: the row's place in the (Q, N) arrays
        q, i = np.divmod(qi, N)
        qj = qi + (j - i)  # the column's place
        da, db = Ra.reshape(-1, 3)[qi], Rb.reshape(-1, 3)[qj]
        if p.epipolar_metric == "image":
            c = cost.reshape(-1)[flat]
        else:
            # The exact (float64) triple products of the candidates.
            tp = np.abs(np.einsum("mk,mk->m", na.reshape(-1, 3)[qi], db))
            c = tp * (fb[q] / la.reshape(-1)[qi] + fa[q] / lb.reshape(-1)[qj])
        # Closest approach of the two rays: in front of both cameras, with enough
        # parallax; its midpoint is the seed's point. (Formed for the few candidates
        # just over the gate too: one filter for both tests.)
        sa, sb = ia[q], ib[q]
        Ca, Cb = v.centers[sa], v.centers[sb]
        lam_a, lam_b, cos = _closest_approach(Ca, da, Cb, db)
        X = 0.5 * ((Ca + lam_a[:, None] * da) + (Cb + lam_b[:, None] * db))
        lo = p.min_range
        ok = np.flatnonzero(
            (c <= gate) & (lam_a > lo) & (lam_b > lo) & (np.abs(cos) < self._cos_parallax)
        )
        if ok.size == 0:
            return np.zeros((0, 4), np.int64), np.zeros((0, 3))
        ok = ok[_hungarian_by_pair(qi[ok], qj[ok], c[ok], gate, ia.size * N)]
        seeds = np.empty((ok.size, 4), np.int64)
        seeds[:, 0], seeds[:, 1], seeds[:, 2], seeds[:, 3] = sa[ok], i[ok], sb[ok], j[ok]
        return seeds, X[ok]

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

    def _pairs(self, cams: np.ndarray) -> tuple[np.ndarray, ...]:
        """Seeding pairs among the cameras present (slot indices), every camera in at least one,
        with each pair's ``[t]_x^T`` (Q, 3, 3) for ``t = C_b - C_a`` (``a @ tx = t x a``) and
        the focal lengths of its cameras a and b (Q,)."""
        key = cams.tobytes()
        hit = self._pair_cache.get(key)
        if hit is None:
            # A rig has few distinct sets of cameras present: computed once each.
            if len(self._pair_cache) >= 256:
                self._pair_cache.clear()
            ia, ib = self._pairs_of(cams)
            t = self.centers[cams[ib]] - self.centers[cams[ia]]
            tx = np.zeros((ia.size, 3, 3))
            # (a @ tx)_j = sum_k a_k tx[k, j] = (t x a)_j.
            tx[:, 1, 0], tx[:, 2, 0] = -t[:, 2], t[:, 1]
            tx[:, 0, 1], tx[:, 2, 1] = t[:, 2], -t[:, 0]
            tx[:, 0, 2], tx[:, 1, 2] = -t[:, 1], t[:, 0]
            hit = (ia, ib, tx, self.focal[cams[ia]], self.focal[cams[ib]])
            self._pair_cache[key] = hit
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
            if np.array_equal(v.centers[a], v.centers[b]):
                # Cameras sharing an optical centre have no epipolar geometry (and
                # their rays no intersection): no seeds, as on the sphere metric.
                continue
            na, nb = v.count[a], v.count[b]
            e = epipolar_error(
                self.cameras[v.cams[a]], v.uv[a, :na], self.cameras[v.cams[b]], v.uv[b, :nb]
            )
            cost[q, :na, :nb] = np.where(np.isfinite(e), e, np.inf)
        return cost

    def _search(self, v: _Views, X: np.ndarray, errors: bool = False):
        """Per point and camera, the detection nearest the point's reprojection if it is
        within the reprojection gate, else -1: (S, n). NaN points find nothing.

        With ``errors``, also the dot products ``(X - C) . r`` (S, n) with the rays
        found and the squared distances ``|X - C|^2`` (S, n): ``f^2 (1 - dot^2 /
        dist2)`` is a found view's squared reprojection error.

        ``(X - C) . r = X . r - C . r``: one matrix product of the points, extended by
        -1, with every ray, extended by its (per frame set) ``C . r``. The gate ``f *
        sin(angle) <= gate`` is tested as ``cos^2 >= 1 - (gate / f)^2`` on the
        unnormalised dot product (``dot * |dot| > cos^2 * |X - C|^2``, which also asks
        the point to be in front): no square root, no division, no error array.
        """
        S, n, N = X.shape[0], v.n, v.rays.shape[1]
        Xe = np.empty((S, 4))
        Xe[:, :3] = X
        Xe[:, 3] = -1.0
        dots = Xe @ v.rays_T  # (S, n * N); padding rays give 0
        best = dots.reshape(S, n, N).argmax(axis=2)
        top = dots.reshape(-1)[np.arange(0, S * n * N, N) + best.reshape(-1)].reshape(S, n)
        V = X[:, None, :] - v.centers[None, :, :]  # (S, n, 3)
        r2 = np.einsum("snk,snk->sn", V, V)
        views = np.where(top * np.abs(top) > v.cos2_gate * r2, best, -1)
        return (views, top, r2) if errors else views

    def _solve(self, v: _Views, views: np.ndarray):
        """Least-squares intersection of each group's rays: ``sum (I - d d^T) X = sum (I - d d^T) C``.

        Returns the points (S, 3) (NaN where the rays do not fix one), whether they
        are fixed (S,), the views' rays (S, n, 3) (zero for missing views) and the
        view counts (S,). The 3x3 systems are solved by their adjugate, all at once
        on flat (S, 9) arrays: a dozen NumPy calls whatever S, far fewer than batched
        LAPACK or per-entry arithmetic takes on the few tiny systems of a frame set.
        """
        m = views >= 0  # (S, n)
        D = v.table[np.where(m, views + v.row_start, v.table.shape[0] - 1)]  # (S, n, 3)
        k = m.sum(axis=1)
        A = k[:, None] * _EYE9 - np.einsum("sni,snj->sij", D, D).reshape(-1, 9)
        dc = np.einsum("snk,nk->sn", D, v.centers)
        b = m.astype(np.float64) @ v.centers - np.einsum("sn,snk->sk", dc, D)
        # Cofactors of the symmetric A (flat, row-major): adj(A) = cof(A)^T = cof(A).
        cof = A[:, _COF[0]] * A[:, _COF[1]] - A[:, _COF[2]] * A[:, _COF[3]]
        det = np.einsum("si,si->s", A[:, :3], cof[:, :3])
        good = det > 1e-9
        X = np.einsum("sij,sj->si", cof.reshape(-1, 3, 3), b) / np.where(good, det, 1.0)[:, None]
        X[~good] = np.nan
        return X, good, D, k

    def _grow(self, v: _Views, X: np.ndarray, seeds: np.ndarray, preds: np.ndarray):
        """Views within the reprojection gate join each seed; solve; look once more.

        ``X``: the points of the pair ``seeds`` (rows slot_a, det_a, slot_b, det_b),
        then the predictions ``preds``.

        Seeds that found no view beyond their own pair and have no track near
        them are dropped after the first look: solving the same two rays again
        cannot find them more, and they are most of the seeds in clutter.
        """
        p = self.params
        r2 = p.prediction_radius**2
        views = self._search(v, X)
        seeded = np.arange(seeds.shape[0])
        views[seeded, seeds[:, 0]] = seeds[:, 1]
        views[seeded, seeds[:, 2]] = seeds[:, 3]
        need = min(p.min_views, v.n)
        # A pair seed that found nothing beyond its own two views has, as its
        # least-squares point, the seed point itself (the midpoint of the two rays'
        # closest approach): the prediction test below is made on it now, so the
        # clutter seeds are dropped before anything is solved for them.
        if need > 2:
            lone = (views >= 0).sum(axis=1) == 2
            lone[seeds.shape[0] :] = False  # the predictions' own seeds stay
            if preds.shape[0]:
                lone[lone] = ~(_nearest_sq(X[lone], preds) <= r2)
            views = views[~lone]
        views = _unique_rows(views)  # the pairs of one UAV agree from here on
        X, good, _, k = self._solve(v, views)
        few = k < need
        if few.any():
            if preds.shape[0]:
                few[few] = ~(_nearest_sq(X[few], preds) <= r2)
            views, X, good, k = views[~few], X[~few], good[~few], k[~few]
        again, top, dist2 = self._search(v, X, errors=True)
        f2 = v.focal**2
        if np.array_equal(again, views):
            # The second look found the same views (the usual case): the point is the
            # one just solved, and the search's dot products are the errors' cosines
            # (a view found is in front: top > 0, dist2 > 0).
            sq = f2 * np.maximum(1.0 - top * top / np.maximum(dist2, 1e-300), 0.0)
        else:
            views = again
            X, good, D, k = self._solve(v, views)
            # Errors of the chosen views only (no search needed any more): f^2 sin^2 of
            # each view's angle, infinite behind the camera or without a point.
            V = X[:, None, :] - v.centers[None, :, :]  # (S, n, 3)
            dot = np.einsum("snk,snk->sn", V, D)
            rr = np.maximum(np.einsum("snk,snk->sn", V, V), 1e-300)
            sq = np.where(dot > 0, f2 * np.maximum(1.0 - dot * dot / rr, 0.0), np.inf)
        rms = np.sqrt(np.where(views >= 0, sq, 0.0).sum(axis=1) / np.maximum(k, 1))
        rms[~good] = np.inf
        return views, X, rms, k

    def _in_range(self, v: _Views, X: np.ndarray) -> np.ndarray:
        p = self.params
        ok = np.ones(X.shape[0], bool)
        if p.max_range > 0:
            d = np.linalg.norm(X[:, None, :] - v.centers[None, :, :], axis=2)
            ok &= d.min(axis=1) <= p.max_range
        return ok

    def _select(self, v: _Views, views, n_views, rms, predicted, need, ok):
        """Greedy choice: most views, then predicted, then smallest error; a detection serves one group.

        Candidates are the rows where ``ok``; seeds that grew into the same set of
        views are one candidate (its first row). A group that shares detections
        with a better one keeps its other views if it still has enough of them (two
        UAVs merged into one blob in one camera). Returns, per chosen sighting, its
        group and its place ``slot * N + det`` in the padded (n, N) layout (groups in
        choice order, slots ascending within a group), each group's predicted
        flag and its number of views; counts the candidates in ``stats``. A plain Python loop (and sort) over
        a few candidates of at most 16 views: cheaper than NumPy calls on rows that
        short.
        """
        N = v.rays.shape[1]
        rows = (views + np.arange(views.shape[1]) * N).tolist()  # flat places, < 0 missing
        found = views.tolist()
        first: dict[tuple[int, ...], int] = {}
        for r, good in enumerate(ok.tolist()):
            if good:
                first.setdefault(tuple(found[r]), r)
        self.stats.candidates = len(first)
        nv, er, pr, nd = n_views.tolist(), rms.tolist(), predicted.tolist(), need.tolist()
        # The stable sort of np.lexsort((rms, ~predicted, -n_views)).
        order = sorted(first.values(), key=lambda r: (-nv[r], not pr[r], er[r]))
        used: set[int] = set()
        out_g: list[int] = []
        out_k: list[int] = []
        out_pred: list[bool] = []
        out_size: list[int] = []
        for r in order:
            members = [k for k, d in zip(rows[r], found[r]) if d >= 0]
            free = [k for k in members if k not in used]
            if len(free) < len(members) and len(free) < nd[r]:
                continue
            used.update(free)
            out_g.extend([len(out_pred)] * len(free))
            out_k.extend(free)
            out_pred.append(bool(pr[r]))
            out_size.append(len(free))
        return np.array(out_g, np.int64), np.array(out_k, np.int64), out_pred, out_size

    def _observations(self, stamp: float, v: _Views, group, place) -> Observations:
        if group.size == 0:
            return Observations.empty(stamp)
        return Observations(
            stamp, group, v.cams[place // v.rays.shape[1]], v.uv.reshape(-1, 2)[place]
        )


@dataclass(frozen=True)
class _Views:
    """One frame set's detections as zero-padded arrays over the n cameras that saw something."""

    cams: np.ndarray  # (n,) index in the rig (calib/extrinsics.yaml order)
    count: np.ndarray  # (n,) detections per camera
    rays: np.ndarray  # (n, N, 3) unit world rays, zero past count
    uv: np.ndarray  # (n, N, 2) raw pixels, NaN past count
    centers: np.ndarray  # (n, 3)
    focal: np.ndarray  # (n,)
    rays_T: np.ndarray  # (4, n * N) the rays flat and transposed, then each one's C . r
    nan_rays: np.ndarray  # (n, N, 3) the rays, NaN past count (fail every gate)
    table: np.ndarray  # (n * N + 1, 3) the rays flat, then a zero ray for missing views
    row_start: np.ndarray  # (1, n) where each slot's rays start in table (N apart)
    cos2_gate: np.ndarray  # (n,) squared cosine of each camera's reprojection gate angle

    @property
    def n(self) -> int:
        return int(self.cams.shape[0])


_EYE9 = np.eye(3).reshape(9)
# Flat indices (a, b, c, d) of the cofactor ``A[a] A[b] - A[c] A[d]`` of each entry
# of a row-major 3x3 matrix.
_COF = np.array(
    [
        [4, 5, 3, 7, 8, 6, 1, 2, 0],
        [8, 6, 7, 2, 0, 1, 5, 3, 4],
        [5, 3, 4, 8, 6, 7, 2, 0, 1],
        [7, 8, 6, 1, 2, 0, 4, 5, 3],
    ]
)


def _nearest_sq(X: np.ndarray, preds: np.ndarray) -> np.ndarray:
    """Squared distance (S,) from each point to its nearest prediction (K >= 1, 3)."""
    d = X[:, None, :] - preds[None, :, :]
    return np.einsum("skd,skd->sk", d, d).min(axis=1)


def _unique_rows(a: np.ndarray, index: bool = False) -> np.ndarray:
    """The distinct rows of an int array >= -1 (or, with ``index``, where they first occur)."""
    base = int(a.max()) + 2 if a.size else 1
    if a.shape[1] * math.log2(max(base, 2)) >= 62:
        raw = np.ascontiguousarray(a).view(np.dtype((np.void, a.dtype.itemsize * a.shape[1])))
        first = np.unique(raw.ravel(), return_index=True)[1]
        return first if index else a[first]
    # Rows as one integer each (digits in base ``base``): sorting int64 keys is several
    # times faster than sorting raw row bytes, and a stable sort keeps the first
    # occurrence of each key first (np.unique(key, return_index=True) without its
    # overhead). The distinct rows come in key order; no caller depends on it.
    key = (a + 1) @ (base ** np.arange(a.shape[1], dtype=np.int64))
    order = np.argsort(key, kind="stable")
    sk = key[order]
    new = np.empty(sk.shape[0], bool)
    new[:1] = True
    np.not_equal(sk[1:], sk[:-1], out=new[1:])
    first = order[new]
    return first if index else a[first]


def _closest_approach(Ca, da, Cb, db) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Ray parameters of the closest points of rays ``Ca + s da`` and ``Cb + t db``, and their cosine."""
    w0 = Ca - Cb
    cos = np.einsum("ij,ij->i", da, db)
    d = np.einsum("ij,ij->i", da, w0)
    e = np.einsum("ij,ij->i", db, w0)
    denom = np.maximum(1.0 - cos**2, 1e-12)
    return (cos * e - d) / denom, (e - cos * d) / denom, cos


def _hungarian_by_pair(
    rkey: np.ndarray, ckey: np.ndarray, cost: np.ndarray, gate: float, size: int
) -> np.ndarray:
    """Which gated candidates the per-pair Hungarian solutions keep (a boolean mask).

    ``rkey`` / ``ckey``: each candidate's row and column as ``pair * N + index``,
    in ``[0, size)``. Candidates that share their row and column with no other
    candidate of their pair (the usual case) are kept as they are. The contested
    ones of all pairs go into one block-diagonal matrix -- rows are row keys,
    columns column keys, so blocks share nothing and one ``linear_sum_assignment``
    solves every pair's eq. 6 at once: most gated matches first, then the smallest
    total error.
    """
    keep = np.ones(rkey.size, bool)
    sel = np.flatnonzero(
        (np.bincount(rkey, minlength=size)[rkey] > 1)
        | (np.bincount(ckey, minlength=size)[ckey] > 1)
    )
    if sel.size == 0:
        return keep
    # Uncontested candidates are 1x1 problems of their own: only the contested go in,
    # a few dozen: their dense row and column ranks (np.unique's inverses) by dicts.
    rows, cols = rkey[sel].tolist(), ckey[sel].tolist()
    rank_r = {k: r for r, k in enumerate(sorted(set(rows)))}
    rank_c = {k: c for c, k in enumerate(sorted(set(cols)))}
    ri = np.array([rank_r[k] for k in rows], np.int64)
    ci = np.array([rank_c[k] for k in cols], np.int64)
    nr, nc = len(rank_r), len(rank_c)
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

    While the tracker's predictions find their UAVs, most frame sets are
    associated from the predictions alone (:meth:`Associator.associate` with
    ``search=False``) and the full search over every seeding camera pair runs
    every ``full_search_period`` seconds to find UAVs no track follows yet, as
    the spot detector searches ROI windows between full frames (the period, not
    a count of frame sets, bounds how late a new UAV is found: a 90 Hz rig
    searches every ninth frame set by default, a 10 Hz one every set). The full
    search runs at once when a prediction finds no group, or one with fewer
    views than an unpredicted group needs (so a manoeuvre that leaves the
    prediction's gate costs no sighting), on every frame set while
    the last search found a group no track predicted (a new UAV gets the hits
    that confirm its track), and whenever there is no prediction.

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
        self.full_searches = 0
        self._last_search: float | None = None
        self._search_next = True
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

        Raises AssociationError for a camera not in the rig or a non-finite stamp.
        """
        return [self.process(fs) for fs in self.builder.push(frame)]

    def flush(self) -> list[Observations]:
        """End of stream: associate whatever frame sets are still buffered."""
        return [self.process(fs) for fs in self.builder.flush()]

    def process(self, frameset: FrameSet) -> Observations:
        """Associate one complete frame set (with the current predictions; see the class docstring)."""
        preds = self.predictions(frameset.stamp)
        n_pred = 0 if preds is None else int(np.isfinite(preds).all(axis=1).sum())
        assoc = self.associator
        last = self._last_search
        search = (
            n_pred == 0
            or self._search_next
            or last is None
            # (1e-6 s: frame sets 1/rate apart reach a period of k/rate despite rounding)
            or not frameset.stamp - last + 1e-6 < self.params.full_search_period
        )
        if not search:
            obs = assoc.associate(frameset, preds, search=False)
            # A prediction without its group, or with fewer views than a new UAV
            # needs: the UAV left the prediction's gate in some camera (or the track
            # is a false one); the full search, seeded by the detections, decides.
            search = assoc.stats.predicted_full < n_pred
        if search:
            obs = assoc.associate(frameset, preds)
            self.full_searches += 1
            self._last_search = frameset.stamp
            self._search_next = (
                assoc.stats.groups > assoc.stats.predicted or assoc.stats.predicted < n_pred
            )
        self.framesets += 1
        self.groups += obs.n_groups
        return obs
