"""Frame sanitising: what detectors accept, convert (with one warning) and refuse (naming why)."""

from __future__ import annotations

import logging

import numpy as np
import pytest
from render_helpers import add_spots, noise_frame, quantise

from uav_camera_array.detection import DetectionError, FrameSanitizer, make_detector
from uav_camera_array.errors import UserError


def _frame(shape=(64, 80), dtype=np.uint8):
    return (np.arange(np.prod(shape)) % 200).reshape(shape).astype(dtype)


def test_mono8_and_mono16_pass_through_unchanged():
    s = FrameSanitizer()
    for dtype in (np.uint8, np.uint16):
        img = _frame(dtype=dtype)
        out, _ = s(img)
        assert out.dtype == dtype and np.array_equal(out, img)


def test_colour_is_converted_to_grey_with_one_warning(caplog):
    s = FrameSanitizer("cam0")
    bgr = np.dstack([_frame(), _frame(), _frame()])
    with caplog.at_level(logging.WARNING):
        out1, _ = s(bgr)
        out2, _ = s(bgr)
        s(np.dstack([_frame()] * 4))  # BGRA, same warning family
    assert out1.shape == (64, 80) and out1.dtype == np.uint8
    assert np.array_equal(out1, _frame()) and np.array_equal(out2, out1)
    assert len([r for r in caplog.records if "grey" in r.getMessage()]) == 1


def test_single_channel_3d_frame_is_squeezed():
    out, _ = FrameSanitizer()(_frame()[:, :, None])
    assert out.shape == (64, 80)


@pytest.mark.parametrize(
    ("image", "words"),
    [
        (None, "no image"),
        (np.zeros((0, 0), np.uint8), "empty"),
        (np.zeros(1000, np.uint8), "truncated"),
        (np.zeros((4, 4), np.uint8), "smaller"),
        (np.zeros((20, 20, 2), np.uint8), "2 channels"),
        (np.zeros((20, 20), np.float32), "float32"),
        (np.full((20, 20), -3, np.int16), "outside the mono16 range"),
        (np.zeros((20, 20, 3), np.float64), "colour image of dtype float64"),
    ],
)
def test_unusable_frames_raise_a_detection_error_naming_the_problem(image, words):
    with pytest.raises(DetectionError, match=words) as info:
        FrameSanitizer("cam7")(image)
    assert isinstance(info.value, UserError)
    assert "cam7: frame 1" in str(info.value)


def test_non_negative_integer_frames_become_mono16_keeping_values(caplog):
    img = _frame(dtype=np.int32)
    with caplog.at_level(logging.WARNING):
        out, _ = FrameSanitizer()(img)
    assert out.dtype == np.uint16 and np.array_equal(out, img)
    assert any("mono16" in r.getMessage() for r in caplog.records)


def test_boolean_masks_become_mono8():
    out, _ = FrameSanitizer()(np.eye(16, dtype=bool))
    assert out.dtype == np.uint8 and out.max() == 255


def test_a_resolution_change_is_reported_with_a_warning(caplog):
    s = FrameSanitizer("cam0")
    assert s(_frame((64, 80)))[1] is False
    assert s(_frame((64, 80)))[1] is False
    with caplog.at_level(logging.WARNING):
        out, changed = s(_frame((48, 100)))
    assert changed and out.shape == (48, 100)
    assert any("re-initialised" in r.getMessage() for r in caplog.records)
    assert s(_frame((64, 80), np.uint16))[1] is True  # dtype change too


def test_non_contiguous_views_are_made_contiguous():
    img = _frame((64, 160))[:, ::2]
    out, _ = FrameSanitizer()(img)
    assert out.flags["C_CONTIGUOUS"] and np.array_equal(out, img)


@pytest.mark.parametrize("method", ["spot", "vibe"])
def test_detectors_survive_a_stream_of_bad_frames(method):
    """Good, colour, unusable, resized, good: only DetectionError, and sane output after."""
    rng = np.random.default_rng(0)
    fr = noise_frame(rng, (120, 160), 20.0, 2.0)
    add_spots(fr, [[60.3, 40.7]], 1.2, 100.0)
    good = quantise(fr)
    det = make_detector({"method": method})
    stream = [
        good,
        good,
        np.dstack([good] * 3),
        np.zeros(7, np.uint8),
        np.zeros((30, 30), np.float64),
    ]
    stream += [quantise(noise_frame(rng, (90, 200), 20.0, 2.0)), good, good]
    for frame in stream:
        try:
            d = det.detect(frame)
        except DetectionError:
            continue
        assert np.isfinite(d.uv).all()
    if method == "spot":
        assert len(d) == 1 and np.allclose(d.uv[0], [60.3, 40.7], atol=0.1)
    else:
        assert len(d) == 0  # a static scene: nothing moves


def test_vibe_reinitialises_on_a_resolution_change():
    det = make_detector({"method": "vibe"})
    rng = np.random.default_rng(1)
    det.detect(quantise(noise_frame(rng, (60, 80), 100.0, 1.0)))
    det.detect(quantise(noise_frame(rng, (60, 80), 100.0, 1.0)))
    assert len(det.detect(quantise(noise_frame(rng, (70, 90), 180.0, 1.0)))) == 0
    assert det.model.shape[1:] == (70, 90)


def test_the_streams_usual_frame_takes_the_fast_path_with_the_same_result():
    # After the first frame, a C-contiguous frame of the same size and dtype is
    # returned as it is; a strided view, another dtype or another size still
    # goes through the checks (copied to contiguous, reported as a change).
    s = FrameSanitizer("cam1")
    img = _frame()
    out, changed = s(img)
    assert out is img and not changed
    again, changed = s(_frame())
    assert not changed and again.flags.c_contiguous and np.array_equal(again, img)
    wide = np.zeros((64, 160), np.uint8)
    view, changed = s(wide[:, ::2])
    assert not changed and view.flags.c_contiguous and view.shape == (64, 80)
    out16, changed = s(_frame(dtype=np.uint16))
    assert changed and out16.dtype == np.uint16
    assert s.frames == 4
    with pytest.raises(DetectionError, match="frame 5"):
        s(np.zeros((20, 20), np.float32))
