"""Test frames with known truth: pixel-integrated Gaussian spots, sensor noise, sky and UAVs.

Spots are integrated over each pixel's area (differences of the error function),
not point-sampled, so the true centre is exact to float precision. Pixel
(i, j) covers [j - 0.5, j + 0.5] x [i - 0.5, i + 0.5] (OpenCV: the centre of the
top-left pixel is (0, 0)). Used by the detection tests and benchmarks.
"""

from __future__ import annotations

import cv2
import numpy as np
from scipy.special import erf

_SQRT2 = np.sqrt(2.0)


def _cdf(t: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + erf(t / _SQRT2))


def spot_stamp(u: float, v: float, sigma: float, half: int) -> tuple[np.ndarray, int, int]:
    """Unit-flux pixel-integrated Gaussian around (u, v): (stamp, column0, row0)."""
    j0, i0 = int(np.floor(u)) - half, int(np.floor(v)) - half
    cols = np.arange(j0, j0 + 2 * half + 2)
    rows = np.arange(i0, i0 + 2 * half + 2)
    ex = _cdf((cols + 0.5 - u) / sigma) - _cdf((cols - 0.5 - u) / sigma)
    ey = _cdf((rows + 0.5 - v) / sigma) - _cdf((rows - 0.5 - v) / sigma)
    return np.outer(ey, ex), j0, i0


def add_spots(
    frame: np.ndarray, uv: np.ndarray, sigma: np.ndarray | float, peak: np.ndarray | float
) -> np.ndarray:
    """Add spots to a float frame in place; ``peak`` is each spot's brightest pixel value.

    Scaling each spot so its brightest *pixel* equals ``peak`` makes "peak SNR"
    the quantity a detector sees, whatever the sub-pixel phase.
    """
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    sig = np.broadcast_to(np.asarray(sigma, dtype=np.float64), (len(uv),))
    pk = np.broadcast_to(np.asarray(peak, dtype=np.float64), (len(uv),))
    h, w = frame.shape
    for (u, v), s, a in zip(uv, sig, pk):
        half = int(np.ceil(5 * s)) + 1
        stamp, j0, i0 = spot_stamp(u, v, s, half)
        stamp *= a / stamp.max()
        r0, r1 = max(i0, 0), min(i0 + stamp.shape[0], h)
        c0, c1 = max(j0, 0), min(j0 + stamp.shape[1], w)
        if r0 < r1 and c0 < c1:
            frame[r0:r1, c0:c1] += stamp[r0 - i0 : r1 - i0, c0 - j0 : c1 - j0]
    return frame


def quantise(frame: np.ndarray, dtype=np.uint8) -> np.ndarray:
    """Round and clip a float frame to a camera's integer pixel type."""
    top = np.iinfo(dtype).max
    return np.clip(np.rint(frame), 0, top).astype(dtype)


def noise_frame(
    rng: np.random.Generator, shape: tuple[int, int], background: float, sigma: float
) -> np.ndarray:
    """Float frame of Gaussian read noise around a constant background."""
    return background + sigma * rng.standard_normal(shape, dtype=np.float32).astype(np.float64)


def random_centres(
    rng: np.random.Generator, n: int, shape: tuple[int, int], margin: float, min_separation: float
) -> np.ndarray:
    """``n`` random sub-pixel centres at least ``min_separation`` apart (rejection sampling)."""
    h, w = shape
    out: list[np.ndarray] = []
    tries = 0
    while len(out) < n and tries < 100 * n:
        tries += 1
        c = rng.uniform((margin, margin), (w - 1 - margin, h - 1 - margin))
        if all(np.hypot(*(c - o)) >= min_separation for o in out):
            out.append(c)
    return np.array(out).reshape(-1, 2)


