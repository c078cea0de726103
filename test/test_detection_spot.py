"""The IR spot detector: sub-pixel accuracy, recall, false alarms, shape limits and ROI mode.

Frames are rendered with pixel-integrated Gaussian spots of known centre
(render_helpers), so errors are measured against exact truth. Peak SNR is the
brightest pixel of a spot over the noise sigma.
"""

from __future__ import annotations

import numpy as np
import pytest
from render_helpers import add_spots, match, noise_frame, quantise, random_centres

from uav_camera_array.detection import DetectionError, SpotDetector, SpotParams, make_detector
from uav_camera_array.detection.spot import (
    _FOLDS,
    Background,
    _elongation,
    _patches,
    cluster_points,
    estimate_background,
)
from uav_camera_array.types import Detections


def _spot_frames(
    seed, n_frames, n_spots, shape, sigma, snr, background=1000.0, noise=10.0, dtype=np.uint16
):
    rng = np.random.default_rng(seed)
    frames, truths = [], []
    for _ in range(n_frames):
        c = random_centres(rng, n_spots, shape, 20, 30)
        fr = noise_frame(rng, shape, background, noise)
        s = sigma(rng, len(c)) if callable(sigma) else sigma
        add_spots(fr, c, s, snr * noise)
        frames.append(quantise(fr, dtype))
        truths.append(c)
    return frames, truths


def _errors(detector, frames, truths, radius=2.0):
    errs, missed, extra = [], 0, 0
    for f, c in zip(frames, truths):
        d = detector.detect(f)
        idx, unmatched = match(d.uv, c, radius)
        ok = idx >= 0
        errs.append(d.uv[idx[ok]] - c[ok])
        missed += int((~ok).sum())
        extra += int(unmatched.sum())
    return np.concatenate(errs), missed, extra


@pytest.mark.parametrize("sigma", [0.8, 1.5, 3.0])
def test_subpixel_centre_rms_and_bias_at_snr_20(sigma):
    # 240 spots: the standard error of the mean is ~0.04 / sqrt(240) = 0.0026 px, so
    # a bias of 0.01 px would show; the Cramer-Rao bound per axis at SNR 20 is ~0.04 px.
    frames, truths = _spot_frames(1, 8, 30, (384, 384), sigma, 20.0)
    e, missed, extra = _errors(SpotDetector(), frames, truths)
    assert missed == 0 and extra == 0
    rms = np.sqrt((e**2).mean(axis=0))
    assert (rms <= 0.05).all(), rms
    assert (np.abs(e.mean(axis=0)) <= 0.01).all(), e.mean(axis=0)


@pytest.mark.parametrize("sigma", [0.8, 1.2, 2.0, 3.0])
def test_gaussian_centroid_is_exact_on_noiseless_spots(sigma):
    # At peak SNR 3000 (noise alone: ~0.0003 px) what is left is the estimator's
    # own error: the first step (weight on the peak, width measured) and the
    # fixed-width re-centring converge to the centre of a pixel-integrated
    # Gaussian at any sub-pixel phase, to ~0.008 px at sigma 0.8 (pixels are not
    # Gaussian there) and ~0.001 px at 3 (the window truncates the spot).
    frames, truths = _spot_frames(20, 2, 30, (384, 384), sigma, 3000.0, noise=1.0)
    e, missed, extra = _errors(SpotDetector(), frames, truths)
    assert missed == 0 and extra == 0
    assert np.abs(e).max() < 0.01, np.abs(e).max()


def test_gaussian_centroid_with_a_fixed_psf_width():
    # spot.psf_sigma > 0: every step re-centres a weight of that width, none
    # measures it; as accurate as the estimated width when it is the spot's.
    frames, truths = _spot_frames(21, 6, 30, (384, 384), 1.5, 20.0)
    e, missed, extra = _errors(SpotDetector(SpotParams(psf_sigma=1.5)), frames, truths)
    assert missed == 0 and extra == 0
    assert (np.sqrt((e**2).mean(axis=0)) <= 0.05).all()
    assert (np.abs(e.mean(axis=0)) <= 0.01).all()


