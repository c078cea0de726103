"""Prediction: the constant-velocity motion model of every track.

State ``x = (x, y, z, vx, vy, vz)`` in the world frame ``map``. The process noise is
the discrete white-noise-acceleration model (Bar-Shalom, Li & Kirubarajan 2001,
sec. 6.3.3): an unmodelled acceleration, constant over one step, with standard
deviation ``sigma_a`` per axis. A UAV that may accelerate at up to ``a_max`` is
modelled with ``sigma_a = a_max / 2`` so that ``a_max`` sits at two sigma.
"""

from __future__ import annotations

import numpy as np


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
        F, _ = self.transition(dt)
        _, Q = self.transition(np.abs(dt))
        xp = np.einsum("kij,kj->ki", F, x)
        Pp = F @ P @ np.transpose(F, (0, 2, 1)) + Q
        return xp, Pp
