"""Accuracy of tracks against ground truth: per-axis RMSE, CLEAR-MOT scores, plots.

Truth and tracks need not share ids, rates or stamps. The evaluation runs on the
truth's timeline: at each truth stamp the tracks of the nearest track set (within
``max_dt``) are moved to that stamp along their own velocity, then matched to the
truth objects CLEAR-MOT style (Bernardin & Stiefelhagen 2008): a correspondence
of the previous step is kept while it stays within ``max_distance``, the rest are
matched by the Hungarian algorithm on distance, gated at ``max_distance``.
Unmatched truth objects are misses, unmatched tracks false positives, and a truth
object whose track differs from the one it last had is an identity switch
(counted separately when it stayed more than ``separation`` metres away from every
other UAV, i.e. a switch the tracker had no excuse for).

``MOTA = 1 - (misses + false positives + switches) / truth objects``;
``MOTP`` is the mean distance of the matches. A *false track* is a track id
that matched truth in fewer than half of the steps it was reported.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment

from .errors import UserError
from .types import TrackSet

TRACK_FIELDS = ("stamp", "track_id", "x", "y", "z", "vx", "vy", "vz", "sigma")


class EvaluationError(UserError, ValueError):
    """Tracks or truth unusable for evaluation (missing fields, no truth, cannot plot)."""


@dataclass(frozen=True)
class EvaluationResult:
    """Scores of one run; the per-match arrays feed :func:`plot`.

    ``errors`` (M, 3): track minus truth position of every match at ``match_stamp``
    (M,), for truth ``match_truth`` and track ``match_track``.
    """

    rmse: np.ndarray  # (3,) per axis, m
    rmse_3d: float
    mota: float
    motp: float
    truth_objects: int
    matches: int
    misses: int
    false_positives: int
    id_switches: int
    id_switches_separated: int
    false_tracks: int
    tracks: int
    steps: int
    max_distance: float
    separation: float
    match_stamp: np.ndarray = field(repr=False)
    match_truth: np.ndarray = field(repr=False)
    match_track: np.ndarray = field(repr=False)
    errors: np.ndarray = field(repr=False)
    truth: np.ndarray = field(repr=False)
    track_rows: np.ndarray = field(repr=False)

    def summary(self) -> str:
        """Human-readable multi-line report (what ``evaluate`` prints)."""
        # Without a single match (or truth) the scores are undefined (NaN in
        # to_dict, null in JSON); "n/a" says so where "nan m" looked like a bug.
        r = [_metres(v) for v in self.rmse]
        return "\n".join(
            [
                f"matched {self.matches} of {self.truth_objects} truth samples over {self.steps} steps "
                f"(gate {self.max_distance:g} m)",
                f"RMSE x {r[0]}, y {r[1]}, z {r[2]}, 3D {_metres(self.rmse_3d)}; "
                f"MOTP {_metres(self.motp)}",
                f"MOTA {_number(self.mota)} (misses {self.misses}, false positives {self.false_positives}, "
                f"identity switches {self.id_switches})",
                f"identity switches while > {self.separation:g} m from other UAVs: {self.id_switches_separated}",
                f"tracks {self.tracks}, false tracks {self.false_tracks}",
            ]
        )

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly scalars (for reports)."""
        return {
            "rmse_x": float(self.rmse[0]),
            "rmse_y": float(self.rmse[1]),
            "rmse_z": float(self.rmse[2]),
            "rmse_3d": float(self.rmse_3d),
            "mota": float(self.mota),
            "motp": float(self.motp),
            "truth_objects": int(self.truth_objects),
            "matches": int(self.matches),
            "misses": int(self.misses),
            "false_positives": int(self.false_positives),
            "id_switches": int(self.id_switches),
            "id_switches_separated": int(self.id_switches_separated),
            "false_tracks": int(self.false_tracks),
            "tracks": int(self.tracks),
            "steps": int(self.steps),
            "max_distance": float(self.max_distance),
        }


def _number(value: float) -> str:
    return f"{value:.4f}" if math.isfinite(value) else "n/a"


def _metres(value: float) -> str:
    return f"{value:.4f} m" if math.isfinite(value) else "n/a"


