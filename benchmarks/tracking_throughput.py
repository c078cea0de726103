"""Throughput of association + triangulation + tracking (issue 4 target).

8 cameras on a 60 m ring, triggered at 90 Hz, 5 UAVs crossing, 45 false
detections per camera and frame: 50 detections per camera, 400 per frame set.
Target: at least 10x real time at 90 Hz on one core, i.e. at most
1 / (90 * 10) s = 1.11 ms per frame set for the three stages together.

The association runs as the associator node and the offline commands run it
(``AssociatorStage`` with the tracker's predictions): once with the full search
over every seeding camera pair on every frame set (``full_search_period: 0``)
and once with the shipped schedule (the full search every
``full_search_period`` s -- every ninth 90 Hz frame set -- while every
confirmed track is found, the groups grown from the predictions between). Besides the mean, the 99th
percentile of the per-frame-set time shows what a frame set with the full
search costs.

Each stage is timed over the same frame sets in CPU time of this process
(``time.process_time``: on a shared machine, wall time also counts the other
processes' turns), best of ``--repeat`` passes; BLAS is held to one thread. For scale, the
same run times a baseline: the NIR landing paper's two-camera method applied
to every camera pair naively (``epipolar.epipolar_error`` and one
``linear_sum_assignment`` per pair, in a Python loop), which does only part of
the association.

Run: ``python benchmarks/tracking_throughput.py [--seconds S] [--repeat N]``.
"""

from __future__ import annotations

import argparse
import os

# One core means one BLAS thread too (set before NumPy loads).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import time  # noqa: E402

import numpy as np  # noqa: E402
from scipy.optimize import linear_sum_assignment  # noqa: E402

from uav_camera_array.association import AssociationParams, AssociatorStage, FrameSet
from uav_camera_array.calibration.io import Rig
from uav_camera_array.epipolar import epipolar_error
from uav_camera_array.sim.detection_level import (
    CameraTiming,
    DetectorModel,
    crossing_circles,
    ring_rig,
    simulate_detections,
)
from uav_camera_array.tracking import TrackerStage

CLOCK = time.process_time
RATE = 90.0
BUDGET = 1.0 / (RATE * 10.0)


def naive_pairs(cams, fs: FrameSet, gate: float) -> int:
    """The paper's pairwise step for every pair, one call each (the baseline)."""
    names = [c.name for c in cams]
    n = 0
    for a in range(len(cams)):
        for b in range(a + 1, len(cams)):
            fa, fb = fs.frames.get(names[a]), fs.frames.get(names[b])
            if fa is None or fb is None or not len(fa) or not len(fb):
                continue
            d = epipolar_error(cams[a], fa.uv, cams[b], fb.uv)
            d = np.where(np.isfinite(d) & (d <= gate), d, 1e6)
            r, c = linear_sum_assignment(d)
            n += int(np.sum(d[r, c] < 1e6))
    return n


def one_pass(cams, sets, method: str, period: float):
    rig = Rig(cams)
    stage = TrackerStage(rig, {"triangulation": {"method": method, "sigma_px": 0.5}})
    assoc = AssociatorStage(
        rig, AssociationParams(full_search_period=period), predictor=stage.predict
    )
    t_assoc = t_tri = t_track = 0.0
    per_set = []
    for fs in sets:
        t0 = CLOCK()
        obs = assoc.process(fs)
        t1 = CLOCK()
        tri = stage.triangulate(obs)
        t2 = CLOCK()
        if tri is None:
            stage.tracker.step(obs.stamp, np.zeros((0, 3)), np.zeros((0, 3, 3)))
        else:
            ok = stage.accepted(tri)
            stage.tracker.step(obs.stamp, tri.points[ok], tri.covariance[ok])
        t3 = CLOCK()
        t_assoc += t1 - t0
        t_tri += t2 - t1
        t_track += t3 - t2
        per_set.append(t3 - t0)
    n = len(sets)
    confirmed = len(stage.tracker.track_set().tracks)
    p99 = float(np.percentile(per_set, 99))
    return t_assoc / n, t_tri / n, t_track / n, confirmed, assoc.full_searches / n, p99


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=3.0, help="simulated flight (s)")
    ap.add_argument("--repeat", type=int, default=3, help="passes; the best is reported")
    args = ap.parse_args()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})  # one core
    cams = ring_rig(8)
    sim = simulate_detections(
        cams,
        crossing_circles(5),
        args.seconds,
        DetectorModel(0.5, 0.0, 45.0),
        timing=CameraTiming(RATE),
        seed=2,
    )
    by: dict[float, dict] = {}
    for f in sim.frames:
        by.setdefault(f.stamp, {})[f.camera] = f
    sets = [FrameSet(t, fr) for t, fr in sorted(by.items())]
    per_set = np.mean([fs.n_detections for fs in sets])
    print(
        f"{len(sets)} frame sets of {len(cams)} cameras, {per_set:.0f} detections each "
        f"(5 UAVs + 45 false per camera); budget {BUDGET * 1e3:.3f} ms per set (10x real time at {RATE:g} Hz)"
    )
    gate = AssociationParams().epipolar_gate_px
    base = []
    for _ in range(args.repeat):
        t0 = CLOCK()
        for fs in sets:
            naive_pairs(cams, fs, gate)
        base.append((CLOCK() - t0) / len(sets))
    b = min(base)
    print(f"baseline (naive per-pair eq. 5 + Hungarian only): {b * 1e3:.3f} ms per set")
    shipped = AssociationParams().full_search_period
    for period in dict.fromkeys((0.0, shipped)):
        print(
            "full search on every frame set:"
            if period == 0
            else f"full search every {period:g} s (the shipped schedule):"
        )
        for method in ("lm", "rays"):
            runs = [one_pass(cams, sets, method, period) for _ in range(args.repeat)]
            best = min(runs, key=lambda r: r[0] + r[1] + r[2])
            ta, tt, tk, confirmed, searched, p99 = best
            total = ta + tt + tk
            print(
                f"  triangulation={method}: association {ta * 1e3:.3f} ms + triangulation {tt * 1e3:.3f} ms + "
                f"tracking {tk * 1e3:.3f} ms = {total * 1e3:.3f} ms per set; "
                f"{1.0 / (RATE * total):.2f}x real time at {RATE:g} Hz (target 10x: {'met' if total <= BUDGET else 'NOT met'}, "
                f"{total / BUDGET:.2f}x the budget); association {ta / b:.2f}x the baseline; "
                f"{confirmed} confirmed tracks; {100 * searched:.0f} % of sets fully searched; "
                f"p99 {p99 * 1e3:.3f} ms per set"
            )


if __name__ == "__main__":
    main()
