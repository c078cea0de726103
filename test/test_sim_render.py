"""Simulated images: spots land where the lens model puts them, with the physics asked for."""

from __future__ import annotations

import numpy as np
import pytest

from uav_camera_array.camera import Intrinsics, Pose
from uav_camera_array.sim.render import CameraRenderer, disc_window, pixel_weights, spot_window
from uav_camera_array.sim.scenario import CameraSpec, Glint, SceneSpec, UavSpec
from uav_camera_array.sim.trajectory import Circle

DUMMY = Circle([0, 0, 50], radius=1.0, speed=1.0)


def camera(model="plumb_bob", fx=400.0, D=None, w=320, h=240, target=(0.0, 100.0, 0.0)):
    intr = Intrinsics.create(w, h, fx, model=model, D=D, name="c")
    return CameraSpec("c", intr, Pose.look_at([0.0, 0.0, 0.0], target), rate=10.0)


def centroid(img: np.ndarray, uv: np.ndarray, background: float, half: int = 6) -> np.ndarray:
    x0, y0 = int(round(uv[0])) - half, int(round(uv[1])) - half
    win = img[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1].astype(np.float64) - background
    yy, xx = np.mgrid[y0 : y0 + 2 * half + 1, x0 : x0 + 2 * half + 1]
    return np.array([(win * xx).sum(), (win * yy).sum()]) / win.sum()


def test_pixel_weights_integrate_the_gaussian_and_centre_on_the_true_position():
    w = pixel_weights(10.37, 0.8, 0, 21)
    assert w.sum() == pytest.approx(1.0, abs=1e-12)
    # E[round(X)] differs from the mean only by ~exp(-2 pi^2 sigma^2) = 3e-6 px at 0.8 px
    assert (w * np.arange(21)).sum() == pytest.approx(10.37, abs=1e-5)


def test_spot_window_is_sub_pixel_exact_in_both_axes():
    x0, y0, patch = spot_window(50.25, 30.8, 1.1, 100, 80)
    yy, xx = np.mgrid[y0 : y0 + patch.shape[0], x0 : x0 + patch.shape[1]]
    assert patch.sum() == pytest.approx(1.0, abs=1e-6)  # tails beyond 4 sigma
    assert (patch * xx).sum() / patch.sum() == pytest.approx(50.25, abs=1e-5)
    assert (patch * yy).sum() / patch.sum() == pytest.approx(30.8, abs=1e-5)


def test_spot_window_outside_the_image_is_none_and_edges_are_cut():
    assert spot_window(-20.0, 10.0, 1.0, 100, 80) is None
    x0, y0, patch = spot_window(0.2, 79.6, 1.0, 100, 80)
    assert x0 == 0 and y0 + patch.shape[0] == 80


def test_nir_spot_centroid_matches_the_projection():
    spec = camera()
    scene = SceneSpec(mode="nir", background=2.0, read_noise=0.5, gain=0.05, psf_sigma=0.9)
    r = CameraRenderer(spec, scene, np.random.default_rng(0))
    X = np.array([[3.3, 100.0, 2.1]])
    img, uv = r.render(0.0, X, np.array([True]), [UavSpec(1, DUMMY, lamp=3000.0)])
    np.testing.assert_allclose(uv[0], spec.camera.project(X)[0])
    # ~3000 DN spread over ~10 px: shot noise (0.05 DN/e-) and 0.5 DN read noise give
    # a centroid error of a few hundredths of a pixel; quantisation adds ~0.01 px
    np.testing.assert_allclose(centroid(img, uv[0], 2.0), uv[0], atol=0.05)


def test_fisheye_spots_follow_the_fisheye_model():
    spec = camera(
        "equidistant", fx=100.0, D=[0.05, -0.01, 0.002, 0.0], w=400, h=400, target=(0.0, 0.0, 100.0)
    )
    scene = SceneSpec(mode="nir", read_noise=0.3, gain=0.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(1))
    X = np.array([[80.0, 30.0, 30.0]])  # ~70 deg off the optical axis
    img, uv = r.render(0.0, X, np.array([True]), [UavSpec(1, DUMMY, lamp=200.0)])
    theta = np.degrees(np.arccos(spec.camera.world_to_camera(X)[0, 2] / np.linalg.norm(X)))
    assert theta > 65
    np.testing.assert_allclose(centroid(img, uv[0], 0.0), uv[0], atol=0.05)


