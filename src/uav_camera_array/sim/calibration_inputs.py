"""Calibration inputs of a simulated array: what a crew would record before flying.

``simulate ... --calibration-inputs`` writes them next to the flight so that every
``calibrate`` step can be tried on data whose answer is known (the scenario's
true cameras, also written here as ``calib_true/``)::

    OUT/calibration_inputs/
        README.md             what is here, the board, the noise, the commands
        board.json            the chessboard: {kind, cols, rows, square}
        board/<camera>/view00.png ...   chessboard views through the camera's true lens
        survey.csv            name,x,y,z: control-point lamps as surveyed (with survey noise)
        camera_positions.csv  name,x,y,z: the cameras' optical centres as surveyed
        survey_true.csv       name,x,y,z: where they really are
        pixels.csv            camera,name,u,v: their raw pixels (true projection + pixel noise)
        lamps/<camera>.png    one dark NIR frame per camera showing the lamps as spots
        calib_true/           the true calibration (<camera>.yaml, extrinsics.yaml)

Chessboard views are ray-cast through the camera model (2 x 2 supersampled, so
corners are sub-pixel exact, plus Gaussian sensor noise), the board tilted up to
45 degrees and placed over a grid of image cells so the views cover the image, as
``calibrate intrinsics`` asks. Control points are lamps at random depths along
rays spread over each camera's image (on the ground where the ray meets it,
otherwise on masts or held by a UAV hovering at surveyed spots), preferring points
several cameras see, and kept apart in every image so spots never merge.
Fisheye cameras get half-size boards within 50 degrees of the axis and lamps within
60 degrees: OpenCV's fisheye calibration diverges on boards farther out, and the
distortion it fits there does not extend to the horizon.

Errors: :class:`CalibrationInputsError` for bad settings; ``OSError`` for
unwritable files.
"""

from __future__ import annotations

import csv
import json
import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from ..calibration.intrinsics import BoardSpec
from ..calibration.io import Rig, save_rig
from ..camera import Camera, Pose
from ..config import param
from ..errors import UserError
from .render import spot_window

FOLDER = "calibration_inputs"
_GREY = 110.0  # DN of the background behind the board
_SS = 2  # supersampling per axis of the board renders: anti-aliased, sub-pixel corners
# OpenCV's fisheye calibration starts from per-view homographies on the undistorted
# plane and diverges on large boards far off axis (tried: 60-70 degrees, 30-55 % of
# the width fail; 50 degrees at half the size recovers f to 0.1 %): fisheye views
# keep every corner this close to the axis, at this share of board_fill.
_FISHEYE_MAX_DEG = 50.0
_FISHEYE_FILL = 0.5
# A distortion fitted to boards within 50 degrees does not extrapolate to the
# horizon of a 200-degree lens, so fisheye cameras see control points only this
# close to their axis: where their calibration holds.
_FISHEYE_LAMP_DEG = 60.0
_CELLS = (4, 3)  # image cells (across, down) that board views and control points cover


class CalibrationInputsError(UserError, ValueError):
    """Settings of the generated calibration inputs are unusable; names the setting."""