def test_matched_centroid_beats_paper_and_binary_moment_centroids():
    frames, truths = _spot_frames(2, 6, 30, (384, 384), 1.5, 20.0)
    rms = {}
    for method in ("gaussian", "threshold", "moment"):
        e, missed, _ = _errors(SpotDetector(SpotParams(centroid=method)), frames, truths)
        assert missed == 0
        rms[method] = float(np.sqrt((e**2).mean()))
    assert rms["gaussian"] < rms["threshold"] < rms["moment"]
    assert rms["threshold"] < 0.1  # eqs. 1-3 are sub-pixel too
    assert rms["moment"] > 2 * rms["gaussian"]


def test_recall_at_peak_snr_10_over_psf_widths():
    # 400 spots with sigma 0.8-3 px on mono8 noise: >= 99.5 % allows 2 misses.
    frames, truths = _spot_frames(
        3,
        10,
        40,
        (768, 768),
        lambda rng, n: rng.uniform(0.8, 3.0, n),
        10.0,
        background=20.0,
        noise=2.0,
        dtype=np.uint8,
    )
    _, missed, extra = _errors(SpotDetector(), frames, truths)
    assert missed <= 2
    assert extra == 0


def test_pure_sensor_noise_gives_almost_no_false_spots():
    # 10 frames of 2048x2048: a rate of 0.01/frame would be 0.1 expected; the
    # detector's own rate (peak >= 6 sigma and a neighbour >= 4 sigma) is ~1e-6.
    rng = np.random.default_rng(4)
    det = SpotDetector()
    false = sum(
        len(det.detect(quantise(noise_frame(rng, (2048, 2048), 20.0, 2.0)))) for _ in range(10)
    )
    assert false <= 0.01 * 10


def test_noise_estimate_is_unbiased_on_mono8():
    rng = np.random.default_rng(5)
    img = quantise(noise_frame(rng, (1024, 1024), 30.0, 2.0))
    bg = estimate_background(img, 256, 32)
    # Quantisation adds 1/12 DN^2; ~1000 sample differences give ~2 % standard error.
    assert bg.sigma == pytest.approx(np.sqrt(4.0 + 1 / 12), rel=0.06)
    # Interquartile mean of 64 samples per tile: standard error ~1.2 sigma / 8 = 0.3 DN.
    assert np.abs(bg.level - 30.0).max() < 4 * 0.3
    assert abs(bg.level.mean() - 30.0) < 4 * 0.3 / 4  # 16 tiles


def test_background_level_from_frame_size_tables_equals_the_direct_interpolation():
    # ROI mode reads the level at its peaks through per-frame-size tables; the
    # numbers must be those of the bilinear formula exactly (ROI and full-frame
    # searches then clip the same border pixels), inside tiles, between tile
    # centres and in the extrapolated margin, on a grid with a gradient.
    rng = np.random.default_rng(7)
    shape = (700, 1000)
    ramp = np.add.outer(np.linspace(0.0, 30.0, shape[0]), np.linspace(0.0, 50.0, shape[1]))
    img = quantise(noise_frame(rng, shape, 20.0, 2.0) + ramp)
    bg = estimate_background(img, 128, 16)
    xy = np.stack([rng.integers(0, shape[1], 2000), rng.integers(0, shape[0], 2000)])
    xy[:, :4] = [[0, shape[1] - 1, 0, shape[1] - 1], [0, 0, shape[0] - 1, shape[0] - 1]]
    assert np.array_equal(bg.at_points(xy, shape), bg.at(xy[0], xy[1]))


def test_background_level_on_a_grid_of_pixels_equals_the_direct_interpolation():
    # The gradient path reads the level at its blocks' corners, a cross
    # product of columns and rows: the same numbers bit for bit, margins included.
    rng = np.random.default_rng(17)
    for dtype in (np.float32, np.float64):
        level = (20.0 + rng.normal(0.0, 3.0, (5, 7))).astype(dtype)
        bg = Background(level=level, tile=128, sigma=2.0)
        shape = (600, 850)
        xs = np.concatenate([[0, 849], rng.integers(0, 850, 40)])
        ys = np.concatenate([[0, 599], rng.integers(0, 600, 30)])
        grid = bg.at_grid(xs, ys, shape)
        xx, yy = np.meshgrid(xs, ys)
        assert grid.shape == (ys.size, xs.size)
        assert np.array_equal(grid.ravel(), bg.at(xx.ravel(), yy.ravel()))


