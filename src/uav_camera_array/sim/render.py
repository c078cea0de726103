"""Image synthesis for simulated cameras, through the real camera models.

A frame is a precomputed background (sensor noise for NIR; sky, drifting clouds
and noise for visible light) with small windows rendered on top where there is
something to see, so a frame costs little more than a copy however large it is.

Spots are sub-pixel correct: the Gaussian PSF is integrated over each pixel's
area (pixel ``x`` covers ``[x - 0.5, x + 0.5]``, OpenCV convention), using
differences of the normal CDF, so the expected intensity centroid of a spot is
the projected point (to within exp(-2 pi^2 sigma^2) px, 3e-6 px at sigma 0.8 px: the
residual of pixel sampling). Positions come from :meth:`Camera.project`, so
fisheye and distorted lenses place targets where a real lens would.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.special import ndtr

from .scenario import CameraSpec, Glint, SceneSpec, UavSpec

# Noise is drawn once into a few tiles a little larger than the image; each frame
# takes a randomly offset crop, which looks fresh to a detector at a copy's cost.
_BANK_SIZE = 4
_BANK_PAD = 64


def pixel_weights(center: float, sigma: float, lo: int, hi: int) -> np.ndarray:
    """Fraction of a 1-D Gaussian (``center``, ``sigma`` px) falling on pixels ``lo..hi-1``.

    Pixel ``x`` spans ``[x - 0.5, x + 0.5]``; the weights are CDF differences.
    """
    edges = (np.arange(lo, hi + 1, dtype=np.float64) - 0.5 - center) / sigma
    return np.diff(ndtr(edges))


def spot_window(
    u: float, v: float, sigma: float, width: int, height: int, radius: float = 4.0
) -> tuple[int, int, np.ndarray] | None:
    """The pixel-integrated unit-flux Gaussian around ``(u, v)``, cut to the image.

    Returns ``(x0, y0, patch)`` with ``patch[i, j]`` the fraction of the flux on pixel
    ``(x0 + j, y0 + i)``, or ``None`` if the window lies outside the image. The window
    extends ``radius`` sigmas (at least 2 px) each side.
    """
    half = max(2, int(np.ceil(radius * sigma)))
    x0, x1 = int(np.floor(u)) - half, int(np.floor(u)) + half + 2
    y0, y1 = int(np.floor(v)) - half, int(np.floor(v)) + half + 2
    x0, y0 = max(x0, 0), max(y0, 0)
    x1, y1 = min(x1, width), min(y1, height)
    if x0 >= x1 or y0 >= y1:
        return None
    return x0, y0, np.outer(pixel_weights(v, sigma, y0, y1), pixel_weights(u, sigma, x0, x1))


def disc_window(
    u: float, v: float, radius_px: float, blur: float, width: int, height: int
) -> tuple[int, int, np.ndarray] | None:
    """Coverage (0..1) of a blurred disc of ``radius_px`` around ``(u, v)``, cut to the image.

    Discs smaller than the blur become a Gaussian carrying the disc's area (so a
    distant silhouette fades instead of vanishing); larger ones have an erf edge.
    """
    if radius_px < blur:
        win = spot_window(u, v, blur, width, height)
        if win is None:
            return None
        x0, y0, patch = win
        return x0, y0, np.minimum(patch * (np.pi * radius_px**2), 1.0)
    half = int(np.ceil(radius_px + 4 * blur)) + 1
    x0, x1 = max(int(np.floor(u)) - half, 0), min(int(np.floor(u)) + half + 2, width)
    y0, y1 = max(int(np.floor(v)) - half, 0), min(int(np.floor(v)) + half + 2, height)
    if x0 >= x1 or y0 >= y1:
        return None
    yy, xx = np.mgrid[y0:y1, x0:x1]
    d = np.hypot(xx - u, yy - v)
    return x0, y0, ndtr((radius_px - d) / blur)


def _periodic_texture(shape: tuple[int, int], scale: float, rng: np.random.Generator) -> np.ndarray:
    """Smooth, tileable noise (zero mean, unit std) with features ``scale`` px large."""
    white = rng.standard_normal(shape)
    fy = np.fft.fftfreq(shape[0])[:, None]
    fx = np.fft.rfftfreq(shape[1])[None, :]
    # Gaussian low-pass with a 1/f tail for ragged cloud edges
    spectrum = np.exp(-0.5 * (fx**2 + fy**2) * (2 * np.pi * scale / 4) ** 2) + 0.05 / (
        1 + (np.hypot(fx, fy) * scale) ** 2
    )
    tex = np.fft.irfft2(np.fft.rfft2(white) * spectrum, s=shape)
    return (tex - tex.mean()) / (tex.std() + 1e-12)


class CameraRenderer:
    """Renders the frames of one simulated camera.

    ``rng`` drives everything random about this camera (noise, flicker), so a
    scenario seed reproduces the images exactly.
    """

    def __init__(self, spec: CameraSpec, scene: SceneSpec, rng: np.random.Generator) -> None:
        self.spec = spec
        self.scene = scene
        self.camera = spec.camera
        self.rng = rng
        intr = spec.intrinsics
        self.width, self.height = intr.width, intr.height
        self.dtype = np.uint8 if scene.bits == 8 else np.uint16
        self.saturation = float(scene.saturation)
        shape = (_BANK_SIZE, self.height + _BANK_PAD, self.width + _BANK_PAD)
        if scene.mode == "nir":
            # Dark background: black level plus read noise and the shot noise of the
            # (dim) background, quantised once.
            sigma = np.sqrt(scene.read_noise**2 + scene.gain * scene.background)
            noise = scene.background + sigma * rng.standard_normal(shape, dtype=np.float32)
            self._bank = np.clip(np.rint(noise), 0, self.saturation).astype(self.dtype)
            self._sky = None
        else:
            self._sky = self._sky_image()
            self._sigma = np.sqrt(scene.read_noise**2 + scene.gain * self._sky).astype(np.float32)
            self._bank = rng.standard_normal(shape, dtype=np.float32)
            # one image-sized periodic tile, stored 2x2 so any offset crops without wrapping
            tex_shape = (max(256, self.height), max(256, self.width))
            tex = _periodic_texture(tex_shape, scene.cloud_scale, rng)
            # cover fraction -> threshold on the unit-variance texture; soft edges
            thresh = (
                float(np.quantile(tex, 1.0 - scene.cloud_cover))
                if scene.cloud_cover > 0
                else np.inf
            )
            clouds = np.clip((tex - thresh) / 0.6, 0.0, 1.0) * scene.cloud_contrast
            self._clouds = np.tile(clouds.astype(np.float32), (2, 2))
            self._tex_shape = tex_shape
            self._sky_mask = self._sky_valid.astype(np.float32)
        # dark frames and an unusable sky outside the lens: plain sensor noise
        dark_sigma = scene.read_noise
        self._dark = np.clip(
            np.rint(
                dark_sigma * rng.standard_normal((self.height + _BANK_PAD, self.width + _BANK_PAD))
            ),
            0,
            None,
        ).astype(self.dtype)

    # ------------------------------------------------------------------ background

    def _sky_image(self) -> np.ndarray:
        """Sky brightness per pixel from the elevation of the pixel's ray (world frame)."""
        scene = self.scene
        vv, uu = np.mgrid[0 : self.height, 0 : self.width]
        uv = np.column_stack([uu.ravel(), vv.ravel()]).astype(np.float64)
        rays = self.camera.bearings(uv) @ self.camera.pose.rotation.T
        up = rays[:, 2].reshape(self.height, self.width)
        valid = np.isfinite(up)
        up = np.where(valid, up, -1.0)
        elev = np.clip(up, 0.0, 1.0)
        # brighter towards the horizon (forward scattering of the low sky), Rayleigh-ish
        sky = scene.sky_zenith + (scene.sky_horizon - scene.sky_zenith) * (1.0 - elev) ** 3
        # below the horizon the ground (dark), with a soft horizon line
        ground_w = np.clip(-up / 0.02, 0.0, 1.0)
        img = sky * (1 - ground_w) + scene.ground * ground_w
        self._sky_valid = valid & (up > -0.02)
        img = np.where(valid, img, 0.0)
        return img.astype(np.float32)

    def _crop(self, arr: np.ndarray) -> np.ndarray:
        oy, ox = self.rng.integers(0, _BANK_PAD, size=2)
        return arr[oy : oy + self.height, ox : ox + self.width]

    def background(self, t: float) -> np.ndarray:
        """A fresh background frame at scenario time ``t`` (no targets)."""
        if self._sky is None:
            return self._crop(self._bank[self.rng.integers(_BANK_SIZE)]).copy()
        dx, dy = self.scene.cloud_drift
        th, tw = self._tex_shape
        # the texture window moves against the drift so the clouds move with it
        oy, ox = int(np.floor(-dy * t)) % th, int(np.floor(-dx * t)) % tw
        clouds = self._clouds[oy : oy + self.height, ox : ox + self.width]
        noise = self._crop(self._bank[self.rng.integers(_BANK_SIZE)])
        img = self._sky + clouds * self._sky_mask + noise * self._sigma
        return np.clip(np.rint(img), 0, self.saturation).astype(self.dtype)

    def dark_frame(self) -> np.ndarray:
        """What a covered lens delivers: read noise around zero."""
        return self._crop(self._dark).copy()

    # ------------------------------------------------------------------ frames

    def render(
        self,
        t: float,
        positions: np.ndarray,
        active: np.ndarray,
        uavs: Sequence[UavSpec],
        dark: bool = False,
    ) -> tuple[np.ndarray, np.ndarray]:
        """The image at scenario time ``t`` with the UAVs at ``positions`` (U, 3).

        Returns ``(image (H, W), uv (U, 2))``: the image and each UAV's true pixel
        position (NaN where it is not in view or not ``active``).
        """
        uv = np.full((len(uavs), 2), np.nan)
        if dark:
            return self.dark_frame(), uv
        img = self.background(t)
        if len(uavs):
            proj = self.camera.project(np.asarray(positions, dtype=np.float64).reshape(-1, 3))
            rng_m = np.linalg.norm(positions - self.camera.center, axis=1)
            seen = (
                active & np.all(np.isfinite(proj), axis=1) & self.camera.in_image(proj, margin=-3.0)
            )
            uv[seen] = proj[seen]
            for i in np.flatnonzero(seen):  # a handful of UAVs per frame
                self._draw_uav(img, proj[i], float(rng_m[i]), uavs[i])
        for glint in self.scene.glints:
            self._draw_glint(img, glint, t)
        return img, uv

    def _draw_uav(self, img: np.ndarray, uv: np.ndarray, rng_m: float, uav: UavSpec) -> None:
        scene = self.scene
        if scene.mode == "nir":
            # inverse-square fall-off of the lamp, plus atmospheric extinction
            ratio = scene.reference_range / max(rng_m, 1e-3)
            flux = uav.lamp * ratio**2 * np.exp(-scene.extinction * (rng_m - scene.reference_range))
            self._add_spot(img, uv[0], uv[1], scene.psf_sigma, flux)
        else:
            radius = 0.5 * uav.size * self.camera.focal_px / max(rng_m, 1e-3)
            win = disc_window(uv[0], uv[1], radius, scene.psf_sigma, self.width, self.height)
            if win is None:
                return
            x0, y0, cover = win
            h, w = cover.shape
            region = img[y0 : y0 + h, x0 : x0 + w].astype(np.float32)
            region *= 1.0 - scene.uav_contrast * cover
            img[y0 : y0 + h, x0 : x0 + w] = np.clip(np.rint(region), 0, self.saturation).astype(
                self.dtype
            )

    def _draw_glint(self, img: np.ndarray, glint: Glint, t: float) -> None:
        if glint.camera is not None and glint.camera != self.spec.name:
            return
        if not glint.start <= t <= glint.end:
            return
        dt = t - glint.start
        flux = glint.flux * max(0.0, 1.0 + glint.flicker * float(self.rng.standard_normal()))
        if glint.position is not None:
            vel = np.asarray(glint.velocity, dtype=np.float64)
            X = np.asarray(glint.position) + (vel * dt if vel.size == 3 else 0.0)
            uv = self.camera.project(X[None, :])[0]
            if not np.all(np.isfinite(uv)):
                return
            rng_m = float(np.linalg.norm(X - self.camera.center))
            flux *= (self.scene.reference_range / max(rng_m, 1e-3)) ** 2
            u, v = float(uv[0]), float(uv[1])
        else:
            assert glint.uv is not None
            u = glint.uv[0] + glint.velocity[0] * dt
            v = glint.uv[1] + glint.velocity[1] * dt
        self._add_spot(img, u, v, glint.sigma, flux)

    def _add_spot(self, img: np.ndarray, u: float, v: float, sigma: float, flux: float) -> None:
        if flux <= 0:
            return
        # Far enough out that the tail falls below half a DN: a bright (close) lamp
        # blooms into a wide saturated disc instead of a clipped square.
        peak = flux / (2.0 * np.pi * sigma**2)
        radius = min(max(4.0, float(np.sqrt(2.0 * np.log(max(2.0 * peak, 1.0))))), 60.0)
        win = spot_window(u, v, sigma, self.width, self.height, radius=radius)
        if win is None:
            return
        x0, y0, patch = win
        h, w = patch.shape
        signal = flux * patch
        # shot noise of the signal (Gaussian approximation of Poisson); the read noise
        # is already in the background underneath
        noisy = signal + np.sqrt(self.scene.gain * signal) * self.rng.standard_normal(signal.shape)
        region = img[y0 : y0 + h, x0 : x0 + w].astype(np.float64) + noisy
        img[y0 : y0 + h, x0 : x0 + w] = np.clip(np.rint(region), 0, self.saturation).astype(
            self.dtype
        )