@dataclass(frozen=True)
class CalibrationInputSettings:
    """How the calibration inputs are made (build with ``config.from_parameters``).

    The board defaults to README's example (9 x 6 inner corners, 40 mm squares);
    control points go one per image cell (``_CELLS``) until every camera sees
    ``points_per_camera``; the survey and pixel noise default to a total station
    (~1 cm) and a lamp's spot centroid (~0.2 px).
    """

    board_cols: int = param(9, "chessboard inner corners across", min=2)
    board_rows: int = param(6, "chessboard inner corners down", min=2)
    board_square: float = param(0.04, "chessboard square size, m", min=1e-4)
    views: int = param(20, "chessboard views per camera", min=4)
    board_fill: tuple[float, float] = param(
        (0.3, 0.55), "range of the board's width over the image width", min=0.01, max=0.95
    )
    image_noise: float = param(1.0, "Gaussian sensor noise of the board views, DN", min=0.0)
    points_per_camera: int = param(12, "control points placed over each camera's image", min=6)
    near: float = param(8.0, "nearest control point to a camera, m", min=0.1)
    far: float = param(120.0, "farthest control point from a camera, m", min=0.1)
    lamp_height: float = param(0.3, "height of the ground lamps, m", min=0.0)
    survey_sigma: float = param(0.01, "1-sigma survey error per axis, m", min=0.0)
    pixel_sigma: float = param(0.2, "1-sigma error of the listed pixels, px", min=0.0)
    min_separation_px: float = param(15.0, "closest two lamps come in any image, px", min=0.0)

    def __post_init__(self) -> None:
        if not self.board_fill[0] <= self.board_fill[1]:
            raise CalibrationInputsError(
                f"calibration inputs: board_fill: expected [low, high], got {list(self.board_fill)}"
            )
        if not self.near < self.far:
            raise CalibrationInputsError(
                f"calibration inputs: near: must be below far ({self.far} m), got {self.near}"
            )

    @property
    def board(self) -> BoardSpec:
        """The chessboard as ``calibrate intrinsics`` takes it."""
        return BoardSpec("chessboard", self.board_cols, self.board_rows, self.board_square)


# ------------------------------------------------------------------ board views


def _optical(cam: Camera) -> Camera:
    """``cam`` at the origin of its own optical frame (rays and projections in it)."""
    return cam.with_pose(Pose(np.zeros(3), np.eye(3)))


def _pixel_rays(cam: Camera) -> np.ndarray:
    """(h*SS, w*SS, 3) float32 optical-frame rays of the supersampled pixel grid
    (NaN where the lens model has no ray, outside a fisheye's image circle)."""
    w, h = cam.intrinsics.width, cam.intrinsics.height
    off = (np.arange(_SS) + 0.5) / _SS - 0.5
    u = (np.arange(w)[:, None] + off[None, :]).ravel()
    v = (np.arange(h)[:, None] + off[None, :]).ravel()
    uu, vv = np.meshgrid(u, v)
    rays = _optical(cam).bearings(np.c_[uu.ravel(), vv.ravel()])
    return rays.astype(np.float32).reshape(h * _SS, w * _SS, 3)


def _rotation_to(b: np.ndarray) -> np.ndarray:
    """The smallest rotation taking the optical axis (0, 0, 1) to the unit vector ``b``."""
    z = np.array([0.0, 0.0, 1.0])
    axis = np.cross(z, b)
    s, c = np.linalg.norm(axis), float(z @ b)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    rvec = axis / s * math.atan2(s, c)
    return cv2.Rodrigues(rvec)[0]


