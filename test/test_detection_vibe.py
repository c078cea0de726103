"""ViBe detector: UAVs against a drifting-cloud sky, regional merging, ghosts, illumination, seeds."""

from __future__ import annotations

import numpy as np
import pytest
from render_helpers import SkyScene, quantise

from uav_camera_array.config import ConfigError
from uav_camera_array.detection import VibeDetector, VibeParams, make_detector

WARMUP = 20  # frames for the ghosts of UAVs present in the first frame to separate and heal


def _score(scene: SkyScene, detector: VibeDetector, frames: int, change_at: int | None = None):
    """(hits, truths, false blobs, evaluated frames): a hit lies within the UAV's outline."""
    hits = truths = false = evaluated = 0
    for t in range(frames):
        if change_at is not None and t == change_at:
            scene.gain = 0.7  # a cloud over the sun
        d = detector.detect(scene.frame(t))
        if t < WARMUP:
            continue
        truth = scene.uav_positions(t)
        radius = np.maximum(scene.size / 2, 5.0)
        if len(d):
            dist = np.hypot(*(d.uv[None, :, :] - truth[:, None, :]).transpose(2, 0, 1))
            near = dist <= radius[:, None]
            hits += int(near.any(axis=1).sum())
            false += int((~near.any(axis=0)).sum())
        truths += len(truth)
        evaluated += 1
    return hits, truths, false, evaluated


@pytest.mark.parametrize("seed", [0, 1])
def test_recall_and_false_blobs_on_sky_with_drifting_clouds(seed):
    scene = SkyScene(
        np.random.default_rng(seed), shape=(270, 480), n_uavs=3, size_px=(6.0, 40.0), frames=100
    )
    hits, truths, false, n = _score(scene, VibeDetector(), 100)
    assert hits / truths >= 0.98
    assert false / n <= 0.5


def test_smallest_uavs_are_found():
    scene = SkyScene(
        np.random.default_rng(2), shape=(270, 480), n_uavs=3, size_px=(6.0, 7.0), frames=60
    )
    hits, truths, false, n = _score(scene, VibeDetector(), 60)
    assert hits / truths >= 0.98 and false / n <= 0.5


def test_sudden_illumination_change_does_not_flood_the_frame():
    scene = SkyScene(np.random.default_rng(3), shape=(270, 480), n_uavs=2, frames=80)
    det = VibeDetector()
    hits, truths, false, n = _score(scene, det, 80, change_at=40)
    assert det.adaptations == 1  # detected and answered by rescaling the model
    assert hits / truths >= 0.98 and false / n <= 0.5


def test_a_completely_new_scene_reinitialises_the_model():
    rng = np.random.default_rng(4)
    det = VibeDetector()
    sky = quantise(np.full((120, 160), 150.0) + rng.normal(0, 1.5, (120, 160)))
    det.detect(sky)
    det.detect(sky)
    # Same median brightness, different picture (the camera was bumped).
    bumped = quantise(np.where(np.indices((120, 160)).sum(axis=0) % 40 < 20, 110.0, 190.0))
    assert len(det.detect(bumped)) == 0
    assert det.reinitialisations == 1
    assert len(det.detect(bumped)) == 0


def test_propeller_pieces_merge_into_one_target():
    rng = np.random.default_rng(5)
    base = np.full((200, 300), 170.0)
    det = VibeDetector()
    det.detect(quantise(base + rng.normal(0, 1.5, base.shape)))
    img = base.copy()
    # Four rotor discs 6 px apart (edge to edge), no body: merge distance is 8 px.
    for dx, dy in ((-5, -5), (5, -5), (-5, 5), (5, 5)):
        img[100 + dy - 2 : 100 + dy + 2, 80 + dx - 2 : 80 + dx + 2] = 60.0
    img[98:103, 218:223] = 60.0  # a second, compact UAV far away
    d = det.detect(quantise(img + rng.normal(0, 1.5, base.shape)))
    assert len(d) == 2
    order = np.argsort(d.uv[:, 0])
    assert np.allclose(d.uv[order[0]], [79.5, 99.5], atol=0.6)
    assert d.area[order[0]] >= 4 * 16


def test_ghost_of_a_uav_in_the_first_frame_is_healed():
    rng = np.random.default_rng(6)
    base = np.full((150, 300), 170.0)

    def frame(x):
        img = base.copy()
        img[70:82, x - 6 : x + 6] = 60.0
        return quantise(img + rng.normal(0, 1.5, base.shape))

    det = VibeDetector()
    det.detect(frame(50))  # the model learns the UAV as background
    for t in range(1, 30):
        d = det.detect(frame(50 + 4 * t))
    assert len(d) == 1 and abs(d.uv[0, 0] - (50 + 4 * 29 - 0.5)) < 1.0
    # Where the UAV started there is sky, and the model knows it again.
    assert (det.model[:, 76, 50] > 150).mean() > 0.9


