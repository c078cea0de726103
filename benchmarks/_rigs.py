"""Camera rigs shared by the triangulation benchmarks.

``runway_rig``: the NIR landing paper's cameras (Yang et al. 2016, section 2.2:
Point Grey GS3-U3-41C6NIR, 2048 x 2048 px of 5.5 um, Myutron HF3514V 35 mm lens,
TV distortion -0.027 %) beside a runway with a 20 m baseline across it; 3- and
4-camera variants add a camera behind the threshold on the centre line and a
second pair 30 m further back. ``fisheye_ring``: upward fisheye cameras
(equidistant, 220 degree field of view) on a 30 m radius ring, tilted 40 degrees
outward, so targets on the far side are seen beyond 90 degrees off axis.
"""

from __future__ import annotations

import numpy as np

from uav_camera_array.camera import Camera, Intrinsics, Pose

PIXEL_PITCH_M = 5.5e-6
FOCAL_M = 0.035
RUNWAY_FOCAL_PX = FOCAL_M / PIXEL_PITCH_M
RUNWAY_CAMERAS = (
    (0.0, -10.0, 1.5),
    (0.0, 10.0, 1.5),
    (-20.0, 0.0, 1.5),
    (-30.0, -10.0, 1.5),
    (-30.0, 10.0, 1.5),
)
GLIDE_SLOPE_DEG = 5.0
RING_RADIUS_M = 30.0
RING_TILT_DEG = 40.0
TARGET_AZIMUTH_DEG = 30.0
TARGET_ELEVATION_DEG = 20.0


def runway_intrinsics(name: str) -> Intrinsics:
    """2048 x 2048 px, f = 35 mm / 5.5 um, small barrel distortion (plumb_bob)."""
    return Intrinsics.create(
        2048, 2048, RUNWAY_FOCAL_PX, model="plumb_bob", D=[-0.01, 0.002, 0, 0, 0], name=name
    )


def runway_target(distance_m: float) -> np.ndarray:
    """A point on the approach path: ``distance_m`` out along the runway (+x) on the glide slope."""
    return np.array([distance_m, 0.0, 1.5 + distance_m * np.tan(np.radians(GLIDE_SLOPE_DEG))])


def runway_rig(n_cameras: int, aim: np.ndarray) -> list[Camera]:
    """``n_cameras`` (2..5) runway cameras, each aimed at ``aim`` (pan-tilt, as for a cell)."""
    if n_cameras == 4:
        picks = (0, 1, 3, 4)
    else:
        picks = tuple(range(n_cameras))
    cams = []
    for k, i in enumerate(picks):
        pos = np.array(RUNWAY_CAMERAS[i])
        cams.append(Camera(f"nir{k}", runway_intrinsics(f"nir{k}"), Pose.look_at(pos, aim)))
    return cams


def fisheye_intrinsics(name: str) -> Intrinsics:
    """2048 x 2048 px equidistant fisheye, f = 480 px, field of view about 220 degrees."""
    return Intrinsics.create(
        2048, 2048, 480.0, model="equidistant", D=[0.02, -0.005, 0.001, 0.0], name=name
    )


def ring_target(distance_m: float) -> np.ndarray:
    """A point ``distance_m`` from the ring centre at azimuth 30, elevation 20 degrees."""
    az, el = np.radians(TARGET_AZIMUTH_DEG), np.radians(TARGET_ELEVATION_DEG)
    return distance_m * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def fisheye_ring(n_cameras: int) -> list[Camera]:
    """``n_cameras`` upward fisheyes evenly on the ring; the first faces the target azimuth."""
    cams = []
    tilt = np.radians(RING_TILT_DEG)
    for k in range(n_cameras):
        phi = np.radians(TARGET_AZIMUTH_DEG) + 2 * np.pi * k / n_cameras
        pos = np.array([RING_RADIUS_M * np.cos(phi), RING_RADIUS_M * np.sin(phi), 1.0])
        axis = np.array([np.sin(tilt) * np.cos(phi), np.sin(tilt) * np.sin(phi), np.cos(tilt)])
        pose = Pose.look_at(pos, pos + axis)
        cams.append(Camera(f"fish{k}", fisheye_intrinsics(f"fish{k}"), pose))
    return cams


def crlb(cameras: list[Camera], X: np.ndarray, sigma_px: float) -> np.ndarray:
    """Cramér–Rao bound (3, 3) of a point ``X`` seen by all ``cameras`` with isotropic
    pixel noise ``sigma_px``: ``(sum_i J_i^T J_i / sigma^2)^-1``, J from the camera model."""
    info = np.zeros((3, 3))
    for cam in cameras:
        _, J, _ = cam.project_jacobian(X[None, :])
        info += J[0].T @ J[0] / sigma_px**2
    return np.linalg.inv(info)


def off_axis_deg(cameras: list[Camera], X: np.ndarray) -> np.ndarray:
    """Angle (degrees) of ``X`` from each camera's optical axis."""
    out = []
    for cam in cameras:
        v = cam.world_to_camera(X[None, :])[0]
        out.append(np.degrees(np.arccos(v[2] / np.linalg.norm(v))))
    return np.array(out)
