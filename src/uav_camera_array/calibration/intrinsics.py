"""Intrinsic calibration from a chessboard or ChArUco board (Zhang 2000, as in OpenCV).

The NIR landing paper (2.2) calibrates intrinsics with a chessboard; the fisheye
paper (3.1) with OpenCV's fisheye model (its eq. 1). Views come from an image
folder or a video (every ``stride``-th frame); blurred frames (variance of the
Laplacian below ``blur_ratio`` times the median of the sampled frames) and views
that repeat an accepted one (mean corner displacement below ``duplicate_px``) are
rejected before calibration, since a board held still for a second would
otherwise dominate the fit.

Models: ``plumb_bob`` (``cv2.calibrateCamera``), ``rational_polynomial``
(``cv2.CALIB_RATIONAL_MODEL``, 8 coefficients) and ``equidistant``
(``cv2.fisheye.calibrate``). Per-image reprojection errors are recomputed with
the package's own camera model (:class:`~uav_camera_array.camera.Camera`), so the
report measures the calibration as the pipeline will use it.

Errors raise :class:`IntrinsicsError` naming the source, file or parameter.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from ..camera import MODELS, Camera, Intrinsics, Pose
from ..config import param
from ..errors import UserError
from ..progress import StageCallback

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".pgm")
# Fewer views than this cannot separate focal length, principal point and distortion.
MIN_VIEWS = 4


class IntrinsicsError(UserError, ValueError):
    """Unusable calibration images, board description or calibration result."""


@dataclass(frozen=True)
class BoardSpec:
    """The calibration target.

    ``chessboard``: ``cols`` x ``rows`` *inner* corners, ``square`` m apart.
    ``charuco``: ``cols`` x ``rows`` *squares* of ``square`` m with ArUco markers of
    ``marker`` m from ``dictionary`` (``cv2.aruco.DICT_*`` name).
    """

    kind: str = "chessboard"
    cols: int = 9
    rows: int = 6
    square: float = 0.025
    marker: float = 0.0
    dictionary: str = "DICT_4X4_50"

    def __post_init__(self) -> None:
        if self.kind not in ("chessboard", "charuco"):
            raise IntrinsicsError(f"board: unknown kind {self.kind!r} (chessboard, charuco)")
        if self.cols < 2 or self.rows < 2:
            raise IntrinsicsError(
                f"board: need at least 2 x 2 corners, got {self.cols} x {self.rows}"
            )
        if not self.square > 0:
            raise IntrinsicsError(f"board: square size must be positive, got {self.square}")
        if self.kind == "charuco" and not 0 < self.marker < self.square:
            raise IntrinsicsError(
                f"board: ChArUco marker size must be between 0 and the square size, got {self.marker}"
            )

    def object_points(self) -> np.ndarray:
        """(N, 3) board-frame corner positions (z = 0): a chessboard's in detection order;
        a ChArUco board's in id order, origin at the outer corner of its first square."""
        if self.kind == "chessboard":
            nx, ny, first = self.cols, self.rows, 0
        else:
            nx, ny, first = self.cols - 1, self.rows - 1, 1
        gx, gy = np.meshgrid(np.arange(nx) + first, np.arange(ny) + first)
        return np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)] * self.square


@dataclass(frozen=True)
class IntrinsicsParams:
    """Frame sampling and rejection settings."""

    stride: int = param(15, "use every stride-th video frame", min=1)
    max_views: int = param(60, "most accepted views (evenly spread over the source)", min=MIN_VIEWS)
    blur_ratio: float = param(
        0.35, "reject frames sharper than this fraction of the median sharpness", min=0.0, max=1.0
    )
    duplicate_px: float = param(
        0.02, "reject views whose corners moved less than this fraction of the image diagonal",
        min=0.0,
    )  # fmt: skip
    worst: int = param(5, "worst images listed in the report", min=0)


@dataclass(frozen=True)
class View:
    """One accepted view: the board corners found in an image."""

    name: str
    image_points: np.ndarray  # (N, 2) px
    object_points: np.ndarray  # (N, 3) m, board frame


@dataclass
class IntrinsicsResult:
    """Calibrated intrinsics, the fit per view and what was rejected (name -> reason)."""

    intrinsics: Intrinsics
    rms_px: float
    per_view_px: dict[str, float]
    views: list[View]
    poses: dict[str, Pose]
    rejected: dict[str, str] = field(default_factory=dict)

    def worst(self, n: int) -> list[tuple[str, float]]:
        return sorted(self.per_view_px.items(), key=lambda kv: -kv[1])[:n]


# ----------------------------------------------------------------- sources


