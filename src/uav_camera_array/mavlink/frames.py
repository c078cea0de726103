"""Frame conventions between ROS (REP-103/105) and MAVLink.

ROS ``map`` is ENU (x east, y north, z up); MAVLink's local frame is NED
(x north, y east, z down). The change of basis is a fixed permutation with a
sign, its own inverse, so one matrix converts both ways. Covariances rotate
with it (``T P T^T``). MAVLink carries 6x6 covariances as the 21-element
row-major upper-right triangle (ODOMETRY, VISION_POSITION_ESTIMATE,
ATT_POS_MOCAP: "first six entries are the first ROW, next five entries are
the second ROW, etc.") and VISION_SPEED_ESTIMATE a row-major 3x3.
"""

from __future__ import annotations

import numpy as np

from ..errors import UserError


class FrameError(UserError, ValueError):
    """An array handed to a frame conversion has the wrong shape."""


# Rows are the NED axes written in ENU: north = y_enu, east = x_enu, down = -z_enu.
ENU_TO_NED = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
ENU_TO_NED.setflags(write=False)
NED_TO_ENU = ENU_TO_NED.T.copy()
NED_TO_ENU.setflags(write=False)

# The same change of basis as an index permutation with signs, for the hot path:
# ned[i] = SIGN[i] * enu[PERM[i]] for a stacked (position, velocity) 6-vector.
STATE_PERM = np.array([1, 0, 2, 4, 3, 5])
STATE_SIGN = np.array([1.0, 1.0, -1.0, 1.0, 1.0, -1.0])
_STATE_SIGN2 = np.outer(STATE_SIGN, STATE_SIGN)

# Row/column indices of the upper-right triangle of a 6x6 matrix, row-major:
# (0,0) (0,1) .. (0,5) (1,1) .. (1,5) (2,2) .. (5,5) -> 21 entries.
_TRIU6 = np.triu_indices(6)
# Positions of the diagonal in that layout: 0, 6, 11, 15, 18, 20 (as PX4's
# mavlink_receiver reads x, y, z, roll, pitch, yaw variances).
TRIU6_DIAGONAL = (0, 6, 11, 15, 18, 20)


def enu_to_ned(vectors: np.ndarray) -> np.ndarray:
    """ENU vectors (..., 3) -> NED vectors (..., 3); positions and velocities alike.

    Raises :class:`FrameError` when the last axis is not 3.
    """
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise FrameError(f"enu_to_ned: expected (..., 3) vectors, got shape {v.shape}")
    return v @ ENU_TO_NED.T


def ned_to_enu(vectors: np.ndarray) -> np.ndarray:
    """NED vectors (..., 3) -> ENU vectors (..., 3). Raises :class:`FrameError` on a bad shape."""
    v = np.asarray(vectors, dtype=np.float64)
    if v.shape[-1:] != (3,):
        raise FrameError(f"ned_to_enu: expected (..., 3) vectors, got shape {v.shape}")
    return v @ NED_TO_ENU.T


def covariance_enu_to_ned(covariance: np.ndarray) -> np.ndarray:
    """Rotate a (3k, 3k) covariance of stacked ENU 3-vectors into NED.

    ``TrackEstimate.covariance`` (position, velocity: 6x6) is the usual input;
    every 3x3 block, cross terms included, goes through ``R P_ij R^T``.
    Raises :class:`FrameError` unless the matrix is square with a side that is a
    multiple of 3.
    """
    p = np.asarray(covariance, dtype=np.float64)
    if p.ndim != 2 or p.shape[0] != p.shape[1] or p.shape[0] % 3:
        raise FrameError(f"covariance_enu_to_ned: expected a (3k, 3k) matrix, got shape {p.shape}")
    t = np.kron(np.eye(p.shape[0] // 3), ENU_TO_NED)
    return t @ p @ t.T


def state_enu_to_ned(state: np.ndarray, covariance: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(position, velocity) 6-vector and its 6x6 covariance, ENU -> NED, by indexing.

    Identical to ``enu_to_ned`` / :func:`covariance_enu_to_ned` (a permutation with
    signs is exact in floating point) at a fraction of the cost; the uplink calls it
    per estimate. Raises :class:`FrameError` on other shapes.
    """
    x = np.asarray(state, dtype=np.float64)
    p = np.asarray(covariance, dtype=np.float64)
    if x.shape != (6,) or p.shape != (6, 6):
        raise FrameError(f"state_enu_to_ned: expected (6,) and (6, 6), got {x.shape} and {p.shape}")
    return x[STATE_PERM] * STATE_SIGN, p[STATE_PERM[:, None], STATE_PERM] * _STATE_SIGN2


def upper_triangle(matrix: np.ndarray) -> np.ndarray:
    """6x6 matrix -> the 21-element row-major upper-right triangle MAVLink sends.

    Raises :class:`FrameError` for anything but a 6x6 matrix.
    """
    m = np.asarray(matrix, dtype=np.float64)
    if m.shape != (6, 6):
        raise FrameError(f"upper_triangle: expected a 6x6 matrix, got shape {m.shape}")
    return m[_TRIU6]


def from_upper_triangle(values: np.ndarray) -> np.ndarray:
    """The 21-element row-major upper-right triangle -> symmetric 6x6 matrix.

    Raises :class:`FrameError` unless there are exactly 21 values.
    """
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if v.size != 21:
        raise FrameError(f"from_upper_triangle: expected 21 values, got {v.size}")
    m = np.zeros((6, 6))
    m[_TRIU6] = v
    return m + np.triu(m, 1).T
