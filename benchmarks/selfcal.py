"""Self-calibration on a simulated flight: accuracy of the camera centres and adjustment speed.

The issue's conditions: 6 cameras spread over 100 m (four 100-degree pinholes looking
at the flight area, two upward equidistant fisheyes), 1 px noise, 10 % of the
sightings replaced by random pixels, a few false detections per second, cameras
free-running at 25-60 fps with unknown clock offsets up to +-0.5 s and clock-rate
errors up to +-0.1 %. One UAV flies a climbing, banking circle long enough for
the bundle adjustment to hold ``--observations`` sightings (default 20,000).

Scale from one measured baseline (``--baseline`` mode of the command), then a
similarity alignment to the truth for comparison. Printed: camera-centre errors as a
fraction of the array's size (target <= 0.1 %), clock errors, and the wall time of the
bundle adjustment and of the whole run as a ratio against the 60 s target. With
``--trf`` the same final adjustment is also solved by ``scipy.optimize.least_squares``
(trf, soft-L1, lsmr, analytic sparse Jacobian) as the baseline in the same run.

Run: ``python benchmarks/selfcal.py [--observations N] [--seed S] [--trf]``.
"""

from __future__ import annotations

import os

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # small products stall with threaded BLAS

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import math  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from uav_camera_array.calibration.selfcal import (  # noqa: E402
    BaselineScale,
    SelfCalParams,
    self_calibrate,
    similarity,
)
from uav_camera_array.camera import Camera, Intrinsics, Pose  # noqa: E402
from uav_camera_array.sim.detection_level import (  # noqa: E402
    CameraTiming,
    CircleTrajectory,
    DetectorModel,
    simulate_detections,
)
from uav_camera_array.types import DetectionFrame, Detections  # noqa: E402

TARGET_S = 60.0
TARGET_FRACTION = 1e-3
SPREAD_M = 100.0


def rig(seed: int) -> list[Camera]:
    """6 cameras within a 100 m wide area: 4 pinholes aimed at the flight, 2 fisheyes up."""
    rng = np.random.default_rng(seed)
    cams = []
    for k in range(6):
        a = 2 * math.pi * k / 6 + rng.uniform(-0.3, 0.3)
        r = SPREAD_M / 2 * rng.uniform(0.7, 1.0)
        pos = np.array([r * math.cos(a), r * math.sin(a), rng.uniform(0.5, 3.0)])
        if k % 3 == 2:
            intr = Intrinsics.create(1280, 1024, 330.0, model="equidistant", D=[0.01, -0.003, 0, 0], name=f"cam{k}")  # fmt: skip
            target = pos + np.array([0.0, 0.01, 50.0])
        else:
            f = 0.5 * 1920 / math.tan(math.radians(100.0) / 2)
            intr = Intrinsics.create(1920, 1080, f, D=[-0.05, 0.01, 0, 0, 0], name=f"cam{k}")
            target = np.array([0.0, 0.0, 40.0])
        cams.append(Camera(f"cam{k}", intr, Pose.look_at(pos, target)))
    return cams