def match(found: np.ndarray, truth: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """For each truth point, the index of the nearest found point within ``radius`` (-1: missed).

    Returns (index per truth, found points matched to no truth as a boolean mask).
    """
    found = np.asarray(found, dtype=np.float64).reshape(-1, 2)
    truth = np.asarray(truth, dtype=np.float64).reshape(-1, 2)
    idx = np.full(len(truth), -1)
    used = np.zeros(len(found), bool)
    if len(found) and len(truth):
        d = np.hypot(*(truth[:, None, :] - found[None, :, :]).transpose(2, 0, 1))
        for t in np.argsort(d.min(axis=1)):
            j = int(np.argmin(np.where(used, np.inf, d[t])))
            if not used[j] and d[t, j] <= radius:
                idx[t] = j
                used[j] = True
    return idx, ~used


# --------------------------------------------------------------------------- visible sky


class SkyScene:
    """A static upward camera's sky: gradient, drifting soft clouds, dark UAVs.

    ``frame(t)`` renders mono8 at frame index ``t`` with the UAVs at
    ``uav_positions(t)``; truth is each UAV's centre. UAVs are dark ellipses (body)
    with four flickering arms (propellers change from frame to frame, which is
    what splits a UAV into pieces in ViBe).
    """

    def __init__(
        self,
        rng: np.random.Generator,
        shape: tuple[int, int] = (270, 480),
        n_uavs: int = 2,
        size_px: tuple[float, float] = (6.0, 40.0),
        noise: float = 1.5,
        cloud_speed: float = 0.4,
        n_clouds: int = 6,
        frames: int = 400,
    ) -> None:
        self.rng = rng
        self.shape = shape
        h, w = shape
        yy, xx = np.mgrid[0:h, 0:w]
        self.base = 150.0 + 50.0 * (1.0 - yy / h) + 10.0 * xx / w
        self.noise = noise
        # Clouds drift uniformly: render them once on a strip wide enough for
        # ``frames`` frames and slide a window over it.
        self.cloud_v = cloud_speed
        pad = int(np.ceil(cloud_speed * frames)) + 2
        cy, cx = np.mgrid[0:h, 0 : w + pad].astype(np.float32)
        self.clouds = np.zeros((h, w + pad), np.float32)
        for _ in range(n_clouds * (w + pad) // w):
            x0, y0 = rng.uniform(0, w + pad), rng.uniform(0, h)
            rx, ry, amp = rng.uniform(30, 90), rng.uniform(15, 40), rng.uniform(20, 45)
            self.clouds += amp * np.exp(-(((cx - x0) / rx) ** 2 + ((cy - y0) / ry) ** 2))
        self.pad = pad
        self.gain = 1.0
        self.size = rng.uniform(*size_px, n_uavs)
        # Each UAV flies in its own horizontal lane, so two UAVs never merge
        # into one target (which a detector rightly reports as one).
        self.lane = (np.arange(n_uavs) + 0.5) * h / n_uavs
        self.lane_half = 0.5 * h / n_uavs - 25.0
        self.start = np.column_stack([rng.uniform(0.2 * w, 0.8 * w, n_uavs), self.lane])
        speed = rng.uniform(1.0, 3.0, n_uavs) * rng.choice([-1.0, 1.0], n_uavs)
        self.vel = np.column_stack([speed, rng.uniform(-0.3, 0.3, n_uavs)])

    def uav_positions(self, t: int) -> np.ndarray:
        """(n_uavs, 2) true centres at frame ``t`` (bouncing inside the frame and their lanes)."""
        w = self.shape[1]
        p = self.start + self.vel * t
        u = _bounce(p[:, 0], 30.0, w - 30.0)
        v = _bounce(p[:, 1], self.lane - self.lane_half, self.lane + self.lane_half)
        return np.column_stack([u, v])

    def background(self, t: int) -> np.ndarray:
        """The sky at frame ``t`` without UAVs or noise (float)."""
        w = self.shape[1]
        shift = float(np.clip(self.pad - 2 - self.cloud_v * t, 0, self.pad - 2))
        i = int(shift)
        f = shift - i
        clouds = (1 - f) * self.clouds[:, i : i + w] + f * self.clouds[:, i + 1 : i + 1 + w]
        return (self.base + clouds) * self.gain

    def frame(self, t: int) -> np.ndarray:
        img = self.background(t)
        mask = np.zeros(self.shape, np.uint8)
        for (u, v), s in zip(self.uav_positions(t), self.size):
            self._draw_uav(mask, u, v, s, t)
        # Soft edges: the silhouette is blurred by the optics.
        alpha = cv2.GaussianBlur(mask.astype(np.float32) / 255.0, (0, 0), 0.7)
        img = img * (1.0 - 0.7 * alpha) + 40.0 * alpha * 0.7
        img += self.noise * self.rng.standard_normal(self.shape, dtype=np.float32)
        return quantise(img, np.uint8)

    def _draw_uav(self, mask: np.ndarray, u: float, v: float, size: float, t: int) -> None:
        sh = 4  # sub-pixel drawing precision for cv2 (coordinates x 16)
        c = (int(round(u * 16)), int(round(v * 16)))
        body = max(1, int(round(size * 0.22 * 16)))
        cv2.ellipse(mask, c, (body, int(body * 0.7)), 0, 0, 360, 255, -1, cv2.LINE_AA, sh)
        arm = size * 0.5
        for k in range(4):
            a = np.pi / 4 + k * np.pi / 2
            tip = (u + arm * np.cos(a), v + arm * np.sin(a))
            tip_px = (int(round(tip[0] * 16)), int(round(tip[1] * 16)))
            cv2.line(mask, c, tip_px, 255, max(1, int(size / 14)), cv2.LINE_AA, sh)
            # Propeller disc: blurred, visible only on some frames (spinning blades).
            if self.rng.random() < 0.6:
                r = max(1, int(round(size * 0.18 * 16)))
                cv2.circle(mask, tip_px, r, 200, -1, cv2.LINE_AA, sh)


def _bounce(p: np.ndarray, lo: np.ndarray | float, hi: np.ndarray | float) -> np.ndarray:
    """Reflect positions into [lo, hi] (motion bouncing off the edges)."""
    span = np.maximum(np.asarray(hi) - np.asarray(lo), 1e-9)
    q = np.mod(p - lo, 2 * span)
    return lo + np.where(q > span, 2 * span - q, q)
