"""Triangulation accuracy against the Cramér–Rao bound, with OpenCV's linear method beside it.

For each rig (runway cameras of the NIR landing paper, 2/3/4 of them; a ring of
2/3/4 fisheye cameras), target distance (10-1000 m) and pixel noise sigma (0.1,
0.2, 0.5, 1 px) the same target is triangulated from ``--trials`` independent
noisy sightings by :func:`uav_camera_array.triangulation.triangulate` (DLT + LM,
robust mode on). Printed per cell: RMSE per axis, the Cramér–Rao bound per axis
``sqrt(diag((sum_i J_i^T J_i / sigma^2)^-1))`` from the camera model's Jacobians at
the true point, their ratio (target <= 1.05), and the ratio of
``cv2.triangulatePoints`` (linear, first two views, undistorted coordinates) to
the same bound. The ratio's own 1-sigma statistical noise is about
``1 / sqrt(2 trials)``. ``sR/R`` is the bound's range standard deviation over
the range: where it reaches ~10 % no estimator attains the bound (the range,
which goes as 1 / parallax, comes out biased and skewed), so the ratio there
measures the geometry, not the solver. ``off-axis`` is the largest angle of the
target from a camera's optical axis.

Run: ``python benchmarks/triangulation_accuracy.py [--trials N]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _rigs import (  # noqa: E402
    crlb,
    fisheye_ring,
    off_axis_deg,
    ring_target,
    runway_rig,
    runway_target,
)

from uav_camera_array.camera import Camera  # noqa: E402
from uav_camera_array.triangulation import triangulate  # noqa: E402

DISTANCES = (10.0, 30.0, 100.0, 300.0, 1000.0)
SIGMAS = (0.1, 0.2, 0.5, 1.0)
TARGET_RATIO = 1.05


def _cell_cameras(kind: str, n: int, distance: float) -> tuple[list[Camera], np.ndarray]:
    if kind == "runway":
        X = runway_target(distance)
        # Cameras on pan-tilt units aimed at the target of the cell.
        return runway_rig(n, X), X
    return fisheye_ring(n), ring_target(distance)


def _cv2_linear(cams: list[Camera], uv: np.ndarray) -> np.ndarray:
    """cv2.triangulatePoints on the first two views; (T, 3), NaN where undefined.

    Pinhole cameras: projection matrices K [R^T | -R^T C] on undistorted pixels.
    Fisheye cameras: [R^T | -R^T C] on undistorted normalised coordinates, which
    do not exist for rays 90 degrees or more off axis (NaN there).
    """
    Ps, xs = [], []
    for k in range(2):
        cam = cams[k]
        xy = cam.normalized(uv[:, k])
        Rt = cam.pose.rotation.T
        P = np.hstack([Rt, -(Rt @ cam.pose.position)[:, None]])
        if not cam.intrinsics.is_fisheye:
            P = cam.intrinsics.K @ P
            xy = xy @ cam.intrinsics.K[:2, :2].T + cam.intrinsics.K[:2, 2]
        Ps.append(P)
        xs.append(xy)
    good = np.all(np.isfinite(xs[0]), axis=1) & np.all(np.isfinite(xs[1]), axis=1)
    out = np.full((uv.shape[0], 3), np.nan)
    if good.any():
        Xh = cv2.triangulatePoints(Ps[0], Ps[1], xs[0][good].T.copy(), xs[1][good].T.copy())
        out[good] = (Xh[:3] / Xh[3]).T
    return out


def run(trials: int, seed: int) -> int:
    rng = np.random.default_rng(seed)
    rigs = [("runway", n) for n in (2, 3, 4)] + [("fisheye", n) for n in (2, 3, 4)]
    print(
        f"trials per cell: {trials}; 1-sigma statistical noise of each RMSE/CRLB ratio "
        f"~ 1/sqrt(2 trials) = {1 / np.sqrt(2 * trials):.4f}"
    )
    print(
        "runway: 2048x2048 px, f = 35 mm / 5.5 um = 6364 px, plumb_bob, 20 m baseline "
        "across the runway, cameras aimed at each cell's target on a 5 deg glide slope"
    )
    print(
        "fisheye: 2048x2048 px equidistant f = 480 px, ring radius 30 m, axes tilted 40 deg "
        "outward; target at azimuth 30, elevation 20 deg"
    )
    header = (
        f"{'rig':<10}{'dist m':>7}{'sig px':>7}  {'RMSE x,y,z (m)':<30}{'CRLB x,y,z (m)':<30}"
        f"{'RMSE/CRLB x,y,z':<21}{'cv2/CRLB x,y,z':<22}{'sR/R':>9}{'off-axis':>9}"
    )
    worst = 0.0
    failing = 0
    failed: list[str] = []
    cells = 0
    t0 = time.perf_counter()
    for kind, n in rigs:
        print()
        print(header)
        for distance in DISTANCES:
            cams, X = _cell_cameras(kind, n, distance)
            uv_true = np.stack([c.project(X[None])[0] for c in cams])
            for sigma in SIGMAS:
                uv = uv_true[None] + rng.normal(0.0, sigma, (trials, n, 2))
                point = np.repeat(np.arange(trials), n)
                camera = np.tile(np.arange(n), trials)
                tri = triangulate(cams, point, camera, uv.reshape(-1, 2), sigma_px=sigma)
                ok = tri.valid
                rmse = np.sqrt(np.mean((tri.points[ok] - X) ** 2, axis=0))
                cov = crlb(cams, X, sigma)
                bound = np.sqrt(np.diag(cov))
                # Range uncertainty relative to range: far above a few per cent the
                # bound is out of reach for any estimator (the ML range is biased
                # and skewed, since it goes as 1 / parallax).
                u = X - np.mean([c.center for c in cams], axis=0)
                rel_range = np.sqrt(u @ cov @ u) / (u @ u)
                ratio = rmse / bound
                Xcv = _cv2_linear(cams, uv)
                good = np.all(np.isfinite(Xcv), axis=1)
                if good.mean() > 0.99:
                    cv_ratio = np.sqrt(np.mean((Xcv[good] - X) ** 2, axis=0)) / bound
                    cv_text = " ".join(f"{v:6.2f}" for v in cv_ratio)
                else:
                    cv_text = "n/a (a ray >= 90 deg)"
                cells += 1
                worst = max(worst, ratio.max())
                if ratio.max() > TARGET_RATIO:
                    failing += 1
                    failed.append(f"{kind}-{n} {distance:.0f} m {sigma} px")
                flag = "" if ok.all() else f"  ({(~ok).sum()} not OK)"
                print(
                    f"{kind + '-' + str(n):<10}{distance:>7.0f}{sigma:>7.1f}  "
                    f"{' '.join(f'{v:9.3g}' for v in rmse):<30}"
                    f"{' '.join(f'{v:9.3g}' for v in bound):<30}"
                    f"{' '.join(f'{v:6.3f}' for v in ratio):<21}{cv_text:<22}"
                    f"{f'{100 * rel_range:.2g}%':>9}{off_axis_deg(cams, X).max():>8.1f}d{flag}"
                )
    elapsed = time.perf_counter() - t0
    print()
    print(
        f"cells: {cells}; worst RMSE/CRLB (any axis): {worst:.3f}; cells above {TARGET_RATIO}: "
        f"{failing} {failed}; elapsed {elapsed:.1f} s"
    )
    return 0 if failing == 0 else 1


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=20000, help="noisy trials per cell")
    parser.add_argument("--seed", type=int, default=1, help="random seed")
    args = parser.parse_args()
    return run(args.trials, args.seed)


if __name__ == "__main__":
    raise SystemExit(main())
