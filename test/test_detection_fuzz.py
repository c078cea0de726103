"""Random frames and settings through both detectors: never a crash, never a warning.

Seeded, so a failure reproduces; each case is small, so the whole file runs in
a few seconds. The only exception allowed is the documented DetectionError
(a window larger than the frame, an unusable frame), and the output must be
finite and within the spot limit.
"""

from __future__ import annotations

import numpy as np
import pytest
from render_helpers import add_spots, noise_frame, quantise, random_centres

from uav_camera_array.detection import DetectionError, SpotDetector, SpotParams
from uav_camera_array.detection.vibe import VibeDetector


def _random_frame(rng: np.random.Generator, h: int, w: int, dtype, kind: int) -> np.ndarray:
    top = np.iinfo(dtype).max
    if kind == 0:
        return np.zeros((h, w), dtype)
    if kind == 1:
        return np.full((h, w), top, dtype)
    if kind == 2:
        return rng.integers(0, top + 1, (h, w)).astype(dtype)
    fr = noise_frame(rng, (h, w), float(rng.uniform(0, 0.5)) * top, float(rng.uniform(0.1, 20)))
    if kind == 4:  # a background gradient
        fr += rng.normal(0, 30) * np.linspace(0, 1, w)[None, :] * (top / 255)
    c = random_centres(rng, int(rng.integers(1, 30)), (h, w), 1, 2)
    add_spots(fr, c, rng.uniform(0.5, 5, len(c)), rng.uniform(0, 1, len(c)) * top)
    if kind == 5:  # saturated hot pixels
        fr[rng.integers(0, h, 50), rng.integers(0, w, 50)] = top
    return quantise(fr, dtype)


def _random_params(rng: np.random.Generator) -> SpotParams:
    if rng.random() < 0.4:
        return SpotParams()
    tile = int(rng.choice([16, 32, 64, 100, 256]))
    return SpotParams(
        threshold=float(rng.choice([0, 5, 50, 200])),
        threshold_sigma=float(rng.uniform(1, 8)),
        peak_sigma=float(rng.uniform(1, 10)),
        background_tile=tile,
        background_step=int(rng.integers(1, tile + 1)),
        cluster_window=float(rng.uniform(1, 6)),
        min_area=int(rng.integers(1, 5)),
        window=int(rng.integers(2, 12)),
        centroid=str(rng.choice(["gaussian", "threshold", "moment"])),
        max_spots=int(rng.integers(1, 80)),
        roi_radius=int(rng.integers(1, 20)),
        psf_sigma=float(rng.choice([0, 1.5])),
    )


@pytest.mark.parametrize("seed", [1, 2])
def test_spot_detector_survives_random_frames_and_settings(seed, strict):
    rng = np.random.default_rng(seed)
    runs = 0
    for it in range(60):
        h, w = (int(v) for v in rng.integers(8, 260, 2))
        dtype = np.uint16 if it % 3 == 0 else np.uint8
        img = _random_frame(rng, h, w, dtype, it % 6)
        det = SpotDetector(_random_params(rng))
        predictions = (
            None,
            rng.uniform(-10, max(h, w) + 10, (int(rng.integers(0, 6)), 2)),
            np.array([[np.nan, np.inf]]),
            np.zeros((0, 2)),
        )
        for pred in predictions:
            try:
                found = det.detect(img, pred)
            except DetectionError:
                continue
            runs += 1
            assert np.isfinite(found.uv).all() and np.isfinite(found.intensity).all()
            assert len(found) <= det.params.max_spots
    assert runs > 100  # most cases run to the end, not into the allowed error


def test_vibe_detector_survives_random_frames_and_size_changes(strict):
    rng = np.random.default_rng(3)
    for _ in range(8):
        det = VibeDetector()
        h, w = (int(v) for v in rng.integers(8, 160, 2))
        for _ in range(10):
            if rng.random() < 0.15:  # a resolution change mid-stream
                h, w = (int(v) for v in rng.integers(8, 160, 2))
            kind = int(rng.integers(0, 6))
            if kind == 2:
                img = rng.integers(0, 256, (h, w, 3)).astype(np.uint8)  # colour
            elif kind == 3:
                img = rng.integers(0, 65536, (h, w)).astype(np.uint16)
            else:
                img = _random_frame(rng, h, w, np.uint8, kind)
            try:
                found = det.detect(img)
            except DetectionError:
                continue
            assert np.isfinite(found.uv).all()
