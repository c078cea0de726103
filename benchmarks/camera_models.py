"""Speed and accuracy of the camera models against OpenCV, as ratios measured in this run.

For each model (plumb_bob, rational_polynomial, equidistant), N world points in
the field of view of a randomly posed camera:
  - project vs cv2.projectPoints / cv2.fisheye.projectPoints (time ratio, max px difference);
  - project_jacobian (uv, d uv / d X, d uv / d pose) vs the same OpenCV call: the Python
    binding of projectPoints always computes its jacobian (rvec, tvec, f, c, distortion);
  - bearings (Newton undistortion to float64 precision) vs cv2.undistortPoints run to
    convergence and with its default 5 fixed-point steps (time ratio and the pixel
    error each leaves, reprojected). OpenCV's fisheye.undistortPoints clips theta_d to
    pi / 2 ("the current camera model is only valid up to 180 FOV"), so fisheye pixels
    whose distorted angle exceeds 90 degrees come back wrong there (the tens of px in
    its equidistant row); ours inverts eq. 1 up to the model's max_theta.

Run: python benchmarks/camera_models.py [--n N] [--repeat R]
"""

from __future__ import annotations

import os

# One BLAS thread: the (N, 3) x (3, 3) products here gain nothing from threads, and
# on a loaded machine OpenBLAS's spinning workers add 100 ms tails to 1 ms calls.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import argparse
import time
from functools import partial

import cv2
import numpy as np

from uav_camera_array import geometry
from uav_camera_array.camera import Camera, Intrinsics, Pose

DISTORTIONS = {
    "plumb_bob": [-0.28, 0.09, 1.2e-3, -6.0e-4, -0.012],
    "rational_polynomial": [0.4, -0.1, 1.0e-3, -6.0e-4, 0.02, 0.7, -0.05, 0.04],
    "equidistant": [0.05, -0.01, 0.002, -0.0003],
}


def best_of(fn, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def setup(model: str, n: int, rng: np.random.Generator):
    K = np.array([[1402.5, 0.0, 1021.3], [0.0, 1398.1, 771.8], [0.0, 0.0, 1.0]])
    if model == "equidistant":
        K[:2, :2] *= 0.45
    intr = Intrinsics(2048, 1536, K, model, np.array(DISTORTIONS[model]))
    cam = Camera(
        "bench", intr, Pose(rng.uniform(-50, 50, 3), geometry.rotvec_to_matrix(rng.normal(size=3)))
    )
    phi = rng.uniform(0, 2 * np.pi, n)
    if model == "equidistant":
        theta = np.arccos(rng.uniform(np.cos(np.radians(85.0)), 1.0, n))
    else:
        theta = np.arctan(0.6 * np.sqrt(rng.uniform(0, 1, n)))
    rays = np.column_stack(
        [np.sin(theta) * np.cos(phi), np.sin(theta) * np.sin(phi), np.cos(theta)]
    )
    Xc = rays * rng.uniform(1.0, 1000.0, (n, 1))
    return cam, cam.camera_to_world(Xc), Xc


def opencv_project(Xw: np.ndarray, rvec, tvec, intr: Intrinsics) -> np.ndarray:
    if intr.is_fisheye:
        uv, _ = cv2.fisheye.projectPoints(Xw.reshape(-1, 1, 3), rvec, tvec, intr.K, intr.D)
    else:
        uv, _ = cv2.projectPoints(Xw, rvec, tvec, intr.K, intr.D)
    return uv.reshape(-1, 2)


def opencv_undistort(uv: np.ndarray, intr: Intrinsics, criteria=None) -> np.ndarray:
    src = uv.reshape(-1, 1, 2)
    if intr.is_fisheye:
        if criteria is None:
            return cv2.fisheye.undistortPoints(src, intr.K, intr.D).reshape(-1, 2)
        return cv2.fisheye.undistortPoints(src, intr.K, intr.D, criteria=criteria).reshape(-1, 2)
    return cv2.undistortPoints(src, intr.K, intr.D, None, None, None, criteria).reshape(-1, 2)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=100_000, help="points per model")
    ap.add_argument("--repeat", type=int, default=5, help="best of this many runs")
    args = ap.parse_args()
    rng = np.random.default_rng(1)
    print(f"{args.n} points, best of {args.repeat}; ratio = ours / OpenCV (lower is faster)\n")
    print(
        f"{'model':<20} {'operation':<28} {'ours ms':>9} {'OpenCV ms':>10} {'ratio':>7}  accuracy"
    )
    for model in DISTORTIONS:
        cam, Xw, Xc = setup(model, args.n, rng)
        intr = cam.intrinsics
        R_cw = cam.pose.rotation.T
        rvec, _ = cv2.Rodrigues(R_cw)
        tvec = -R_cw @ cam.pose.position

        cv_project = partial(opencv_project, Xw, rvec, tvec, intr)
        ours = cam.project(Xw)
        ref = cv_project()
        t_ours = best_of(partial(cam.project, Xw), args.repeat)
        t_cv = best_of(cv_project, args.repeat)
        err = np.nanmax(np.abs(ours - ref))
        print(
            f"{model:<20} {'project':<28} {1e3 * t_ours:9.2f} {1e3 * t_cv:10.2f} {t_ours / t_cv:7.2f}  max |ours - OpenCV| = {err:.1e} px"
        )

        t_ours = best_of(partial(cam.project_jacobian, Xw), args.repeat)
        t_cv = best_of(cv_project, args.repeat)
        print(
            f"{'':<20} {'project_jacobian':<28} {1e3 * t_ours:9.2f} {1e3 * t_cv:10.2f} {t_ours / t_cv:7.2f}  (cv2's Python binding always returns projectPoints' jacobian)"
        )

        uv = ours
        truth = geometry.unit(Xc)
        t_ours = best_of(partial(cam.bearings, uv), args.repeat)
        b = cam.bearings(uv)
        # chord length = angle for small errors, without arccos's sqrt(eps) floor
        ang = np.linalg.norm(b - truth, axis=1)
        crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-10)
        cv_conv = partial(opencv_undistort, uv, intr, crit)
        cv_fast = partial(opencv_undistort, uv, intr)
        for label, fn in (
            ("bearings vs undistort (conv.)", cv_conv),
            ("bearings vs undistort (5 it)", cv_fast),
        ):
            t_cv = best_of(fn, args.repeat)
            xy = fn()
            back = cam.project_camera(np.column_stack([xy, np.ones(len(xy))]))
            cv_err = np.nanmax(np.hypot(*(back - uv).T))
            print(
                f"{'':<20} {label:<28} {1e3 * t_ours:9.2f} {1e3 * t_cv:10.2f} {t_ours / t_cv:7.2f}  "
                f"ours {np.nanmax(ang):.1e} rad; OpenCV reprojects to {cv_err:.1e} px"
            )


if __name__ == "__main__":
    main()