def frames_from(source: str | Path, stride: int = 1) -> Iterator[tuple[str, np.ndarray]]:
    """``(name, grey image)`` from an image folder (sorted by name) or a video file
    (every ``stride``-th frame, named ``frame<index>``).

    Raises:
        IntrinsicsError: a missing source, a folder without images, an unreadable
            image or video.
    """
    path = Path(source)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES)
        if not files:
            raise IntrinsicsError(f"{path}: no images ({', '.join(IMAGE_SUFFIXES)})")
        for p in files:
            img = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
            if img is None:
                raise IntrinsicsError(f"{p}: cannot read the image")
            yield p.name, _grey(img)
        return
    if not path.exists():
        raise IntrinsicsError(f"{path}: no such image folder or video")
    cap = cv2.VideoCapture(str(path))
    if not cap.isOpened():
        raise IntrinsicsError(f"{path}: cannot open the video")
    try:
        index = 0
        while True:
            ok, img = cap.read()
            if not ok:
                break
            if index % stride == 0:
                yield f"frame{index:06d}", _grey(img)
            index += 1
    finally:
        cap.release()
    if index == 0:
        raise IntrinsicsError(f"{path}: no frames could be decoded")


def _grey(img: np.ndarray) -> np.ndarray:
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2GRAY if img.shape[2] == 3 else cv2.COLOR_BGRA2GRAY)
    if img.dtype != np.uint8:
        img = cv2.normalize(img, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return img


def sharpness(img: np.ndarray) -> float:
    """Variance of the Laplacian: low for motion-blurred or defocused frames."""
    return float(cv2.Laplacian(img, cv2.CV_64F).var())


# --------------------------------------------------------------- detection


def detect_board(img: np.ndarray, board: BoardSpec) -> tuple[np.ndarray, np.ndarray] | None:
    """Corners of ``board`` in ``img``: ``(image_points (N, 2), object_points (N, 3))``,
    or None when the board is not (fully, for a chessboard) visible.

    Raises:
        IntrinsicsError: a ChArUco board without ``cv2.aruco`` or an unknown dictionary.
    """
    if board.kind == "chessboard":
        size = (board.cols, board.rows)
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        found, corners = cv2.findChessboardCornersSB(img, size, flags=flags)
        if not found:
            found, corners = cv2.findChessboardCorners(
                img, size, flags=cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
            )
            if not found:
                return None
            crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 50, 1e-3)
            corners = cv2.cornerSubPix(img, corners, (5, 5), (-1, -1), crit)
        uv = corners.reshape(-1, 2).astype(np.float64)
        obj = board.object_points()
        # OpenCV may start from either end of the board; orient corner 0 top-left-ish
        # consistently is not needed: each view has its own pose.
        return uv, obj
    detector, cb = _charuco_detector(board)
    corners, ids, _, _ = detector.detectBoard(img)
    if ids is None or len(ids) < 6:
        return None
    # OpenCV's own corner positions (board origin at the outer corner of square 0)
    obj = np.asarray(cb.getChessboardCorners(), dtype=np.float64).reshape(-1, 3)
    return corners.reshape(-1, 2).astype(np.float64), obj[ids.ravel()]


def _charuco_detector(board: BoardSpec):
    aruco = getattr(cv2, "aruco", None)
    if aruco is None or not hasattr(aruco, "CharucoDetector"):
        raise IntrinsicsError(
            "board: ChArUco needs the OpenCV >= 4.7 cv2.aruco API (cv2.aruco.CharucoDetector)"
        )
    try:
        dictionary = aruco.getPredefinedDictionary(getattr(aruco, board.dictionary))
    except AttributeError:
        raise IntrinsicsError(f"board: unknown ArUco dictionary {board.dictionary!r}") from None
    cb = aruco.CharucoBoard((board.cols, board.rows), board.square, board.marker, dictionary)
    return aruco.CharucoDetector(cb), cb


def collect_views(
    frames: Iterator[tuple[str, np.ndarray]] | Sequence[tuple[str, np.ndarray]],
    board: BoardSpec,
    params: IntrinsicsParams,
    progress: StageCallback | None = None,
) -> tuple[list[View], tuple[int, int], dict[str, str]]:
    """Detect the board in every frame, rejecting blurred frames and repeated views.

    Returns the accepted views, the image size ``(width, height)`` and the rejected
    frames with their reason. ``progress`` is told the frames searched for the board
    (stage ``board search``), the long step: a frame without a board costs the
    detector its exhaustive search.

    Raises:
        IntrinsicsError: frames of different sizes, or no frames.
    """
    frames = list(frames)
    if not frames:
        raise IntrinsicsError("no frames to calibrate from")
    h, w = frames[0][1].shape[:2]
    sharp = np.array([sharpness(img) for _, img in frames])
    floor = params.blur_ratio * float(np.median(sharp))
    diag = math.hypot(w, h)
    views: list[View] = []
    rejected: dict[str, str] = {}
    report = progress if progress is not None else _quiet
    for i, ((name, img), s) in enumerate(zip(frames, sharp)):
        report("board search", i, len(frames), "frames")
        if img.shape[:2] != (h, w):
            raise IntrinsicsError(
                f"{name}: image is {img.shape[1]}x{img.shape[0]}, the first was {w}x{h}"
            )
        if s < floor:
            rejected[name] = f"blurred (sharpness {s:.0f} < {floor:.0f})"
            continue
        found = detect_board(img, board)
        if found is None:
            rejected[name] = "board not found"
            continue
        uv, obj = found
        dup = _duplicate_of(uv, obj, views, params.duplicate_px * diag)
        if dup is not None:
            rejected[name] = f"same view as {dup}"
            continue
        views.append(View(name, uv, obj))
    report("board search", len(frames), len(frames), "frames")
    if len(views) > params.max_views:
        keep = np.linspace(0, len(views) - 1, params.max_views).round().astype(int)
        for i in sorted(set(range(len(views))) - set(keep.tolist())):
            rejected[views[i].name] = f"more than max_views ({params.max_views}) views"
        views = [views[i] for i in keep]
    return views, (w, h), rejected