def track_rows(tracks: Iterable[TrackSet] | np.ndarray) -> np.ndarray:
    """Tracks as a structured array with :data:`TRACK_FIELDS` (confirmed tracks of TrackSets)."""
    dtype = [(n, np.int64 if n == "track_id" else np.float64) for n in TRACK_FIELDS]
    if isinstance(tracks, np.ndarray):
        missing = [n for n in TRACK_FIELDS[:5] if n not in (tracks.dtype.names or ())]
        if missing:
            raise EvaluationError(f"tracks: missing field {missing[0]}")
        out = np.zeros(tracks.shape[0], dtype=dtype)
        for n in TRACK_FIELDS:
            if n in tracks.dtype.names:
                out[n] = tracks[n]
        return out
    rows = [
        (t.stamp, t.track_id, *t.position, *t.velocity, t.sigma)
        for ts in tracks
        for t in ts.tracks
        if t.confirmed
    ]
    return np.array(rows, dtype=dtype) if rows else np.zeros(0, dtype=dtype)


def evaluate(
    tracks: Iterable[TrackSet] | np.ndarray,
    truth: np.ndarray,
    max_distance: float = 1.0,
    max_dt: float | None = None,
    separation: float = 2.0,
    span: tuple[float, float] | None = None,
) -> EvaluationResult:
    """Score ``tracks`` against ``truth`` (structured array stamp, track_id, x, y, z).

    ``max_dt``: how far (s) a track set may be from a truth stamp to stand for it
    (default: 0.6 of the median track-set interval, at least 1 ms). ``span``:
    evaluate truth stamps within (start, end) only (default: all of them).
    Raises EvaluationError for truth without the required fields or with no rows.
    """
    truth = np.asarray(truth)
    for n in ("stamp", "track_id", "x", "y", "z"):
        if n not in (truth.dtype.names or ()):
            raise EvaluationError(f"truth: missing field {n}")
    if truth.size == 0:
        raise EvaluationError("truth: no rows")
    rows = track_rows(tracks)
    rows = rows[np.argsort(rows["stamp"], kind="stable")]
    set_stamps, set_start = np.unique(rows["stamp"], return_index=True)
    set_end = np.append(set_start[1:], rows.shape[0])
    if max_dt is None:
        gaps = np.diff(set_stamps)
        max_dt = max(0.6 * float(np.median(gaps)) if gaps.size else 0.05, 1e-3)
    t_stamps = np.unique(truth["stamp"])
    if span is not None:
        t_stamps = t_stamps[(t_stamps >= span[0]) & (t_stamps <= span[1])]
    tpos = np.stack([truth["x"], truth["y"], truth["z"]], axis=1)
    torder = np.argsort(truth["stamp"], kind="stable")
    tstamp_sorted = truth["stamp"][torder]
    hpos_all = np.stack([rows["x"], rows["y"], rows["z"]], axis=1)
    hvel_all = np.stack([rows["vx"], rows["vy"], rows["vz"]], axis=1)

    last_match: dict[int, int] = {}  # truth id -> track id it last had
    current: dict[int, int] = {}  # correspondences of the previous step
    m_stamp, m_truth, m_track, m_err = [], [], [], []
    misses = fps = switches = switches_sep = n_truth = 0
    reported: dict[int, int] = {}
    matched_count: dict[int, int] = {}
    for t in t_stamps:
        lo = np.searchsorted(tstamp_sorted, t, side="left")
        sel = torder[lo : np.searchsorted(tstamp_sorted, t, side="right")]
        o_ids = truth["track_id"][sel].astype(np.int64)
        o_pos = tpos[sel]
        n_truth += o_ids.size
        h_ids = np.zeros(0, np.int64)
        h_pos = np.zeros((0, 3))
        if set_stamps.size:
            j = int(np.searchsorted(set_stamps, t))
            cand = [k for k in (j - 1, j) if 0 <= k < set_stamps.size]
            k = min(cand, key=lambda k: abs(set_stamps[k] - t))
            if abs(set_stamps[k] - t) <= max_dt:
                r = slice(set_start[k], set_end[k])
                h_ids = rows["track_id"][r].astype(np.int64)
                h_pos = hpos_all[r] + hvel_all[r] * (t - set_stamps[k])
        for h in h_ids:
            reported[int(h)] = reported.get(int(h), 0) + 1
        pairs = _match(o_ids, o_pos, h_ids, h_pos, current, max_distance)
        current = {}
        for oi, hi_ in pairs:
            oid, hid = int(o_ids[oi]), int(h_ids[hi_])
            current[oid] = hid
            if oid in last_match and last_match[oid] != hid:
                switches += 1
                others = np.delete(o_pos, oi, axis=0)
                sep = np.linalg.norm(others - o_pos[oi], axis=1).min() if others.size else math.inf
                if sep > separation:
                    switches_sep += 1
            last_match[oid] = hid
            matched_count[hid] = matched_count.get(hid, 0) + 1
            m_stamp.append(t)
            m_truth.append(oid)
            m_track.append(hid)
            m_err.append(h_pos[hi_] - o_pos[oi])
        misses += o_ids.size - len(pairs)
        fps += h_ids.size - len(pairs)
    err = np.array(m_err).reshape(-1, 3)
    n = err.shape[0]
    rmse = np.sqrt(np.mean(err**2, axis=0)) if n else np.full(3, np.nan)
    dist = np.linalg.norm(err, axis=1)
    false_tracks = sum(1 for h, c in reported.items() if matched_count.get(h, 0) < 0.5 * c)
    return EvaluationResult(
        rmse=rmse,
        rmse_3d=float(np.sqrt(np.mean(dist**2))) if n else math.nan,
        mota=1.0 - (misses + fps + switches) / n_truth if n_truth else math.nan,
        motp=float(dist.mean()) if n else math.nan,
        truth_objects=n_truth,
        matches=n,
        misses=misses,
        false_positives=fps,
        id_switches=switches,
        id_switches_separated=switches_sep,
        false_tracks=false_tracks,
        tracks=int(np.unique(rows["track_id"]).size),
        steps=int(t_stamps.size),
        max_distance=float(max_distance),
        separation=float(separation),
        match_stamp=np.array(m_stamp, float),
        match_truth=np.array(m_truth, np.int64),
        match_track=np.array(m_track, np.int64),
        errors=err,
        truth=truth,
        track_rows=rows,
    )


