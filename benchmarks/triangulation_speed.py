"""Triangulation speed: 10,000 points x 4 views, batched DLT + LM, against OpenCV.

The NIR landing paper's 4-camera runway rig (benchmarks/_rigs.py) sees 10,000
targets spread over 50-1000 m of approach with 0.5 px noise.
:func:`uav_camera_array.triangulation.triangulate` solves all of them in one call
(bearing undistortion, DLT, Levenberg-Marquardt, robust view test, covariances).
The baseline is ``cv2.triangulatePoints`` on the same points' first two views,
given already-undistorted pixels (linear, two views, no covariance); a second
baseline adds ``cv2.undistortPoints`` so that both sides start from raw pixels.
Times are the best of ``--repeat`` interleaved runs in this process; the ratio is
the figure to read (target: at most 10x ``cv2.triangulatePoints``).

Run: ``python benchmarks/triangulation_speed.py [--points N] [--repeat R]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _rigs import crlb, runway_rig, runway_target  # noqa: E402

from uav_camera_array.epipolar import undistorted_pixels  # noqa: E402
from uav_camera_array.triangulation import triangulate  # noqa: E402

SIGMA_PX = 0.5


def best_times(fns: list[Callable[[], object]], repeat: int) -> list[float]:
    """Best wall time of each function over ``repeat`` rounds.

    The functions run interleaved, one after the other in every round, so that
    a burst of load from other processes hits them alike.
    """
    for fn in fns:
        fn()  # warm caches and lazy imports
    best = [np.inf] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t = time.perf_counter()
            fn()
            best[i] = min(best[i], time.perf_counter() - t)
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=10_000)
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--seed", type=int, default=3)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)

    cams = runway_rig(4, runway_target(400.0))
    n, P = len(cams), args.points
    X = np.stack([runway_target(d) for d in rng.uniform(50.0, 1000.0, P)])
    X += rng.normal(0.0, [0.0, 3.0, 3.0], X.shape)
    uv_true = np.stack([c.project(X) for c in cams], axis=1)
    in_view = np.mean([c.in_image(uv_true[:, k]).mean() for k, c in enumerate(cams)])
    uv = uv_true + rng.normal(0.0, SIGMA_PX, uv_true.shape)
    point = np.repeat(np.arange(P), n)
    camera = np.tile(np.arange(n), P)
    flat = uv.reshape(-1, 2)

    # OpenCV inputs: projection matrices and undistorted pixels of the first two views.
    P0, P1 = cams[0].projection_matrix(), cams[1].projection_matrix()
    x0 = np.ascontiguousarray(undistorted_pixels(cams[0], uv[:, 0])[:, :2].T)
    x1 = np.ascontiguousarray(undistorted_pixels(cams[1], uv[:, 1])[:, :2].T)
    raw = [np.ascontiguousarray(uv[:, k].reshape(-1, 1, 2)) for k in range(2)]

    def ours():
        return triangulate(cams, point, camera, flat, sigma_px=SIGMA_PX)

    def cv_triangulate():
        Xh = cv2.triangulatePoints(P0, P1, x0, x1)
        return Xh[:3] / Xh[3]

    def cv_undistort_triangulate():
        xs = [
            cv2.undistortPoints(
                raw[k], cams[k].intrinsics.K, cams[k].intrinsics.D, P=cams[k].intrinsics.K
            )
            .reshape(-1, 2)
            .T
            for k in range(2)
        ]
        Xh = cv2.triangulatePoints(P0, P1, xs[0], xs[1])
        return Xh[:3] / Xh[3]

    t_ours, t_cv, t_cv_u = best_times([ours, cv_triangulate, cv_undistort_triangulate], args.repeat)

    tri = ours()
    Xcv = cv_triangulate().T

    # Efficiency check on the same data: error normalised by each point's bound.
    def mean_nees(est):
        e = est - X
        out = []
        for k in range(0, P, max(P // 200, 1)):  # a sample of points (bounds per point)
            out.append(e[k] @ np.linalg.inv(crlb(cams, X[k], SIGMA_PX)) @ e[k])
        return float(np.mean(out))

    print(
        f"{P} points x {n} views, sigma {SIGMA_PX} px, runway rig, targets 50-1000 m "
        f"({100 * in_view:.1f} % of sightings on the sensor); best of {args.repeat} interleaved runs"
    )
    print(f"{'method':<55}{'time ms':>9}{'us/point':>10}{'ours/this':>11}")
    rows = [
        ("triangulate (4 views: undistort, DLT, LM, robust, cov)", t_ours),
        ("cv2.triangulatePoints (2 views, undistorted input)", t_cv),
        ("cv2.undistortPoints + cv2.triangulatePoints (2 views)", t_cv_u),
    ]
    for name, t in rows:
        print(f"{name:<55}{1e3 * t:>9.2f}{1e6 * t / P:>10.2f}{t_ours / t:>11.2f}")
    print(f"time ratio triangulate / cv2.triangulatePoints: {t_ours / t_cv:.1f}x (target <= 10x)")
    print(
        f"time ratio triangulate / (cv2.undistortPoints + triangulatePoints): "
        f"{t_ours / t_cv_u:.1f}x"
    )
    print(f"status: {tri.status_counts()}")
    print(
        f"mean squared error / CRLB (Mahalanobis, 3 = efficient), sampled points: "
        f"triangulate {mean_nees(tri.points):.2f}, cv2 two views {mean_nees(Xcv):.2f}"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