def _quiet(stage: str, done: int, total: int | None, unit: str) -> None:
    """The progress callback of a caller that asked for none."""


def _duplicate_of(uv: np.ndarray, obj: np.ndarray, views: list[View], tol: float) -> str | None:
    for v in views:
        if v.object_points.shape != obj.shape or not np.array_equal(v.object_points, obj):
            continue
        if float(np.mean(np.linalg.norm(v.image_points - uv, axis=1))) < tol:
            return v.name
    return None


# ------------------------------------------------------------- calibration


def calibrate(
    views: Sequence[View], size: tuple[int, int], model: str = "plumb_bob", name: str = ""
) -> IntrinsicsResult:
    """Calibrate ``model`` from the views; per-view errors with the package's camera model.

    Raises:
        IntrinsicsError: an unknown model, fewer than 4 views, or OpenCV failing to converge.
    """
    if model not in MODELS:
        raise IntrinsicsError(
            f"model: unknown distortion model {model!r} (known: {', '.join(MODELS)})"
        )
    if len(views) < MIN_VIEWS:
        raise IntrinsicsError(
            f"{len(views)} usable views of the board, need at least {MIN_VIEWS} "
            "(move the board over the whole image at different tilts)"
        )
    w, h = size
    obj = [v.object_points.astype(np.float32) for v in views]
    img = [v.image_points.astype(np.float32) for v in views]
    crit = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 100, 1e-12)
    try:
        if model == "equidistant":
            flags = cv2.fisheye.CALIB_RECOMPUTE_EXTRINSIC | cv2.fisheye.CALIB_FIX_SKEW
            _, K, D, rvecs, tvecs = cv2.fisheye.calibrate(
                [o.reshape(-1, 1, 3).astype(np.float64) for o in obj],
                [i.reshape(-1, 1, 2).astype(np.float64) for i in img],
                (w, h), np.eye(3), np.zeros(4), flags=flags, criteria=crit,
            )  # fmt: skip
            D = np.asarray(D, dtype=np.float64).ravel()[:4]
        else:
            flags = cv2.CALIB_RATIONAL_MODEL if model == "rational_polynomial" else 0
            _, K, D, rvecs, tvecs = cv2.calibrateCamera(
                obj, img, (w, h), None, None, flags=flags, criteria=crit
            )
            D = np.asarray(D, dtype=np.float64).ravel()[: 8 if flags else 5]
    except cv2.error as exc:
        raise IntrinsicsError(
            f"OpenCV calibration failed: {str(exc).strip().splitlines()[-1]}"
        ) from exc
    K = np.asarray(K, dtype=np.float64)
    K[0, 1] = 0.0
    intr = Intrinsics(w, h, K, model, D, name)
    per_view: dict[str, float] = {}
    poses: dict[str, Pose] = {}
    sq = 0.0
    n = 0
    for v, rv, tv in zip(views, rvecs, tvecs):
        Rb, _ = cv2.Rodrigues(np.asarray(rv, dtype=np.float64))
        t = np.asarray(tv, dtype=np.float64).ravel()
        # board frame as world: X_cam = Rb X_board + t  ->  R_world_cam = Rb^T, C = -Rb^T t
        pose = Pose(-Rb.T @ t, Rb.T)
        poses[v.name] = pose
        proj = Camera(name or "camera", intr, pose).project(v.object_points)
        e2 = np.sum((proj - v.image_points) ** 2, axis=1)
        per_view[v.name] = float(np.sqrt(np.mean(e2)))
        sq += float(e2.sum())
        n += e2.size
    rms = math.sqrt(sq / n)
    return IntrinsicsResult(intr, rms, per_view, list(views), poses)


def coverage(views: Sequence[View], size: tuple[int, int], cells: int = 8) -> float:
    """Fraction of a ``cells`` x ``cells`` grid over the image that holds a board corner."""
    w, h = size
    hit = np.zeros((cells, cells), dtype=bool)
    for v in views:
        i = np.clip((v.image_points[:, 1] / h * cells).astype(int), 0, cells - 1)
        j = np.clip((v.image_points[:, 0] / w * cells).astype(int), 0, cells - 1)
        hit[i, j] = True
    return float(hit.mean())
