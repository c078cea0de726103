"""ViBe background subtraction for unmarked UAVs against the sky (fisheye anti-UAV paper, 3.2, 4.2).

ViBe as published by Barnich and Van Droogenbroeck (IEEE TIP 2011): each pixel
keeps N samples of past values; a pixel is background when at least #min
samples lie within radius R of its value. The model starts from one frame
(each sample a random neighbour's value) and is updated conservatively: a
background pixel, with probability 1/phi, replaces one of its own samples chosen
at random and, independently with probability 1/phi, one random sample of a
random 8-neighbour (spatial propagation, which absorbs ghosts and slow drift).

Vectorised: classification compares whole sample planes with the frame, and
only the first #min of them everywhere (the rest only where a pixel is still
undecided, the published early stop); the update is two masked plane copies
whose random choices come from a table drawn once and a handful of draws per
frame from a seeded ``numpy.random.Generator``, so runs repeat exactly.

After ViBe, as in the paper's 4.2, a morphological closing and a regional
merge join the pieces spinning propellers split a UAV into: foreground pixels
closer than ``merge_distance`` form one target (the same clustering as the
paper's eq. 2, shared with the spot detector); the detection is the centroid
of the target's foreground pixels.

A sudden global illumination change (a cloud over the sun) would turn the
whole frame into foreground. It is detected by the jump of the frame's median
level and answered by scaling the model by the brightness ratio; if most of the
frame is still foreground afterwards the model is re-initialised from the
frame.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import param
from ..types import Detections
from .frames import FrameSanitizer
from .spot import cluster_points

log = logging.getLogger(__name__)

# Undecided pixels after the first #min samples beyond this share of the frame
# are compared densely (gathering samples by index costs more per pixel).
_SPARSE_FRACTION = 1 / 32
# The update table exceeds the frame by this many rows and columns: its
# (pad + 1)^2 offsets are the distinct update patterns.
_TABLE_PAD = 64
# Regions up to this many pixels (the ghosts healed in _ghosts) draw each pick
# directly: the table's fixed size and 8 masked copies per sample would cost
# more than the region (a 20x20 crop: ~0.36 ms against ~0.07 ms; even at ~35x35).
_DIRECT_INIT_PIXELS = 32 * 32
_NEIGHBOURS = np.array([(-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1)])


@dataclass(frozen=True)
class VibeParams:
    """Settings of :class:`VibeDetector` (ROS parameters ``vibe.*`` of node ``detector``)."""

    samples: int = param(20, "N: background samples kept per pixel", min=2, max=64)
    radius: int = param(
        20, "R: a sample matches when within this many grey levels of the pixel", min=1, max=255
    )
    min_matches: int = param(2, "#min: matching samples that make a pixel background", min=1)
    subsampling: int = param(
        16, "phi: a background pixel updates its model with probability 1/phi", min=1
    )
    seed: int = param(0, "seed of the random generator (runs repeat exactly)", min=0)
    close_size: int = param(
        3,
        "morphological closing kernel (px, elliptic) joining propeller pieces; 0 or 1 = off",
        min=0,
        max=31,
    )
    open_size: int = param(
        0, "morphological opening kernel (px) removing speckle; 0 or 1 = off", min=0, max=31
    )
    merge_distance: float = param(
        8.0,
        "regional merging: foreground pixels closer than this are one target, px",
        min=1.0,
        max=200.0,
    )
    min_area: int = param(6, "fewest foreground pixels of a target after merging", min=1)
    min_piece_area: int = param(
        4,
        "a target must contain an 8-connected piece of at least this many pixels (rejects scattered pixels)",
        min=1,
    )
    max_area: int = param(
        50000, "most foreground pixels of a target (larger: cloud, not a UAV)", min=1
    )
    max_blobs: int = param(64, "report at most this many targets per frame (the largest)", min=1)
    ghost_contrast: float = param(
        10.0,
        "grey levels within which a surrounding pixel looks like a foreground piece; 0 = no ghost test",
        min=0.0,
    )
    ghost_fraction: float = param(
        0.5,
        "a piece that this fraction of its surroundings looks like is a ghost (the model still holds "
        "what left the spot, e.g. a UAV in the first frame) or a drifting cloud edge: it is dropped "
        "and the model there re-initialised from the frame",
        min=0.0,
        max=1.0,
    )
    polarity: str = param(
        "dark",
        "which foreground counts: dark (darker than the background model: UAV silhouettes against "
        "the sky; also drops ghosts, which are brighter), bright, or both",
        choices=("dark", "bright", "both"),
    )
    ghost_margin: int = param(
        4, "width of the surroundings ring for the ghost test, px", min=1, max=64
    )
    illumination_ratio: float = param(
        0.12,
        "a jump of the frame's median brightness by more than this fraction is a global "
        "illumination change: the model is rescaled by the brightness ratio",
        min=0.0,
    )
    reinit_fraction: float = param(
        0.3,
        "if more than this fraction of the frame is foreground, the model is re-initialised",
        min=0.0,
        max=1.0,
    )

    def __post_init__(self) -> None:
        if self.min_matches > self.samples:
            raise ValueError(f"min_matches {self.min_matches} exceeds samples {self.samples}")
        if self.min_area > self.max_area:
            raise ValueError(f"min_area {self.min_area} exceeds max_area {self.max_area}")


class VibeDetector:
    """ViBe + morphology + regional merging on mono8 frames. One per camera (it is stateful).

    mono16 frames are reduced to their top 8 bits (ViBe's radius is in 8-bit grey
    levels).
    """

    def __init__(self, params: VibeParams | None = None, name: str = "vibe") -> None:
        self.params = params or VibeParams()
        self.frames = FrameSanitizer(name)
        self.rng = np.random.default_rng(self.params.seed)
        self.model: np.ndarray | None = None  # (N, H, W) uint8
        self.level: float | None = None
        self.reinitialisations = 0
        self.adaptations = 0
        self.last_foreground: np.ndarray | None = None
        self._table: np.ndarray | None = None  # update choices (0/255), see _update
        self._kernels = {
            "close": _ellipse(self.params.close_size),
            "open": _ellipse(self.params.open_size),
        }

    def reset(self) -> None:
        """Forget the background model (the next frame initialises it) and the stream."""
        self.frames.reset()
        self.model = None
        self.level = None
        self.rng = np.random.default_rng(self.params.seed)
        self._table = None

    # ------------------------------------------------------------------ public

    def detect(self, image: np.ndarray, predicted_uv: np.ndarray | None = None) -> Detections:
        """Moving targets in one frame (``predicted_uv`` is not used: ViBe sees the whole frame).

        The first frame (and the first after a resolution change or a
        re-initialisation) builds the model and yields no detections.

        Raises:
            DetectionError: the frame is unusable (see :class:`FrameSanitizer`).
        """
        img, changed = self.frames(image)
        if img.dtype == np.uint16:
            img = (img >> 8).astype(np.uint8)
        level = float(np.median(img[::16, ::16]))
        if self.model is None or changed:
            self.initialise(img)
            self.level = level
            return Detections.empty()
        p = self.params
        prev = self.level if self.level is not None else level
        if prev > 0 and abs(level / prev - 1.0) > p.illumination_ratio:
            self._rescale(level / prev)
        self.level = level
        fg = self._classify_and_update(img)
        if p.reinit_fraction < 1.0 and cv2.countNonZero(fg) > p.reinit_fraction * fg.size:
            log.warning(
                "%s: %.0f%% of the frame is foreground (illumination change?); background model re-initialised",
                self.frames.name,
                100.0 * cv2.countNonZero(fg) / fg.size,
            )
            self.reinitialisations += 1
            self.initialise(img)
            return Detections.empty()
        return self._blobs(img, fg)

    def initialise(self, img: np.ndarray) -> None:
        """One-frame initialisation: each sample is the value of a random 3x3 neighbour."""
        self.model = _init_samples(img, self.params.samples, self.rng)
        h, w = img.shape
        if self._table is None or self._table.shape != (h + _TABLE_PAD, w + _TABLE_PAD):
            # Each entry updates with probability exactly 1/phi.
            chosen = (
                self.rng.random((h + _TABLE_PAD, w + _TABLE_PAD)) < 1.0 / self.params.subsampling
            )
            self._table = chosen.astype(np.uint8) * np.uint8(255)

    # ------------------------------------------------------------------ ViBe

    def _classify_and_update(self, img: np.ndarray) -> np.ndarray:
        """ViBe's classification and conservative update; returns the foreground mask (0/255).

        Classification (Barnich 2011, 3.1): a pixel is background when at least
        #min of its N samples lie within R. The whole frame is classified
        against the model as it was before this frame's update, then updated.
        """
        fg = self._classify(img)
        self._update(img, fg)
        return fg

    def _classify(self, img: np.ndarray) -> np.ndarray:
        """Foreground mask (0/255): fewer than #min of the pixel's N samples within R.

        Barnich 2011 stop comparing a pixel's samples as soon as #min match. The
        vectorised analogue: the first #min sample planes are compared over the
        whole frame, which settles every pixel whose first #min samples all
        match (on sky, all but a fraction of a percent); only the undecided
        pixels are compared with the remaining samples, gathered by index. The
        mask is exactly that of comparing all N samples everywhere. When many
        pixels stay undecided (a large change of the scene) the remaining
        planes are compared densely instead, which is cheaper beyond a few
        percent of the frame.
        """
        assert self.model is not None
        p = self.params
        m, r = p.min_matches, p.radius
        # |frame - sample| < R  <=>  sample in [frame - (R-1), frame + (R-1)]
        # (saturated at 0 and 255, which samples cannot pass): one inRange per
        # sample. inRange writes 255 for a match, and 255 subtracted modulo 256
        # adds one to the count.
        lo = cv2.subtract(img, r - 1)
        hi = cv2.add(img, r - 1)
        count = np.zeros(img.shape, np.uint8)
        hit = np.empty_like(count)
        for sample in self.model[:m]:
            cv2.inRange(sample, lo, hi, dst=hit)
            np.subtract(count, hit, out=count)
        fg = cv2.compare(count, m, cv2.CMP_LT)  # undecided so far
        undecided = cv2.countNonZero(fg)
        if undecided == 0 or m == p.samples:
            return fg
        if undecided > fg.size * _SPARSE_FRACTION:
            for sample in self.model[m:]:
                cv2.inRange(sample, lo, hi, dst=hit)
                np.subtract(count, hit, out=count)
            return cv2.compare(count, m, cv2.CMP_LT, dst=fg)
        xy = cv2.findNonZero(fg).reshape(-1, 2)
        x, y = xy[:, 0], xy[:, 1]
        diff = self.model[m:, y, x].astype(np.int16) - img[y, x].astype(np.int16)
        total = count[y, x] + np.count_nonzero(np.abs(diff) < r, axis=0)
        settled = total >= m
        fg[y[settled], x[settled]] = 0
        return fg

    def _update(self, img: np.ndarray, fg: np.ndarray) -> None:
        """Random conservative update with spatial propagation (Barnich 2011, 3.4).

        Each background pixel, with probability 1/phi, writes its value into a
        random sample of its own model and, independently with probability
        1/phi, into a random sample of a random 8-neighbour's model.

        As in the authors' implementation, the random choice of updating pixels
        comes from a table drawn once (``_table``) and read at a random offset
        each frame: a 2-D shift of an i.i.d. Bernoulli(1/phi) field, so each
        pixel updates with probability 1/phi, independently of its neighbours
        and (over the table's thousands of offsets) of its past. The sample
        index and the neighbour direction are drawn once per frame for all
        pixels: for each pixel that is the same uniform choice, independent
        from frame to frame, that ViBe makes, and it turns the update into two
        masked copies of whole planes. All per-frame draws (two offsets, two
        sample indices, one direction) come from the seeded generator, in a
        fixed order on the calling thread (no worker threads: classification
        and update together are a few whole-plane calls), so a run repeats
        exactly.
        """
        assert self.model is not None and self._table is not None
        n, h, w = self.model.shape
        th, tw = self._table.shape
        k_own, k_prop, d, oy_own, oy_prop = self.rng.integers(
            [0, 0, 0, 0, 0], [n, n, 8, th - h + 1, th - h + 1]
        )
        ox_own, ox_prop = self.rng.integers(0, tw - w + 1, 2)
        # Updating and background: the table's 255 minus the foreground's 255, saturated.
        own = cv2.subtract(self._table[oy_own : oy_own + h, ox_own : ox_own + w], fg)
        cv2.copyTo(img, own, dst=self.model[k_own])
        src = cv2.subtract(self._table[oy_prop : oy_prop + h, ox_prop : ox_prop + w], fg)
        dy, dx = (int(v) for v in _NEIGHBOURS[d])
        # Pixel (y, x) writes into its neighbour (y + dy, x + dx); border pixels
        # whose neighbour lies outside the frame do not propagate.
        ys = slice(max(-dy, 0), h - max(dy, 0))
        xs = slice(max(-dx, 0), w - max(dx, 0))
        yd = slice(max(dy, 0), h - max(-dy, 0))
        xd = slice(max(dx, 0), w - max(-dx, 0))
        cv2.copyTo(img[ys, xs], src[ys, xs], dst=self.model[k_prop][yd, xd])

    def _rescale(self, gain: float) -> None:
        """Scale every sample by the brightness ratio of a sudden global illumination change."""
        assert self.model is not None
        n, h, w = self.model.shape
        flat = self.model.reshape(n * h, w)
        cv2.convertScaleAbs(flat, dst=flat, alpha=gain)
        self.adaptations += 1
        log.info(
            "%s: global illumination changed by x%.2f; background model rescaled",
            self.frames.name,
            gain,
        )

    # ------------------------------------------------------------------ blobs

    def _blobs(self, img: np.ndarray, fg: np.ndarray) -> Detections:
        """Morphology, regional merging and centroids of the foreground."""
        p = self.params
        nz = cv2.findNonZero(fg)
        if nz is None:
            self.last_foreground = fg
            return Detections.empty()
        # Morphology only where there is foreground (its bounding box and a margin).
        h, w = fg.shape
        bx, by, bw, bh = cv2.boundingRect(nz)
        m = max(p.close_size, p.open_size) + 1
        x0, y0 = max(bx - m, 0), max(by - m, 0)
        x1, y1 = min(bx + bw + m, w), min(by + bh + m, h)
        mask = np.zeros_like(fg)
        crop = fg[y0:y1, x0:x1]
        if self._kernels["open"] is not None:
            crop = cv2.morphologyEx(crop, cv2.MORPH_OPEN, self._kernels["open"])
        if self._kernels["close"] is not None:
            crop = cv2.morphologyEx(crop, cv2.MORPH_CLOSE, self._kernels["close"])
        mask[y0:y1, x0:x1] = crop
        self.last_foreground = mask
        nz = cv2.findNonZero(crop)
        if nz is None:
            return Detections.empty()
        nz = nz + np.array([x0, y0], dtype=nz.dtype)
        xy = nz.reshape(-1, 2)
        x, y = xy[:, 0].astype(np.int64), xy[:, 1].astype(np.int64)
        piece = cluster_points(x, y, 1.5)  # 8-connected pieces
        if p.ghost_contrast > 0:
            # Ghost test per piece, before merging: a ghost is usually a
            # crescent touching the target that left it.
            ghost = self._ghosts(img, mask, x, y, piece)
            if ghost.any():
                real = ~ghost[piece]
                x, y, piece = x[real], y[real], piece[real]
                if x.size == 0:
                    return Detections.empty()
        assert self.model is not None
        # Signed difference from the background (the median of the pixel's
        # samples): the polarity test and the intensity.
        signed = img[y, x].astype(np.float64) - np.median(self.model[:, y, x], axis=0)
        if p.polarity != "both":
            keep = signed < 0 if p.polarity == "dark" else signed > 0
            x, y, piece, signed = x[keep], y[keep], piece[keep], signed[keep]
            if x.size == 0:
                return Detections.empty()
        piece_area = np.bincount(piece)[piece]
        label = cluster_points(x, y, p.merge_distance)
        area = np.bincount(label)
        # A target needs one solid piece: scattered single pixels (a slowly
        # drifting cloud outpacing the model's update) merge but do not count.
        largest = np.zeros(area.size, np.int64)
        np.maximum.at(largest, label, piece_area)
        ok = (area >= p.min_area) & (area <= p.max_area) & (largest >= p.min_piece_area)
        if not ok.any():
            return Detections.empty()
        keep = ok[label]
        x, y, label, signed = x[keep], y[keep], label[keep], signed[keep]
        n = np.maximum(area, 1).astype(np.float64)
        u = np.bincount(label, x, minlength=area.size) / n
        v = np.bincount(label, y, minlength=area.size) / n
        # Intensity: mean |frame - background| over the target.
        inten = np.bincount(label, np.abs(signed), minlength=area.size) / n
        idx = np.flatnonzero(ok)
        if idx.size > p.max_blobs:
            idx = idx[np.argsort(-area[idx], kind="stable")[: p.max_blobs]]
        return Detections(
            np.column_stack([u[idx], v[idx]]), area[idx].astype(np.float64), inten[idx]
        )

    def _ghosts(
        self, img: np.ndarray, mask: np.ndarray, x: np.ndarray, y: np.ndarray, piece: np.ndarray
    ) -> np.ndarray:
        """Per foreground piece: does it look like its surroundings in the current frame (a ghost)?

        A real target differs from all the sky around it; a ghost (the model
        still holding an object that has left, e.g. a UAV in the first frame) is
        like its surroundings, and a drifting cloud edge is like the cloud it
        extends: at least ``ghost_fraction`` of the surrounding pixels lie within
        ``ghost_contrast`` grey levels of the piece's mean. Ghost regions are healed at once: the
        model is re-initialised there from the current frame instead of waiting
        for ViBe's slow propagation. One loop over the frame's larger pieces (a
        handful), each on its bounding box; pieces under 3 px are left alone.
        """
        assert self.model is not None
        p = self.params
        h, w = img.shape
        k = int(piece.max()) + 1
        area = np.bincount(piece, minlength=k)
        x0 = np.full(k, w)
        y0 = np.full(k, h)
        x1 = np.full(k, -1)
        y1 = np.full(k, -1)
        np.minimum.at(x0, piece, x)
        np.minimum.at(y0, piece, y)
        np.maximum.at(x1, piece, x)
        np.maximum.at(y1, piece, y)
        m = p.ghost_margin
        ghost = np.zeros(k, bool)
        candidates = np.flatnonzero(area >= 3)
        candidates = candidates[np.argsort(-area[candidates], kind="stable")[: 4 * p.max_blobs]]
        for j in candidates:
            ya, yb = max(y0[j] - m, 0), min(y1[j] + m + 1, h)
            xa, xb = max(x0[j] - m, 0), min(x1[j] + m + 1, w)
            crop = img[ya:yb, xa:xb]
            fg = mask[ya:yb, xa:xb] > 0
            if fg.all():
                continue
            inside = float(crop[fg].mean())
            ring = crop[~fg].astype(np.float32)
            like = np.count_nonzero(np.abs(ring - inside) < p.ghost_contrast) / ring.size
            if like >= p.ghost_fraction or abs(inside - float(np.median(ring))) < p.ghost_contrast:
                ghost[j] = True
                self.model[:, ya:yb, xa:xb] = _init_samples(crop, p.samples, self.rng)
        return ghost


def _init_samples(img: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, H, W) samples, each pixel's drawn from its 3x3 neighbourhood (Barnich 2011, 3.2).

    The neighbour choices come from one table of uniform picks (0..8) larger
    than the image, read at a distinct random offset for each sample: a pixel's
    N picks are N different entries of an i.i.d. table, hence independent and
    uniform, for one table's draws instead of N images' worth; each neighbour
    is then one masked copy per sample (1080p: 1.2 s -> tens of ms). Small
    regions draw one pick per sample and pixel and gather them at once.
    """
    h, w = img.shape
    padded = cv2.copyMakeBorder(img, 1, 1, 1, 1, cv2.BORDER_REFLECT_101)
    if h * w <= _DIRECT_INIT_PIXELS:
        # pick = 3 (dy + 1) + (dx + 1): row y + dy of the frame is row y + dy + 1 of
        # the padded one.
        dy, dx = np.divmod(rng.integers(0, 9, (n, h, w), dtype=np.uint8), np.uint8(3))
        return padded[np.arange(h)[:, None] + dy, np.arange(w) + dx]
    pick = rng.integers(0, 9, (h + _TABLE_PAD, w + _TABLE_PAD), dtype=np.uint8)
    oy, ox = np.divmod(rng.choice((_TABLE_PAD + 1) ** 2, n, replace=False), _TABLE_PAD + 1)
    shifts = [(dy, dx) for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    chosen = {s: cv2.compare(pick, s, cv2.CMP_EQ) for s in range(9) if s != 4}  # 4: the pixel
    model = np.empty((n, h, w), np.uint8)
    model[:] = img
    for k in range(n):
        for s, mask in chosen.items():
            dy, dx = shifts[s]
            cv2.copyTo(
                padded[1 + dy : 1 + dy + h, 1 + dx : 1 + dx + w],
                mask[oy[k] : oy[k] + h, ox[k] : ox[k] + w],
                dst=model[k],
            )
    return model


def _ellipse(size: int) -> np.ndarray | None:
    return cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)) if size > 1 else None