def test_lamp_signal_falls_with_the_square_of_range():
    spec = camera(fx=600.0)
    scene = SceneSpec(mode="nir", read_noise=0.0, gain=0.0, reference_range=100.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(2))
    sums = []
    for rng_m in (100.0, 200.0):
        img, uv = r.render(
            0.0, np.array([[0.0, rng_m, 0.0]]), np.array([True]), [UavSpec(1, DUMMY, lamp=800.0)]
        )
        sums.append(img.astype(float).sum())
    # no noise: only quantisation (+-0.5 DN on ~30 pixels) separates the sums from 800, 200
    assert sums[0] == pytest.approx(800.0, abs=10) and sums[1] == pytest.approx(200.0, abs=10)


def test_bright_spots_saturate_instead_of_wrapping():
    spec = camera()
    scene = SceneSpec(mode="nir", read_noise=0.5, gain=0.05, saturation=200.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(3))
    img, uv = r.render(
        0.0, np.array([[0.0, 30.0, 0.0]]), np.array([True]), [UavSpec(1, DUMMY, lamp=1e6)]
    )
    assert img.max() == 200 and img.dtype == np.uint8
    assert (img >= 200).sum() > 4  # a saturated blob, not a single pixel


def test_nir_background_has_the_asked_level_and_noise():
    spec = camera()
    scene = SceneSpec(mode="nir", background=10.0, read_noise=1.5, gain=0.0)
    img = CameraRenderer(spec, scene, np.random.default_rng(4)).background(0.0).astype(float)
    # 76800 pixels: mean to ~0.01 DN; quantisation adds 1/12 DN^2 of variance
    assert img.mean() == pytest.approx(10.0, abs=0.05)
    assert img.std() == pytest.approx(np.sqrt(1.5**2 + 1 / 12), rel=0.03)


def test_inactive_and_behind_camera_uavs_are_not_drawn():
    spec = camera()
    scene = SceneSpec(mode="nir", read_noise=0.0, gain=0.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(5))
    uavs = [UavSpec(1, DUMMY, lamp=1000.0), UavSpec(2, DUMMY, lamp=1000.0)]
    X = np.array([[0.0, 100.0, 0.0], [0.0, -100.0, 0.0]])
    img, uv = r.render(0.0, X, np.array([False, True]), uavs)
    assert img.max() == 0 and np.isnan(uv).all()


def test_dark_frames_show_no_targets():
    spec = camera()
    scene = SceneSpec(mode="nir", read_noise=0.3, gain=0.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(6))
    img, _ = r.render(
        0.0,
        np.array([[0.0, 100.0, 0.0]]),
        np.array([True]),
        [UavSpec(1, DUMMY, lamp=5000.0)],
        dark=True,
    )
    assert img.max() <= 3  # read noise only: 0.3 DN rms


def test_rendering_is_reproducible_from_the_seed():
    spec = camera()
    scene = SceneSpec(
        mode="nir",
        background=3.0,
        read_noise=1.0,
        glints=(Glint(flux=500.0, uv=(30.0, 40.0), flicker=0.3),),
    )
    X, act, uavs = np.array([[1.0, 100.0, 0.0]]), np.array([True]), [UavSpec(1, DUMMY, lamp=2000.0)]
    a = [
        CameraRenderer(spec, scene, np.random.default_rng(9)).render(t, X, act, uavs)[0]
        for t in (0.0, 0.1)
    ]
    b = [
        CameraRenderer(spec, scene, np.random.default_rng(9)).render(t, X, act, uavs)[0]
        for t in (0.0, 0.1)
    ]
    c = CameraRenderer(spec, scene, np.random.default_rng(10)).render(0.0, X, act, uavs)[0]
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert not np.array_equal(a[0], c)


def test_world_glints_appear_where_every_camera_projects_them():
    spec = camera()
    P = (5.0, 100.0, -3.0)
    scene = SceneSpec(
        mode="nir", read_noise=0.0, gain=0.0, glints=(Glint(flux=1000.0, position=P),)
    )
    img, _ = CameraRenderer(spec, scene, np.random.default_rng(11)).render(
        0.0, np.zeros((0, 3)), np.zeros(0, bool), []
    )
    uv = spec.camera.project(np.array([P]))[0]
    np.testing.assert_allclose(centroid(img, uv, 0.0), uv, atol=0.02)


def test_moving_image_glints_move_at_their_pixel_velocity():
    spec = camera()
    g = Glint(flux=1000.0, uv=(100.0, 100.0), velocity=(20.0, -10.0), start=1.0, camera="c")
    r = CameraRenderer(
        spec,
        SceneSpec(mode="nir", read_noise=0.0, gain=0.0, glints=(g,)),
        np.random.default_rng(12),
    )
    before, _ = r.render(0.5, np.zeros((0, 3)), np.zeros(0, bool), [])
    after, _ = r.render(3.0, np.zeros((0, 3)), np.zeros(0, bool), [])
    assert before.max() == 0
    np.testing.assert_allclose(
        centroid(after, np.array([140.0, 80.0]), 0.0), [140.0, 80.0], atol=0.02
    )


