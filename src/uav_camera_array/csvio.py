"""The CSV layouts of CONTRACTS.md: detections, tracks, raw triangulations, truth.

Readers stream and validate: a malformed file raises :class:`CsvError` naming the
file and line; with ``strict=False`` a single bad row is skipped and counted in
the returned :class:`ReadStats` instead (the caller reports the count).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from .errors import UserError
from .types import DetectionFrame, Detections, TrackEstimate, TrackSet

DETECTION_HEADER = ("stamp", "camera", "u", "v", "area", "intensity")
TRACK_HEADER = ("stamp", "track_id", "x", "y", "z", "vx", "vy", "vz", "sigma")
RAW_HEADER = ("stamp", "group", "x", "y", "z", "reproj_rms", "n_views")
TRUTH_HEADER = ("stamp", "track_id", "x", "y", "z")


class CsvError(UserError, ValueError):
    """A CSV file cannot be used; the message is ``file:line: what is wrong``."""


@dataclass
class ReadStats:
    """What a lenient read skipped: ``skipped`` rows, first few reasons in ``warnings``."""

    rows: int = 0
    skipped: int = 0
    warnings: list[str] = field(default_factory=list)

    def skip(self, message: str) -> None:
        self.skipped += 1
        if len(self.warnings) < 10:
            self.warnings.append(message)


# --------------------------------------------------------------------------- reading


def _rows(path: Path, required: tuple[str, ...]) -> Iterator[tuple[int, dict[str, str]]]:
    try:
        handle = open(path, newline="")
    except OSError as exc:
        raise CsvError(f"{path}: cannot read: {exc.strerror or exc}") from exc
    with handle:
        reader = csv.DictReader(handle)
        if reader.fieldnames is None:
            raise CsvError(f"{path}:1: empty file, expected header {','.join(required)}")
        names = [n.strip() for n in reader.fieldnames]
        missing = [c for c in required if c not in names]
        if missing:
            raise CsvError(
                f"{path}:1: header lacks column {missing[0]} (expected {','.join(required)})"
            )
        reader.fieldnames = names
        for row in reader:
            yield reader.line_num, row


def _num(row: dict[str, str], key: str, path: Path, line: int) -> float:
    text = row.get(key)
    if text is None or text.strip() == "":
        raise CsvError(f"{path}:{line}: column {key} is empty")
    try:
        value = float(text)
    except ValueError:
        raise CsvError(f"{path}:{line}: column {key}: {text!r} is not a number") from None
    if not math.isfinite(value):
        raise CsvError(f"{path}:{line}: column {key}: {text!r} is not finite")
    return value


def read_detections(
    path: str | Path,
    cameras: Iterable[str] | None = None,
    strict: bool = True,
    stats: ReadStats | None = None,
) -> Iterator[DetectionFrame]:
    """Stream :class:`DetectionFrame` s, one per (camera, stamp), in file order.

    Rows of one frame must be adjacent (as written by :func:`write_detections`).
    A frame with no detections has one row with empty ``u``/``v``. ``cameras``:
    the known names; any other name raises (``strict``) or is skipped and counted.
    """
    path = Path(path)
    known = set(cameras) if cameras is not None else None
    stats = stats if stats is not None else ReadStats()
    last_stamp: dict[str, float] = {}
    current: tuple[str, float] | None = None
    buf: list[tuple[float, float, float, float]] = []

    def flush() -> DetectionFrame | None:
        if current is None:
            return None
        arr = np.asarray(buf, dtype=np.float64).reshape(-1, 4)
        return DetectionFrame(current[0], current[1], Detections(arr[:, :2], arr[:, 2], arr[:, 3]))

    for line, row in _rows(path, DETECTION_HEADER[:4]):
        stats.rows += 1
        try:
            camera = (row.get("camera") or "").strip()
            if not camera:
                raise CsvError(f"{path}:{line}: column camera is empty")
            if known is not None and camera not in known:
                raise CsvError(
                    f"{path}:{line}: unknown camera {camera!r} (calibrated: {', '.join(sorted(known))})"
                )
            stamp = _num(row, "stamp", path, line)
            empty = (row.get("u") or "").strip() == "" and (row.get("v") or "").strip() == ""
            if not empty:
                u = _num(row, "u", path, line)
                v = _num(row, "v", path, line)
                area = _num(row, "area", path, line) if (row.get("area") or "").strip() else 1.0
                inten = (
                    _num(row, "intensity", path, line)
                    if (row.get("intensity") or "").strip()
                    else 0.0
                )
        except CsvError as exc:
            if strict:
                raise
            stats.skip(str(exc))
            continue
        key = (camera, stamp)
        if key != current:
            prev = last_stamp.get(camera)
            if prev is not None and stamp <= prev:
                msg = (
                    f"{path}:{line}: camera {camera}: stamp {stamp!r} "
                    f"{'repeats' if stamp == prev else 'goes back from'} {prev!r} "
                    "(rows of a frame must be adjacent and stamps increasing per camera)"
                )
                if strict:
                    raise CsvError(msg)
                stats.skip(msg)
                continue
            frame = flush()
            if frame is not None:
                yield frame
            current, buf = key, []
            last_stamp[camera] = stamp
        if not empty:
            buf.append((u, v, area, inten))
    frame = flush()
    if frame is not None:
        yield frame


def read_tracks(
    path: str | Path, strict: bool = True, stats: ReadStats | None = None
) -> Iterator[TrackSet]:
    """Stream :class:`TrackSet` s from a tracks CSV, grouping adjacent rows of one stamp.

    The covariance is rebuilt as isotropic from ``sigma`` (the file keeps no more).
    """
    path = Path(path)
    stats = stats if stats is not None else ReadStats()
    current: float | None = None
    buf: list[TrackEstimate] = []
    for line, row in _rows(path, TRACK_HEADER[:5]):
        stats.rows += 1
        try:
            stamp = _num(row, "stamp", path, line)
            tid = _num(row, "track_id", path, line)
            pos = [_num(row, k, path, line) for k in ("x", "y", "z")]
            vel = [
                _num(row, k, path, line) if (row.get(k) or "").strip() else 0.0
                for k in ("vx", "vy", "vz")
            ]
            sigma = _num(row, "sigma", path, line) if (row.get("sigma") or "").strip() else 0.0
            if current is not None and stamp < current:
                raise CsvError(f"{path}:{line}: stamp {stamp!r} goes back from {current!r}")
        except CsvError as exc:
            if strict:
                raise
            stats.skip(str(exc))
            continue
        if current is not None and stamp != current:
            yield TrackSet(current, tuple(buf))
            buf = []
        current = stamp
        cov = np.zeros((6, 6))
        cov[:3, :3] = np.eye(3) * sigma**2
        buf.append(TrackEstimate(stamp, int(tid), pos, vel, cov))
    if current is not None:
        yield TrackSet(current, tuple(buf))


def read_truth(path: str | Path) -> np.ndarray:
    """Ground truth as a structured array with fields stamp, track_id, x, y, z (vx, vy, vz if present)."""
    path = Path(path)
    rows = []
    has_vel = None
    for line, row in _rows(path, TRUTH_HEADER):
        if has_vel is None:
            has_vel = all((row.get(k) or "").strip() for k in ("vx", "vy", "vz"))
        vals = [_num(row, k, path, line) for k in TRUTH_HEADER]
        if has_vel:
            vals += [_num(row, k, path, line) for k in ("vx", "vy", "vz")]
        rows.append(tuple(vals))
    names = list(TRUTH_HEADER) + (["vx", "vy", "vz"] if has_vel else [])
    dtype = [(n, np.int64 if n == "track_id" else np.float64) for n in names]
    return np.array(rows, dtype=dtype)


def read_raw(path: str | Path) -> np.ndarray:
    """Raw triangulations as a structured array (the ``--raw`` layout)."""
    path = Path(path)
    rows = [
        tuple(_num(row, k, path, line) for k in RAW_HEADER) for line, row in _rows(path, RAW_HEADER)
    ]
    dtype = [(n, np.int64 if n in ("group", "n_views") else np.float64) for n in RAW_HEADER]
    return np.array(rows, dtype=dtype)


# --------------------------------------------------------------------------- writing


def _fmt(x: float) -> str:
    return repr(float(x)) if isinstance(x, float | np.floating) else str(x)


class _Writer:
    def __init__(self, target: str | Path | TextIO, header: tuple[str, ...]) -> None:
        if isinstance(target, str | Path):
            try:
                self._handle: TextIO = open(target, "w", newline="")
            except OSError as exc:  # a missing directory, no permission: one line, not a traceback
                raise CsvError(f"{target}: cannot write: {exc.strerror or exc}") from exc
            self._own = True
        else:
            self._handle, self._own = target, False
        self._csv = csv.writer(self._handle, lineterminator="\n")
        self._csv.writerow(header)
        self.rows = 0

    def close(self) -> None:
        if self._own:
            self._handle.close()
        else:
            self._handle.flush()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DetectionWriter(_Writer):
    """Incremental detections CSV: ``with DetectionWriter(p) as w: w.write(frame)``.

    A frame with no detections is written as one row with empty u, v so the frame's
    existence (the camera was alive) survives the round trip.
    """

    def __init__(self, target: str | Path | TextIO) -> None:
        super().__init__(target, DETECTION_HEADER)

    def write(self, frame: DetectionFrame) -> None:
        d = frame.detections
        stamp = f"{frame.stamp:.9f}"
        if len(d) == 0:
            self._csv.writerow((stamp, frame.camera, "", "", "", ""))
            self.rows += 1
            return
        for (u, v), a, i in zip(d.uv, d.area, d.intensity):
            self._csv.writerow(
                (stamp, frame.camera, f"{u:.4f}", f"{v:.4f}", f"{a:.1f}", f"{i:.2f}")
            )
        self.rows += len(d)
        self._handle.flush() if self.rows % 10000 == 0 else None


class TrackWriter(_Writer):
    """Incremental tracks CSV (confirmed tracks only unless ``tentative=True``)."""

    def __init__(self, target: str | Path | TextIO, tentative: bool = False) -> None:
        super().__init__(target, TRACK_HEADER)
        self.tentative = tentative

    def write(self, tracks: TrackSet) -> None:
        for t in tracks.tracks:
            if not (t.confirmed or self.tentative):
                continue
            p, v = t.position, t.velocity
            self._csv.writerow(
                (
                    f"{t.stamp:.9f}",
                    t.track_id,
                    *(f"{x:.4f}" for x in p),
                    *(f"{x:.4f}" for x in v),
                    f"{t.sigma:.4f}",
                )
            )
            self.rows += 1


class RawWriter(_Writer):
    """Raw triangulations CSV (``--raw``): one row per triangulated group."""

    def __init__(self, target: str | Path | TextIO) -> None:
        super().__init__(target, RAW_HEADER)

    def write(self, stamp: float, group: int, point, reproj_rms: float, n_views: int) -> None:
        self._csv.writerow(
            (
                f"{stamp:.9f}",
                int(group),
                *(f"{x:.4f}" for x in point),
                f"{reproj_rms:.4f}",
                int(n_views),
            )
        )
        self.rows += 1


class TruthWriter(_Writer):
    """Ground-truth CSV (``stamp,track_id,x,y,z,vx,vy,vz``)."""

    def __init__(self, target: str | Path | TextIO) -> None:
        super().__init__(target, TRUTH_HEADER + ("vx", "vy", "vz"))

    def write(self, stamp: float, track_id: int, position, velocity) -> None:
        self._csv.writerow(
            (
                f"{stamp:.9f}",
                int(track_id),
                *(f"{x:.5f}" for x in position),
                *(f"{x:.5f}" for x in velocity),
            )
        )
        self.rows += 1
