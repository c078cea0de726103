"""Speed and quality of the ViBe detector (issue 3 targets), measured in this run.

Speed: 1920x1080 mono8 sky frames with drifting clouds and UAVs; the whole
ViBe detector (classification, update, morphology, merging, centroids) against
OpenCV's ``createBackgroundSubtractorMOG2().apply`` on the same frames (target:
ratio MOG2 / ViBe >= 1, i.e. no slower).
Quality: rendered sky with drifting clouds and dark UAVs of 6-40 px: recall
(a detection within the UAV's outline; target >= 98 %) and false blobs per frame
(target <= 0.5), after a warm-up for the ghosts of UAVs present in the first frame;
also through a sudden 30 % darkening (a cloud over the sun).

Run: python benchmarks/detection_vibe.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from render_helpers import SkyScene  # noqa: E402

from uav_camera_array.detection.vibe import VibeDetector  # noqa: E402

WARMUP = 20


def speed(n_frames: int) -> None:
    scene = SkyScene(
        np.random.default_rng(0), shape=(1080, 1920), n_uavs=4, size_px=(6.0, 40.0), frames=n_frames
    )
    frames = [scene.frame(t) for t in range(n_frames)]
    vibe = VibeDetector()
    mog = cv2.createBackgroundSubtractorMOG2()
    t_vibe, t_mog = [], []  # (wall, process CPU) per frame
    vibe.detect(frames[0])
    mog.apply(frames[0])
    for f in frames[1:]:
        # Alternate frame by frame so load from other processes hits both alike.
        c0, t0 = time.process_time(), time.perf_counter()
        vibe.detect(f)
        c1, t1 = time.process_time(), time.perf_counter()
        mog.apply(f)
        c2, t2 = time.process_time(), time.perf_counter()
        t_vibe.append((t1 - t0, c1 - c0))
        t_mog.append((t2 - t1, c2 - c1))
    (v, v_cpu), (m, m_cpu) = np.median(t_vibe, axis=0), np.median(t_mog, axis=0)
    # Per-frame ratios show how much of the margin survives the slowest frames.
    lo, hi = np.percentile(np.array(t_mog)[:, 0] / np.array(t_vibe)[:, 0], [10, 90])
    print(
        f"speed: {n_frames} frames 1920x1080 mono8 (median per frame), OpenCV {cv2.__version__}, "
        f"{cv2.getNumThreads()} threads; CPU = process time over all threads"
    )
    print(f"  MOG2 apply                {m * 1e3:8.2f} ms  (CPU {m_cpu * 1e3:6.2f} ms)")
    print(
        f"  ViBe detector (all steps) {v * 1e3:8.2f} ms  (CPU {v_cpu * 1e3:6.2f} ms)"
        f"  = MOG2 / ViBe {m / v:5.2f} (target >= 1; per frame p10-p90 {lo:.2f}-{hi:.2f})"
    )


def quality(seeds: int, n_frames: int) -> None:
    for label, sizes, change in (
        ("6-40 px UAVs", (6.0, 40.0), None),
        ("6-8 px UAVs", (6.0, 8.0), None),
        ("6-40 px, -30 % light", (6.0, 40.0), n_frames // 2),
    ):
        hits = truths = false = frames = 0
        for seed in range(seeds):
            scene = SkyScene(
                np.random.default_rng(100 + seed),
                shape=(360, 640),
                n_uavs=3,
                size_px=sizes,
                frames=n_frames,
            )
            det = VibeDetector()
            for t in range(n_frames):
                if change is not None and t == change:
                    scene.gain = 0.7
                d = det.detect(scene.frame(t))
                if t < WARMUP:
                    continue
                truth = scene.uav_positions(t)
                radius = np.maximum(scene.size / 2, 5.0)
                if len(d):
                    dist = np.hypot(*(d.uv[None] - truth[:, None]).transpose(2, 0, 1))
                    near = dist <= radius[:, None]
                    hits += int(near.any(axis=1).sum())
                    false += int((~near.any(axis=0)).sum())
                truths += len(truth)
                frames += 1
        print(
            f"quality, {label:22s}: {seeds} scenes x {n_frames - WARMUP} frames 640x360, 3 UAVs: "
            f"recall {hits}/{truths} = {hits / truths:.4f} (target >= 0.98), "
            f"false blobs {false / frames:.3f}/frame (target <= 0.5)"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames")
    args = ap.parse_args()
    speed(15 if args.quick else 40)
    quality(2 if args.quick else 5, 80 if args.quick else 200)


if __name__ == "__main__":
    main()