def test_background_level_from_the_per_row_table_equals_the_direct_interpolation():
    # ROI mode reads its peaks' levels from the grid interpolated along x once
    # per background: the same numbers bit for bit, also after the frame size
    # changes (the table is rebuilt, not reused).
    # Levels with full mantissas (an estimate's are short sums of integers, whose
    # products with the weights happen to be exact even in float32).
    rng = np.random.default_rng(8)
    shape = (700, 1000)
    for dtype in (np.float32, np.float64):
        level = (20.0 + rng.normal(0.0, 3.0, (6, 8))).astype(dtype)
        bg = Background(level=level, tile=128, sigma=2.0)
        for size in (shape, (300, 450), shape):
            xy = np.stack([rng.integers(0, size[1], 2000), rng.integers(0, size[0], 2000)])
            xy[:, :4] = [[0, size[1] - 1, 0, size[1] - 1], [0, 0, size[0] - 1, size[0] - 1]]
            assert np.array_equal(bg.at_pixels(xy[0], xy[1], size), bg.at(xy[0], xy[1]))


def test_background_grid_is_padded_by_linear_extrapolation():
    # The level grid gets one tile on every side: 2 v[0] - v[1] before the
    # first tile and likewise after the last (the value itself on an axis of
    # one tile), columns first, then whole rows, so the corners extrapolate
    # the extrapolated columns. Compared bit for bit with that recipe, on
    # levels with full mantissas in both float widths.
    rng = np.random.default_rng(9)

    def extend(v, axis):
        first, last = np.take(v, [0], axis), np.take(v, [-1], axis)
        if v.shape[axis] > 1:
            first = 2 * first - np.take(v, [1], axis)
            last = 2 * last - np.take(v, [-2], axis)
        return np.concatenate([first, v, last], axis)

    for dtype in (np.float32, np.float64):
        for shape in ((6, 8), (2, 3), (1, 5), (4, 1), (1, 1)):
            level = (20.0 + rng.normal(0.0, 3.0, shape)).astype(dtype)
            grid = Background(level=level, tile=128, sigma=2.0)._padded()
            expected = extend(extend(level, 1), 0)
            assert grid.dtype == dtype and grid.shape == expected.shape
            assert np.array_equal(grid, expected), (dtype, shape)


def test_small_frames_get_a_denser_background_sample():
    # The default sample (every 32nd pixel, from 16 px in) finds nothing in a
    # frame under 18 px on a side, and only a handful of pixels under 128 px.
    # Such frames (8 px and up are accepted) are sampled at a quarter of their
    # smaller side: the noise sigma comes out right, pure noise gives no spots
    # where the centroid window (17 px) fits and the window's own clear error
    # where it does not, and a spot whose window fits is found.
    rng = np.random.default_rng(25)
    for shape in ((8, 8), (16, 16), (40, 17), (17, 40), (12, 300), (300, 9)):
        img = quantise(noise_frame(rng, shape, 20.0, 2.0))
        bg = estimate_background(img, 256, 32)
        assert bg.sigma == pytest.approx(np.sqrt(4.0 + 1 / 12), rel=0.5), shape
        if min(shape) >= 17:
            assert len(SpotDetector().detect(img)) == 0, shape
        else:
            try:
                assert len(SpotDetector().detect(img)) == 0, shape
            except DetectionError as e:
                assert "exceeds the" in str(e)
    fr = noise_frame(rng, (40, 17), 20.0, 2.0)
    add_spots(fr, [[8.3, 20.6]], 1.2, 100.0)
    d = SpotDetector().detect(quantise(fr))
    assert len(d) == 1 and np.allclose(d.uv[0], [8.3, 20.6], atol=0.1)
    with pytest.raises(DetectionError, match="2 px wide"):
        estimate_background(np.zeros((5, 1), np.uint8), 256, 32)


def test_isolated_hot_pixels_are_not_spots():
    rng = np.random.default_rng(6)
    fr = noise_frame(rng, (512, 512), 20.0, 2.0)
    hot = rng.integers(10, 500, (40, 2))
    fr[hot[:, 1], hot[:, 0]] = 250.0
    assert len(SpotDetector().detect(quantise(fr))) == 0


def test_glint_larger_than_max_area_is_rejected():
    rng = np.random.default_rng(7)
    fr = noise_frame(rng, (512, 512), 20.0, 2.0)
    yy, xx = np.mgrid[0:512, 0:512]
    fr[(xx - 150) ** 2 + (yy - 150) ** 2 < 30**2] = 255.0  # sun glint: ~2800 px
    add_spots(fr, [[400.3, 400.7]], 1.2, 100.0)
    d = SpotDetector(SpotParams(max_area=1000)).detect(quantise(fr))
    assert len(d) == 1
    assert np.allclose(d.uv[0], [400.3, 400.7], atol=0.1)


