"""Multi-UAV tracking accuracy on the detection-level simulator (issue 4 targets).

Scenarios (4 cameras on a 60 m ring, free-running at 30/30/25/40 fps, 0.5 px
noise, 5 % missed detections, 20 false detections per camera and frame, 5 UAVs
on circles that all cross over one point, stacked 1.5 m apart):

- ``crossing``: 60 s as above. Targets: MOTA >= 0.98, no identity switch while
  two UAVs are more than 2 m apart, RMSE of confirmed tracks <= the single-frame
  triangulation Cramer-Rao bound (ratio printed; the bound is computed from the
  projection Jacobians at the true positions over every camera that sees them).
- ``dark camera``: the same with cam1 silent from 20 s to 30 s. Target: the
  tracks continue from the other three cameras (MOTA and switches printed for
  the dark interval alone).
- ``nearest``: ``crossing`` with frame sets by nearest stamp instead of
  tracklet interpolation (and the residual consistency test off, as sync
  errors break its assumption), to show what interpolation buys.
- ``fisheye``: ``crossing`` through four 170 degree equidistant fisheye lenses
  (1280 px) on a 30 m ring: the same association on the viewing sphere.

Run: ``python benchmarks/tracking_scenarios.py [--duration S] [--seed N]``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from uav_camera_array.association import AssociatorStage
from uav_camera_array.calibration.io import Rig
from uav_camera_array.evaluation import evaluate, triangulation_crlb
from uav_camera_array.sim.detection_level import (
    CameraTiming,
    DetectorModel,
    Dropout,
    crossing_circles,
    ring_rig,
    simulate_detections,
)
from uav_camera_array.tracking import TrackerStage

SIGMA_PX = 0.5
TIMING = [
    CameraTiming(30, 0.0),
    CameraTiming(30, 0.011),
    CameraTiming(25, 0.02),
    CameraTiming(40, 0.005),
]


def run(sim, cams, assoc_params=None, tracker_params=None):
    rig = Rig(cams)
    tracker = TrackerStage(rig, tracker_params or {"triangulation": {"sigma_px": SIGMA_PX}})
    assoc = AssociatorStage(rig, assoc_params, predictor=tracker.predict)
    out = []
    t0 = time.perf_counter()
    for f in sim.frames:
        for obs in assoc.push(f):
            out.append(tracker.push(obs))
    for obs in assoc.flush():
        out.append(tracker.push(obs))
    return out, assoc, time.perf_counter() - t0


def report(name, sim, cams, out, assoc, wall, span=None, seeing=None):
    ev = evaluate(out, sim.truth, span=span)
    tr = sim.truth
    if span is not None:
        tr = tr[(tr["stamp"] >= span[0]) & (tr["stamp"] <= span[1])]
    crlb = triangulation_crlb(
        seeing or cams, np.stack([tr["x"], tr["y"], tr["z"]], axis=1), SIGMA_PX
    )
    crlb_axis = np.sqrt(np.nanmean(np.diagonal(crlb, axis1=1, axis2=2), axis=0))
    crlb_3d = float(np.sqrt(np.nanmean(np.trace(crlb, axis1=1, axis2=2))))
    print(f"== {name}")
    print(
        f"  {assoc.framesets} frame sets, {assoc.groups} groups, {sum(len(f) for f in sim.frames)} detections, "
        f"{wall:.1f} s wall ({sim.duration / wall:.1f}x real time)"
    )
    print(
        f"  MOTA {ev.mota:.4f}  misses {ev.misses}  false positives {ev.false_positives}  "
        f"id switches {ev.id_switches} (while > 2 m apart: {ev.id_switches_separated})  "
        f"tracks {ev.tracks}  false tracks {ev.false_tracks}"
    )
    print(
        f"  RMSE x {ev.rmse[0]:.4f} y {ev.rmse[1]:.4f} z {ev.rmse[2]:.4f} 3D {ev.rmse_3d:.4f} m;  "
        f"single-frame CRLB x {crlb_axis[0]:.4f} y {crlb_axis[1]:.4f} z {crlb_axis[2]:.4f} 3D {crlb_3d:.4f} m;  "
        f"RMSE/CRLB 3D {ev.rmse_3d / crlb_3d:.3f}"
    )
    return ev


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    cams = ring_rig(4)
    det = DetectorModel(sigma_px=SIGMA_PX, p_miss=0.05, false_per_frame=20.0)
    trajs = crossing_circles(5)

    sim = simulate_detections(cams, trajs, args.duration, det, timing=TIMING, seed=args.seed)
    out, assoc, wall = run(sim, cams)
    report(
        "crossing: 4 cameras, 5 UAVs, 5 % misses, 20 false/camera/frame",
        sim,
        cams,
        out,
        assoc,
        wall,
    )

    dark = (20.0, 30.0) if args.duration > 30 else (args.duration / 3, 2 * args.duration / 3)
    sim_d = simulate_detections(
        cams,
        trajs,
        args.duration,
        det,
        timing=TIMING,
        dropouts=[Dropout("cam1", *dark)],
        seed=args.seed,
    )
    out_d, assoc_d, wall_d = run(sim_d, cams)
    report(
        f"dark camera: cam1 silent {dark[0]:g}-{dark[1]:g} s, whole run",
        sim_d,
        cams,
        out_d,
        assoc_d,
        wall_d,
    )
    report(
        f"dark camera: the dark interval {dark[0]:g}-{dark[1]:g} s only (CRLB of the 3 cameras left)",
        sim_d,
        cams,
        out_d,
        assoc_d,
        wall_d,
        span=dark,
        seeing=[c for c in cams if c.name != "cam1"],
    )
    ids_before = {t.track_id for ts in out_d if dark[0] - 1 < ts.stamp < dark[0] for t in ts.tracks}
    ids_after = {t.track_id for ts in out_d if dark[1] < ts.stamp < dark[1] + 1 for t in ts.tracks}
    print(
        f"  track ids just before the dark interval {sorted(ids_before)}, just after {sorted(ids_after)}"
    )

    # Nearest-stamp sets mix exposures up to 20 ms apart: residuals then carry the sync
    # error, which the chi-square consistency test (made for synchronous views) refuses.
    out_n, assoc_n, wall_n = run(
        sim,
        cams,
        {"framesets": {"mode": "nearest", "tolerance": 0.02}},
        {"triangulation": {"sigma_px": SIGMA_PX, "consistency": 0.0}},
    )
    report(
        "nearest: crossing with frame sets by nearest stamp (no interpolation)",
        sim,
        cams,
        out_n,
        assoc_n,
        wall_n,
    )

    fish = ring_rig(4, radius=30.0, model="equidistant", hfov_deg=170.0, width=1280, height_px=1280)
    sim_f = simulate_detections(fish, trajs, args.duration, det, timing=TIMING, seed=args.seed)
    out_f, assoc_f, wall_f = run(sim_f, fish)
    report(
        "fisheye: crossing seen by 4 equidistant 170 deg lenses on a 30 m ring",
        sim_f,
        fish,
        out_f,
        assoc_f,
        wall_f,
    )


if __name__ == "__main__":
    main()
