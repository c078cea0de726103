"""Replay speed on PNG-compressed bags against plain ``cv2.imdecode`` of the same frames.

A bag of ``sensor_msgs/CompressedImage`` (``mono8; png compressed``, what the
simulator and ``image_transport`` write) is bound by PNG decoding. This prints,
for the same frames, measured in this run:

* decode-only baselines: ``cv2.imdecode(buf, IMREAD_GRAYSCALE)`` and
  ``IMREAD_UNCHANGED`` in one thread, and ``IMREAD_UNCHANGED`` on a two-thread pool
  (cv2 releases the GIL while decoding);
* the full replay (decode + detection in the lanes, association, tracking,
  outputs) with the thread and the process executor, as frames per second,
  as a ratio to the single-thread decode baseline, and as real-time factor.

    python benchmarks/replay_png.py [--seconds 5] [--width 1280 --height 1024]
"""

from __future__ import annotations

import argparse
import concurrent.futures as cf
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2

sys.path.insert(0, str(Path(__file__).resolve().parent))
from replay_raw import CAMERAS, CHILD, FPS, make_bag, run_child  # noqa: E402


def compressed_frames(bag: Path) -> list:
    """The PNG payloads of every image message, as the uint8 arrays rosbags returns."""
    from uav_camera_array.bagio import BagReader

    out = []
    with BagReader(bag) as reader:
        for m in reader.messages():
            if m.topic.endswith("/image_raw/compressed"):
                out.append(m.msg.data)
    return out


def decode_once(bufs: list, flag: int, threads: int) -> float:
    """Seconds to decode every buffer once, in ``threads`` threads."""
    t = time.perf_counter()
    if threads == 1:
        for b in bufs:
            cv2.imdecode(b, flag)
    else:
        with cf.ThreadPoolExecutor(threads) as pool:
            for _ in pool.map(lambda b: cv2.imdecode(b, flag), bufs):
                pass  # results dropped as they come: only the decode is timed
    return time.perf_counter() - t


def time_decodes(bufs: list, variants: dict, repeats: int = 5) -> dict:
    """Best-of-``repeats`` seconds per variant, the variants interleaved so that load
    drifting on a shared machine hits them alike."""
    best = {k: float("inf") for k in variants}
    for _ in range(repeats):
        for name, (flag, threads) in variants.items():
            best[name] = min(best[name], decode_once(bufs, flag, threads))
    return best


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0)
    parser.add_argument("--width", type=int, default=1280)
    parser.add_argument("--height", type=int, default=1024)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--keep", type=Path, default=None, help="generate into / reuse this folder")
    parser.add_argument(
        "--sparse",
        action="store_true",
        help="encode as the simulator does (run-length deflate, no row filter) instead of "
        "image_transport's default PNG settings",
    )
    args = parser.parse_args()
    root = args.keep or Path(tempfile.mkdtemp(prefix="bench_png_"))
    try:
        root.mkdir(parents=True, exist_ok=True)
        if not (root / "bag" / "metadata.yaml").exists():
            t = time.perf_counter()
            from uav_camera_array.messages import PNG_SPARSE

            make_bag(
                root,
                args.seconds,
                compressed=True,
                width=args.width,
                height=args.height,
                png_params=PNG_SPARSE if args.sparse else (),
            )
            print(
                f"generated a PNG bag ({len(CAMERAS)} x {args.width}x{args.height} @ {FPS:g} fps, "
                f"{args.seconds:g} s) in {time.perf_counter() - t:.1f} s"
            )
        bufs = compressed_frames(root / "bag")
        n = len(bufs)
        mean_kb = sum(b.size for b in bufs) / n / 1024
        print(f"{n} PNG frames, mean {mean_kb:.0f} kB")
        variants = {
            "IMREAD_GRAYSCALE, 1 thread": (cv2.IMREAD_GRAYSCALE, 1),
            "IMREAD_UNCHANGED, 1 thread": (cv2.IMREAD_UNCHANGED, 1),
            f"IMREAD_UNCHANGED, {args.workers} threads": (cv2.IMREAD_UNCHANGED, args.workers),
        }
        times = time_decodes(bufs, variants)
        base = times["IMREAD_GRAYSCALE, 1 thread"]
        for name, sec in times.items():
            print(
                f"cv2.imdecode {name}: {n / sec:.0f} frames/s ({1000 * sec / n:.2f} ms/frame, "
                f"{base / sec:.2f}x the IMREAD_GRAYSCALE single-thread baseline)"
            )
        del bufs
        for ex in ("thread", "process"):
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
            fps = n / rep["wall_s"]
            print(
                f"replay executor={ex} workers={args.workers}: {fps:.0f} frames/s, "
                f"{fps / (n / base):.2f}x the single-thread decode baseline, "
                f"realtime factor {rep['realtime_factor']:.2f}x, peak RSS "
                f"{(res['rss_self_kb'] + (res['rss_children_kb'] if ex == 'process' else 0)) / 1024:.0f} MB"
            )
            stages = ", ".join(f"{k} {v['wall_s']:.2f}s" for k, v in rep["stages"].items())
            print(f"  stages: {stages}")
    finally:
        if args.keep is None:
            shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
