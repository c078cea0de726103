"""Epipolar geometry between two calibrated cameras, for the association stage.

``fundamental_matrix`` maps undistorted pixel coordinates (each camera's own K
applied to its undistorted normalised coordinates) of camera a to epipolar lines
in camera b: ``x_b^T F x_a = 0``, the convention of ``cv2.findFundamentalMat(pts_a,
pts_b)``.

``epipolar_error`` is the symmetric epipolar transfer error of Yang et al. 2016
(NIR landing paper, eq. 5), ``d(x_a, F^T x_b) + d(x_b, F x_a)``, in pixels, for
every pair of sightings. Between two pinhole cameras it is computed on
undistorted pixel coordinates exactly as eq. 5 says. When either camera is a
fisheye, undistorted pixel coordinates do not exist for rays 90 degrees or more
off axis, so it is computed on bearings instead: the angle between each ray and
the epipolar plane of the other (the plane through both optical centres and that
ray), times the camera's focal length. Near the image centre of a pinhole camera
the two forms agree (an angle of ``e`` radians is ``f * e`` pixels).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .errors import UserError

if TYPE_CHECKING:
    from .camera import Camera


class EpipolarError(UserError, ValueError):
    """Epipolar geometry is undefined for these cameras or inputs."""


def _baseline(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    t = cam_b.pose.position - cam_a.pose.position
    if not np.linalg.norm(t) > 0:
        raise EpipolarError(
            f"epipolar: cameras {cam_a.name} and {cam_b.name} share an optical centre "
            "(no epipolar geometry)"
        )
    return t


def essential_matrix(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    """(3, 3) ``E`` with ``y_b^T E y_a = 0`` for normalised coordinates / bearings ``y``.

    With ``X_b = R X_a + t`` (``R = R_b^T R_a``, ``t = R_b^T (C_a - C_b)``),
    ``E = [t]_x R``.

    Raises:
        EpipolarError: if the cameras share an optical centre.
    """
    _baseline(cam_a, cam_b)
    Ra, Rb = cam_a.pose.rotation, cam_b.pose.rotation
    R = Rb.T @ Ra
    t = Rb.T @ (cam_a.pose.position - cam_b.pose.position)
    tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
    return tx @ R


def fundamental_matrix(cam_a: Camera, cam_b: Camera) -> np.ndarray:
    """(3, 3) ``F = K_b^-T E K_a^-1``, so ``x_b^T F x_a = 0`` for undistorted pixels.

    Undistorted pixels are ``K (x, y, 1)`` of :meth:`Camera.normalized`; scaled to
    ``||F|| = 1``. Meant for pinhole cameras (for a fisheye it holds only for rays
    less than 90 degrees off both axes; :func:`epipolar_error` uses bearings there).

    Raises:
        EpipolarError: if the cameras share an optical centre.
    """
    E = essential_matrix(cam_a, cam_b)
    Ka_inv = np.linalg.inv(cam_a.intrinsics.K)
    Kb_inv = np.linalg.inv(cam_b.intrinsics.K)
    F = Kb_inv.T @ E @ Ka_inv
    return F / np.linalg.norm(F)


def undistorted_pixels(cam: Camera, uv: np.ndarray) -> np.ndarray:
    """(N, 3) homogeneous undistorted pixels ``K (x, y, 1)`` of raw pixels ``uv`` (N, 2).

    Raises:
        CameraError: if ``uv`` is not (N, 2).
    """
    xy = cam.normalized(uv)
    h = np.concatenate([xy, np.ones((xy.shape[0], 1))], axis=1)
    with np.errstate(invalid="ignore"):  # (inf * 0 of an infinite pixel: NaN)
        return h @ cam.intrinsics.K.T


def epipolar_error(cam_a: Camera, uv_a: np.ndarray, cam_b: Camera, uv_b: np.ndarray) -> np.ndarray:
    """(Na, Nb) symmetric epipolar transfer error (Yang et al. 2016, eq. 5) in pixels.

    Entry ``[i, j]`` is ``d(x_a_i, F^T x_b_j) + d(x_b_j, F x_a_i)`` for raw pixels
    ``uv_a`` (Na, 2) of ``cam_a`` and ``uv_b`` (Nb, 2) of ``cam_b``; bearing-based when
    either camera is a fisheye (see the module docstring). NaN for a pixel that
    does not undistort; infinite for a pinhole pixel at the other camera's epipole
    (no epipolar line) or so far off the image that the products overflow.

    Raises:
        EpipolarError: if the cameras share an optical centre.
        CameraError: if a pixel array is not (N, 2).
    """
    t = _baseline(cam_a, cam_b)
    if not (cam_a.intrinsics.is_fisheye or cam_b.intrinsics.is_fisheye):
        F = fundamental_matrix(cam_a, cam_b)
        xa = undistorted_pixels(cam_a, uv_a)
        xb = undistorted_pixels(cam_b, uv_b)
        # (An infinite pixel's row is NaN once multiplied by a zero of F; one of
        # 1e150 px or more overflows to an infinite error.)
        with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
            lines_b = xa @ F.T  # (Na, 3): F x_a, lines in image b
            lines_a = xb @ F  # (Nb, 3): F^T x_b, lines in image a
            algebraic = np.abs(lines_b @ xb.T)  # (Na, Nb): |x_b^T F x_a|
            d_b = algebraic / np.hypot(lines_b[:, 0], lines_b[:, 1])[:, None]
            d_a = algebraic / np.hypot(lines_a[:, 0], lines_a[:, 1])[None, :]
        return d_a + d_b
    # Bearings in the world frame; the epipolar plane of ray r_a contains the
    # baseline t and r_a, its unit normal is t x r_a / |t x r_a|, and the sine of
    # the angle between r_b and it is |(t x r_a) . r_b| / |t x r_a|. The triple
    # product [t, r_a, r_b] is the common numerator of both directions.
    t = t / np.linalg.norm(t)
    ra = cam_a.bearings(uv_a) @ cam_a.pose.rotation.T
    rb = cam_b.bearings(uv_b) @ cam_b.pose.rotation.T
    na = np.cross(t, ra)  # (Na, 3)
    nb = np.cross(t, rb)  # (Nb, 3)
    triple = np.abs(na @ rb.T)  # (Na, Nb)
    with np.errstate(invalid="ignore", divide="ignore"):
        sin_b = triple / np.linalg.norm(na, axis=1)[:, None]
        sin_a = triple / np.linalg.norm(nb, axis=1)[None, :]
    angle_b = np.arcsin(np.clip(sin_b, 0.0, 1.0))
    angle_a = np.arcsin(np.clip(sin_a, 0.0, 1.0))
    return cam_a.focal_px * angle_a + cam_b.focal_px * angle_b
