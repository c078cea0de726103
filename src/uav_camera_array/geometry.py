"""Rotations and small geometric helpers, vectorised over leading axes.

Conventions (CONTRACTS.md): quaternions are in tf / ROS order ``(x, y, z, w)``;
a rotation ``R_a_b`` maps vectors in frame ``b`` to frame ``a`` (its columns are
``b``'s axes expressed in ``a``); rotation vectors are axis * angle (Rodrigues).
Every function accepts a single item (``(3,)``, ``(4,)``, ``(3, 3)``) or a stack
(``(..., 3)`` etc.) and returns the same leading shape.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .errors import UserError


class GeometryError(UserError, ValueError):
    """A geometric input is degenerate (zero-length quaternion, coincident points)."""


# Below this angle (rad) the Rodrigues coefficients switch to their Taylor series:
# sin(t)/t and (1 - cos t)/t^2 lose all precision to cancellation near t = 0.
_SMALL_ANGLE = 1e-4


def skew(v: np.ndarray | Sequence[float]) -> np.ndarray:
    """Cross-product matrix: ``skew(a) @ b == np.cross(a, b)``; ``(..., 3) -> (..., 3, 3)``."""
    v = np.asarray(v, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise GeometryError(f"skew: expected (..., 3) vectors, got shape {v.shape}")
    out = np.zeros(v.shape + (3,), dtype=np.float64)
    x, y, z = v[..., 0], v[..., 1], v[..., 2]
    out[..., 0, 1] = -z
    out[..., 0, 2] = y
    out[..., 1, 0] = z
    out[..., 1, 2] = -x
    out[..., 2, 0] = -y
    out[..., 2, 1] = x
    return out


def unit(v: np.ndarray | Sequence[float], axis: int = -1) -> np.ndarray:
    """``v`` scaled to unit length along ``axis``; zero vectors become NaN, and so do
    vectors with a non-finite or overflowing length (no half-NaN rows)."""
    v = np.asarray(v, dtype=np.float64)
    with np.errstate(invalid="ignore", divide="ignore", over="ignore"):
        n = np.linalg.norm(v, axis=axis, keepdims=True)
        ok = (n > 0) & (n < np.inf)
        return np.where(ok, v / np.where(ok, n, 1.0), np.nan)


def rotvec_to_matrix(rotvec: np.ndarray | Sequence[float]) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues' formula); ``(..., 3) -> (..., 3, 3)``.

    Raises:
        GeometryError: if the last axis is not of length 3.
    """
    r = np.asarray(rotvec, dtype=np.float64)
    if r.shape[-1:] != (3,):
        raise GeometryError(f"rotvec_to_matrix: expected (..., 3), got shape {r.shape}")
    t2 = np.sum(r * r, axis=-1)
    t = np.sqrt(t2)
    small = t < _SMALL_ANGLE
    safe_t = np.where(small, 1.0, t)
    # R = I + (sin t / t) [r]x + ((1 - cos t) / t^2) [r]x^2
    a = np.where(small, 1.0 - t2 / 6.0, np.sin(safe_t) / safe_t)
    b = np.where(small, 0.5 - t2 / 24.0, (1.0 - np.cos(safe_t)) / (safe_t * safe_t))
    k = skew(r)
    return np.eye(3) + a[..., None, None] * k + b[..., None, None] * (k @ k)


def matrix_to_rotvec(matrix: np.ndarray) -> np.ndarray:
    """Rotation vector (axis * angle, angle in [0, pi]) of rotation matrices ``(..., 3, 3)``.

    Goes through the quaternion, which stays accurate near 0 and pi where the
    trace/antisymmetric-part formulas do not.

    Raises:
        GeometryError: if the input is not ``(..., 3, 3)``.
    """
    q = matrix_to_quaternion(matrix)
    v = q[..., :3]
    w = q[..., 3]
    s = np.linalg.norm(v, axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    # angle / s -> 2 / w as s -> 0 (w -> 1): the limit avoids 0/0.
    scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0 / np.where(w != 0, w, 1.0))
    return v * scale[..., None]


def quaternion_to_matrix(q_xyzw: np.ndarray | Sequence[float]) -> np.ndarray:
    """Rotation matrix of a quaternion in tf order ``(x, y, z, w)``; normalises first.

    Raises:
        GeometryError: if a quaternion has zero (or non-finite) length.
    """
    q = np.asarray(q_xyzw, dtype=np.float64)
    if q.shape[-1:] != (4,):
        raise GeometryError(
            f"quaternion_to_matrix: expected (..., 4) in x, y, z, w order, got {q.shape}"
        )
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n)) or np.any(n == 0):
        raise GeometryError("quaternion_to_matrix: quaternion of zero or non-finite length")
    x, y, z, w = np.moveaxis(q / n, -1, 0)
    out = np.empty(q.shape[:-1] + (3, 3), dtype=np.float64)
    out[..., 0, 0] = 1 - 2 * (y * y + z * z)
    out[..., 0, 1] = 2 * (x * y - z * w)
    out[..., 0, 2] = 2 * (x * z + y * w)
    out[..., 1, 0] = 2 * (x * y + z * w)
    out[..., 1, 1] = 1 - 2 * (x * x + z * z)
    out[..., 1, 2] = 2 * (y * z - x * w)
    out[..., 2, 0] = 2 * (x * z - y * w)
    out[..., 2, 1] = 2 * (y * z + x * w)
    out[..., 2, 2] = 1 - 2 * (x * x + y * y)
    return out


