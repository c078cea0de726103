"""IR marker spots: threshold, cluster, sub-pixel centre (Yang et al. 2016, NIR landing, 2.3).

A UAV carrying an 808/850 nm lamp, seen through a band-pass filter, is a small
bright spot on a dark, noisy frame. The detector:

1. estimates the background level per tile and the noise sigma from a sparse
   sample of the frame (a few thousand pixels: the frame itself is read once,
   by the next step);
2. lists the few foreground pixels above the threshold (fixed level, or
   adaptive: ``threshold_sigma`` sigma above the local background): the frame
   is read once, by a per-pixel maximum folding it to a quarter of its
   height, which is compared with the level and scanned word by word; the
   four frame pixels behind each hit are then tested themselves. With a
   background gradient (vignetting, sky glow) each pixel is compared with its
   own threshold: the fold's pixels with a bound per 64 px block, the
   candidates behind them exactly. Everything after that works on a sparse
   point set, never on the full frame again;
3. clusters foreground pixels closer than the clustering window J into one
   candidate (eq. 4) and drops isolated pixels (the effect a morphological
   opening has on a sparse foreground: hot pixels), clusters outside the area
   limits and too elongated ones (smear, lines);
4. refines each candidate to sub-pixel accuracy in a window of half-size T1
   around its brightest pixel, after subtracting the background measured on the
   window's border: ``centroid: gaussian`` (default) iterates an
   intensity-weighted centroid with a Gaussian weight matched to the spot's
   width, which reaches the Cramer-Rao bound of a Gaussian spot in white noise
   and is immune to a residual background offset; ``centroid: threshold`` is the
   paper's bilinear-interpolated, T0-thresholded centroid (eqs. 1-3);
   ``centroid: moment`` the binary-blob centroid, kept as the baseline;
5. accepts a candidate only if its peak stands ``peak_sigma`` sigma above the
   background, which sets the false-alarm rate on pure sensor noise.

ROI mode: given predicted pixel positions (the tracker's, reprojected), only
windows around them are searched, with a full-frame search every
``full_frame_interval`` frames and whenever a predicted target is not found.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from ..config import param
from ..types import Detections
from .frames import DetectionError, FrameSanitizer

log = logging.getLogger(__name__)

# MAD-to-sigma of a Gaussian, and the variance kept by a +-3.5 sigma clip of one.
_MAD_TO_SIGMA = 1.4826
_CLIP = 3.5
_CLIP_VAR_KEPT = 0.99389  # 1 - 2c phi(c) / (2 Phi(c) - 1) at c = 3.5


@dataclass(frozen=True)
class SpotParams:
    """Settings of :class:`SpotDetector` (ROS parameters ``spot.*`` of node ``detector``)."""

    threshold: float = param(
        0.0,
        "fixed foreground threshold, DN above zero; 0 = adaptive (local background + threshold_sigma * noise sigma)",
        min=0.0,
    )
    threshold_sigma: float = param(
        4.0,
        "adaptive threshold k: foreground pixels are k noise sigma above the local background",
        min=1.0,
    )
    peak_sigma: float = param(
        6.0,
        "a candidate's brightest pixel must be this many noise sigma above its background "
        "(6 gives < 0.01 false spots per 4-Mpx frame of pure Gaussian noise)",
        min=0.0,
    )
    background_tile: int = param(
        256, "side of the tiles the local background level is estimated on, px", min=16
    )
    background_step: int = param(
        32,
        "sampling step of the background / noise estimate, px (every step-th pixel of every step-th row)",
        min=1,
    )
    min_noise: float = param(
        0.5, "floor of the estimated noise sigma, DN (a noiseless synthetic frame)", min=0.0
    )
    cluster_window: float = param(
        3.0,
        "J of eq. 4: foreground pixels closer than this are one candidate, px",
        min=1.0,
        max=64.0,
    )
    min_area: int = param(
        2, "fewest foreground pixels in a candidate (1 keeps isolated hot pixels)", min=1
    )
    max_area: int = param(
        5000, "most foreground pixels in a candidate (larger: glint, sun), px", min=1
    )
    max_elongation: float = param(
        6.0,
        "largest ratio of the principal axes of a candidate's pixels (rejects smear and lines)",
        min=1.0,
    )
    centroid: str = param(
        "gaussian",
        "sub-pixel centre: gaussian (matched iterated weighted centroid), threshold (eqs. 1-3), moment (binary blob)",
        choices=("gaussian", "threshold", "moment"),
    )
    window: int = param(
        8, "T1 of eq. 3: half-size of the centroid window around the peak, px", min=1, max=32
    )
    centroid_threshold_sigma: float = param(
        2.0, "T0 of eq. 3 for centroid: threshold, in noise sigma above the background", min=0.0
    )
    upsample: int = param(
        4, "bilinear interpolation factor of eq. 1 for centroid: threshold", min=1, max=16
    )
    psf_sigma: float = param(
        0.0,
        "spot width sigma for the Gaussian weight, px; 0 = estimate it per spot",
        min=0.0,
        max=10.0,
    )
    max_spots: int = param(64, "report at most this many spots per frame (the brightest)", min=1)
    roi_radius: int = param(
        12, "ROI mode: half-size of the search square around a predicted position, px", min=1
    )
    full_frame_interval: int = param(
        30, "ROI mode: search the full frame every this many frames (new targets appear)", min=1
    )

    def __post_init__(self) -> None:
        if self.min_area > self.max_area:
            raise ValueError(f"min_area {self.min_area} exceeds max_area {self.max_area}")
        if self.background_step > self.background_tile:
            raise ValueError(
                f"background_step {self.background_step} exceeds background_tile {self.background_tile}"
            )


# The full-frame search folds the frame to 1 / 2^_FOLDS of its height (SpotDetector._above).
_FOLDS = 2
# Largest block side of the gradient path's per-block threshold bounds (SpotDetector._above_gradient).
_GRADIENT_BLOCK = 64

_AXIS_TABLES: dict[tuple, tuple[np.ndarray, ...]] = {}


def _axis_tables(
    shape: tuple[int, int], tile: int, f_max: np.ndarray, i_max: np.ndarray, grid_width: int
) -> tuple[np.ndarray, ...]:
    """Bilinear lookup tables of a background grid for a frame ``shape`` (cached).

    Per column: the flat grid index of the tile centre left of it and the
    weights (1 - w, w); then per row: the flat index offset of the tile centre
    above and its weights. Computed exactly as :meth:`Background.at_points`
    computes them per point, so the levels are bit-identical.
    """
    key = (shape, tile, grid_width, float(f_max[1, 0]))
    if key not in _AXIS_TABLES:
        if len(_AXIS_TABLES) > 16:  # a few streams' sizes; never grows without bound
            _AXIS_TABLES.clear()
        out: list[np.ndarray] = []
        for axis, stride in ((0, 1), (1, grid_width)):
            f = (np.arange(shape[1 - axis]) + 0.5) / tile + 0.5
            f = np.minimum(np.maximum(f, 0.0), f_max[axis, 0])
            i0 = np.minimum(f.astype(np.int64), i_max[axis, 0])
            wt = np.empty((f.size, 2))
            wt[:, 1] = f - i0
            wt[:, 0] = 1.0 - wt[:, 1]
            out += [i0 * stride, wt]
        _AXIS_TABLES[key] = tuple(out)
    return _AXIS_TABLES[key]


_GRID_CONSTANTS: dict[tuple, tuple[np.ndarray, ...]] = {}


def _grid_constants(shape: tuple[int, int], dtype: np.dtype) -> tuple[np.ndarray, ...]:
    """Per level-grid shape (ny, nx) and dtype (cached): the extrapolation matrices of Background's padding.

    Ey (ny + 2, ny) and Ex^T (nx, nx + 2), whose products pad a grid by one
    linearly extrapolated tile on every side; then at_points' constants for
    the padded grid: the largest fractional tile index (x, y), the largest
    left / upper tile index (x, y), and the flat offsets of a tile centre's
    four neighbours.
    """
    key = (shape, dtype)
    if key not in _GRID_CONSTANTS:
        if len(_GRID_CONSTANTS) > 16:  # a few streams' grids; never grows without bound
            _GRID_CONSTANTS.clear()
        mats = []
        for n in shape:
            e = np.zeros((n + 2, n), dtype)
            e[1:-1] = np.eye(n, dtype=dtype)
            if n > 1:
                e[0, :2] = e[-1, -1:-3:-1] = (2, -1)
            else:
                e[0, 0] = e[-1, 0] = 1
            mats.append(e)
        ny, nx = shape[0] + 2, shape[1] + 2
        _GRID_CONSTANTS[key] = (
            mats[0],
            np.ascontiguousarray(mats[1].T),
            np.array([[nx - 1.0], [ny - 1.0]]),
            np.array([[nx - 2], [ny - 2]]),
            np.array([0, 1, nx, nx + 1]),
        )
    return _GRID_CONSTANTS[key]


@dataclass(frozen=True)
class Background:
    """Local background level per tile (DN), tile side (px) and the frame's noise sigma (DN)."""

    level: np.ndarray  # (tiles_y, tiles_x) float
    tile: int
    sigma: float

    def __post_init__(self) -> None:
        lv = self.level
        ey, ex_t, *lookup = _grid_constants(lv.shape, lv.dtype)
        # The level grid with one tile of linear extrapolation on every side
        # (2 v[0] - v[1] before the first value, the same after the last; the
        # value itself on an axis of one tile): columns first, then whole rows,
        # so the corners come from the extrapolated columns. As two products
        # with 0 / 1 / 2 / -1 matrices, exact: each value is one product or
        # one difference of two exact doubles, rounded once, plus zeros.
        grid = ey @ (lv @ ex_t)
        object.__setattr__(self, "_grid", grid)
        # Constants of at_points (which runs on a handful of points per ROI frame,
        # where building them per call costs more than the interpolation).
        object.__setattr__(self, "_lookup", (grid.ravel(), *lookup))

    def _padded(self) -> np.ndarray:
        return self._grid  # type: ignore[attr-defined]

    def at(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Background level at pixel positions: bilinear between tile centres, linear beyond."""
        return self.at_points(np.stack([np.asarray(x), np.asarray(y)]))

    def at_points(self, xy: np.ndarray, shape: tuple[int, int] | None = None) -> np.ndarray:
        """:meth:`at` for positions ``xy`` (2, K): x row and y row.

        With ``shape`` (h, w), positions must be pixels of such a frame
        (0 <= x < w, 0 <= y < h): the interpolation weights then come from
        per-column and per-row tables, which depend only on the frame size, the
        tile and the grid's shape and so are built once per stream, not per
        background estimate (the same numbers, fewer calls on a handful of points).
        """
        flat, f_max, i_max, corners = self._lookup  # type: ignore[attr-defined]
        k = xy.shape[1]
        if shape is not None:
            col, wt_x, row, wt_y = _axis_tables(shape, self.tile, f_max, i_max, int(corners[2]))
            q = flat.take((col.take(xy[0]) + row.take(xy[1]))[:, None] + corners)
            wx, wy = wt_x.take(xy[0], axis=0), wt_y.take(xy[1], axis=0)
        else:
            # Both axes at once and the four tile centres around each point in one gather.
            f = np.minimum(np.maximum((xy + 0.5) / self.tile + 0.5, 0.0), f_max)
            i0 = np.minimum(f.astype(np.int64), i_max)
            wt = np.empty((2, k, 2))
            np.subtract(f, i0, out=wt[:, :, 1])
            np.subtract(1.0, wt[:, :, 1], out=wt[:, :, 0])
            q = flat.take((i0[1] * corners[2] + i0[0])[:, None] + corners)
            wx, wy = wt
        # The two interpolation steps, column by column: the sums over pairs
        # that a reduction over a trailing axis of 2 would make, without its
        # loop per pair (8x faster for a few thousand points, as fast for ten).
        wx0, wx1 = wx[:, 0], wx[:, 1]
        top = q[:, 0] * wx0
        top += q[:, 1] * wx1
        bottom = q[:, 2] * wx0
        bottom += q[:, 3] * wx1
        top *= wy[:, 0]
        bottom *= wy[:, 1]
        top += bottom
        return top

    def at_grid(self, xs: np.ndarray, ys: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """:meth:`at_points` of every pixel (x, y), x in ``xs``, y in ``ys``, of a frame ``shape``: (len(ys), len(xs)), bit-identical.

        The x step of the interpolation is done once per column and grid row,
        the y step once per point: the same products and sums as at_points',
        without a gather per point.
        """
        _, f_max, i_max, corners = self._lookup  # type: ignore[attr-defined]
        gw = int(corners[2])
        col, wt_x, row, wt_y = _axis_tables(shape, self.tile, f_max, i_max, gw)
        grid = self._padded()
        left = col.take(xs)
        wx = wt_x.take(xs, axis=0)
        along = grid.take(left, axis=1) * wx[:, 0]
        along += grid.take(left + 1, axis=1) * wx[:, 1]
        above = row.take(ys) // gw
        wy = wt_y.take(ys, axis=0)
        top = along.take(above, axis=0)
        top *= wy[:, :1]
        bottom = along.take(above + 1, axis=0)
        bottom *= wy[:, 1:]
        top += bottom
        return top

    def at_pixels(self, x: np.ndarray, y: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
        """:meth:`at_points` of integer pixels ``x``, ``y`` (K,) of a frame ``shape`` (h, w), bit-identical.

        The x step of the interpolation depends only on the column, so it is
        done once per background and frame size for every column of every grid
        row (a few rows of w values, each value stored beside the one a grid
        row below); a point then needs one gather of its two values and the y
        step instead of four gathers and both steps (the ROI path, a handful of
        points per frame, where each call costs more than its arithmetic).
        Positions must be pixels of the frame (0 <= x < w, 0 <= y < h).
        """
        rows = self.__dict__.get("_rows")
        if rows is None or rows[0] != shape:
            _, f_max, i_max, corners = self._lookup  # type: ignore[attr-defined]
            gw = int(corners[2])
            col, wt_x, row, wt_y = _axis_tables(shape, self.tile, f_max, i_max, gw)
            # The same products (in float64, as at_points' mixed-type ones are)
            # and sum as at_points' first step, per element.
            grid = self._padded().astype(np.float64)
            w_left, w_right = wt_x.T.copy()  # contiguous rows: faster products
            along_x = grid.take(col, axis=1)
            along_x *= w_left
            right = grid.take(col + 1, axis=1)
            right *= w_right
            along_x += right
            along_x = along_x.ravel()
            w = shape[1]
            pairs = np.stack([along_x[:-w], along_x[w:]], axis=1)
            rows = (shape, pairs, (row // gw) * w, wt_y)
            object.__setattr__(self, "_rows", rows)
        _, pairs, row_start, wt_y = rows
        q = pairs.take(row_start.take(y) + x, axis=0)  # (K, 2): above, below
        return np.add.reduce(q * wt_y.take(y, axis=0), axis=1)

    def threshold_map(self, shape: tuple[int, int], k: float) -> np.ndarray:
        """Per-pixel level + k sigma as :meth:`at` gives it, to float32 rounding (float32, ``shape``).

        One bilinear resize of the padded grid: within about 1e-6 of the value
        (relative) of :meth:`at` plus k sigma in float64, not bit-identical.
        """
        lv = self._padded()
        ny, nx = lv.shape
        full = cv2.resize(
            (lv + k * self.sigma).astype(np.float32),
            (nx * self.tile, ny * self.tile),
            interpolation=cv2.INTER_LINEAR,
        )
        t = self.tile
        return full[t : t + shape[0], t : t + shape[1]]


def estimate_background(
    image: np.ndarray, tile: int, step: int, min_noise: float = 0.0
) -> Background:
    """Robust per-tile background and global noise sigma from a sparse pixel sample.

    Every ``step``-th pixel of every ``step``-th row is sampled (for 2048x2048 and
    step 32: 4096 pixels), so the cost does not grow with the frame. The noise
    sigma comes from the differences of horizontally adjacent pixels (divided by
    sqrt 2), which a background gradient or vignetting does not inflate; the
    level of each tile is the interquartile mean of its samples, an unbiased,
    non-integer level even for mono8 data (the false-alarm rate depends on the
    distance from background to threshold in sigma) and robust to the few
    samples that fall on spots or glints. A frame under 4 steps on a side
    (128 px at the default 32, where a few samples would set the noise) is
    sampled at a quarter of its smaller side instead, down to every pixel.

    Raises:
        DetectionError: the image is narrower than 2 pixels (no horizontal pairs).
    """
    h, w = image.shape
    if w < 2:
        raise DetectionError(
            f"spot: background sample needs a frame 2 px wide or more, got {w}x{h}"
        )
    if min(h, w - 1) < 4 * step:
        step = max(1, min(h, w - 1) // 4)
    ts = max(1, tile // step)
    o = step // 2
    s1 = image[o::step, o + 1 :: step].astype(np.float32)
    s = image[o::step, o::step].astype(np.float32)
    d = (s1 - s[:, : s1.shape[1]]).ravel()
    # MAD start, then a clipped standard deviation. Integer data with little
    # noise can give a MAD of 0; the clip then starts from 0.5 DN.
    # The median as np.median computes it (mean of the two middle values), from a
    # sort: without np.median's copy and NaN checks, which cost more here (and a
    # SIMD sort of a few thousand float32 beats a two-point partition).
    a = np.abs(d)
    n_d = a.size
    mid = a.copy()
    mid.sort()
    mad = 0.5 * (float(mid[(n_d - 1) // 2]) + float(mid[n_d // 2]))
    sd = max(_MAD_TO_SIGMA * mad, 0.5 * math.sqrt(2.0))
    inside = d[a < _CLIP * sd]
    var = float(np.dot(inside, inside) / inside.size) if inside.size else 0.0
    sigma = max(math.sqrt(var / _CLIP_VAR_KEPT / 2.0), min_noise, 1e-6)
    sh, sw = s.shape
    ty, tx = -(-sh // ts), -(-sw // ts)
    if ty * ts != sh or tx * ts != sw:
        s = np.pad(s, ((0, ty * ts - sh), (0, tx * ts - sw)), mode="edge")
    blocks = s.reshape(ty, ts, tx, ts).transpose(0, 2, 1, 3).reshape(ty, tx, ts * ts)
    blocks.sort(axis=2)  # in place: s, a copy of the samples, is not read again
    n = blocks.shape[2]
    # Interquartile mean: robust to a few bright samples, unbiased and not
    # integer-valued for noise, and the centre value of a tile with a gradient.
    # (np.mean's own arithmetic: the sum in the samples' dtype, then one division.)
    level = np.add.reduce(blocks[:, :, n // 4 : n - n // 4], axis=2) / (n - 2 * (n // 4))
    return Background(level=level, tile=ts * step, sigma=float(sigma))


# Offsets of the (up to) three cells below a cell among the sorted cells (cluster_points).
_BELOW = np.arange(3)[:, None]


def cluster_points(
    x: np.ndarray, y: np.ndarray, window: float, width: int | None = None
) -> np.ndarray:
    """Single-linkage labels of pixel positions on a grid of cells of side J (eq. 4).

    Pixels closer than J always share a label (they lie in the same or 8-adjacent
    cells); pixels more than 2*sqrt(2)*J apart never do unless linked through
    others. Labels are in 0..K-1 but need not all be used (a label is the index
    of a cluster's first cell). Runs on the sparse foreground only: cost grows
    with the number of foreground pixels, not the frame size. ``width``: a
    bound on x (every x < width), such as the frame's width, if known (it
    saves a pass to find the largest x; the labels are the same).
    """
    if x.size == 0:
        return np.zeros(0, np.int64)
    c = math.ceil(window)
    cx = x.astype(np.int64) // c
    cy = y.astype(np.int64) // c
    ncx = (int(cx.max()) if width is None else (width - 1) // c) + 2
    keys = cy * ncx + cx
    # np.unique(keys, return_inverse=True), by hand: a stable argsort and a
    # run mask (the same cells and inverse, without np.unique's extra passes).
    order = keys.argsort(kind="stable")
    sk = keys[order]
    new_cell = np.empty(sk.size, bool)
    new_cell[0] = True
    np.not_equal(sk[1:], sk[:-1], out=new_cell[1:])
    cells = sk[new_cell]
    inverse = np.empty(sk.size, np.int64)
    inverse[order] = new_cell.cumsum() - 1
    n = cells.size
    if n == 1:
        return np.zeros(x.size, np.int64)
    # Half of the 8-neighbourhood is enough for an undirected graph: the right
    # neighbour, and the three below. ncx leaves an empty column right of the
    # last occupied one, so a key +-1 never wraps onto a cell of another row.
    # Cells are sorted: the right neighbour, if any, is the next cell; the ones
    # below (keys t-1, t, t+1 with t = cell + ncx) are the (up to) three cells
    # from the first one not below t-1: one search for all three. Reads past
    # the last cell land on a sentinel key above every t+1, so never hit.
    right = (cells[1:] == cells[:-1] + 1).nonzero()[0]
    low = cells + (ncx - 1)
    start = cells.searchsorted(low)
    nxt = start + _BELOW  # (3, n)
    hit = np.concatenate([cells, cells[-1:] + (ncx + 2)])[np.minimum(nxt, n)] <= low + 2
    below_a = hit.nonzero()[1]  # the cell of each edge: hit's column
    a = np.concatenate([right, below_a])
    b = np.concatenate([right + 1, nxt[hit]])
    if a.size == 0:
        return inverse
    # Min-label propagation along cell adjacencies with pointer jumping, in
    # place: labels only fall, and each is the index of a cell of the same
    # cluster, so once both ends of every edge agree each cluster carries one
    # label, which is then its first cell's (the one that cannot fall below
    # its own index). A few passes for blob-shaped clusters.
    label = np.arange(n)
    la, lb = a, b  # label[a], label[b] of the starting labels
    while np.count_nonzero(la != lb):
        np.minimum.at(label, b, la)
        np.minimum.at(label, a, lb)
        label = label[label[label]]
        la, lb = label[a], label[b]
    return label[inverse]


def _patches(image: np.ndarray, n: int) -> np.ndarray:
    """The n x n windows of ``image`` as a read-only view (no copy), by flat top-left index.

    ``view[y * w + x]`` is the window whose top-left pixel is (x, y), for
    0 <= x <= w - n and 0 <= y <= h - n (w, h: the image's width and height;
    other indices are windows that wrap around a row end, never asked for):
    indexing it with K flat indices gathers K windows in one call, without
    building a (K, n, n) index array (which costs more than the copy itself),
    and one index array is cheaper to apply than a pair of them. ``image``
    must be C-contiguous (as FrameSanitizer makes every frame).
    """
    h, w = image.shape
    sy, sx = image.strides
    return np.ndarray(
        ((h - n) * w + w - n + 1, n, n), image.dtype, buffer=image, strides=(sx, sy, sx)
    )


_WINDOW_CONSTANTS: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}


def _window_constants(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """For an n x n window: coordinates -half..half (n,), moment basis [1, u, u^2] (n, 3), border indices."""
    if n not in _WINDOW_CONSTANTS:
        u = np.arange(n, dtype=np.float64) - n // 2
        border = np.ones((n, n), bool)
        border[1:-1, 1:-1] = False
        basis = np.ascontiguousarray(np.stack([np.ones(n), u, u * u], axis=1))
        _WINDOW_CONSTANTS[n] = (u, basis, np.flatnonzero(border))
    return _WINDOW_CONSTANTS[n]


def _windows(image: np.ndarray, pos: np.ndarray, half: int) -> tuple[np.ndarray, np.ndarray | None]:
    """(K, n, n) windows (the frame's dtype) of side n = 2*half+1 around ``pos`` (2, K), shifted inside the image.

    Returns the windows and the shift (2, K) of each window's centre from its
    requested centre (x, y), nonzero only where a window was shifted at the
    border; None when no window was.

    Raises:
        DetectionError: the window is larger than the frame.
    """
    h, w = image.shape
    n = 2 * half + 1
    if n > h or n > w:
        raise DetectionError(
            f"spot: window {n} px exceeds the {w}x{h} frame (spot.window / spot.roi_radius)"
        )
    centred = pos - half
    top_left = np.minimum(np.maximum(centred, 0), np.array([[w - n], [h - n]]))
    win = _patches(image, n)[top_left[1] * w + top_left[0]]
    shift = top_left - centred
    return win, (shift if shift.any() else None)


def _border_background(win: np.ndarray, level: np.ndarray, sigma: float) -> np.ndarray:
    """Mean of each window's border pixels below the tile level + 3.5 sigma: the background under the spot."""
    k, n = win.shape[0], win.shape[1]
    ring = win.reshape(k, -1).take(_window_constants(n)[2], axis=1)
    keep = ring < (level + _CLIP * sigma)[:, None]
    # Integer counts and sums (exact), then one division: the same mean as on
    # float windows, without float casting loops.
    if np.count_nonzero(keep) == keep.size:
        # Usually no border pixel is clipped: the plain mean, the same numbers.
        return np.add.reduce(ring, axis=1, dtype=np.uint32) / ring.shape[1]
    cnt = np.add.reduce(keep.view(np.uint8), axis=1, dtype=np.uint32)
    total = np.add.reduce(ring * keep, axis=1, dtype=np.uint32)
    if np.count_nonzero(cnt) == k:
        return total / cnt
    return np.divide(total, cnt, out=level.astype(np.float64), where=cnt > 0)


# Pixels above half maximum cover pi * 2 ln 2 * s^2 = 4.355 s^2 of a Gaussian spot.
_HALF_MAX_AREA = 4.355

# 0-d arrays of the centroid iteration's constants: p^2 / sw^2 ceiling, s^2 floor,
# and 0.5, 1, -0.5 (a 0-d array operand is cheaper than a Python float).
_CENTROID_CONSTANTS = tuple(np.array(v) for v in (0.9, 0.16, 0.5, 1.0, -0.5))


_CENTROID_SETUP: dict[int, tuple[np.ndarray, ...]] = {}


def _centroid_setup(n: int) -> tuple[np.ndarray, ...]:
    """Constants of the Gaussian centroid on n x n windows (n = 2 half + 1), built once per size.

    Returns u and u^2 (n,), the moment basis [1, u, u^2] as rows (3, n), the
    centre limits -half/2 and half/2 and the width limit s_max^2 (0-d arrays),
    and the first weight's tables, indexed by the count of pixels above half
    the peak (0..n*n): widths s^2 (n*n + 1,) and weights (n*n + 1, n), the same
    numbers the iteration would compute, looked up instead of exponentiated.
    """
    if n not in _CENTROID_SETUP:
        u, basis, _ = _window_constants(n)
        half = n // 2
        s_max2 = max(half / 2.5, 0.8) ** 2
        sw2 = np.minimum(np.maximum(np.arange(n * n + 1) / _HALF_MAX_AREA, 0.36), s_max2)
        w = np.exp(u * u * (_CENTROID_CONSTANTS[-1] / sw2)[:, None])
        _CENTROID_SETUP[n] = (
            u,
            u * u,
            np.ascontiguousarray(basis.T),
            np.array(-0.5 * half),
            np.array(0.5 * half),
            np.array(s_max2),
            sw2,
            w,
        )
    return _CENTROID_SETUP[n]


def _gaussian_centroid(
    pair: np.ndarray,
    shift: np.ndarray | None,
    psf_sigma: float,
    n_half: np.ndarray | None = None,
    iterations: int = 2,
) -> tuple[np.ndarray, np.ndarray]:
    """Iterated Gaussian-weighted centroid of background-subtracted windows.

    With weight W of width sw centred at c, the weighted centroid of a Gaussian
    spot of width s at x0 is m = (x0 sw^2 + c s^2) / (s^2 + sw^2), and the
    weighted second moment is p^2 = s^2 sw^2 / (s^2 + sw^2) whatever c is. The
    first step (W on the peak) measures s from p^2 and solves for x0:
    c <- c + (s^2 + sw^2) / sw^2 * (m - c), exact for a Gaussian spot. The next
    ones re-centre a weight as wide as the measured spot, where a constant
    background residual has no pull and the noise variance equals the
    Cramer-Rao bound of a Gaussian spot in white noise (8 pi s^4 sigma^2 / F^2
    per axis). With sw = s the update is c <- 2 m - c: the width is not
    measured again, since a second estimate from the same pixels would only add
    its own noise to the step (the same RMS error on rendered spots, a dozen
    fewer operations per step). With a fixed ``psf_sigma`` every step is that one.

    ``pair`` (2, K, n, n): the windows transposed, then as they are (the x
    profile is a product with the transposed window: both profiles come from
    one stacked product). ``shift`` (2, K): each window's centre minus the
    peak's position (x, y), or None (all windows centred on their peak);
    ``n_half``: (K,) integer count of pixels above half the peak, which gives
    the first guess of s^2 (default 1.5^2).
    Returns offsets (2, K) of the centre from the peak and (K,) whether they
    are valid (the weighted sums positive on both axes).
    """
    k, n = pair.shape[1], pair.shape[2]
    u, u2, basis_t, lo, hi, s2_max, sw2_table, w_table = _centroid_setup(n)
    p2_frac, s2_min, half_, one, neg_half = _CENTROID_CONSTANTS
    # The per-window state is kept as (2, K) arrays, x row and y row (the width,
    # the same on both axes, as (K,)), and the constants as 0-d arrays: on
    # arrays this small a Python scalar operand costs more than the arithmetic.
    # Window coordinates u: the weight's centre starts on the peak, -shift, and
    # is kept within +-half/2 of the peak (n = 2 half + 1).
    if shift is None:
        c = None  # 0: the first weight is the same along both axes
    else:
        c = (-shift).astype(np.float64)
        lo, hi = lo + c, hi + c
    fixed = psf_sigma > 0
    w = None
    if fixed:
        sw2 = np.full(k, psf_sigma**2)
    elif n_half is not None:
        sw2 = sw2_table.take(n_half)
        if shift is None:
            # The first width comes from an integer count: its weights are tabulated.
            w = w_table.take(n_half, axis=0)[None]  # (1, K, n): both axes
    else:
        sw2 = np.full(k, min(2.25, float(s2_max)))
    # A window whose weighted sum is 0 (flat at its border's level) gives NaN
    # offsets, refused by the validity test: no RuntimeWarning for them.
    with np.errstate(invalid="ignore", divide="ignore"):
        for i in range(iterations):
            if w is None and c is None:
                w = np.exp(u2 * (neg_half / sw2)[:, None])[None]  # (1, K, n): both axes
            elif w is None:
                d = u - c[:, :, None]
                d *= d
                d *= (neg_half / sw2)[:, None]
                w = np.exp(d, out=d)  # (2, K, n): column and row weights
            # Separable weight: the x profile is the column sums weighted by the row
            # weights (a product with the transposed window) and the y profile the
            # row sums weighted by the column weights: one stacked matrix-vector
            # product, then one matrix product gives every moment of every profile.
            prof = np.matmul(pair, w[::-1, :, :, None])[..., 0]
            prof *= w
            total, first, second = np.dot(basis_t, prof.reshape(-1, n).T).reshape(3, 2, k)
            m = first / total
            if i == 0 and not fixed:
                p2 = second / total - m * m
                p2 = (p2[0] + p2[1]) * half_  # the mean of both axes
                # Kept below sw^2 (a wider profile than the weight: no spot). No floor:
                # any p^2 under 0.05 gives an s^2 under the floor s2_min (sw^2 >= 0.36).
                p2 = np.minimum(p2, p2_frac * sw2)
                s2 = np.minimum(np.maximum(p2 * sw2 / (sw2 - p2), s2_min), s2_max)
                step = (one + s2 / sw2) * (m if c is None else m - c)
                c = step if c is None else c + step
                sw2 = s2
            else:
                c = m + m if c is None else m + m - c
            c = np.minimum(np.maximum(c, lo), hi)
            w = None
    return (c if shift is None else c + shift), np.minimum.reduce(total, axis=0) > 0


def _threshold_centroid(
    g: np.ndarray, ox: np.ndarray, oy: np.ndarray, t0: float, factor: int
) -> tuple[np.ndarray, np.ndarray]:
    """Yang et al. 2016 eqs. 1-3: bilinear interpolation, then the T0-thresholded weighted centroid.

    Bilinear interpolation (eq. 1) is separable: the window is resampled at
    ``factor`` points per pixel along each axis; weights are the background-
    subtracted grey values at or above T0 (eq. 3) over the window of half-size T1.
    """
    n = g.shape[1]
    m = (n - 1) * factor + 1
    t = np.arange(m) / factor
    i0 = np.minimum(t.astype(np.int64), n - 2)
    frac = t - i0
    interp = np.zeros((m, n))
    interp[np.arange(m), i0] = 1.0 - frac
    interp[np.arange(m), i0 + 1] += frac
    up = np.einsum("ai,kij,bj->kab", interp, g, interp)
    w = np.where(up >= t0, up, 0.0)
    ux = ox[:, :1] + t[None, :]
    uy = oy[:, :1] + t[None, :]
    total = w.sum(axis=(1, 2))
    total = np.where(total > 0, total, np.nan)
    return (w.sum(axis=1) * ux).sum(axis=1) / total, (w.sum(axis=2) * uy).sum(axis=1) / total


def _fold_hits(
    fold: np.ndarray, t: int, limit: int, word_mask: np.ndarray | None = None
) -> np.ndarray | None:
    """Ascending flat indices of the pixels of a C-contiguous ``fold`` above ``t``; None if more than ``limit``.

    The fold's pixels at or below the level are zeroed in place (a pass over
    a few hundred KB still in the cache), and the fold is then read
    as 64-bit words: only the words not zero, a few dozen to a few thousand of
    tens of thousands, are listed and split into their pixels. NumPy's
    ``flatnonzero`` reads a bool array at about 5 GB/s, so listing the word
    mask (one bool per 8 bytes) instead of a mask of every pixel takes a
    fraction of the time; a fold whose size is not a whole number of words
    is compared pixel by pixel. ``word_mask``: a reused bool buffer of one
    element per word, if given (a fresh one of 128 KB and more is a fresh
    mapping, whose page faults cost as much as the comparison).
    """
    per = 8 // fold.itemsize
    if fold.size % per:
        hits = np.flatnonzero(fold > t)
        return None if hits.size > limit else hits
    if t > 0 and cv2.getNumThreads() > 1:
        # A saturating subtraction: OpenCV before 5.0 runs it on one thread, and
        # waking the thread pool for a pass over 1 MB costs more than it saves
        # (OpenCV 4.10 at 2 threads: the whole search 0.955x the time with the
        # threshold, order-balanced A/B; 5.1, where both are threaded: 0.98x).
        cv2.subtract(fold, t, dst=fold)
    elif t > 0:  # (pixels are >= 0: at t == 0 the pixels above it are the nonzero ones)
        cv2.threshold(fold, t, 0, cv2.THRESH_TOZERO, dst=fold)  # on one thread, the faster
    words = fold.reshape(-1).view(np.uint64)
    nonzero = np.not_equal(words, 0, out=word_mask).nonzero()[0]
    if nonzero.size > limit:  # at least as many pixels as words
        return None
    word, at = words.take(nonzero).view(fold.dtype).reshape(-1, per).nonzero()
    hits = (nonzero * per).take(word)
    hits += at
    return None if hits.size > limit else hits


def _pixels_at(image: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """The values of a C-contiguous ``image`` at integer pixels ``xy`` (N, 2) x, y.

    A flat gather: cheaper than 2-D fancy indexing (flat indices x + w y in one
    product of the (N, 2) list).
    """
    return image.reshape(-1).take(np.dot(xy, np.array([1, image.shape[1]], np.int64)))


class SpotDetector:
    """Bright-spot detector for IR marker frames (mono8 / mono16). One per camera."""

    def __init__(self, params: SpotParams | None = None, name: str = "spot") -> None:
        self.params = params or SpotParams()
        self.frames = FrameSanitizer(name)
        self.background: Background | None = None
        self._since_full = 0
        self._buffers: dict[tuple[int, np.dtype], np.ndarray] = {}
        self._flood_warned = False
        self._desc = np.zeros(0, np.int64)
        self._grad_key: tuple[int, int, int] | None = None
        self._grad_consts: tuple = ()
        self._roi_key: tuple[int, int] | None = None
        self._roi: tuple = ()
        self.last_full_frame = False

    def reset(self) -> None:
        """Forget the stream: background model, ROI schedule and frame size."""
        self.frames.reset()
        self.background = None
        self._since_full = 0

    def detect(self, image: np.ndarray, predicted_uv: np.ndarray | None = None) -> Detections:
        """Spots in one frame; with ``predicted_uv`` (M, 2) search only around those positions.

        Raises:
            DetectionError: the frame is unusable (see :class:`FrameSanitizer`),
                smaller than the centroid / ROI window, or ``predicted_uv`` is not (M, 2).
        """
        img, changed = self.frames(image)
        if changed:
            self.background = None
        p = self.params
        pred = None
        if predicted_uv is not None:
            pred = np.asarray(predicted_uv, dtype=np.float64)
            if pred.ndim != 2 or pred.shape[1] != 2:  # (M, 2) as given needs no reshape
                if pred.size % 2 or pred.ndim >= 2:
                    raise DetectionError(
                        f"{self.frames.name}: predicted_uv: expected shape (M, 2), got {pred.shape}"
                    )
                pred = pred.reshape(-1, 2)
        roi_due = self.background is not None and self._since_full < p.full_frame_interval
        if pred is not None and roi_due:
            found, lost = self._detect_roi(img, pred)
            if not lost:
                self._since_full += 1
                self.last_full_frame = False
                return found
        self._since_full = 1
        self.last_full_frame = True
        return self._detect_full(img)

    # ------------------------------------------------------------------ full frame

    def _detect_full(self, img: np.ndarray) -> Detections:
        p = self.params
        bg = estimate_background(img, p.background_tile, p.background_step, p.min_noise)
        self.background = bg
        top = 255 if img.dtype == np.uint8 else 65535
        if p.threshold > 0:
            level = p.threshold
            tile_thr = None
        else:
            tile_thr = bg.level + p.threshold_sigma * bg.sigma
            level = float(np.minimum.reduce(tile_thr, axis=None))
        if level >= top:
            return Detections.empty()
        if tile_thr is not None and np.maximum.reduce(tile_thr, axis=None) - level > bg.sigma:
            # A background gradient (sky glow, vignetting): each pixel is compared
            # with its own level + k sigma, not with the lowest one.
            listed = self._above_gradient(img, bg, p.threshold_sigma * bg.sigma, top)
        else:
            listed = self._above(img, int(np.floor(level)), top)
        if listed is None:
            return Detections.empty()
        xy, val = listed
        x, y = xy[:, 0], xy[:, 1]
        if x.size > 0.25 * img.size and not self._flood_warned:
            self._flood_warned = True
            log.warning(
                "%s: %.0f%% of the frame is above the spot threshold (spot.threshold / spot.threshold_sigma too low?)",
                self.frames.name,
                100.0 * x.size / img.size,
            )
        label = cluster_points(x, y, p.cluster_window, img.shape[1])
        area = np.bincount(label)  # 0 for unused labels
        # Brightest pixel of each cluster in one pass: max of (value, -index) packed
        # in an int64, so that of equal values the first in raster order wins, as
        # in the ROI search's argmax (the same peak, so the same centroid).
        # (A label no pixel has keeps `last`, so names pixel 0: its area is 0, never a candidate.)
        last = (1 << 22) - 1
        best = np.empty(area.size, np.int64)
        best.fill(last)
        if self._desc.size < x.size:  # last - (0, 1, 2, ...), kept: one slice per frame
            self._desc = last - np.arange(max(x.size, 2 * self._desc.size))
        np.maximum.at(best, label, (val.astype(np.int64) << 22) | self._desc[: x.size])
        first = last - (best & last)
        peak_xy = xy[first].T.astype(np.int64)  # (2, clusters): each one's brightest pixel
        ok = (area >= p.min_area) & (area <= p.max_area)
        cand_level = None
        if p.threshold <= 0:
            # Cheap pre-test against the tile background (the final one uses the
            # window's border); 1 sigma of slack for the difference between the two.
            # Only on clusters within the area limits (most are single noise pixels).
            # The peaks' levels are kept for the refinement (the same numbers).
            cand = ok.nonzero()[0]
            cand_level = bg.at_points(peak_xy[:, cand], img.shape)
            ok[cand] = (best[cand] >> 22) - cand_level >= (p.peak_sigma - 1.0) * bg.sigma
        if p.max_elongation < np.inf and np.logical_or.reduce(ok):
            # Only the pixels of clusters still in the running (a few dozen of
            # hundreds): each cluster's moments are sums over its own pixels in
            # frame order, the same numbers whichever other clusters are left out.
            sel = ok[label]
            ok &= _elongation(x[sel], y[sel], label[sel], area) <= p.max_elongation
        if not np.logical_or.reduce(ok):
            return Detections.empty()
        idx = ok.nonzero()[0]
        if idx.size > 4 * p.max_spots:
            idx = idx[
                np.argsort(-val[first[idx]].astype(np.int64), kind="stable")[: 4 * p.max_spots]
            ]
        # idx is a subset of cand (both ascending): its levels are looked up, not recomputed.
        level = None if cand_level is None else cand_level[cand.searchsorted(idx)]
        return self._refine(img, peak_xy[:, idx], area[idx].astype(np.float64), bg, level)

    def _buffer(self, slot: int, shape: tuple[int, int], dtype: np.dtype) -> np.ndarray:
        """A reused output buffer (a fresh multi-MB array per frame costs page faults).

        One per slot and dtype: a mono16 stream folds both its frames and, with
        a background gradient, their uint8 comparison maps.
        """
        key = (slot, dtype)
        buf = self._buffers.get(key)
        if buf is None or buf.shape != shape:
            buf = self._buffers[key] = np.empty(shape, dtype)
        return buf

    def _word_mask(self, fold: np.ndarray) -> np.ndarray | None:
        """A reused bool buffer of one element per 64-bit word of ``fold`` (None if it is not whole words)."""
        n, tail = divmod(fold.nbytes, 8)
        return None if tail else self._buffer(5, (n,), np.dtype(np.bool_))

    def _above(self, img: np.ndarray, t: int, top: int) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixels strictly above the integer level ``t`` in raster order: (N, 2) int32 x, y and values.

        None if there are none.

        The frame is first folded to a quarter of its height: the per-pixel
        maximum of its top and bottom halves, then of that one's halves
        (OpenCV's multi-threaded passes; the first reads the frame once and
        writes half of it). Only the fold is then searched (:func:`_fold_hits`);
        each of its pixels above the level stands for one or more of four
        frame pixels (rows y + j h/4), which are then read and tested
        themselves. The last h mod 4 rows are tested directly. That lists the
        same pixels in the same raster order as a threshold pass and a scan
        of the whole frame (the bands are concatenated in order, each in
        raster order), for less: on 2048x2048 mono8 at 2 threads, 0.95x the
        time of the pass and scan with OpenCV 5.1, where ``findNonZero`` is
        vectorised, and 0.4x with OpenCV 4.10 (Ubuntu 24.04's), where it is
        not (same-run ratios, the order of the two rotated). Frames under
        four rows, of 2^31 pixels and more (the flat indices are int32), and
        ones whose fold is densely above the level (a flooded frame, where
        the re-test would cost more than it saves) take the direct pass.
        """
        h, w = img.shape
        q = h >> _FOLDS
        if q == 0 or img.size >= 2**31:
            return self._above_direct(img, t, top)
        n = q << _FOLDS
        fold = img[:n]
        for i in range(_FOLDS):
            m = fold.shape[0] // 2
            out = self._buffer(1 + i, (m, w), img.dtype)
            cv2.max(fold[:m], fold[m:], dst=out)
            fold = out
        hits = _fold_hits(fold, t, fold.size // 64, self._word_mask(fold))
        if hits is None:
            return self._above_direct(img, t, top)
        # Flat indices in int32 (the frame is below 2^31 pixels), whose
        # arithmetic costs half of int64's; band-major, so in raster order.
        idx = (hits.astype(np.int32) + np.arange(0, n * w, q * w, np.int32)[:, None]).ravel()
        if n < h:
            rest = np.flatnonzero(img[n:] > t).astype(np.int32)
            rest += n * w
            idx = np.concatenate([idx, rest])
        val = img.reshape(-1).take(idx)
        keep = val > t
        idx = idx[keep]
        if idx.size == 0:
            return None
        xy = np.empty((idx.size, 2), np.int32)
        np.divmod(idx, np.int32(w), out=(xy[:, 1], xy[:, 0]))
        return xy, val[keep]

    def _above_direct(
        self, img: np.ndarray, t: int, top: int
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`_above` by one full-resolution threshold pass and a scan of its output (``findNonZero``)."""
        # The pixels above keep their values (the level is >= 0, so they are the
        # nonzero ones): their values are then read from this just-listed
        # buffer, not from the frame, most of which the pass has pushed out of
        # the cache.
        binary = self._buffer(0, img.shape, img.dtype)
        cv2.threshold(img, t, top, cv2.THRESH_TOZERO, dst=binary)
        nz = cv2.findNonZero(binary)
        if nz is None:
            return None
        xy = nz.reshape(-1, 2)
        return xy, _pixels_at(binary, xy)

    def _above_gradient(
        self, img: np.ndarray, bg: Background, ks: float, top: int
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Pixels above their own threshold ``bg.at(x, y) + ks``, listed as :meth:`_above` lists them.

        (N, 2) int32 x, y in raster order and the values; None if there are none.
        The comparison is exact: the threshold of each listed pixel is
        :meth:`Background.at_points` + ``ks`` in float64, the level ROI mode
        compares its peaks with.

        The frame is cut into blocks of b x b pixels (b = 64 or less) that each
        lie between four tile centres, where the level is bilinear, so its
        lowest threshold is at one of the block's corners: 4 points per block,
        a few thousand per frame. The frame is folded by runs of four adjacent
        rows (two ``cv2.max`` passes over interleaved rows; a block's rows fold
        onto its own fold rows) and the fold compared with its blocks' lowest
        thresholds, floored to integers (one broadcast NumPy comparison); the
        four pixels behind each fold pixel above it are read, those above
        their block's bound are given their exact threshold, and the list is
        sorted back into raster order. The last h mod 4 rows are all given
        their exact thresholds. A whole 2048x2048 search with a gradient then
        takes 1.1-1.5x a flat frame's, and a fifth to an eighth of the time
        through a full-resolution threshold map (a 26 MB float32 resize
        compared with every pixel). Tiles whose half is not a multiple of 4 px,
        frames under four rows, folds densely above their bounds and
        thresholds below 0 take :meth:`_above_map`.
        """
        h, w = img.shape
        h4 = h - h % 4
        tile = bg.tile
        b = math.gcd(tile // 2, _GRADIENT_BLOCK) if tile % 8 == 0 else 0
        if b < 4 or h4 == 0 or img.size >= 2**31:
            return self._above_map(img, bg, ks, top)
        key = (h, w, b)
        if self._grad_key != key:
            # Block corners: x0, x1 of each block column; y0, y1 of each block
            # row (the last one ending at h4 - 1).
            ys0 = np.arange(0, h4, b)
            xs0 = np.arange(0, w, b)
            cy = np.stack([ys0, np.minimum(ys0 + b, h4) - 1], axis=1).ravel()
            cx = np.stack([xs0, np.minimum(xs0 + b, w) - 1], axis=1).ravel()
            self._grad_consts = (cx, cy, ys0.size, xs0.size, np.arange(4, dtype=np.int32) * w)
            self._grad_key = key
        cx, cy, nby, nbx, band = self._grad_consts
        low = (bg.at_grid(cx, cy, (h, w)) + ks).reshape(nby, 2, nbx, 2).min(axis=(1, 3))
        # The bound may sit below the threshold, never above it: slack for
        # float64 rounding between the corners and the pixels inside.
        bound = np.floor(low - 1e-9 * (1.0 + np.abs(low)))
        if bound.min() < 0:  # a pixel of 0 may be above its threshold
            return self._above_map(img, bg, ks, top)
        rows = np.repeat(np.minimum(bound, top).astype(img.dtype), b, axis=1)[:, :w]
        half = self._buffer(1, (h4 // 2, w), img.dtype)
        cv2.max(img[0:h4:2], img[1:h4:2], dst=half)
        fold = self._buffer(2, (h4 // 4, w), img.dtype)
        cv2.max(half[0::2], half[1::2], dst=fold)  # fold row r: rows 4r .. 4r + 3
        mask = self._buffer(3, fold.shape, np.dtype(np.bool_))
        per = b // 4  # fold rows per block row
        m = (h4 // b) * per  # fold rows of whole block rows
        if m:
            np.greater(
                fold[:m].reshape(-1, per, w),
                rows[: m // per, None],
                out=mask[:m].reshape(-1, per, w),
            )
        if m < fold.shape[0]:
            np.greater(fold[m:], rows[-1], out=mask[m:])
        hits = _fold_hits(mask.view(np.uint8), 0, fold.size // 64, self._word_mask(mask))
        if hits is None:
            return self._above_map(img, bg, ks, top)
        hits = hits.astype(np.int32)
        r = hits // np.int32(w)
        # Each hit's block bound, and the four frame pixels behind it (rows 4r .. 4r + 3).
        at_bound = rows.reshape(-1).take((r * 4 // b) * w + (hits - r * w))
        cand = ((hits + r * (3 * w))[:, None] + band).ravel()
        val = img.reshape(-1).take(cand)
        keep = val > np.repeat(at_bound, 4)
        cand = cand[keep]
        if h4 < h:
            cand = np.concatenate([cand, np.arange(h4 * w, h * w, dtype=np.int32)])
        return self._exact_above(img, bg, ks, np.sort(cand))

    def _above_map(
        self, img: np.ndarray, bg: Background, ks: float, top: int
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """:meth:`_above_gradient` through a full-resolution threshold map (its fallback).

        The map (:meth:`Background.threshold_map`, float32) less a slack well
        beyond its rounding gives a superset of the pixels, listed through the
        fold of the 0/1 comparison; each is then given its exact threshold.
        """
        m = bg.threshold_map(img.shape, ks / bg.sigma)
        np.subtract(m, 1e-5 * (top + 1), out=m)
        listed = self._above(np.greater(img, m).view(np.uint8), 0, 1)
        if listed is None:
            return None
        xy = listed[0]
        idx = xy[:, 1].astype(np.int64) * img.shape[1] + xy[:, 0]
        return self._exact_above(img, bg, ks, idx)

    def _exact_above(
        self, img: np.ndarray, bg: Background, ks: float, idx: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray] | None:
        """Of the pixels at ascending flat indices ``idx``, those above ``bg.at_points`` + ``ks``: xy and values."""
        h, w = img.shape
        xy = np.empty((idx.size, 2), idx.dtype)
        np.divmod(idx, idx.dtype.type(w), out=(xy[:, 1], xy[:, 0]))
        val = img.reshape(-1).take(idx)
        keep = val > bg.at_points(xy.T, (h, w)) + ks
        if not keep.any():
            return None
        return xy[keep].astype(np.int32, copy=False), val[keep]

    # ------------------------------------------------------------------ ROI

    def _roi_constants(self, h: int, w: int) -> tuple:
        """Constants of ROI mode for a frame size (cached): see :meth:`_detect_roi`.

        Search half-size r and square side ns; bounds of the predictions and of
        the corners; the flat-index strides (1, w); and per place ``a`` of the
        brightest pixel in a search square (row-major, 0..ns^2-1), the flat
        offset of its centroid window from the square's corner and its (x, y)
        from that corner: looked up instead of a division and four updates.
        """
        if self._roi_key != (h, w):
            half = self.params.window
            r = max(min(self.params.roi_radius, (min(h, w) - 1) // 2 - half), 0)
            ns = 2 * r + 1
            iy, ix = np.divmod(np.arange(ns * ns), ns)
            self._roi = (
                r,
                ns,
                np.array([w - 0.5, h - 0.5]),
                np.array([[w - 2 * half - ns], [h - 2 * half - ns]]),
                np.array([1, w]),
                iy * w + ix,
                np.stack([ix, iy]) + half,
            )
            self._roi_key = (h, w)
        return self._roi

    def _detect_roi(self, img: np.ndarray, pred: np.ndarray) -> tuple[Detections, bool]:
        """Search windows around predicted positions; ``lost`` if one yields nothing.

        A few dozen whole-array calls whatever the number of predictions: with
        windows this small, each NumPy call costs more than its arithmetic.
        """
        p = self.params
        bg = self.background
        assert bg is not None
        h, w = img.shape
        r, ns, pred_max, corner_max, strides, peak_offset, peak_xy = self._roi_constants(h, w)
        # NaN predictions compare False: dropped with those outside the frame.
        inside = (pred >= -0.5) & (pred < pred_max)
        if np.count_nonzero(inside) < inside.size:
            pred = pred[inside.all(axis=1)]
        k = pred.shape[0]
        if k == 0:
            return Detections.empty(), False
        # The search square (half-size r) is kept `half` inside the frame, so the
        # centroid window around the peak is always inside it and centred.
        half = p.window
        nb = ns + 2 * half
        if nb > h or nb > w:
            raise DetectionError(
                f"{self.frames.name}: ROI window {nb} px exceeds the {w}x{h} frame"
            )
        # corner: top-left of the search square less `half` (so that plus the
        # peak's place in the square it is the centroid window's top-left).
        corner = np.minimum(
            np.maximum(np.rint(pred.T).astype(np.int64) - (r + half), 0), corner_max
        )
        top = np.dot(strides, corner)
        search = _patches(img, ns)[top + half * (w + 1)].reshape(k, -1)  # (K, ns^2)
        at = search.argmax(axis=1)  # first in raster order among equals, as in full frame
        top += peak_offset.take(at)  # of the centroid windows, one per peak
        win = _patches(img, 2 * half + 1)[top]  # centred on the peaks
        peak = win[:, half, half]
        pos = corner + peak_xy.take(at, axis=1)  # (2, K): the peaks
        level = bg.at_pixels(pos[0], pos[1], (h, w))
        thr = (
            np.full(k, float(p.threshold))
            if p.threshold > 0
            else level + p.threshold_sigma * bg.sigma
        )
        if np.count_nonzero(peak > thr) < k:
            return Detections.empty(), True
        # Integer pixels: x > thr is x >= floor(thr) + 1, a comparison in the
        # frame's own dtype (floor(thr) + 1 <= peak fits; pixels are >= 0).
        first = np.maximum(np.floor(thr) + 1.0, 0.0).astype(img.dtype)
        area = np.add.reduce(
            (search >= first[:, None]).view(np.uint8),
            axis=1,
            dtype=np.uint16 if ns < 256 else np.uint32,
        ).astype(np.float64)
        if k > 1:
            key = top  # one per peak position
            if len(set(key.tolist())) < k:
                # Two predictions on one target: keep the first.
                order = np.argsort(key, kind="stable")
                keep = np.ones(k, bool)
                keep[order[1:]] = key[order[1:]] != key[order[:-1]]
                pos, area, level, win = pos[:, keep], area[keep], level[keep], win[keep]
                k = pos.shape[1]
        found = self._refine_windows(win, None, pos, area, bg, level)
        return found, len(found) < k

    # ------------------------------------------------------------------ sub-pixel

    def _refine(
        self,
        img: np.ndarray,
        pos: np.ndarray,
        area: np.ndarray,
        bg: Background,
        level: np.ndarray | None = None,
    ) -> Detections:
        """Refine candidates with peaks ``pos`` (2, K) int64; ``level``: the background there, if known."""
        win, shift = _windows(img, pos, self.params.window)
        if level is None:
            # Peaks are pixels of the frame: the per-stream level tables apply.
            level = bg.at_points(pos, img.shape)
        return self._refine_windows(win, shift, pos, area, bg, level)

    def _refine_windows(
        self,
        win: np.ndarray,
        shift: np.ndarray | None,
        pos: np.ndarray,
        area: np.ndarray,
        bg: Background,
        level: np.ndarray | None = None,
    ) -> Detections:
        """Background, peak test and sub-pixel centre of candidates with peaks ``pos`` (2, K).

        ``win`` (K, n, n): the frame around each peak; ``shift`` (2, K) each
        window's centre minus its peak (x, y), None if all are centred.
        """
        p = self.params
        half = p.window
        k = win.shape[0]
        if (
            shift is None
            and level is not None
            and k
            and p.centroid == "gaussian"
            and p.psf_sigma <= 0
            and p.threshold <= 0
        ):
            return self._refine_centred(win, pos, area, bg, level)
        local = _border_background(win, bg.at_points(pos) if level is None else level, bg.sigma)
        gaussian = p.centroid == "gaussian"
        # The Gaussian centroid reads the windows transposed too (see _gaussian_centroid).
        pair = np.empty((2 if gaussian else 1,) + win.shape)
        g = pair[-1]
        g[...] = win  # in float64, then subtract: faster than a mixed-type subtraction
        # On (K, n*n) views: one long inner loop per window instead of n short ones.
        g2 = g.reshape(k, -1)
        g2 -= local[:, None]
        # Each window's peak pixel: its centre, unless the window was shifted.
        at = (
            (slice(None), half, half)
            if shift is None
            else (np.arange(k), half - shift[1], half - shift[0])
        )
        peak = g[at]
        ok = win[at] > p.threshold if p.threshold > 0 else peak >= p.peak_sigma * bg.sigma
        if gaussian:
            # Start the weight width at the spot's (see _HALF_MAX_AREA).
            n_half = np.add.reduce(
                (g2 > 0.5 * peak[:, None]).view(np.uint8), axis=1, dtype=np.uint16
            )
            pair[0] = g.transpose(0, 2, 1)
            off, good = _gaussian_centroid(pair, shift, p.psf_sigma, n_half=n_half)
        else:
            u = _window_constants(2 * half + 1)[0]
            ox = np.broadcast_to(u, (k, u.size)) if shift is None else u + shift[0][:, None]
            oy = np.broadcast_to(u, (k, u.size)) if shift is None else u + shift[1][:, None]
            if p.centroid == "threshold":
                off = np.stack(
                    _threshold_centroid(
                        g, ox, oy, p.centroid_threshold_sigma * bg.sigma, p.upsample
                    )
                )
            else:
                fg_thr = (
                    (p.threshold - local)
                    if p.threshold > 0
                    else np.full(k, p.threshold_sigma * bg.sigma)
                )
                b = g > fg_thr[:, None, None]
                nb = np.maximum(b.sum(axis=(1, 2)), 1)
                off = np.stack(
                    [(b.sum(axis=1) * ox).sum(axis=1) / nb, (b.sum(axis=2) * oy).sum(axis=1) / nb]
                )
            good = np.isfinite(off).all(axis=0)
        flux = np.add.reduce(g2, axis=1)
        # A spot adds light: a window darker than its border on the whole (a
        # compression artefact, the edge of a bright region) is not one.
        ok &= good & (flux > 0)
        uv = (pos + off).T
        # All float64 arrays of this call's own (area: a fresh copy by the
        # callers), so the unchecked constructor gives what Detections() would.
        if np.count_nonzero(ok) == k and k <= p.max_spots:
            return Detections._trusted(uv, area, flux)
        idx = ok.nonzero()[0]
        if idx.size > p.max_spots:
            idx = idx[np.argsort(-peak[idx], kind="stable")[: p.max_spots]]
        return Detections._trusted(uv[idx], area[idx], flux[idx])

    def _refine_centred(
        self, win: np.ndarray, pos: np.ndarray, area: np.ndarray, bg: Background, level: np.ndarray
    ) -> Detections:
        """:meth:`_refine_windows` of K >= 1 windows centred on their peaks, with the defaults.

        The Gaussian centroid with the width estimated per spot and the
        adaptive threshold: the same arithmetic in the same order as the
        general path (:func:`_border_background`, :func:`_gaussian_centroid`'s
        two steps), so the same numbers, without its per-call branches and
        calls. ROI mode always lands here, and so does a full-frame search
        whose candidates are all clear of the frame's border; ROI mode's cost
        is mostly such per-call overhead, not arithmetic.
        """
        p = self.params
        k, n = win.shape[0], win.shape[1]
        half = n // 2
        sigma = bg.sigma
        u, _, basis_t, lo, hi, s2_max, sw2_table, w_table = _centroid_setup(n)
        p2_frac, s2_min, half_, one, neg_half = _CENTROID_CONSTANTS
        local = _border_background(win, level, sigma)
        pair = np.empty((2,) + win.shape)
        g = pair[1]
        g[...] = win
        g2 = g.reshape(k, -1)
        g2 -= local[:, None]
        peak = g[:, half, half]
        n_half = np.add.reduce((g2 > 0.5 * peak[:, None]).view(np.uint8), axis=1, dtype=np.uint16)
        pair[0] = g.transpose(0, 2, 1)
        # First step: the tabulated weight of the spot's width on the peak,
        # the width from the weighted second moment, and the exact update.
        sw2 = sw2_table.take(n_half)
        w = w_table.take(n_half, axis=0)
        prof = np.matmul(pair, w[:, :, None])[..., 0]
        prof *= w
        total, first, second = np.dot(basis_t, prof.reshape(-1, n).T).reshape(3, 2, k)
        m = first / total
        p2 = second / total - m * m
        p2 = (p2[0] + p2[1]) * half_
        p2 = np.minimum(p2, p2_frac * sw2)
        s2 = np.minimum(np.maximum(p2 * sw2 / (sw2 - p2), s2_min), s2_max)
        c = np.minimum(np.maximum((one + s2 / sw2) * m, lo), hi)
        # Second step: re-centred at the measured width, c <- 2 m - c.
        d = u - c[:, :, None]
        d *= d
        d *= (neg_half / s2)[:, None]
        w = np.exp(d, out=d)
        prof = np.matmul(pair, w[::-1, :, :, None])[..., 0]
        prof *= w
        total, first, _ = np.dot(basis_t, prof.reshape(-1, n).T).reshape(3, 2, k)
        m = first / total
        c = np.minimum(np.maximum(m + m - c, lo), hi)
        flux = np.add.reduce(g2, axis=1)
        uv = (pos + c).T
        # Kept: peak_sigma above the background, the weighted sums positive on
        # both axes, more light than the border (NaN fails every test).
        t_peak = p.peak_sigma * sigma
        if (
            k <= p.max_spots
            and np.minimum.reduce(peak) >= t_peak
            and np.minimum.reduce(total, axis=None) > 0
            and np.minimum.reduce(flux) > 0
        ):
            return Detections._trusted(uv, area, flux)
        ok = (peak >= t_peak) & (np.minimum.reduce(total, axis=0) > 0) & (flux > 0)
        idx = ok.nonzero()[0]
        if idx.size > p.max_spots:
            idx = idx[np.argsort(-peak[idx], kind="stable")[: p.max_spots]]
        return Detections._trusted(uv[idx], area[idx], flux[idx])


def _elongation(x: np.ndarray, y: np.ndarray, label: np.ndarray, area: np.ndarray) -> np.ndarray:
    """Ratio of principal-axis lengths of each cluster's pixel set (1 for a disc).

    ``x``, ``y``, ``label``: the pixels of any set of whole clusters (a cluster
    left out gets 1); ``area``: every cluster's pixel count.
    """
    n = np.maximum(area, 1).astype(np.float64)
    xf = x.astype(np.float64)
    yf = y.astype(np.float64)
    mx = np.bincount(label, xf, minlength=area.size) / n
    my = np.bincount(label, yf, minlength=area.size) / n
    dx = xf - mx[label]
    dy = yf - my[label]
    # +1/12: a pixel is a unit square, not a point (a single pixel is round).
    sxx = np.bincount(label, dx * dx, minlength=area.size) / n + 1.0 / 12.0
    syy = np.bincount(label, dy * dy, minlength=area.size) / n + 1.0 / 12.0
    sxy = np.bincount(label, dx * dy, minlength=area.size) / n
    tr = 0.5 * (sxx + syy)
    det = np.sqrt(np.maximum(0.25 * (sxx - syy) ** 2 + sxy * sxy, 0.0))
    return np.sqrt((tr + det) / np.maximum(tr - det, 1e-12))
