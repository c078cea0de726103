"""Data association: which triangulated point continues which track.

NIR landing paper eqs. 11-12: the distance between every predicted track and
every current 3D point fills a matching matrix, solved by the Hungarian algorithm
(``scipy.optimize.linear_sum_assignment``). Beyond the paper, pairs outside a gate
are never assigned, and the distance may be the Mahalanobis distance of the
innovation (which knows that a triangulation is long along the viewing rays)
instead of the Euclidean one. Confirmed tracks choose first, so a tentative track
born from clutter cannot take a confirmed UAV's point.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

METRICS = ("mahalanobis", "euclidean")


class GNNAssociator:
    """Global nearest neighbour with a gate, solved in priority tiers.

    ``metric``: ``"mahalanobis"`` compares ``nu^T S^-1 nu`` with ``gate`` (a
    chi-square quantile, 3 degrees of freedom); ``"euclidean"`` compares the
    distance (m) of eq. 11 with ``gate``.
    """

    def __init__(self, metric: str = "mahalanobis", gate: float = 16.27) -> None:
        """Raises ValueError for an unknown metric or a non-positive gate."""
        if metric not in METRICS:
            raise ValueError(f"metric: {metric!r} is not one of {', '.join(METRICS)}")
        if not gate > 0:
            raise ValueError(f"gate: expected a positive number, got {gate!r}")
        self.metric = metric
        self.gate = float(gate)

    def cost(self, x: np.ndarray, P: np.ndarray, z: np.ndarray, R: np.ndarray) -> np.ndarray:
        """Matching matrix (K tracks, M points) of eq. 12 in the configured metric."""
        nu = z[None, :, :] - x[:, None, :3]  # (K, M, 3)
        if self.metric == "euclidean":
            return np.linalg.norm(nu, axis=2)
        S = P[:, None, :3, :3] + R[None, :, :, :]  # (K, M, 3, 3)
        sol = np.linalg.solve(S, nu[..., None])[..., 0]
        return np.einsum("kmi,kmi->km", nu, sol)

    def associate(
        self,
        x: np.ndarray,
        P: np.ndarray,
        z: np.ndarray,
        R: np.ndarray,
        tier: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Assign points to tracks.

        ``x`` (K, 6), ``P`` (K, 6, 6): predicted tracks; ``z`` (M, 3), ``R`` (M, 3, 3):
        points; ``tier`` (K,) int: lower tiers choose first (default: all 0).
        Returns ``(track_index, point_index, cost)`` of the accepted pairs.
        """
        k, m = x.shape[0], z.shape[0]
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0))
        if k == 0 or m == 0:
            return empty
        cost = self.cost(x, P, z, R)
        tier = np.zeros(k, np.int64) if tier is None else np.asarray(tier, np.int64)
        ok = cost <= self.gate
        if ok.sum(axis=0).max() <= 1 and ok.sum(axis=1).max() <= 1:
            # No point within two tracks' gates and no track with two points: every
            # tier's Hungarian solution is its admissible pairs (see below), and no
            # tier takes a point another one could want. So the answer is all
            # admissible pairs, tier by tier in row order.
            ti, pi = np.nonzero(ok)
            by_tier = np.argsort(tier[ti], kind="stable")
            ti, pi = ti[by_tier], pi[by_tier]
            return ti, pi, cost[ti, pi]
        free = np.ones(m, bool)
        rows_out, cols_out = [], []
        for level in sorted(set(tier.tolist())):
            rows = np.flatnonzero(tier == level)
            cols = np.flatnonzero(free)
            if cols.size == 0:
                break
            sub = cost if rows.size == k and cols.size == m else cost[np.ix_(rows, cols)]
            ok = sub <= self.gate
            if not ok.any():
                continue
            if ok.sum(axis=0).max() == 1 and ok.sum(axis=1).max() == 1:
                # No two tracks want one point and no track two points (the usual
                # frame: well separated UAVs). The Hungarian solution then holds every
                # admissible pair -- leaving one out would pair its track and its point
                # with gated-out partners, and pairing them instead saves at least
                # big - gate -- so they are the answer, in its row order.
                r, c = np.nonzero(ok)
            else:
                # Gated-out pairs get a cost no admissible assignment can beat, and are
                # dropped afterwards: unmatched tracks and points stay unmatched.
                big = self.gate * 1e3 + 1.0
                r, c = linear_sum_assignment(np.where(ok, sub, big))
                keep = ok[r, c]
                r, c = r[keep], c[keep]
            rows_out.append(rows[r])
            cols_out.append(cols[c])
            free[cols[c]] = False
        if not rows_out:
            return empty
        ti = np.concatenate(rows_out)
        pi = np.concatenate(cols_out)
        return ti, pi, cost[ti, pi]
