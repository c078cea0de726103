"""Simulator speed: rendering and PNG encoding against baselines measured in this run.

For one scenario (default: the bundled demo) this prints

* render only: ms per frame, as a ratio to copying a frame (``ndarray.copy``);
* PNG encoding of the rendered frames with the simulator's settings
  (run-length deflate, no row filter) against OpenCV's default PNG settings at the
  same zlib level: time and size ratios;
* the whole ``simulate`` run: wall time, real-time factor and bag size.

    python benchmarks/simulate_throughput.py [--scenario config/scenarios/demo.yaml] [--frames 200]
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from uav_camera_array import messages as M
from uav_camera_array.sim.record import simulate
from uav_camera_array.sim.render import CameraRenderer
from uav_camera_array.sim.scenario import load_scenario
from uav_camera_array.sim.trajectory import sample

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", type=Path, default=REPO / "config" / "scenarios" / "demo.yaml")
    ap.add_argument("--frames", type=int, default=200, help="frames for the render/encode timings")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    spec = sc.cameras[0]
    r = CameraRenderer(spec, sc.scene, np.random.default_rng(0))
    times = np.linspace(0.0, sc.duration, args.frames, endpoint=False)
    pos, _, act = sample([u.trajectory for u in sc.uavs], times)

    t0 = time.perf_counter()
    frames = [r.render(t, pos[:, k], act[:, k], sc.uavs)[0] for k, t in enumerate(times)]
    render_s = (time.perf_counter() - t0) / len(frames)
    t0 = time.perf_counter()
    for f in frames:
        f.copy()
    copy_s = (time.perf_counter() - t0) / len(frames)

    def encode(params: list[int]) -> tuple[float, float]:
        t = time.perf_counter()
        size = sum(len(cv2.imencode(".png", f, params)[1]) for f in frames)
        return (time.perf_counter() - t) / len(frames), size / len(frames)

    sparse = [cv2.IMWRITE_PNG_COMPRESSION, 3, *M.PNG_SPARSE]
    default = [cv2.IMWRITE_PNG_COMPRESSION, 3]
    params_sim = sparse if sc.scene.mode == "nir" else default
    enc_sim, size_sim = encode(params_sim)
    enc_def, size_def = encode(default)

    w, h = spec.intrinsics.width, spec.intrinsics.height
    print(f"scenario {sc.name}: {len(sc.cameras)} cameras {w}x{h}, mode {sc.scene.mode}")
    print(
        f"render only : {render_s * 1e3:7.2f} ms/frame = {render_s / copy_s:6.1f}x a frame copy ({copy_s * 1e3:.3f} ms)"
    )
    print(f"PNG encode  : {enc_sim * 1e3:7.2f} ms/frame, {size_sim / 1e3:7.1f} kB "
          f"= {enc_sim / enc_def:.2f}x the time and {size_sim / size_def:.2f}x the size of OpenCV defaults "
          f"({enc_def * 1e3:.2f} ms, {size_def / 1e3:.1f} kB)")  # fmt: skip

    tmp = Path(tempfile.mkdtemp(prefix="simbench_"))
    try:
        res = simulate(sc, tmp / "bag", show_progress=False)
        n = sum(res.frames.values())
        print(f"simulate    : {res.wall_time:7.2f} s for {res.duration:.1f} s of {n} frames "
              f"= {res.duration / res.wall_time:.2f}x real time, bag {res.bag_bytes / 1e6:.1f} MB")  # fmt: skip
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