def test_visible_silhouettes_are_dark_and_grow_as_the_uav_approaches():
    spec = camera(target=(0.0, 100.0, 30.0))
    scene = SceneSpec(mode="visible", read_noise=0.0, gain=0.0, cloud_cover=0.0, uav_contrast=0.8)
    r = CameraRenderer(spec, scene, np.random.default_rng(13))
    sky = r.background(0.0).astype(float)
    dark_px = []
    for rng_m in (200.0, 50.0):
        X = np.array([[0.0, rng_m, rng_m * 0.3]])
        img, uv = r.render(0.0, X, np.array([True]), [UavSpec(1, DUMMY, size=2.0)])
        diff = sky - img.astype(float)
        assert diff.max() > 0.5 * 0.8 * sky.mean()  # strongly darker than the sky
        dark_px.append((diff > 0.25 * 0.8 * sky.mean()).sum())
    # disc radius f * size / 2 / R: 2 px at 200 m, 8 px at 50 m -> area x16
    assert dark_px[1] > 8 * dark_px[0]


def test_tiny_silhouettes_fade_rather_than_vanish():
    _, _, cover = disc_window(20.0, 20.0, 0.2, 0.8, 40, 40)
    assert cover.sum() == pytest.approx(np.pi * 0.2**2, rel=1e-6)


def test_visible_sky_is_brighter_at_the_horizon_and_clouds_drift():
    spec = camera(target=(0.0, 100.0, 20.0))
    scene = SceneSpec(mode="visible", read_noise=0.0, gain=0.0, sky_zenith=120.0, sky_horizon=200.0, ground=50.0,
                      cloud_cover=0.5, cloud_drift=(10.0, 0.0))  # fmt: skip
    r = CameraRenderer(spec, scene, np.random.default_rng(14))
    clear = CameraRenderer(spec, SceneSpec(mode="visible", read_noise=0.0, gain=0.0, sky_zenith=120.0,
                                           sky_horizon=200.0, ground=50.0, cloud_cover=0.0), np.random.default_rng(14))  # fmt: skip
    sky = clear.background(0.0).astype(float)
    # rows at the top look higher (bluer, darker) than rows near the horizon; below it, ground
    horizon_row = int(round(spec.camera.project(np.array([[0.0, 1e5, 0.0]]))[0, 1]))
    assert sky[0].mean() < sky[horizon_row - 5].mean()
    assert sky[-1].mean() == pytest.approx(50.0, abs=1)
    a, b = r.background(0.0).astype(float), r.background(1.0).astype(float)
    shifted = np.roll(a, 10, axis=1)  # 10 px/s for 1 s
    top = slice(0, horizon_row - 10)
    assert np.abs(b[top, 20:] - shifted[top, 20:]).mean() < 0.1 * np.abs(b[top] - a[top]).mean()


def test_sixteen_bit_scenes_render_mono16_with_their_own_saturation():
    spec = camera()
    scene = SceneSpec(
        mode="nir", bits=16, saturation=4095.0, background=40.0, read_noise=3.0, gain=0.5
    )
    r = CameraRenderer(spec, scene, np.random.default_rng(15))
    img, uv = r.render(
        0.0, np.array([[0.0, 20.0, 0.0]]), np.array([True]), [UavSpec(1, DUMMY, lamp=1e6)]
    )
    assert img.dtype == np.uint16 and img.max() == 4095  # a 12-bit sensor in mono16
    assert 30 < np.median(img) < 50


def test_very_bright_lamps_bloom_round_not_square():
    spec = camera()
    scene = SceneSpec(mode="nir", read_noise=0.0, gain=0.0, psf_sigma=2.0)
    r = CameraRenderer(spec, scene, np.random.default_rng(16))
    img, uv = r.render(
        0.0, np.array([[0.0, 5.0, 0.0]]), np.array([True]), [UavSpec(1, DUMMY, lamp=1e8)]
    )
    # 1e8 DN at 100 m is 4e10 DN at 5 m: saturated out to r = sigma sqrt(2 ln(peak / 255)),
    # ~11.7 px, well beyond a 4-sigma (8 px) window
    flux, sigma = 1e8 * (100.0 / 5.0) ** 2, 2.0
    expected = sigma * np.sqrt(2 * np.log(flux / (2 * np.pi * sigma**2) / 255))
    sat = img >= 255
    yy, xx = np.nonzero(sat)
    radii = np.hypot(xx - uv[0, 0], yy - uv[0, 1])
    assert radii.max() == pytest.approx(expected, abs=1.0)
    # round: the saturated area is that of a disc, not of a clipped square
    assert sat.sum() == pytest.approx(np.pi * expected**2, rel=0.1)