def board_poses(
    cam: Camera, settings: CalibrationInputSettings, rng: np.random.Generator
) -> list[tuple[np.ndarray, np.ndarray]]:
    """``settings.views`` board poses ``(R, t)`` in ``cam``'s optical frame (board point
    ``X`` at ``R X + t``), the whole board at least 10 px inside the image, the
    views' centres cycling over the image cells and tilted 10-45 degrees.

    Raises:
        CalibrationInputsError: no pose fits (a lens too narrow or an image too small).
    """
    board = settings.board
    corners = board.object_points()
    centre = corners.mean(axis=0)
    width_m = (board.cols + 1) * board.square
    optical = _optical(cam)
    w, h = cam.intrinsics.width, cam.intrinsics.height
    nx, ny = _CELLS
    poses: list[tuple[np.ndarray, np.ndarray]] = []
    tries = 0
    while len(poses) < settings.views:
        tries += 1
        if tries > 200 * settings.views:
            raise CalibrationInputsError(
                f"{cam.name}: found only {len(poses)} of {settings.views} chessboard views "
                "that fit the image (board_fill too large for this lens?)"
            )
        # later tries shrink towards the centre, so a strongly distorted corner cell
        # cannot stall the generation
        cell = len(poses) % (nx * ny)
        shrink = 1.0 / (1.0 + tries / (50.0 * (len(poses) + 1)))
        cu = (cell % nx + rng.uniform()) / nx
        cv = (cell // nx + rng.uniform()) / ny
        target = np.array([w * (0.5 + shrink * (cu - 0.5)), h * (0.5 + shrink * (cv - 0.5))])
        b = optical.bearings(target[None])[0]
        if not np.all(np.isfinite(b)):
            continue
        fill = rng.uniform(*settings.board_fill)
        fill *= _FISHEYE_FILL if cam.intrinsics.is_fisheye else 1.0
        rng_m = width_m * cam.intrinsics.fx / (fill * w)
        tilt_axis = rng.normal(size=2)
        tilt = np.radians(rng.uniform(10.0, 45.0)) * tilt_axis / np.linalg.norm(tilt_axis)
        R_tilt = cv2.Rodrigues(np.array([tilt[0], tilt[1], 0.0]))[0]
        R_roll = cv2.Rodrigues(np.array([0.0, 0.0, np.radians(rng.uniform(-20.0, 20.0))]))[0]
        R = _rotation_to(b) @ R_tilt @ R_roll
        t = rng_m * b - R @ centre
        Xc = corners @ R.T + t
        uv = optical.project_camera(Xc)
        if not (np.all(np.isfinite(uv)) and np.all(optical.in_image(uv, margin=10.0))):
            continue
        if cam.intrinsics.is_fisheye and np.any(
            Xc[:, 2] < math.cos(math.radians(_FISHEYE_MAX_DEG)) * np.linalg.norm(Xc, axis=1)
        ):
            continue
        poses.append((R, t))
    return poses


def render_board(rays: np.ndarray, R: np.ndarray, t: np.ndarray, board: BoardSpec) -> np.ndarray:
    """The chessboard (black/white squares inside a one-square white margin, on a
    grey background) at pose ``(R, t)`` seen along ``rays`` (from :func:`_pixel_rays`):
    float image, DN, averaged over the supersamples."""
    # a ray d meets the board plane at lam = (n . t) / (n . d); its board coordinates
    # are R^T (lam d - t), so three dot products per ray give all of it
    Rf = R.astype(np.float32)
    proj = rays @ Rf  # (.., 3): d . x_board, d . y_board, d . n
    tb = (R.T @ t).astype(np.float32)
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = tb[2] / proj[..., 2]
        bx = lam * proj[..., 0] - tb[0]
        by = lam * proj[..., 1] - tb[1]
    i = np.floor(bx / board.square) + 1  # squares 0..cols around the inner corners
    j = np.floor(by / board.square) + 1
    on = (i >= 0) & (i <= board.cols) & (j >= 0) & (j <= board.rows)
    margin = (i >= -1) & (i <= board.cols + 1) & (j >= -1) & (j <= board.rows + 1)
    val = np.full(bx.shape, _GREY, dtype=np.float32)
    val[margin] = 235.0
    val[on & ((i + j) % 2 == 0)] = 20.0
    val[~(lam > 0)] = _GREY
    hh, ww = val.shape
    return val.reshape(hh // _SS, _SS, ww // _SS, _SS).mean(axis=(1, 3))


def _board_box(
    cam: Camera, R: np.ndarray, t: np.ndarray, board: BoardSpec
) -> tuple[int, int, int, int]:
    """Pixel bounds ``(x0, y0, x1, y1)`` (exclusive ends, cut to the image) of the
    board with its margin: its outline, densely sampled so a distorted edge's bulge
    is inside, projected, plus 3 px."""
    s = board.square
    lo, hx, hy = -2 * s, (board.cols + 1) * s, (board.rows + 1) * s
    k = np.linspace(0.0, 1.0, 41)
    edges = np.concatenate(
        [
            np.c_[lo + (hx - lo) * k, np.full_like(k, lo)],
            np.c_[lo + (hx - lo) * k, np.full_like(k, hy)],
            np.c_[np.full_like(k, lo), lo + (hy - lo) * k],
            np.c_[np.full_like(k, hx), lo + (hy - lo) * k],
        ]
    )
    Xc = np.c_[edges, np.zeros(len(edges))] @ R.T + t
    uv = _optical(cam).project_camera(Xc)
    w, h = cam.intrinsics.width, cam.intrinsics.height
    if not np.all(np.isfinite(uv)):
        return 0, 0, w, h
    x0, y0 = np.floor(uv.min(axis=0)).astype(int) - 3
    x1, y1 = np.ceil(uv.max(axis=0)).astype(int) + 4
    return max(x0, 0), max(y0, 0), min(x1, w), min(y1, h)


def board_views(
    cam: Camera, settings: CalibrationInputSettings, rng: np.random.Generator
) -> list[np.ndarray]:
    """The camera's chessboard views as 8-bit images (see :func:`board_poses`).

    Raises:
        CalibrationInputsError: no pose fits the image.
    """
    rays = _pixel_rays(cam)
    out = []
    h, w = cam.intrinsics.height, cam.intrinsics.width
    for R, t in board_poses(cam, settings, rng):
        # only the board's box is ray-cast; the rest of the frame is background
        x0, y0, x1, y1 = _board_box(cam, R, t, settings.board)
        img = np.full((h, w), _GREY, dtype=np.float32)
        img[y0:y1, x0:x1] = render_board(
            rays[y0 * _SS : y1 * _SS, x0 * _SS : x1 * _SS], R, t, settings.board
        )
        if settings.image_noise:
            img = img + settings.image_noise * rng.standard_normal(img.shape, dtype=np.float32)
        out.append(np.clip(np.rint(img), 0, 255).astype(np.uint8))
    return out


# ------------------------------------------------------------------ control points


@dataclass(frozen=True)
class ControlSurvey:
    """Generated control points: ``names``, true ``xyz`` (N, 3), ``surveyed`` (N, 3)
    (with survey noise) and per camera the names it sees with their noisy pixels."""

    names: tuple[str, ...]
    xyz: np.ndarray
    surveyed: np.ndarray
    pixels: dict[str, tuple[tuple[str, ...], np.ndarray]]
    true_pixels: dict[str, np.ndarray]


def _visible(cams: list[Camera], X: np.ndarray, settings: CalibrationInputSettings):
    """(cams, N) visibility and (cams, N, 2) raw pixels of points ``X``."""
    vis = np.zeros((len(cams), len(X)), dtype=bool)
    uv = np.full((len(cams), len(X), 2), np.nan)
    for c, cam in enumerate(cams):
        Xc = cam.world_to_camera(X)
        rng_m = np.linalg.norm(Xc, axis=1)
        if cam.intrinsics.is_fisheye:
            front = Xc[:, 2] > math.cos(math.radians(_FISHEYE_LAMP_DEG)) * rng_m
        else:
            front = Xc[:, 2] > 0
        with np.errstate(invalid="ignore"):
            p = cam.project(X)
        ok = np.all(np.isfinite(p), axis=1) & front
        ok &= cam.in_image(np.where(np.isfinite(p), p, -1e9), margin=20.0)
        ok &= (rng_m >= settings.near) & (rng_m <= 1.5 * settings.far)
        vis[c], uv[c] = ok, p
    return vis, uv


def control_points(
    cams: list[Camera], settings: CalibrationInputSettings, rng: np.random.Generator
) -> ControlSurvey:
    """Lamps over every camera's image: per image cell the candidate most cameras see,
    at least ``min_separation_px`` from the lamps already chosen in every image.

    Raises:
        CalibrationInputsError: a camera ends with fewer than 6 lamps (the DLT's minimum).
    """
    nx, ny = _CELLS
    cand = []
    for cam in cams:
        w, h = cam.intrinsics.width, cam.intrinsics.height
        uv = rng.uniform((0.05 * w, 0.05 * h), (0.95 * w, 0.95 * h), size=(400, 2))
        C, d = cam.rays(uv)
        d = d[np.all(np.isfinite(d), axis=1)]
        r = np.exp(rng.uniform(math.log(settings.near), math.log(settings.far), len(d)))
        X = C + r[:, None] * d
        # a ray that meets the ground before its depth ends in a lamp on the ground
        with np.errstate(invalid="ignore", divide="ignore"):
            r_ground = (settings.lamp_height - C[2]) / d[:, 2]
        low = (X[:, 2] < settings.lamp_height) & (d[:, 2] < 0)
        X[low] = C + r_ground[low, None] * d[low]
        cand.append(X[X[:, 2] >= settings.lamp_height - 1e-9])
    X = np.vstack(cand)
    vis, uv = _visible(cams, X, settings)
    score = vis.sum(axis=0) + rng.uniform(0, 0.5, len(X))  # ties broken at random
    chosen: list[int] = []
    sep2 = settings.min_separation_px**2
    for _ in range(math.ceil(settings.points_per_camera / (nx * ny)) + 1):
        for c, cam in enumerate(cams):
            w, h = cam.intrinsics.width, cam.intrinsics.height
            have = int(vis[c, chosen].sum()) if chosen else 0
            if have >= settings.points_per_camera:
                continue
            p = np.nan_to_num(uv[c], nan=-1.0)
            cell = np.where(
                vis[c],
                np.clip((p[:, 0] / w * nx).astype(int), 0, nx - 1)
                + nx * np.clip((p[:, 1] / h * ny).astype(int), 0, ny - 1),
                -1,
            )
            for k in range(nx * ny):
                if have >= settings.points_per_camera:
                    break
                ok = cell == k
                if chosen:
                    ok[chosen] = False
                    # apart from every chosen lamp in every image that sees both
                    d2 = ((uv[:, ok, None, :] - uv[:, None, chosen, :]) ** 2).sum(axis=3)
                    both = vis[:, ok, None] & vis[:, None, chosen]
                    clash = np.any(both & (d2 < sep2), axis=(0, 2))
                    idx = np.flatnonzero(ok)
                    ok[idx[clash]] = False
                if ok.any():
                    chosen.append(int(np.flatnonzero(ok)[np.argmax(score[ok])]))
                    have += 1
    chosen_arr = np.array(chosen, dtype=int)
    xyz = X[chosen_arr]
    vis, uv = vis[:, chosen_arr], uv[:, chosen_arr]
    for c, cam in enumerate(cams):
        if vis[c].sum() < 6:
            raise CalibrationInputsError(
                f"{cam.name}: only {int(vis[c].sum())} control points in view between "
                f"{settings.near} and {settings.far} m (need 6)"
            )
    names = tuple(f"L{k:02d}" for k in range(len(xyz)))
    surveyed = xyz + settings.survey_sigma * rng.standard_normal(xyz.shape)
    pixels, true_pixels = {}, {}
    for c, cam in enumerate(cams):
        idx = np.flatnonzero(vis[c])
        true_pixels[cam.name] = uv[c, idx]
        noisy = uv[c, idx] + settings.pixel_sigma * rng.standard_normal((len(idx), 2))
        pixels[cam.name] = (tuple(names[i] for i in idx), noisy)
    return ControlSurvey(names, xyz, surveyed, pixels, true_pixels)


def lamp_image(
    cam: Camera, uv: np.ndarray, rng: np.random.Generator, flux: float = 800.0
) -> np.ndarray:
    """A dark NIR frame (2 DN black level, 0.5 DN read noise) with a lamp spot
    (PSF sigma 0.9 px, ``flux`` DN) at each raw pixel of ``uv``, 8-bit."""
    w, h = cam.intrinsics.width, cam.intrinsics.height
    img = 2.0 + 0.5 * rng.standard_normal((h, w))
    for u, v in uv:
        win = spot_window(float(u), float(v), 0.9, w, h)
        if win is not None:
            x0, y0, patch = win
            img[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]] += flux * patch
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


# ------------------------------------------------------------------ writing


def _write_points(path: Path, names: tuple[str, ...], xyz: np.ndarray) -> None:
    with open(path, "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(("name", "x", "y", "z"))
        for n, p in zip(names, xyz):
            w.writerow((n, *(f"{x:.4f}" for x in p)))


def write_calibration_inputs(
    out: str | Path,
    true_rig: Rig,
    seed: int,
    settings: CalibrationInputSettings | None = None,
) -> Path:
    """Write ``out/calibration_inputs/`` (see the module docstring) for ``true_rig``,
    reproducibly from ``seed``; returns the folder.

    Raises:
        CalibrationInputsError: a camera gets no board view or too few control points.
        OSError: the folder cannot be written.
    """
    settings = settings or CalibrationInputSettings()
    root = Path(out) / FOLDER
    root.mkdir(parents=True, exist_ok=True)
    cams = list(true_rig.cameras)
    # one stream per camera for the boards and one for the survey: adding a camera
    # leaves the other cameras' views alone
    seeds = np.random.SeedSequence([seed, 0xCA11B]).spawn(len(cams) + 1)
    board = settings.board
    (root / "board.json").write_text(
        json.dumps(
            {"kind": board.kind, "cols": board.cols, "rows": board.rows, "square": board.square},
            indent=2,
        )
        + "\n"
    )
    for cam, s in zip(cams, seeds):
        folder = root / "board" / cam.name
        folder.mkdir(parents=True, exist_ok=True)
        for k, img in enumerate(board_views(cam, settings, np.random.default_rng(s))):
            cv2.imwrite(str(folder / f"view{k:02d}.png"), img)
    rng = np.random.default_rng(seeds[-1])
    survey = control_points(cams, settings, rng)
    _write_points(root / "survey.csv", survey.names, survey.surveyed)
    _write_points(root / "survey_true.csv", survey.names, survey.xyz)
    with open(root / "pixels.csv", "w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(("camera", "name", "u", "v"))
        for cam_name, (names, uv) in survey.pixels.items():
            for n, (u, v) in zip(names, uv):
                w.writerow((cam_name, n, f"{u:.4f}", f"{v:.4f}"))
    # the cameras' own positions as a GNSS/total-station survey would give them: the
    # world frame and scale of `calibrate selfcal --survey`
    centres = np.array([c.center for c in cams])
    _write_points(
        root / "camera_positions.csv",
        tuple(c.name for c in cams),
        centres + settings.survey_sigma * rng.standard_normal(centres.shape),
    )
    (root / "lamps").mkdir(exist_ok=True)
    for cam in cams:
        img = lamp_image(cam, survey.true_pixels[cam.name], rng)
        cv2.imwrite(str(root / "lamps" / f"{cam.name}.png"), img)
    save_rig(root / "calib_true", true_rig)
    (root / "README.md").write_text(_readme(cams, settings, survey))
    return root


def _readme(cams: list[Camera], s: CalibrationInputSettings, survey: ControlSurvey) -> str:
    b = s.board
    names = " ".join(c.name for c in cams)
    seen = ", ".join(f"{c.name} {len(survey.pixels[c.name][0])}" for c in cams)
    images = " ".join(f"--image {c.name}=lamps/{c.name}.png" for c in cams)
    intrinsics = "\n".join(
        f"uav-camera-array calibrate intrinsics board/{c.name} --camera {c.name} --cols {b.cols} "
        f"--rows {b.rows} --square {b.square} --model {c.intrinsics.model} -o calib/"
        for c in cams
    )
    return f"""# Calibration inputs of a simulated array

Generated by `uav-camera-array simulate ... --calibration-inputs` from the
scenario's true cameras (`calib_true/`: compare every calibration result with it).

- `board/<camera>/view*.png`: {s.views} chessboard views per camera through its true
  lens (2x2 supersampled, {s.image_noise} DN noise). Board: {b.kind}, {b.cols} x {b.rows}
  inner corners, {b.square} m squares (`board.json`).
- `survey.csv` (`name,x,y,z`): {len(survey.names)} control-point lamps as surveyed,
  {s.survey_sigma} m 1-sigma per axis; `survey_true.csv`: their true positions.
- `pixels.csv` (`camera,name,u,v`): their raw pixels, true projection plus
  {s.pixel_sigma} px 1-sigma noise (lamps per camera: {seen}).
- `camera_positions.csv` (`name,x,y,z`): the cameras' optical centres as surveyed
  (same noise), for `calibrate selfcal --survey`.
- `lamps/<camera>.png`: one dark NIR frame per camera with the lamps as spots.

From this folder (cameras: {names}):

```bash
{intrinsics}
uav-camera-array calibrate extrinsics --points survey.csv --calib calib/ --pixels pixels.csv -o calib/
uav-camera-array calibrate extrinsics --points survey.csv --calib calib/ {images} --initial calib/extrinsics.yaml -o calib_lamps/
uav-camera-array calibrate check calib/
uav-camera-array calibrate check calib_true/
```
"""