def _match(
    o_ids, o_pos, h_ids, h_pos, current: dict[int, int], max_distance: float
) -> list[tuple[int, int]]:
    """CLEAR-MOT correspondences at one step: kept ones first, then Hungarian on the rest."""
    if o_ids.size == 0 or h_ids.size == 0:
        return []
    d = np.linalg.norm(o_pos[:, None, :] - h_pos[None, :, :], axis=2)
    pairs = []
    o_free = np.ones(o_ids.size, bool)
    h_free = np.ones(h_ids.size, bool)
    h_index = {int(h): i for i, h in enumerate(h_ids)}
    for oi, oid in enumerate(o_ids):
        hi = h_index.get(current.get(int(oid), -(10**12)))
        if hi is not None and h_free[hi] and d[oi, hi] <= max_distance:
            pairs.append((oi, hi))
            o_free[oi] = h_free[hi] = False
    ro, rh = np.flatnonzero(o_free), np.flatnonzero(h_free)
    if ro.size and rh.size:
        sub = d[np.ix_(ro, rh)]
        ok = sub <= max_distance
        if ok.any():
            r, c = linear_sum_assignment(np.where(ok, sub, max_distance * 1e3 + 1.0))
            pairs.extend((int(ro[i]), int(rh[j])) for i, j in zip(r, c) if ok[i, j])
    return pairs


def triangulation_crlb(cameras: Sequence[Any], points: np.ndarray, sigma_px: float) -> np.ndarray:
    """Cramér-Rao bound (P, 3, 3) of single-frame triangulation of ``points`` (P, 3).

    Every camera that sees a point (in front, on the sensor) contributes
    ``J^T J / sigma^2`` to its Fisher information, ``J`` the 2x3 projection
    Jacobian; points seen by fewer than two cameras get NaN.
    """
    points = np.asarray(points, float).reshape(-1, 3)
    info = np.zeros((points.shape[0], 3, 3))
    views = np.zeros(points.shape[0], int)
    for cam in cameras:
        uv, J, _ = cam.project_jacobian(points)
        depth = cam.world_to_camera(points)[:, 2]
        seen = (depth > 0) & cam.in_image(np.nan_to_num(uv, nan=-1e9))
        info[seen] += np.einsum("nji,njk->nik", J[seen], J[seen]) / sigma_px**2
        views += seen
    out = np.full_like(info, np.nan)
    ok = views >= 2
    out[ok] = np.linalg.inv(info[ok])
    return out


PLOT_NAMES = ("top_view.png", "altitude.png", "error.png")


def _pyplot():
    """matplotlib.pyplot on the headless Agg backend; EvaluationError if it is not installed.

    Plots are an extra: a ROS install without python3-matplotlib still
    evaluates, and the caller decides whether a missing plot is an error.
    """
    try:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError as exc:
        raise EvaluationError(
            f"plots need matplotlib, which cannot be imported ({exc}); "
            "install it (pip install matplotlib, or apt install python3-matplotlib)"
        ) from exc
    return plt


