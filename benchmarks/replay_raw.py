"""Replay speed and peak memory on a 4-camera 1280x1024 30 fps bag of raw sensor_msgs/Image.

Target (issue 5): at least 2x real time with peak memory under 1 GB on this
2-core machine. The bag is what ``ros2 bag record`` stores for a mono8
camera: one ``sensor_msgs/Image`` per frame (1.3 MB each). It is generated
here with the package's own BagWriter and message conversions: dark NIR-like
frames (read noise) with the UAV lamps rendered as sub-pixel Gaussian spots at
their projections through the rig, plus ``/ground_truth/tracks``.

The replay runs in a fresh child process so its peak RSS is the replay's
alone (``resource.getrusage`` ru_maxrss, capped by ``/proc/self/status`` VmHWM
because Linux carries ru_maxrss over ``execve`` from the parent). Baseline measured in the same
run: a bare streaming read of the bag (BagReader + deserialisation, nothing
else), which bounds what any replay of this bag can reach.

    python benchmarks/replay_raw.py [--seconds 10] [--workers 2] [--executor thread|process]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

WIDTH, HEIGHT, FPS = 1280, 1024, 30.0
CAMERAS = ("cam0", "cam1", "cam2", "cam3")
T0 = 1_700_000_000.0  # a realistic ROS time (s) for the first exposure


def make_rig(width: int = WIDTH, height: int = HEIGHT, cameras=CAMERAS):
    """Four pinhole cameras on the corners of a 60 m square, looking at a point 25 m up."""
    from uav_camera_array.calibration.io import Rig
    from uav_camera_array.camera import Camera, Intrinsics, Pose

    f = 0.9 * width  # ~70 deg horizontal field of view
    corners = [(-30.0, -30.0), (30.0, -30.0), (30.0, 30.0), (-30.0, 30.0)]
    cams = []
    for name, (x, y) in zip(cameras, corners):
        intr = Intrinsics.create(width, height, f, name=name)
        pose = Pose.look_at((x, y, 1.5), (0.0, 0.0, 25.0))
        cams.append(Camera(name, intr, pose))
    return Rig(cams)


def uav_positions(t: np.ndarray) -> np.ndarray:
    """(len(t), 2, 3): two UAVs circling at 25 m and 30 m, radii 12 m and 8 m."""
    a = 2 * np.pi * t / 20.0
    b = -2 * np.pi * t / 14.0
    p0 = np.stack([12 * np.cos(a), 12 * np.sin(a), 25 + 0 * t], axis=-1)
    p1 = np.stack([8 * np.cos(b) + 3, 8 * np.sin(b) - 2, 30 + 2 * np.sin(a)], axis=-1)
    return np.stack([p0, p1], axis=1)


def render(
    background: np.ndarray, uv: np.ndarray, sigma: float = 1.4, peak: float = 180.0
) -> np.ndarray:
    """``background`` plus a Gaussian spot at each finite ``uv`` (sub-pixel centre)."""
    img = background.astype(np.float32)
    h, w = img.shape
    r = int(np.ceil(4 * sigma))
    for u, v in uv[np.isfinite(uv).all(axis=1)]:
        iu, iv = int(round(u)), int(round(v))
        u0, u1, v0, v1 = max(iu - r, 0), min(iu + r + 1, w), max(iv - r, 0), min(iv + r + 1, h)
        if u0 >= u1 or v0 >= v1:
            continue
        xs = np.arange(u0, u1) - u
        ys = np.arange(v0, v1) - v
        img[v0:v1, u0:u1] += peak * np.exp(-(ys[:, None] ** 2 + xs[None, :] ** 2) / (2 * sigma**2))
    return np.clip(img, 0, 255).astype(np.uint8)


def make_bag(
    root: Path,
    seconds: float,
    compressed: bool = False,
    width: int = WIDTH,
    height: int = HEIGHT,
    fps: float = FPS,
    seed: int = 1,
    png_params: tuple[int, ...] = (),
) -> tuple[Path, Path, int]:
    """Write ``root/bag`` and ``root/calib``; returns (bag, calib, number of image frames).

    ``png_params``: extra cv2 PNG settings for compressed bags (e.g. messages.PNG_SPARSE).
    """
    from uav_camera_array import messages
    from uav_camera_array.bagio import BagWriter
    from uav_camera_array.calibration.io import save_rig
    from uav_camera_array.types import TrackEstimate, TrackSet

    rig = make_rig(width, height)
    calib = root / "calib"
    save_rig(calib, rig)
    bag = root / "bag"
    types = messages.rosbags_types()
    rng = np.random.default_rng(seed)
    # A few read-noise backgrounds, cycled: rendering fresh noise for every frame
    # would make generation, not the replay, the slow part of the benchmark.
    backgrounds = [
        np.clip(rng.normal(10, 2.5, (height, width)), 0, 255).astype(np.uint8) for _ in range(5)
    ]
    n = int(round(seconds * fps))
    t = np.arange(n) / fps
    truth = uav_positions(t)
    vel = np.gradient(truth, 1.0 / fps, axis=0)
    suffix = "/image_raw/compressed" if compressed else "/image_raw"
    msgtype = "sensor_msgs/msg/CompressedImage" if compressed else "sensor_msgs/msg/Image"
    frames = 0
    with BagWriter(bag) as writer:
        for name in rig.names:
            writer.add_topic(f"/{name}{suffix}", msgtype)
        writer.add_topic("/ground_truth/tracks", "sensor_msgs/msg/PointCloud2")
        for k in range(n):
            stamp = T0 + t[k]
            cov = np.eye(6) * 1e-6
            ts = TrackSet(
                stamp, tuple(TrackEstimate(stamp, j, truth[k, j], vel[k, j], cov) for j in range(2))
            )
            writer.write("/ground_truth/tracks", messages.tracks_to_msg(ts, types), stamp)
            for i, name in enumerate(rig.names):
                # Free-running cameras: each exposes up to a few ms off the others.
                cam_stamp = stamp + 0.002 * i
                uv = rig[name].project(truth[k])
                img = render(backgrounds[(k + i) % len(backgrounds)], uv)
                if compressed:
                    msg = messages.compressed_image_to_msg(
                        img, cam_stamp, f"{name}_optical", types, png_params=png_params
                    )
                else:
                    msg = messages.image_to_msg(img, cam_stamp, f"{name}_optical", types)
                writer.write(f"/{name}{suffix}", msg, cam_stamp)
                frames += 1
    return bag, calib, frames


CHILD = r"""
import json, resource, sys, time
from uav_camera_array.pipeline import replay
bag, calib, out, workers, executor = sys.argv[1:6]
t = time.perf_counter()
res = replay(bag, calib, out, workers=int(workers), executor=executor, plots=False, progress=False)
wall = time.perf_counter() - t
me = resource.getrusage(resource.RUSAGE_SELF)
kids = resource.getrusage(resource.RUSAGE_CHILDREN)
cpu = me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime
# Linux keeps ru_maxrss across execve (it would report the parent's peak at fork);
# VmHWM is this process's own high-water mark, also without psutil.
hwm = int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM")).split()[1])
print(json.dumps({"wall": wall, "report": res.report, "rss_self_kb": min(hwm, me.ru_maxrss),
                  "rss_children_kb": kids.ru_maxrss, "cpu_s": cpu}))