def matrix_to_quaternion(matrix: np.ndarray) -> np.ndarray:
    """Unit quaternion ``(x, y, z, w)`` with ``w >= 0`` of rotation matrices ``(..., 3, 3)``.

    Shepperd's method: the largest of the four diagonal combinations is the pivot,
    so no branch divides by a small number.

    Raises:
        GeometryError: if the input is not ``(..., 3, 3)``.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape[-2:] != (3, 3):
        raise GeometryError(f"matrix_to_quaternion: expected (..., 3, 3), got shape {m.shape}")
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    diag = np.stack([m00, m11, m22, tr], axis=-1)
    pivot = np.argmax(diag, axis=-1)
    q = np.empty(m.shape[:-2] + (4,), dtype=np.float64)
    d10 = m[..., 1, 0] - m[..., 0, 1]
    s10 = m[..., 1, 0] + m[..., 0, 1]
    d02 = m[..., 0, 2] - m[..., 2, 0]
    s02 = m[..., 0, 2] + m[..., 2, 0]
    d21 = m[..., 2, 1] - m[..., 1, 2]
    s21 = m[..., 2, 1] + m[..., 1, 2]
    with np.errstate(invalid="ignore", divide="ignore"):
        # pivot w
        r = np.sqrt(np.maximum(1.0 + tr, 0.0))
        cand_w = np.stack([d21 / (2 * r), d02 / (2 * r), d10 / (2 * r), r / 2], axis=-1)
        # pivot x
        r = np.sqrt(np.maximum(1.0 + m00 - m11 - m22, 0.0))
        cand_x = np.stack([r / 2, s10 / (2 * r), s02 / (2 * r), d21 / (2 * r)], axis=-1)
        # pivot y
        r = np.sqrt(np.maximum(1.0 - m00 + m11 - m22, 0.0))
        cand_y = np.stack([s10 / (2 * r), r / 2, s21 / (2 * r), d02 / (2 * r)], axis=-1)
        # pivot z
        r = np.sqrt(np.maximum(1.0 - m00 - m11 + m22, 0.0))
        cand_z = np.stack([s02 / (2 * r), s21 / (2 * r), r / 2, d10 / (2 * r)], axis=-1)
    p = pivot[..., None]
    q = np.where(p == 3, cand_w, np.where(p == 0, cand_x, np.where(p == 1, cand_y, cand_z)))
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., 3:4] < 0, -q, q)


def quaternion_multiply(a_xyzw: np.ndarray, b_xyzw: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (rotation ``b`` first, then ``a``), tf order ``(x, y, z, w)``."""
    a = np.asarray(a_xyzw, dtype=np.float64)
    b = np.asarray(b_xyzw, dtype=np.float64)
    ax, ay, az, aw = np.moveaxis(a, -1, 0)
    bx, by, bz, bw = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ],
        axis=-1,
    )


def rotation_angle(ra: np.ndarray, rb: np.ndarray) -> np.ndarray:
    """Angle (rad, in [0, pi]) of the rotation taking ``rb`` to ``ra``: ``|log(ra rb^T)|``."""
    rel = np.asarray(ra, dtype=np.float64) @ np.swapaxes(np.asarray(rb, dtype=np.float64), -1, -2)
    return np.linalg.norm(matrix_to_rotvec(rel), axis=-1)


def look_at_rotation(
    position: np.ndarray | Sequence[float],
    target: np.ndarray | Sequence[float],
    up: np.ndarray | Sequence[float] = (0.0, 0.0, 1.0),
) -> np.ndarray:
    """``R_world_optical`` of a camera at ``position`` looking at ``target``.

    The optical frame is z forward, x right, y down (CONTRACTS.md), so the image's
    top edge points as close to ``up`` as the view direction allows. When the view
    direction is parallel to ``up`` (a ground camera looking straight up, with the
    default ``up``), the world axis least aligned with the view direction is used
    as ``up`` instead: for a zenith-looking camera the image top then points north
    (+y).

    Raises:
        GeometryError: if ``target`` equals ``position`` or ``up`` is zero.
    """
    c = np.asarray(position, dtype=np.float64).reshape(3)
    t = np.asarray(target, dtype=np.float64).reshape(3)
    u = np.asarray(up, dtype=np.float64).reshape(3)
    z = t - c
    nz = np.linalg.norm(z)
    if not nz > 0:
        raise GeometryError("look_at: target coincides with the camera position")
    z = z / nz
    nu = np.linalg.norm(u)
    if not nu > 0:
        raise GeometryError("look_at: up vector has zero length")
    u = u / nu
    x = np.cross(z, u)
    if np.linalg.norm(x) < 1e-9:
        axes = np.eye(3)
        u = axes[np.argmin(np.abs(axes @ z))]
        # Prefer north for the image top of a zenith camera (argmin ties pick x first).
        if abs(z[2]) > 1 - 1e-9:
            u = np.array([0.0, 1.0, 0.0])
        x = np.cross(z, u)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.column_stack([x, y, z])


def is_rotation(matrix: np.ndarray, tol: float = 1e-6) -> bool:
    """Whether ``matrix`` (3, 3) is orthonormal with determinant +1 to ``tol``."""
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (3, 3) or not np.all(np.isfinite(m)):
        return False
    return bool(np.max(np.abs(m.T @ m - np.eye(3))) <= tol and abs(np.linalg.det(m) - 1.0) <= tol)