def test_runs_repeat_exactly_with_the_same_seed():
    def run(seed):
        scene = SkyScene(np.random.default_rng(7), shape=(120, 200), n_uavs=1, frames=30)
        det = VibeDetector(VibeParams(seed=seed))
        out = [det.detect(scene.frame(t)).uv.copy() for t in range(30)]
        return out, det.model.copy()

    a, model_a = run(0)
    b, model_b = run(0)
    _, model_c = run(1)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert np.array_equal(model_a, model_b)
    assert not np.array_equal(model_a, model_c)


def test_first_frame_builds_the_model_and_reports_nothing():
    scene = SkyScene(np.random.default_rng(8), shape=(120, 200), n_uavs=2, frames=5)
    det = VibeDetector()
    img = scene.frame(0)
    assert len(det.detect(img)) == 0
    assert det.model.shape == (20, 120, 200)
    # One-frame initialisation: every sample is the value of a pixel of the 3x3 neighbourhood.
    pad = np.pad(img, 1, mode="reflect")
    neighbours = np.stack(
        [pad[1 + dy : 121 + dy, 1 + dx : 201 + dx] for dy in (-1, 0, 1) for dx in (-1, 0, 1)]
    )
    assert (det.model[:, None] == neighbours[None]).any(axis=1).all()
    # ... and the samples are not all the centre value.
    assert (det.model != img[None]).mean() > 0.3


def test_mono16_frames_are_used_through_their_top_8_bits():
    scene = SkyScene(
        np.random.default_rng(9), shape=(120, 200), n_uavs=1, size_px=(20.0, 25.0), frames=40
    )
    det8, det16 = VibeDetector(), VibeDetector()
    for t in range(40):
        img = scene.frame(t)
        d8 = det8.detect(img)
        d16 = det16.detect(img.astype(np.uint16) * 256)
    assert np.array_equal(d8.uv, d16.uv)


def test_inconsistent_settings_are_refused_naming_the_parameter():
    with pytest.raises(ConfigError, match="min_matches"):
        make_detector({"method": "vibe", "vibe": {"samples": 4, "min_matches": 6}})
    with pytest.raises(ConfigError, match="vibe.radius"):
        make_detector({"method": "vibe", "vibe": {"radius": 0}})


def test_polarity_selects_dark_silhouettes_or_both():
    rng = np.random.default_rng(10)
    base = np.full((120, 200), 150.0)

    def frame(with_targets):
        img = base.copy()
        if with_targets:
            img[40:50, 40:50] = 60.0  # dark UAV
            img[40:50, 140:150] = 240.0  # something bright
        return quantise(img + rng.normal(0, 1.5, base.shape))

    found = {}
    for polarity in ("dark", "bright", "both"):
        det = VibeDetector(VibeParams(polarity=polarity))
        det.detect(frame(False))
        found[polarity] = sorted(np.round(det.detect(frame(True)).uv[:, 0]).tolist())
    assert found == {"dark": [44.0], "bright": [144.0], "both": [44.0, 144.0]}


def _brute_force_foreground(det: VibeDetector, img: np.ndarray) -> np.ndarray:
    """ViBe's classification by definition: fewer than #min of the N samples within R."""
    p = det.params
    close = np.abs(det.model.astype(np.int16) - img.astype(np.int16)) < p.radius
    return close.sum(axis=0) < p.min_matches


@pytest.mark.parametrize("noise, changed_share", [(2.0, 0.002), (8.0, 0.4)])
def test_early_stop_classification_equals_comparing_every_sample(noise, changed_share):
    # Few undecided pixels take the sparse path (remaining samples gathered by
    # index), many the dense one: both must give the full comparison's mask.
    rng = np.random.default_rng(11)
    det = VibeDetector()
    det.initialise(quantise(np.full((96, 160), 120.0) + rng.normal(0, noise, (96, 160))))
    img = quantise(np.full((96, 160), 120.0) + rng.normal(0, noise, (96, 160)))
    far = rng.random(img.shape) < changed_share
    img[far] = quantise(rng.uniform(0, 255, far.sum()))
    fg = det._classify(img)
    assert set(np.unique(fg)) <= {0, 255}
    assert np.array_equal(fg > 0, _brute_force_foreground(det, img))


