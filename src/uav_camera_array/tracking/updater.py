"""Update: the Kalman measurement update with a triangulated 3D position.

The measurement is the triangulated point ``z`` (3,) with the covariance ``R``
(3, 3) that the triangulation derives from the pixel noise, so a point seen
from a wide baseline pulls the state harder than one from near-parallel rays.
"""

from __future__ import annotations

import numpy as np

_EYE6 = np.eye(6)[None]
_EYE6.setflags(write=False)


class KalmanUpdater:
    """Batched linear Kalman update for a position-only measurement ``H = [I 0]``."""

    def innovation(
        self, x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Innovations ``nu`` (K, 3) and their covariances ``S`` (K, 3, 3)."""
        return z - x[:, :3], P[:, :3, :3] + R

    def update(
        self, x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Posterior states (K, 6) and covariances (K, 6, 6) for K paired (state, measurement).

        Uses the Joseph form so the covariance stays symmetric positive definite
        when ``R`` is much smaller than ``P`` (a fresh track meeting a precise point).
        """
        x = np.asarray(x, dtype=np.float64).reshape(-1, 6)
        if x.shape[0] == 0:
            return x.copy(), np.zeros((0, 6, 6))
        nu, S = self.innovation(x, P, z, R)
        PHt = P[:, :, :3]  # (K, 6, 3)
        # K = P H^T S^-1, solved rather than inverted.
        gain = np.transpose(np.linalg.solve(S, np.transpose(PHt, (0, 2, 1))), (0, 2, 1))
        xn = x + np.einsum("kij,kj->ki", gain, nu)
        IKH = np.repeat(_EYE6, x.shape[0], axis=0)  # (np.tile is slower)
        IKH[:, :, :3] -= gain
        Pn = IKH @ P @ np.transpose(IKH, (0, 2, 1)) + gain @ R @ np.transpose(gain, (0, 2, 1))
        Pn = 0.5 * (Pn + np.transpose(Pn, (0, 2, 1)))
        return xn, Pn