def test_streak_is_rejected_by_the_elongation_limit():
    rng = np.random.default_rng(8)
    fr = noise_frame(rng, (256, 256), 20.0, 2.0)
    for x in np.arange(60.0, 110.0, 0.5):
        add_spots(fr, [[x, 128.0]], 1.0, 8.0)
    add_spots(fr, [[200.4, 60.6]], 1.2, 100.0)
    d = SpotDetector().detect(quantise(fr))
    assert len(d) == 1 and np.allclose(d.uv[0], [200.4, 60.6], atol=0.1)


def test_fragments_closer_than_the_clustering_window_are_one_candidate():
    # Eq. 4: pixels closer than J merge; clusters further apart stay separate.
    x = np.array([10, 11, 13, 40, 41])
    y = np.array([10, 10, 11, 10, 10])
    label = cluster_points(x, y, 3.0)
    assert label[0] == label[1] == label[2]
    assert label[3] == label[4] != label[0]
    assert len(np.unique(cluster_points(x, y, 1.0))) == 3  # J = 1 px: only touching pixels


def test_clusters_are_the_8_connected_groups_of_occupied_cells():
    # Eq. 4 on the cell grid of side ceil(J): a cluster is an 8-connected group of
    # occupied cells (checked against scipy's labelling of the dense cell image),
    # and each cluster's label is the index of its first cell in row-major order.
    from scipy import ndimage

    rng = np.random.default_rng(11)
    for window in (1.0, 2.5, 3.0):
        c = int(np.ceil(window))
        for _ in range(40):
            side = int(rng.integers(4, 120))
            n = int(rng.integers(1, 300))
            x, y = rng.integers(0, side, n), rng.integers(0, side, n)
            label = cluster_points(x, y, window)
            occupied = np.zeros((side // c + 1, side // c + 1), bool)
            occupied[y // c, x // c] = True
            truth = ndimage.label(occupied, structure=np.ones((3, 3)))[0][y // c, x // c]
            # The same partition: label and truth determine each other.
            pairs = np.unique(np.stack([label, truth]), axis=1)
            assert len(np.unique(pairs[0])) == len(np.unique(pairs[1])) == pairs.shape[1]
            cells = np.unique((y // c) * (side // c + 1) + x // c)
            first = np.searchsorted(cells, (y // c) * (side // c + 1) + x // c)
            for lab in np.unique(label):
                assert lab == first[label == lab].min()


def test_two_lamps_far_apart_are_two_detections_and_close_ones_one():
    rng = np.random.default_rng(9)
    fr = noise_frame(rng, (256, 256), 20.0, 2.0)
    add_spots(fr, [[60.0, 60.0], [61.5, 60.0], [180.0, 180.0]], 1.0, 100.0)
    d = SpotDetector().detect(quantise(fr))
    assert len(d) == 2


def test_adaptive_threshold_follows_a_background_gradient():
    rng = np.random.default_rng(10)
    shape = (768, 768)
    c = random_centres(rng, 30, shape, 20, 40)
    fr = noise_frame(rng, shape, 0.0, 2.0) + np.linspace(20.0, 150.0, shape[1])[None, :]
    add_spots(fr, c, 1.2, 12 * 2.0)
    d = SpotDetector().detect(quantise(fr))
    idx, extra = match(d.uv, c, 2.0)
    assert (idx >= 0).all() and not extra.any()


def test_mono16_gives_the_same_centres_as_mono8():
    rng = np.random.default_rng(11)
    fr = noise_frame(rng, (256, 256), 20.0, 2.0)
    add_spots(fr, [[50.3, 70.8], [180.6, 200.1]], [1.0, 2.0], 80.0)
    img8 = quantise(fr)
    d8 = SpotDetector().detect(img8)
    d16 = SpotDetector().detect(img8.astype(np.uint16) * 256)
    assert len(d8) == len(d16) == 2
    order8, order16 = np.argsort(d8.uv[:, 0]), np.argsort(d16.uv[:, 0])
    assert np.allclose(d8.uv[order8], d16.uv[order16], atol=1e-6)


def test_fixed_threshold_keeps_only_spots_above_it():
    rng = np.random.default_rng(12)
    fr = noise_frame(rng, (256, 256), 20.0, 2.0)
    add_spots(fr, [[60.0, 60.0]], 1.2, 100.0)  # peak 120 DN
    add_spots(fr, [[180.0, 180.0]], 1.2, 30.0)  # peak 50 DN
    d = SpotDetector(SpotParams(threshold=80.0)).detect(quantise(fr))
    assert len(d) == 1 and np.allclose(d.uv[0], [60.0, 60.0], atol=0.1)


def test_spot_at_the_image_border_is_found():
    rng = np.random.default_rng(13)
    fr = noise_frame(rng, (128, 128), 20.0, 2.0)
    add_spots(fr, [[2.2, 64.4], [125.5, 3.1]], 1.0, 100.0)
    d = SpotDetector().detect(quantise(fr))
    idx, _ = match(d.uv, [[2.2, 64.4], [125.5, 3.1]], 0.5)
    assert (idx >= 0).all()


# --------------------------------------------------------------------------- ROI mode


def _roi_scene(seed=14, n=6):
    frames, truths = _spot_frames(
        seed, 1, n, (512, 512), 1.5, 30.0, background=20.0, noise=2.0, dtype=np.uint8
    )
    return frames[0], truths[0]


def test_roi_mode_finds_predicted_spots_exactly_as_full_frame():
    img, truth = _roi_scene()
    det = SpotDetector(SpotParams(full_frame_interval=100))
    full = det.detect(img)
    assert det.last_full_frame
    pred = truth + np.random.default_rng(0).normal(0, 2.0, truth.shape)
    roi = det.detect(img, pred)
    assert not det.last_full_frame
    assert len(roi) == len(full) == len(truth)
    a, b = np.lexsort(full.uv.T), np.lexsort(roi.uv.T)
    assert np.allclose(full.uv[a], roi.uv[b], atol=1e-9)


def test_roi_mode_and_full_frame_pick_the_same_peak_among_equal_brightest_pixels():
    # mono8 spots often have two brightest pixels of one value: both searches
    # take the first in raster order, so their windows and centroids agree.
    img, truth = _roi_scene(seed=15, n=8)
    img = img.copy()
    for u, v in np.rint(truth).astype(int):
        box = img[v - 2 : v + 3, u - 2 : u + 3]
        iy, ix = np.unravel_index(box.argmax(), box.shape)
        box[iy, ix + 1] = box[iy + 1, ix] = box[iy, ix]  # right and below: same value
    det = SpotDetector(SpotParams(full_frame_interval=100))
    full = det.detect(img)
    roi = det.detect(img, truth + np.random.default_rng(1).normal(0, 1.5, truth.shape))
    assert not det.last_full_frame
    assert len(roi) == len(full) == len(truth)
    a, b = np.lexsort(full.uv.T), np.lexsort(roi.uv.T)
    assert np.array_equal(full.uv[a], roi.uv[b])


def test_roi_mode_searches_the_full_frame_every_n_frames():
    img, truth = _roi_scene()
    det = SpotDetector(SpotParams(full_frame_interval=3))
    pattern = []
    for _ in range(7):
        det.detect(img, truth)
        pattern.append(det.last_full_frame)
    assert pattern == [True, False, False, True, False, False, True]


def test_roi_mode_falls_back_to_full_frame_when_a_target_is_lost():
    img, truth = _roi_scene()
    det = SpotDetector(SpotParams(full_frame_interval=100))
    det.detect(img)
    pred = np.vstack([truth, [[300.0, 20.0]]])  # nothing there
    found = det.detect(img, pred)
    assert det.last_full_frame
    assert len(found) == len(truth)


def test_roi_mode_sees_a_new_target_at_the_next_full_search():
    img, truth = _roi_scene()
    rng = np.random.default_rng(15)
    fr = noise_frame(rng, img.shape, 20.0, 2.0)
    add_spots(fr, truth, 1.5, 60.0)
    add_spots(fr, [[450.5, 450.5]], 1.5, 60.0)  # a new lamp, not predicted
    new = quantise(fr)
    det = SpotDetector(SpotParams(full_frame_interval=2))
    det.detect(img)
    assert len(det.detect(new, truth)) == len(truth)  # ROI: only the predicted ones
    assert len(det.detect(new, truth)) == len(truth) + 1  # full frame again


def test_predictions_outside_the_image_or_nan_are_ignored():
    img, truth = _roi_scene()
    det = SpotDetector(SpotParams(full_frame_interval=100))
    det.detect(img)
    pred = np.vstack([truth[:2], [[-50.0, 10.0], [10.0, 9000.0], [np.nan, 3.0]]])
    found = det.detect(img, pred)
    assert not det.last_full_frame
    assert len(found) == 2


def test_badly_shaped_predictions_are_refused():
    img, _ = _roi_scene()
    det = SpotDetector()
    for bad in (np.zeros((3, 3)), np.zeros(5), np.zeros((2, 2, 2))):
        with pytest.raises(DetectionError, match="predicted_uv"):
            det.detect(img, bad)


def test_flat_predictions_are_read_as_uv_pairs():
    img, truth = _roi_scene()
    pairs = SpotDetector(SpotParams(full_frame_interval=100))
    flat = SpotDetector(SpotParams(full_frame_interval=100))
    pairs.detect(img)
    flat.detect(img)
    a, b = pairs.detect(img, truth), flat.detect(img, truth.ravel().tolist())
    assert not pairs.last_full_frame and not flat.last_full_frame
    assert np.array_equal(a.uv, b.uv) and np.array_equal(a.intensity, b.intensity)


def test_factory_builds_the_configured_spot_detector():
    det = make_detector({"method": "spot", "spot": {"peak_sigma": 8.0}})
    assert isinstance(det, SpotDetector) and det.params.peak_sigma == 8.0


def test_trusted_detections_equal_validated_ones():
    # The detector's unchecked constructor builds what Detections() builds from
    # float64 arrays of the right shapes: the same values, read-only arrays.
    rng = np.random.default_rng(16)
    uv, area, flux = rng.normal(size=(5, 2)), rng.uniform(1, 9, 5), rng.uniform(10, 90, 5)
    ref = Detections(uv.copy(), area.copy(), flux.copy())
    fast = Detections._trusted(uv.T.copy().T, area, flux)  # a transposed view, as the detector's
    assert len(fast) == len(ref) == 5
    for name in ("uv", "area", "intensity"):
        a, b = getattr(fast, name), getattr(ref, name)
        assert a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b)
        assert not a.flags.writeable
    assert len(Detections._trusted(np.zeros((0, 2)), np.zeros(0), np.zeros(0))) == 0


def test_window_gather_by_flat_index_equals_slicing():
    # Windows gathered through the flat-index view are the image's n x n slices,
    # at every corner including the last row and column, for mono8 and mono16.
    rng = np.random.default_rng(17)
    for dtype in (np.uint8, np.uint16):
        img = rng.integers(0, 1000, (37, 53)).astype(dtype)
        h, w = img.shape
        for n in (1, 5, 17):
            x = np.r_[0, w - n, rng.integers(0, w - n + 1, 20)]
            y = np.r_[h - n, 0, rng.integers(0, h - n + 1, 20)]
            win = _patches(img, n)[y * w + x]
            assert win.dtype == dtype
            for k in range(x.size):
                assert np.array_equal(win[k], img[y[k] : y[k] + n, x[k] : x[k] + n])


def test_elongation_of_a_subset_of_clusters_equals_that_of_all():
    # The full-frame search measures only the clusters still in the running:
    # their ratios must be those computed with every cluster present, bit for bit.
    rng = np.random.default_rng(18)
    x = rng.integers(0, 400, 3000)
    y = rng.integers(0, 400, 3000)
    label = cluster_points(x, y, 3.0)
    area = np.bincount(label)
    every = _elongation(x, y, label, area)
    keep = rng.random(area.size) < 0.3
    sel = keep[label]
    some = _elongation(x[sel], y[sel], label[sel], area)
    assert np.array_equal(some[keep], every[keep])
    assert np.all(some[~keep] == 1.0)


def test_results_do_not_depend_on_the_opencv_thread_count():
    # OpenCV's passes over the frame split it among its threads; the
    # detections are the same with one thread as with two.
    cv2 = pytest.importorskip("cv2")
    frames, _ = _spot_frames(19, 2, 12, (600, 700), 1.5, 25.0, 20.0, 2.0, np.uint8)
    before = cv2.getNumThreads()
    try:
        found = {}
        for threads in (1, 2):
            cv2.setNumThreads(threads)
            det = SpotDetector()
            found[threads] = [det.detect(f) for f in frames]
    finally:
        cv2.setNumThreads(before)
    for a, b in zip(found[1], found[2]):
        assert len(a) == 12
        assert np.array_equal(a.uv, b.uv) and np.array_equal(a.intensity, b.intensity)


def test_foreground_listed_through_the_folded_frame_equals_the_direct_pass():
    # The full-frame search lists pixels above the level from a four-way fold
    # of the frame, read as 64-bit words; the list (positions, order, dtypes,
    # values) must be the direct threshold pass's, for heights that fold whole,
    # ones with rows left over and ones too short to fold, for folds of whole
    # words and ones that end inside a word (compared pixel by pixel), for
    # mono8 and mono16, and for nothing, a few and most pixels above the level
    # (a flooded fold takes the direct pass); with one OpenCV thread and with
    # two (OpenCV splits its passes over the frame among its threads).
    cv2 = pytest.importorskip("cv2")
    rng = np.random.default_rng(20)
    det = SpotDetector()
    direct_pass = det._above_direct
    fallbacks = []
    det._above_direct = lambda *a: fallbacks.append(1) or direct_pass(*a)
    before = cv2.getNumThreads()
    try:
        for threads in (1, 2):
            cv2.setNumThreads(threads)
            _check_folded_listing(det, direct_pass, fallbacks, rng)
    finally:
        cv2.setNumThreads(before)


def _check_folded_listing(det, direct_pass, fallbacks, rng):
    for dtype, top in ((np.uint8, 255), (np.uint16, 65535)):
        # Folds of (h // 4) * w pixels: 40 * 3334 is a whole number of 4-pixel
        # (mono16) words but not of 8-pixel (mono8) ones, 10 * 3333 of neither.
        shapes = ((256, 320), (264, 200), (263, 200), (97, 600), (7, 4000), (40, 3334), (41, 3333))
        for shape in shapes + ((3, 50),):
            img = rng.integers(0, 100, shape).astype(dtype)
            h, w = shape
            # Sparse bright pixels anywhere, in the last row (left over by the
            # fold when h is not a multiple of 8) and down one column, so that
            # several bands share fold pixels.
            img[rng.integers(0, h, 30), rng.integers(0, w, 30)] = rng.integers(150, top, 30)
            img[h - 1, rng.integers(0, w, 3)] = top - 1
            img[:, w // 2] = np.where(np.arange(h) % 5 == 0, top - 1, 0)
            for t in (0, 98, 200, top - 2, top - 1):
                fallbacks.clear()
                folded = det._above(img, t, top)
                assert bool(fallbacks) == (h < 1 << _FOLDS or t < 100), (shape, t)
                direct = direct_pass(img, t, top)
                if direct is None:
                    assert folded is None
                    continue
                assert folded is not None
                for a, b in zip(folded, direct):
                    assert a.dtype == b.dtype and np.array_equal(a, b)


def test_centred_refinement_equals_the_general_path(monkeypatch):
    # ROI mode and border-free full-frame candidates are refined by a path
    # without the general one's branches; it must give the same detections,
    # bit for bit, including windows with a bright border pixel (the clipped
    # background), spots too faint to keep, and more spots than max_spots.
    rng = np.random.default_rng(21)
    calls = []
    centred = SpotDetector._refine_centred
    monkeypatch.setattr(
        SpotDetector, "_refine_centred", lambda self, *a: calls.append(1) or centred(self, *a)
    )
    for max_spots in (64, 3):
        det = SpotDetector(SpotParams(max_spots=max_spots))
        frames, truths = _spot_frames(22, 3, 12, (300, 400), 1.5, 25.0, 20.0, 2.0, np.uint8)
        for img, c in zip(frames, truths):
            det.detect(img)
            calls.clear()  # the full-frame search's own refinement
            bg = det.background
            pos = np.rint(c.T).astype(np.int64)
            pos = np.concatenate([pos, rng.integers(40, 260, (2, 4))], axis=1)  # noise peaks
            img = img.copy()
            img[pos[1, 0] + 8, pos[0, 0] - 3] = 255  # on the first window's border
            half = det.params.window
            win = _patches(img, 2 * half + 1)[(pos[1] - half) * img.shape[1] + pos[0] - half]
            area = np.arange(pos.shape[1], dtype=np.float64) + 5.0
            level = bg.at_points(pos, img.shape)
            fast = det._refine_windows(win, None, pos, area.copy(), bg, level)
            assert calls.pop()  # taken by the centred path
            general = det._refine_windows(win, None, pos, area.copy(), bg, None)
            assert not calls
            assert 0 < len(fast) <= max_spots
            for name in ("uv", "area", "intensity"):
                a, b = getattr(fast, name), getattr(general, name)
                assert a.dtype == b.dtype and np.array_equal(a, b)


def _exact_listing(img, bg, ks):
    """Every pixel above bg.at(x, y) + ks, by brute force: (N, 2) x, y in raster order and values."""
    h, w = img.shape
    yy, xx = np.divmod(np.arange(h * w), w)
    idx = np.flatnonzero(img.ravel() > bg.at_points(np.stack([xx, yy]), img.shape) + ks)
    return np.stack([xx[idx], yy[idx]], axis=1), img.ravel()[idx]


def test_gradient_listing_compares_each_pixel_with_its_own_threshold():
    # With a background gradient every pixel is compared with its own level
    # + k sigma, exactly as Background.at_points gives it (ROI mode's level):
    # the per-block bounds and folds of the fast path, and the threshold-map
    # fallback, must list the brute-force set, in raster order, with values.
    # Gradients along either axis, radial vignetting and a steep ramp (whose
    # fold is flooded: the fallback); tiles whose half is a multiple of 4 px
    # and one whose is not (the fallback); heights with rows left over by the
    # fold of four and widths that end inside a block and inside a word.
    rng = np.random.default_rng(23)
    det = SpotDetector()
    fallback = det._above_map
    used = []
    det._above_map = lambda *a: used.append(1) or fallback(*a)
    cases = [
        # shape, (tile, step), gradient (DN over the frame), axis
        ((256, 384), (64, 8), 12.0, 1),
        ((262, 390), (64, 8), 12.0, 0),
        ((301, 403), (96, 16), 15.0, "radial"),
        ((200, 330), (100, 10), 12.0, 1),
        ((256, 320), (64, 8), 300.0, 1),
    ]
    for dtype, scale in ((np.uint8, 1), (np.uint16, 200)):
        for shape, (tile, step), span, axis in cases:
            h, w = shape
            if axis == "radial":
                yy, xx = np.mgrid[0:h, 0:w]
                ramp = -span * (((xx - w / 2) / w) ** 2 + ((yy - h / 2) / h) ** 2) * 2
            else:
                ramp = np.linspace(0.0, span, shape[axis])
                ramp = ramp[None, :] if axis == 1 else ramp[:, None]
            fr = (noise_frame(rng, shape, 30.0, 2.0) + ramp) * scale
            add_spots(fr, random_centres(rng, 5, shape, 10, 10), 1.5, 20.0 * scale)
            img = quantise(fr, dtype)
            bg = estimate_background(img, tile, step)
            top = np.iinfo(dtype).max
            ks = 4.0 * bg.sigma
            expected = _exact_listing(img, bg, ks)
            used.clear()
            fast = det._above_gradient(img, bg, ks, top)
            want_fallback = tile % 8 != 0 or span > 100
            assert bool(used) == want_fallback, (shape, tile, span)
            for got in (fast, det._above_map(img, bg, ks, top)):
                assert got is not None
                for a, b in zip(got, expected):
                    assert np.array_equal(a, b), (dtype, shape, tile, axis)
                assert got[0].dtype == np.int32 and got[1].dtype == dtype


def test_threshold_map_is_the_exact_threshold_to_float32_rounding():
    # The fallback lists pixels above the float32 map less a slack of 1e-5 of
    # the top value; the map must stay well within it of the exact threshold.
    rng = np.random.default_rng(24)
    for dtype, span in ((np.uint8, 200.0), (np.uint16, 60000.0)):
        shape = (256, 384)
        fr = noise_frame(rng, shape, 0.0, 2.0) + np.linspace(0.0, span, shape[1])[None, :]
        img = quantise(fr, dtype)
        bg = estimate_background(img, 64, 8)
        yy, xx = np.divmod(np.arange(img.size), shape[1])
        exact = bg.at_points(np.stack([xx, yy]), shape) + 4.0 * bg.sigma
        m = bg.threshold_map(shape, 4.0).ravel()
        assert np.abs(m - exact).max() < 0.1 * 1e-5 * (np.iinfo(dtype).max + 1)
