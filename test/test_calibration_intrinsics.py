"""Intrinsic calibration: chessboards rendered through a known camera come back as that camera."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from uav_camera_array.calibration.intrinsics import (
    BoardSpec,
    IntrinsicsError,
    IntrinsicsParams,
    calibrate,
    collect_views,
    coverage,
    frames_from,
)
from uav_camera_array.camera import Camera, Intrinsics, Pose

BOARD = BoardSpec("chessboard", cols=9, rows=6, square=0.03)
SS = 2  # supersampling per axis: anti-aliased edges, so corners are sub-pixel exact


def _bearing_grid(cam: Camera) -> np.ndarray:
    w, h = cam.intrinsics.width, cam.intrinsics.height
    off = (np.arange(SS) + 0.5) / SS - 0.5
    u = (np.arange(w)[:, None] + off[None, :]).ravel()
    v = (np.arange(h)[:, None] + off[None, :]).ravel()
    uu, vv = np.meshgrid(u, v)
    return cam.bearings(np.c_[uu.ravel(), vv.ravel()])  # (h*SS * w*SS, 3)


def render(cam: Camera, bearings: np.ndarray, board: BoardSpec = BOARD) -> np.ndarray:
    """The board (plane z = 0 of the world, black/white squares with a one-square white
    margin on grey) seen by ``cam``: exact ray casting through the camera model."""
    w, h = cam.intrinsics.width, cam.intrinsics.height
    d = bearings @ cam.pose.rotation.T
    C = cam.pose.position
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = -C[2] / d[:, 2]
        X = C[0] + lam * d[:, 0]
        Y = C[1] + lam * d[:, 1]
    i = np.floor(X / board.square) + 1  # squares 0..cols around the inner corners
    j = np.floor(Y / board.square) + 1
    on = (i >= 0) & (i <= board.cols) & (j >= 0) & (j <= board.rows)
    margin = (i >= -1) & (i <= board.cols + 1) & (j >= -1) & (j <= board.rows + 1)
    val = np.full(X.shape, 110.0)
    val[margin] = 235.0
    val[on & ((i + j) % 2 == 0)] = 20.0
    val[~(lam > 0)] = 110.0
    img = val.reshape(h, SS, w, SS).mean(axis=(1, 3))
    return np.clip(img, 0, 255).astype(np.uint8)


def board_views(
    cam: Camera, n: int, seed: int = 0, spread: float = 0.12, dist=(0.35, 0.6), board=BOARD
):
    """``n`` poses that show the whole board tilted, spread over the image."""
    rng = np.random.default_rng(seed)
    corners = board.object_points()
    centre = np.r_[corners[:, :2].mean(axis=0), 0.0]
    poses = []
    while len(poses) < n:
        r = rng.uniform(*dist)
        tilt = np.radians(rng.uniform(0, 40))
        az = rng.uniform(0, 2 * np.pi)
        pos = centre + r * np.array(
            [np.sin(tilt) * np.cos(az), np.sin(tilt) * np.sin(az), -np.cos(tilt)]
        )
        aim = centre + np.r_[rng.uniform(-spread, spread, 2), 0.0]
        pose = Pose.look_at(pos, aim, up=(0.0, -1.0, 0.0))
        uv = cam.with_pose(pose).project(corners)
        if np.all(np.isfinite(uv)) and np.all(cam.with_pose(pose).in_image(uv, margin=15)):
            poses.append(pose)
    return poses


def rendered(cam: Camera, n: int, seed: int = 0, **spread):
    grid = _bearing_grid(cam)
    rng = np.random.default_rng(seed + 100)
    out = []
    for k, pose in enumerate(board_views(cam, n, seed, **spread)):
        img = render(cam.with_pose(pose), grid).astype(np.float64)
        img += rng.normal(0, 1.0, img.shape)  # sensor noise
        out.append((f"view{k:02d}.png", np.clip(img, 0, 255).astype(np.uint8)))
    return out


PINHOLE = Camera("cam", Intrinsics.create(640, 480, 520.0, 515.0, 322.0, 236.0, D=[-0.25, 0.08, 0.001, -0.0005, 0.0]), Pose(np.zeros(3), np.eye(3)))  # fmt: skip
FISHEYE = Camera("fish", Intrinsics.create(640, 640, 230.0, 230.0, 318.0, 322.0, model="equidistant", D=[0.05, -0.02, 0.004, -0.001]), Pose(np.zeros(3), np.eye(3)))  # fmt: skip


@pytest.fixture(scope="module")
def pinhole_views():
    return rendered(PINHOLE, 14)


@pytest.fixture(scope="module")
def pinhole_collected(pinhole_views):
    return collect_views(pinhole_views, BOARD, IntrinsicsParams())


def test_plumb_bob_recovers_focal_length_principal_point_and_distortion(pinhole_collected):
    views, size, rejected = pinhole_collected
    assert size == (640, 480) and len(views) == 14 and not rejected
    res = calibrate(views, size, "plumb_bob", "cam")
    K = res.intrinsics.K
    assert K[0, 0] == pytest.approx(520.0, rel=3e-3) and K[1, 1] == pytest.approx(515.0, rel=3e-3)
    assert K[0, 2] == pytest.approx(322.0, abs=1.5) and K[1, 2] == pytest.approx(236.0, abs=1.5)
    # the distortion model matters through its effect: pixels of a ray well off axis,
    # inside the area the board views covered
    ray = np.array([[0.4, 0.28, 1.0]])
    got = Camera("c", res.intrinsics, PINHOLE.pose).project(ray)
    assert np.linalg.norm(PINHOLE.project(ray) - got) < 0.5
    # corners of a 2x2-supersampled render with 1 grey level of noise: ~0.15 px
    assert res.rms_px < 0.25
    assert set(res.per_view_px) == {v.name for v in views}


def test_rational_model_fits_as_well_with_eight_coefficients(pinhole_collected):
    views, size, _ = pinhole_collected
    res = calibrate(views, size, "rational_polynomial")
    assert res.intrinsics.D.size == 8
    assert res.rms_px < 0.25


def test_equidistant_fisheye_recovers_the_lens():
    frames = rendered(FISHEYE, 12, seed=3, spread=0.5, dist=(0.2, 0.4))
    views, size, _ = collect_views(frames, BOARD, IntrinsicsParams())
    assert len(views) >= 10
    res = calibrate(views, size, "equidistant", "fish")
    K = res.intrinsics.K
    assert K[0, 0] == pytest.approx(230.0, rel=5e-3)
    assert K[0, 2] == pytest.approx(318.0, abs=2.0) and K[1, 2] == pytest.approx(322.0, abs=2.0)
    ray = np.array([[math.sin(1.0), 0.0, math.cos(1.0)]])  # 57 degrees off axis
    got = Camera("f", res.intrinsics, FISHEYE.pose).project(ray)
    assert np.linalg.norm(got - FISHEYE.project(ray)) < 1.0
    assert res.rms_px < 0.25


def render_charuco(cam: Camera, bearings: np.ndarray, board: BoardSpec) -> np.ndarray:
    """A ChArUco board (OpenCV's own drawing as the texture, 2000 px across) ray-cast
    through ``cam``."""
    aruco = cv2.aruco
    cb = aruco.CharucoBoard((board.cols, board.rows), board.square, board.marker,
                            aruco.getPredefinedDictionary(getattr(aruco, board.dictionary)))  # fmt: skip
    ppm = 2000 / (board.cols * board.square)
    tex = cb.generateImage((2000, int(round(board.rows * board.square * ppm))), marginSize=0)
    w, h = cam.intrinsics.width, cam.intrinsics.height
    d = bearings @ cam.pose.rotation.T
    C = cam.pose.position
    with np.errstate(invalid="ignore", divide="ignore"):
        lam = -C[2] / d[:, 2]
    X = np.where(lam > 0, C[0] + lam * d[:, 0], -1.0)
    Y = np.where(lam > 0, C[1] + lam * d[:, 1], -1.0)
    mx = (X * ppm - 0.5).astype(np.float32).reshape(h * SS, w * SS)
    my = (Y * ppm - 0.5).astype(np.float32).reshape(h * SS, w * SS)
    img = cv2.remap(tex, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=235)
    return img.reshape(h, SS, w, SS).mean(axis=(1, 3)).astype(np.uint8)


@pytest.mark.skipif(
    not hasattr(getattr(cv2, "aruco", None), "CharucoDetector"),
    reason="needs the OpenCV >= 4.7 cv2.aruco API (CharucoDetector)",
)
def test_charuco_board_calibrates_the_same_lens():
    board = BoardSpec("charuco", cols=7, rows=5, square=0.04, marker=0.03)
    grid = _bearing_grid(PINHOLE)
    frames = [
        (f"c{k}.png", render_charuco(PINHOLE.with_pose(p), grid, board))
        for k, p in enumerate(board_views(PINHOLE, 10, seed=11, board=board))
    ]
    views, size, _ = collect_views(frames, board, IntrinsicsParams())
    assert len(views) >= 8
    res = calibrate(views, size, "plumb_bob")
    assert res.intrinsics.fx == pytest.approx(520.0, rel=5e-3)
    assert res.intrinsics.cx == pytest.approx(322.0, abs=2.0)
    assert res.rms_px < 0.3


def test_blurred_frames_and_repeated_views_are_rejected(pinhole_views):
    frames = list(pinhole_views[:6])
    frames.append(("blurred.png", cv2.GaussianBlur(pinhole_views[6][1], (0, 0), 4.0)))
    frames.append(("again.png", pinhole_views[2][1].copy()))
    views, _, rejected = collect_views(frames, BOARD, IntrinsicsParams())
    assert rejected["blurred.png"].startswith("blurred")
    assert rejected["again.png"] == "same view as view02.png"
    assert len(views) == 6


def test_frames_without_the_board_are_listed_not_fatal(pinhole_views):
    frames = list(pinhole_views[:5]) + [("empty.png", np.full((480, 640), 110, np.uint8))]
    # a flat frame is also the blurriest; turn the blur test off to see the detector's verdict
    views, _, rejected = collect_views(frames, BOARD, IntrinsicsParams(blur_ratio=0.0))
    assert rejected == {"empty.png": "board not found"} and len(views) == 5


def test_too_few_views_is_refused_with_advice(pinhole_views):
    views, size, _ = collect_views(pinhole_views[:3], BOARD, IntrinsicsParams())
    with pytest.raises(IntrinsicsError, match="3 usable views of the board, need at least 4"):
        calibrate(views, size)


def test_coverage_counts_grid_cells_with_corners(pinhole_collected):
    views, size, _ = pinhole_collected
    assert 0.5 < coverage(views, size) <= 1.0
    assert coverage(views[:1], size) < 0.5


def test_video_frames_are_sampled_every_stride(tmp_path, pinhole_views):
    path = tmp_path / "board.avi"
    vw = cv2.VideoWriter(
        str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (640, 480), isColor=False
    )
    for _, img in pinhole_views[:6]:
        for _ in range(3):
            vw.write(img)
    vw.release()
    names = [n for n, _ in frames_from(path, stride=3)]
    assert names == [f"frame{k:06d}" for k in range(0, 18, 3)]


def test_a_missing_source_is_named(tmp_path):
    with pytest.raises(IntrinsicsError, match="no such image folder or video"):
        list(frames_from(tmp_path / "nope"))
    with pytest.raises(IntrinsicsError, match="no images"):
        list(frames_from(tmp_path))
