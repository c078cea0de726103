"""Prediction: the constant-velocity motion model of every track.

State ``x = (x, y, z, vx, vy, vz)`` in the world frame ``map``. The process noise is
the discrete white-noise-acceleration model (Bar-Shalom, Li & Kirubarajan 2001,
sec. 6.3.3): an unmodelled acceleration, constant over one step, with standard
deviation ``sigma_a`` per axis. A UAV that may accelerate at up to ``a_max`` is
modelled with ``sigma_a = a_max / 2`` so that ``a_max`` sits at two sigma.
"""

from __future__ import annotations

import numpy as np

# Where each block of the white-noise-acceleration Q sits in the 6x6 matrix.
_POS = np.zeros((6, 6))
_POS[:3, :3] = np.eye(3)
_CROSS = np.zeros((6, 6))
_CROSS[:3, 3:] = _CROSS[3:, :3] = np.eye(3)
_VEL = np.zeros((6, 6))
_VEL[3:, 3:] = np.eye(3)


class ConstantVelocityPredictor:
    """Batched Kalman prediction of (K, 6) states over per-track time steps."""

    def __init__(self, max_acceleration: float) -> None:
        """``max_acceleration``: m/s^2; raises ValueError if not positive."""
        if not max_acceleration > 0:
            raise ValueError(
                f"max_acceleration: expected a positive number, got {max_acceleration!r}"
            )
        self.max_acceleration = float(max_acceleration)
        self.sigma_a = 0.5 * float(max_acceleration)

    def transition(self, dt: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Transition matrices ``F`` (K, 6, 6) and process noise ``Q`` (K, 6, 6) for steps ``dt`` (K,) s."""
        dt = np.asarray(dt, dtype=np.float64).reshape(-1)
        k = dt.shape[0]
        eye3 = np.eye(3)
        F = np.tile(np.eye(6), (k, 1, 1))
        F[:, :3, 3:] = dt[:, None, None] * eye3
        q = self.sigma_a**2
        Q = np.zeros((k, 6, 6))
        Q[:, :3, :3] = (q * dt**4 / 4.0)[:, None, None] * eye3
        Q[:, :3, 3:] = (q * dt**3 / 2.0)[:, None, None] * eye3
        Q[:, 3:, :3] = Q[:, :3, 3:]
        Q[:, 3:, 3:] = (q * dt**2)[:, None, None] * eye3
        return F, Q

    def predict(
        self, x: np.ndarray, P: np.ndarray, dt: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Predicted states (K, 6) and covariances (K, 6, 6) ``dt`` (K,) seconds ahead.

        Negative steps are allowed (a late measurement is compared against a state
        predicted backwards); the noise then still grows with ``|dt|``.
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, 6)
        if x.shape[0] == 0:
            return x.copy(), np.zeros((0, 6, 6))
        dt = np.asarray(dt, dtype=np.float64).reshape(-1)
        # F = [[I, dt I], [0, I]] and the white-noise-acceleration Q written out per
        # 3x3 block: F P F^T = [[A + dt (B + B^T) + dt^2 C, B + dt C], [B^T + dt C, C]]
        # for P = [[A, B], [B^T, C]] -- the products of the 6x6 matrices without
        # their zero blocks (a tenth of the batched matmuls' time for a few tracks).
        P = np.asarray(P, dtype=np.float64).reshape(-1, 6, 6)
        t = dt[:, None, None]
        a = np.abs(dt)
        q = self.sigma_a**2
        xp = x.copy()
        xp[:, :3] += dt[:, None] * x[:, 3:]
        Pp = P.copy()
        Pp[:, :3, :] += t * P[:, 3:, :]  # F P
        Pp[:, :, :3] += t * Pp[:, :, 3:]  # (F P) F^T in place: it reads columns it keeps
        # + Q, as one sum over the three blocks' patterns (each entry gets its one
        # nonzero term plus zeros: the same sums as adding each block in place).
        c4, c3, c2 = q * a**4 / 4.0, q * a**3 / 2.0, q * a**2
        Pp += c4[:, None, None] * _POS + c3[:, None, None] * _CROSS + c2[:, None, None] * _VEL
        return xp, Pp