"""

READ_CHILD = r"""
import json, resource, sys, time
from uav_camera_array.bagio import BagReader
t = time.perf_counter()
n = 0
with BagReader(sys.argv[1]) as r:
    for m in r.messages():
        n += 1
hwm = int(next(l for l in open("/proc/self/status") if l.startswith("VmHWM")).split()[1])
print(json.dumps({"wall": time.perf_counter() - t, "messages": n,
                  "rss_self_kb": min(hwm, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss)}))
"""


def run_child(code: str, *args: str) -> dict:
    """Run ``code`` in a fresh interpreter; returns its JSON line."""
    proc = subprocess.run(
        [sys.executable, "-c", code, *map(str, args)], capture_output=True, text=True
    )
    if proc.returncode != 0:
        sys.stderr.write(proc.stderr)
        raise SystemExit(f"child failed with exit code {proc.returncode}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--workers", type=int, default=os.cpu_count() or 2)
    parser.add_argument("--executor", action="append", choices=("thread", "process"))
    parser.add_argument("--keep", type=Path, default=None, help="generate into / reuse this folder")
    args = parser.parse_args()
    executors = args.executor or ["thread", "process"]
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_raw_"))
    try:
        root.mkdir(parents=True, exist_ok=True)
        if not (root / "bag" / "metadata.yaml").exists():
            t = time.perf_counter()
            _, _, frames = make_bag(root, args.seconds)
            print(
                f"generated {frames} raw frames ({len(CAMERAS)} x {WIDTH}x{HEIGHT} @ {FPS:g} fps, "
                f"{args.seconds:g} s) in {time.perf_counter() - t:.1f} s"
            )
        size = sum(p.stat().st_size for p in (root / "bag").iterdir())
        print(f"bag: {size / 1e9:.2f} GB")
        base = run_child(READ_CHILD, root / "bag")
        print(
            f"baseline (bare streaming read of the bag): {base['wall']:.2f} s, "
            f"{args.seconds / base['wall']:.2f}x real time, peak RSS {base['rss_self_kb'] / 1024:.0f} MB"
        )
        for ex in executors:
            load0 = os.getloadavg()[0]
            res = run_child(
                CHILD, root / "bag", root / "calib", root / f"out_{ex}", args.workers, ex
            )
            rep = res["report"]
            # Other work on the machine slows the wall clock, not the CPU time the
            # replay needs: CPU seconds per recorded second, with the load it ran under.
            print(
                f"  (load average {load0:.1f} -> {os.getloadavg()[0]:.1f}; the replay used "
                f"{res['cpu_s']:.2f} CPU s = {res['cpu_s'] / rep['duration_s']:.2f} CPU s per recorded s)"
            )
            rss = res["rss_self_kb"] + (res["rss_children_kb"] if ex == "process" else 0)
            print(
                f"replay executor={ex} workers={args.workers}: {res['wall']:.2f} s wall, "
                f"realtime factor {rep['realtime_factor']:.2f}x (target >= 2x), "
                f"{rep['wall_s'] / base['wall']:.2f}x the bare read, peak RSS {rss / 1024:.0f} MB "
                f"(target < 1024 MB; main {res['rss_self_kb'] / 1024:.0f} MB"
                + (
                    f", largest worker {res['rss_children_kb'] / 1024:.0f} MB"
                    if ex == "process"
                    else ""
                )
                + ")"
            )
            stages = ", ".join(f"{k} {v['wall_s']:.2f}s" for k, v in rep["stages"].items())
            print(
                f"  stages: {stages}; frames {sum(rep['counts']['frames'].values())}, "
                f"track ids {rep['counts']['track_ids']}"
            )
            if "evaluation" in rep:
                ev = {
                    k: v
                    for k, v in rep["evaluation"].items()
                    if k in ("rmse", "mota", "id_switches")
                }
                print(f"  evaluation: {ev}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