def figures(result: EvaluationResult) -> dict[str, Any]:
    """The evaluation plots as open matplotlib figures, by file name (:data:`PLOT_NAMES`).

    Time runs in seconds from the first stamp of truth or tracks (absolute ROS
    stamps near 1.7e9 s only showed as an axis offset). The truth is drawn last,
    as a thin black line over the track markers, so it stays visible where a
    track follows it. The caller closes the figures (:func:`plot` does).

    Raises EvaluationError when matplotlib cannot be imported.
    """
    plt = _pyplot()
    truth, rows = result.truth, result.track_rows
    tids = np.unique(truth["track_id"])
    hids = np.unique(rows["track_id"]) if rows.size else np.zeros(0, np.int64)
    t0 = float(truth["stamp"].min())
    if rows.size:
        t0 = min(t0, float(rows["stamp"].min()))
    time_label = f"time since the first stamp (s; t = 0 at {t0:.3f} s)"
    # Tracks underneath (zorder 2), truth on top (zorder 3), thin enough to see both.
    truth_style = dict(color="k", lw=0.8, zorder=3)
    out: dict[str, Any] = {}

    fig, ax = plt.subplots(figsize=(7, 7))
    for hid in hids:
        m = rows["track_id"] == hid
        ax.plot(
            rows["x"][m],
            rows["y"][m],
            ".",
            ms=2,
            zorder=2,
            label=f"track {hid}" if len(hids) <= 12 else None,
        )
    for k, tid in enumerate(tids):
        m = truth["track_id"] == tid
        ax.plot(truth["x"][m], truth["y"][m], "-", label="truth" if k == 0 else None, **truth_style)
    ax.set_xlabel("x east (m)")
    ax.set_ylabel("y north (m)")
    ax.set_title("top view: truth (black) and tracks")
    ax.set_aspect("equal", adjustable="datalim")
    if len(hids) <= 12:
        ax.legend(fontsize=7, markerscale=4)
    out[PLOT_NAMES[0]] = fig

    fig, ax = plt.subplots(figsize=(9, 4))
    for hid in hids:
        m = rows["track_id"] == hid
        ax.plot(rows["stamp"][m] - t0, rows["z"][m], ".", ms=2, zorder=2)
    for tid in tids:
        m = truth["track_id"] == tid
        ax.plot(truth["stamp"][m] - t0, truth["z"][m], "-", **truth_style)
    ax.set_xlabel(time_label)
    ax.set_ylabel("altitude z (m)")
    ax.set_title("altitude over time: truth (black) and tracks")
    out[PLOT_NAMES[1]] = fig

    fig, ax = plt.subplots(figsize=(9, 4))
    t = result.match_stamp - t0
    for k, axis in enumerate("xyz"):
        ax.plot(t, result.errors[:, k], ".", ms=1.5, label=f"{axis} error")
    if result.errors.size:
        ax.plot(t, np.linalg.norm(result.errors, axis=1), ".", ms=1.5, color="k", label="3D")
    ax.set_xlabel(time_label)
    ax.set_ylabel("track - truth (m)")
    rmse = f"{result.rmse_3d:.3f} m" if math.isfinite(result.rmse_3d) else "n/a, no match"
    ax.set_title(f"error over time (RMSE 3D {rmse})")
    ax.legend(fontsize=7, markerscale=4)
    out[PLOT_NAMES[2]] = fig
    return out


def plot(result: EvaluationResult, out_dir: str | Path, prefix: str = "") -> list[Path]:
    """Write ``top_view.png``, ``altitude.png`` and ``error.png`` into ``out_dir``; returns the paths.

    Raises EvaluationError when matplotlib cannot be imported or the folder
    cannot be created or written.
    """
    plt = _pyplot()
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise EvaluationError(
            f"{out}: cannot create the plot folder: {exc.strerror or exc}"
        ) from exc
    figs = figures(result)
    paths = []
    try:
        for name, fig in figs.items():
            path = out / f"{prefix}{name}"
            try:
                fig.savefig(path, dpi=110)
            except OSError as exc:
                raise EvaluationError(f"{path}: cannot write: {exc.strerror or exc}") from exc
            paths.append(path)
    finally:
        for fig in figs.values():
            plt.close(fig)
    return paths
