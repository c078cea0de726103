"""Speed and accuracy of the IR spot detector (issue 3 targets), as ratios measured in this run.

Speed, on 2048x2048 mono8 NIR frames with 1-20 spots:
  - full-frame detection vs one cv2.threshold pass over the same frame (target <= 5x);
  - vs the obvious threshold + connectedComponentsWithStats baseline (target >= 10x faster);
  - ROI mode (predicted positions given) vs full frame (target >= 10x faster);
each printed twice, with OpenCV's default thread count and with cv2.setNumThreads(1)
(the replay runs one detection lane per core, so a lane's detection gets one core).
Beside them, without a target: full-frame search on vignetted frames (each pixel
compared with its own threshold), against the same search through a threshold map.
Accuracy, on pixel-integrated Gaussian spots (PSF sigma 0.8-3 px, random sub-pixel
centres, peak SNR 20): per-axis RMS error and bias of each centroid method beside the
binary-blob moment centroid (targets RMS <= 0.05 px, |bias| <= 0.01 px); recall at
peak SNR 10 (target >= 99.5 %); false spots per frame of pure sensor noise (<= 0.01).

Run: python benchmarks/detection_spot.py [--quick]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import cv2
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "test"))

from render_helpers import add_spots, match, noise_frame, quantise, random_centres  # noqa: E402

from uav_camera_array.detection.spot import SpotDetector, SpotParams  # noqa: E402

SHAPE = (2048, 2048)
BACKGROUND, NOISE = 20.0, 2.0


def timed(fns, frames, repeat: int) -> list[np.ndarray]:
    """Best-of-``repeat`` wall time of each fn(frame) on each frame, seconds (one array per fn).

    Like a camera stream, each function runs over the whole sequence of distinct
    frames in turn (so no frame is still in the CPU caches from its previous
    call); the functions alternate sequence by sequence, so load from other
    processes on the machine hits all of them alike and the ratios stay
    meaningful, and their order turns by one each repeat: a function's
    sequence is slower by ~5 % after some others' (the baseline's large
    allocations), and each takes each place in turn.
    """
    best = np.full((len(fns), len(frames)), np.inf)
    for fn in fns:
        fn(frames[0])
    for r in range(repeat):
        for i in np.roll(np.arange(len(fns)), -r):
            fn = fns[i]
            for j, f in enumerate(frames):
                t0 = time.perf_counter()
                fn(f)
                best[i, j] = min(best[i, j], time.perf_counter() - t0)
    return list(best)


def spread(num: np.ndarray, den: np.ndarray) -> str:
    """p10-p90 over frames of the per-frame ratio num / den (paired by frame)."""
    lo, hi = np.percentile(num / den, [10, 90])
    return f"per frame p10-p90 {lo:.1f}-{hi:.1f}"


def nir_frames(rng: np.random.Generator, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    frames, truth = [], []
    for i in range(n):
        k = 1 + (i * 19) // max(n - 1, 1)
        c = random_centres(rng, k, SHAPE, 20, 40)
        fr = noise_frame(rng, SHAPE, BACKGROUND, NOISE)
        add_spots(fr, c, rng.uniform(0.8, 3.0, k), NOISE * rng.uniform(20, 100, k))
        frames.append(quantise(fr))
        truth.append(c)
    return frames, truth


def speed(rng: np.random.Generator, n_frames: int, repeat: int) -> None:
    """Speed figures twice: with OpenCV's default thread count and with one thread.

    The replay runs one detection lane per core, so each frame's detection
    effectively gets one core; OpenCV's multi-threaded threshold and
    connected-components passes then run on one thread too, and the
    single-thread ratios are the ones a lane sees. The default-thread figures
    are what one detector alone on an idle machine sees.
    """
    frames, truth = nir_frames(rng, n_frames)
    # Predictions 1 px off the truth (drawn once: both thread settings time the same work).
    preds = {id(f): c + rng.normal(0, 1.0, c.shape) for f, c in zip(frames, truth)}
    found = [SpotDetector().detect(f) for f in frames]
    recall = np.mean([np.mean(match(d.uv, c, 1.5)[0] >= 0) for d, c in zip(found, truth)])
    print(
        f"speed: {n_frames} frames 2048x2048 mono8, 1-20 spots (PSF sigma 0.8-3, peak SNR 20-100), recall {recall:.3f}"
    )
    # ROI mode must give the full-frame search's centroid for the same spot.
    same = SpotDetector(SpotParams(full_frame_interval=10**6))
    worst, n_spots = 0.0, 0
    for f in frames:
        full, roi = same.detect(f), same.detect(f, preds[id(f)])
        idx, _ = match(roi.uv, full.uv, 0.5)
        n_spots += int((idx >= 0).sum())
        if (idx >= 0).any():
            worst = max(worst, float(np.abs(roi.uv[idx[idx >= 0]] - full.uv[idx >= 0]).max()))
    print(
        f"ROI vs full-frame centroids: {n_spots} spots found by both, max |difference| {worst:.1e} px"
    )
    default_threads = cv2.getNumThreads()
    settings = [(f"OpenCV default threads ({default_threads})", default_threads)]
    if default_threads != 1:
        settings.append(("OpenCV 1 thread (one detection lane per core, as in replay)", 1))
    try:
        for label, threads in settings:
            cv2.setNumThreads(threads)
            speed_figures(label, frames, preds, repeat)
    finally:
        cv2.setNumThreads(default_threads)


def speed_figures(label: str, frames: list[np.ndarray], preds: dict, repeat: int) -> None:
    """Time threshold, the CC baseline, full-frame and ROI detection at the current thread setting."""
    level = int(BACKGROUND + 4 * NOISE)

    out = np.empty(SHAPE, np.uint8)

    def threshold_only(f):
        # Into a reused buffer, as the detector does: the floor is the pass, not page faults.
        return cv2.threshold(f, level, 255, cv2.THRESH_BINARY, dst=out)

    def baseline(f):
        _, b = cv2.threshold(f, level, 255, cv2.THRESH_BINARY)
        return cv2.connectedComponentsWithStats(b, connectivity=8)

    det = SpotDetector()
    f_thr, f_base, f_full = timed([threshold_only, baseline, det._detect_full], frames, repeat)
    t_thr, t_base, t_full = (float(np.median(b)) for b in (f_thr, f_base, f_full))

    # ROI mode: each frame's full-frame time is measured interleaved with its
    # ROI time; the detector keeps the background model of its last full-frame
    # search (the same scene).
    roi = SpotDetector(SpotParams(full_frame_interval=10**6))

    def roi_detect(img):
        return roi.detect(img, preds[id(img)])

    roi.detect(frames[0])
    f_roi_full, f_roi = timed([roi._detect_full, roi_detect], frames, repeat)
    t_roi_full, t_roi = float(np.median(f_roi_full)), float(np.median(f_roi))
    assert not roi.last_full_frame
    ratio_roi = t_roi_full / t_roi
    print(f"  [{label}]")
    print(f"  cv2.threshold pass           {t_thr * 1e3:8.3f} ms")
    print(f"  threshold + CC-with-stats    {t_base * 1e3:8.3f} ms")
    print(
        f"  spot detector, full frame    {t_full * 1e3:8.3f} ms  = {t_full / t_thr:5.2f}x threshold"
        f" (target <= 5: {verdict(t_full / t_thr <= 5)})"
        f", {t_base / t_full:5.1f}x faster than CC baseline (target >= 10: {verdict(t_base / t_full >= 10)};"
        f" {spread(f_base, f_full)})"
    )
    print(
        f"  spot detector, ROI mode      {t_roi * 1e3:8.3f} ms  = {ratio_roi:5.1f}x faster than full frame"
        f" ({t_roi_full * 1e3:.3f} ms in the same sequence; target >= 10: {verdict(ratio_roi >= 10)};"
        f" {spread(f_roi_full, f_roi)})"
    )


def vignetted(rng: np.random.Generator, n_frames: int, repeat: int) -> None:
    """Full-frame search on vignetted frames (a background gradient), against the threshold-map path.

    Real lenses darken towards the corners; once the tile levels spread by more
    than 1 sigma the detector compares each pixel with its own threshold. The
    baseline is the same detector with that comparison made through a
    full-resolution threshold map (its fallback), on the same frames; no target
    of issue 3 covers these frames, so no verdict is printed.
    """
    yy, xx = np.mgrid[0 : SHAPE[0], 0 : SHAPE[1]]
    r2 = ((xx - SHAPE[1] / 2) ** 2 + (yy - SHAPE[0] / 2) ** 2) / (SHAPE[0] / 2) ** 2
    falloff = 1.0 - 0.15 * r2  # 30 % darker in the corners: 3 sigma of noise
    frames = []
    for i in range(n_frames):
        k = 1 + (i * 19) // max(n_frames - 1, 1)
        c = random_centres(rng, k, SHAPE, 20, 40)
        fr = noise_frame(rng, SHAPE, 0.0, NOISE) + BACKGROUND * falloff
        add_spots(fr, c, rng.uniform(0.8, 3.0, k), NOISE * rng.uniform(20, 100, k))
        frames.append(quantise(fr))
    det, mapped = SpotDetector(), SpotDetector()
    mapped._above_gradient = lambda img, bg, ks, top: mapped._above_map(img, bg, ks, top)
    for f in frames:
        a, b = det.detect(f), mapped.detect(f)
        assert np.array_equal(a.uv, b.uv) and np.array_equal(a.area, b.area)
    bg = det.background
    assert bg is not None
    level = int(BACKGROUND + 4 * NOISE)
    out = np.empty(SHAPE, np.uint8)

    def threshold_only(f):
        return cv2.threshold(f, level, 255, cv2.THRESH_BINARY, dst=out)

    print(
        f"vignetted: {n_frames} frames 2048x2048 mono8, 30 % darker corners"
        f" (tile levels spread {float(np.ptp(bg.level)) / bg.sigma:.1f} sigma), 1-20 spots"
    )
    default_threads = cv2.getNumThreads()
    try:
        for threads in sorted({default_threads, 1}, reverse=True):
            cv2.setNumThreads(threads)
            f_thr, f_det, f_map = timed(
                [threshold_only, det._detect_full, mapped._detect_full], frames, repeat
            )
            t_thr, t_det, t_map = (float(np.median(x)) for x in (f_thr, f_det, f_map))
            print(
                f"  [OpenCV {threads} thread{'s' if threads > 1 else ''}] full frame {t_det * 1e3:.3f} ms"
                f" = {t_det / t_thr:.2f}x threshold, {t_map / t_det:.1f}x faster than through a"
                f" threshold map ({t_map * 1e3:.3f} ms; {spread(f_map, f_det)})"
            )
    finally:
        cv2.setNumThreads(default_threads)


def verdict(ok: bool) -> str:
    return "met" if ok else "MISSED"


def accuracy(rng: np.random.Generator, n_frames: int) -> None:
    shape = (512, 512)
    print(
        f"accuracy: mono16 background 1000, noise sigma 10, peak SNR 20, {n_frames} frames x 30 spots per PSF width"
    )
    print("  PSF sigma  method      n    RMS x   RMS y   bias x   bias y   (px)")
    for s in (0.8, 1.2, 2.0, 3.0):
        frames, truths = [], []
        for _ in range(n_frames):
            c = random_centres(rng, 30, shape, 20, 30)
            fr = noise_frame(rng, shape, 1000.0, 10.0)
            add_spots(fr, c, s, 200.0)
            frames.append(quantise(fr, np.uint16))
            truths.append(c)
        for method in ("gaussian", "threshold", "moment"):
            det = SpotDetector(SpotParams(centroid=method))
            errs = []
            for f, c in zip(frames, truths):
                d = det.detect(f)
                idx, _ = match(d.uv, c, 2.0)
                ok = idx >= 0
                errs.append(d.uv[idx[ok]] - c[ok])
            e = np.concatenate(errs)
            rms = np.sqrt((e**2).mean(axis=0))
            bias = e.mean(axis=0)
            print(
                f"  {s:9.1f}  {method:9s} {len(e):5d}  {rms[0]:6.4f}  {rms[1]:6.4f}  {bias[0]:+7.4f}  {bias[1]:+7.4f}"
            )


def recall_and_false_alarms(rng: np.random.Generator, n_frames: int) -> None:
    det = SpotDetector()
    hits = total = fa = 0
    for _ in range(n_frames):
        shape = (1024, 1024)
        k = 40
        c = random_centres(rng, k, shape, 20, 30)
        fr = noise_frame(rng, shape, BACKGROUND, NOISE)
        add_spots(fr, c, rng.uniform(0.8, 3.0, k), 10.0 * NOISE)
        d = det.detect(quantise(fr))
        idx, extra = match(d.uv, c, 2.0)
        hits += int((idx >= 0).sum())
        total += k
        fa += int(extra.sum())
    print(
        f"recall at peak SNR 10 (PSF sigma 0.8-3, mono8 noise 2 DN): {hits}/{total} = {hits / total:.4f}"
        f" (target >= 0.995); false spots among them: {fa}"
    )
    n_noise = max(n_frames // 2, 5)
    false = 0
    det = SpotDetector()  # a stream of the other frame size: its own detector
    for _ in range(n_noise):
        false += len(det.detect(quantise(noise_frame(rng, SHAPE, BACKGROUND, NOISE))))
    print(
        f"pure sensor noise, {n_noise} frames 2048x2048: {false} false spots = {false / n_noise:.4f}/frame (target <= 0.01)"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer frames")
    args = ap.parse_args()
    rng = np.random.default_rng(2026)
    q = args.quick
    print(f"OpenCV {cv2.__version__}, {cv2.getNumThreads()} threads")
    speed(rng, 6 if q else 20, 5 if q else 20)
    accuracy(rng, 4 if q else 12)
    recall_and_false_alarms(rng, 10 if q else 40)
    vignetted(rng, 6 if q else 20, 5 if q else 10)  # last: the others' frames as before it


if __name__ == "__main__":
    main()