def flight(cams, duration, seed):
    """Detections with the issue's timing, noise and outliers; returns frames and clocks."""
    rng = np.random.default_rng(seed)
    traj = CircleTrajectory((0.0, 0.0, 40.0), 35.0, 0.25, bob=12.0, bob_omega=0.37)
    n = len(cams)
    fps = rng.uniform(25.0, 60.0, n)
    offset = rng.uniform(-0.5, 0.5, n)
    rate = rng.uniform(-1e-3, 1e-3, n)
    timing = [CameraTiming(rate_hz=float(f), offset=float(rng.uniform(0, 0.04))) for f in fps]
    det = DetectorModel(sigma_px=1.0, p_miss=0.05, false_per_frame=0.2)
    sim = simulate_detections(cams, [traj], duration, det, timing, seed=seed)
    index = {c.name: i for i, c in enumerate(cams)}
    frames = []
    for fr in sim.frames:
        i = index[fr.camera]
        uv = fr.uv.copy()
        bad = rng.random(len(uv)) < 0.10
        w, h = cams[i].intrinsics.width, cams[i].intrinsics.height
        uv[bad] = rng.uniform([0, 0], [w, h], (int(bad.sum()), 2))
        local = (fr.stamp - offset[i]) / (1.0 + rate[i])  # t_true = (1 + rate) t + offset
        frames.append(DetectionFrame(fr.camera, float(local), Detections(uv, fr.detections.area, fr.detections.intensity)))  # fmt: skip
    frames.sort(key=lambda f: (f.stamp, f.camera))
    return frames, offset, rate, fps


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--observations", type=int, default=20000, help="sightings in the adjustment")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--trf", action="store_true", help="also time scipy least_squares (trf)")
    args = ap.parse_args()

    cams = rig(args.seed)
    # ~160 adjusted sightings per second of flight for this rig (measured: 127 s -> 20,600)
    duration = args.observations / 158.0
    frames, offset, rate, fps = flight(cams, duration, args.seed)
    n_det = sum(len(f) for f in frames)
    print(f"flight {duration:.0f} s, {len(frames)} frames, {n_det} detections")
    print("fps " + ", ".join(f"{c.name} {f:.1f}" for c, f in zip(cams, fps)))
    ia, ib = 0, 1
    d = float(np.linalg.norm(cams[ia].center - cams[ib].center))
    tic = time.perf_counter()
    res = self_calibrate(
        frames, {c.name: c.intrinsics for c in cams}, BaselineScale(cams[ia].name, cams[ib].name, d)
    )
    total = time.perf_counter() - tic
    names = [c.name for c in cams if c.name in res.cameras]
    truth = np.array([c.center for c in cams if c.name in res.cameras])
    est = np.array([res.cameras[n].center for n in names])
    s, Q, T = similarity(est, truth)
    err = np.linalg.norm(s * est @ Q.T + T - truth, axis=1)
    size = float(np.max(np.linalg.norm(truth[:, None] - truth[None], axis=2)))
    ref = int(res.reference[3:])
    print(f"\nreference clock {res.reference}; excluded: {res.excluded or 'none'}")
    print(f"{'camera':<8} {'centre err m':>12} {'% of array':>10} {'offset err ms':>13} "
          f"{'rate err ppm':>12} {'inliers':>8} {'rms px':>7}")  # fmt: skip
    for n, e in zip(names, err):
        i = int(n[3:])
        rep = res.reports[n]
        true_off = (offset[i] - offset[ref]) / (1 + rate[ref])
        true_rate = (rate[i] - rate[ref]) / (1 + rate[ref])
        print(
            f"{n:<8} {e:12.4f} {100 * e / size:9.4f}% {1e3 * (rep.offset - true_off):13.2f} "
            f"{1e6 * (rep.rate - true_rate):12.1f} {rep.n_inliers:>8} {rep.rms_px:7.3f}"
        )
    print(f"array size {size:.1f} m; worst centre error {err.max():.4f} m = "
          f"{100 * err.max() / size:.4f} % (target {100 * TARGET_FRACTION:.1f} %: "
          f"ratio {err.max() / size / TARGET_FRACTION:.3f})")  # fmt: skip
    rounds = res.stats["adjustment_rounds"]
    final = [r for r in rounds if len(r["cameras"]) == len(names)]
    ba = sum(r["seconds"] for r in final)
    n_obs = max(r["n_sightings"] for r in final)
    n_par = max(r["n_parameters"] for r in final)
    print("\nstages (s): " + ", ".join(f"{k} {v:.2f}" for k, v in res.stats["stages_s"].items()))
    print(f"bundle adjustment of {len(names)} cameras x {n_obs} sightings ({n_par} parameters), "
          f"{len(final)} rounds: {ba:.2f} s = {ba / TARGET_S:.3f} of the {TARGET_S:.0f} s target")  # fmt: skip
    print(f"whole self-calibration {total:.2f} s = {total / TARGET_S:.3f} of {TARGET_S:.0f} s")
    if args.trf:
        p = dataclasses.replace(SelfCalParams(), solver="trf", rounds=1, max_nfev=100)
        tic = time.perf_counter()
        res2 = self_calibrate(
            frames, {c.name: c.intrinsics for c in cams},
            BaselineScale(cams[ia].name, cams[ib].name, d), p,
        )  # fmt: skip
        r2 = [r for r in res2.stats["adjustment_rounds"] if r["solver"] == "trf"][-1]
        print(f"baseline scipy least_squares trf (one round, <= 100 evaluations): "
              f"{r2['seconds']:.2f} s, rms {r2['final_rms_px']:.3f} px; LM round {final[0]['seconds']:.2f} s "
              f"rms {final[0]['final_rms_px']:.3f} px: LM is {r2['seconds'] / final[0]['seconds']:.1f}x faster")  # fmt: skip
        print(f"(trf run total {time.perf_counter() - tic:.1f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