def test_update_is_conservative_random_and_propagates_to_one_neighbour():
    det = VibeDetector(VibeParams(seed=3))
    h, w = 200, 300
    det.detect(np.full((h, w), 100, np.uint8))  # every sample is 100
    # Background everywhere (within R of 100), each pixel's value distinct from
    # its 8 neighbours' so a propagated value tells its direction; plus a dark
    # foreground square whose value must reach no model (conservative update).
    yy, xx = np.indices((h, w))
    img = (101 + (7 * xx + 3 * yy) % 16).astype(np.uint8)
    img[50:80, 50:80] = 20
    det.detect(img)
    changed = det.model != 100
    assert not (det.model == 20).any()
    planes = np.flatnonzero(changed.any(axis=(1, 2)))
    assert 1 <= planes.size <= 2  # one plane for the own update, one for propagation
    # Own updates write the pixel's value; the others all come from one neighbour direction.
    k, y, x = np.nonzero(changed)
    own = det.model[k, y, x] == img[y, x]
    dirs = set()
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            ys, xs = np.clip(y[~own] - dy, 0, h - 1), np.clip(x[~own] - dx, 0, w - 1)
            if (dy, dx) != (0, 0) and np.array_equal(det.model[k, y, x][~own], img[ys, xs]):
                dirs.add((dy, dx))
    assert len(dirs) == 1
    # Each background pixel updates itself with probability 1/phi and, independently,
    # a neighbour with 1/phi: about 2/phi of the pixels are written (binomial spread).
    expected = 2 * (h * w - 30 * 30) / det.params.subsampling
    assert abs(changed.sum() - expected) < 5 * np.sqrt(expected) + 2 * (h + w)


def _coded_frame(h: int, w: int) -> np.ndarray:
    """A frame in which a sample's value names the neighbour it was drawn from.

    7*dx + 3*dy differs mod 16 for the 9 cells of a 3x3 neighbourhood.
    """
    yy, xx = np.indices((h, w))
    return (100 + (7 * xx + 3 * yy) % 16).astype(np.uint8)


def _neighbour_cells(model: np.ndarray, img: np.ndarray) -> np.ndarray:
    """For each sample of the inner pixels of a :func:`_coded_frame`: its neighbour, 0..8 (-1: none)."""
    inner = model[:, 1:-1, 1:-1].astype(np.int64) - img[1:-1, 1:-1]
    code = {
        (7 * dx + 3 * dy) % 16: 3 * (dy + 1) + (dx + 1) for dy in (-1, 0, 1) for dx in (-1, 0, 1)
    }
    lookup = np.full(16, -1)
    lookup[list(code)] = list(code.values())
    return lookup[inner % 16]


def test_initialisation_picks_each_neighbour_uniformly_and_independently_per_sample():
    h, w = 200, 300
    img = _coded_frame(h, w)
    det = VibeDetector(VibeParams(seed=5))
    det.initialise(img)
    cell = _neighbour_cells(det.model, img)
    assert (cell >= 0).all()
    # The samples read shifted windows of one table of picks: independent per
    # pixel, but the frame's counts rest on about one image's worth of draws.
    tol = 5 * np.sqrt(1 / 9 * 8 / 9 / (h * w))
    share = np.bincount(cell.ravel(), minlength=9) / cell.size
    assert np.abs(share - 1 / 9).max() < tol
    # Two samples of a pixel pick the same neighbour as often as independent draws do.
    assert abs((cell[:-1] == cell[1:]).mean() - 1 / 9) < tol


def test_a_small_region_is_initialised_from_its_neighbours_uniformly_too():
    # The ghost-healing path: regions this small draw every pick directly.
    from uav_camera_array.detection.vibe import _DIRECT_INIT_PIXELS, _init_samples

    h, w = 24, 30
    assert h * w <= _DIRECT_INIT_PIXELS
    img = _coded_frame(h, w)
    n = 400
    model = _init_samples(img, n, np.random.default_rng(3))
    assert model.shape == (n, h, w) and model.dtype == np.uint8
    cell = _neighbour_cells(model, img)
    assert (cell >= 0).all()
    tol = 5 * np.sqrt(1 / 9 * 8 / 9 / cell.size)
    share = np.bincount(cell.ravel(), minlength=9) / cell.size
    assert np.abs(share - 1 / 9).max() < tol
    # Independent draws: two samples of a pixel agree as often as chance says.
    assert abs((cell[:-1] == cell[1:]).mean() - 1 / 9) < 5 * np.sqrt(1 / 9 * 8 / 9 / cell[1:].size)
