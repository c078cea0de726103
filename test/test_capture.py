"""Camera sources without ROS: pacing, stamps, settings read back, and reopening."""

from __future__ import annotations

import shutil
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from uav_camera_array.capture import (
    CameraRunner,
    CaptureArray,
    CaptureError,
    CaptureParams,
    ImageFolderSource,
    ReopenParams,
    SimulatorSource,
    V4L2Source,
    VideoFileSource,
    decode_v4l2,
    fourcc_code,
    make_source,
    parse_source,
)


class FakeClock:
    """Time that passes only when somebody sleeps: pacing becomes exact and instant."""

    def __init__(self, start: float = 1000.0) -> None:
        self.now = start
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, dt: float) -> None:
        self.slept.append(dt)
        self.now += dt


def gradient(k: int, width: int = 64, height: int = 48) -> np.ndarray:
    """A frame whose mean grey level encodes its index (robust to lossy codecs)."""
    return np.full((height, width), 20 + 20 * k, np.uint8)


def write_video(path: Path, n: int, fps: float) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), fps, (64, 48), False)
    assert writer.isOpened()
    for k in range(n):
        writer.write(gradient(k))
    writer.release()
    return path


def drain(source) -> list:
    source.open()
    frames = []
    while (f := source.read()) is not None:
        frames.append(f)
    source.close()
    return frames


@pytest.fixture
def video(tmp_path: Path) -> Path:
    return write_video(tmp_path / "cam0.avi", n=8, fps=20.0)


def test_video_file_is_paced_at_its_frame_rate(video: Path):
    clock = FakeClock()
    frames = drain(VideoFileSource("cam0", video, clock=clock, sleep=clock.sleep))
    assert len(frames) == 8
    np.testing.assert_allclose(np.diff([f.stamp for f in frames]), 0.05, atol=1e-6)
    # The first frame is due at once, each later one a period after the previous.
    assert frames[0].stamp == pytest.approx(1000.0)
    assert sum(clock.slept) == pytest.approx(7 * 0.05, abs=1e-6)


def test_video_frames_are_mono8_with_their_content(video: Path):
    clock = FakeClock()
    frames = drain(VideoFileSource("cam0", video, clock=clock, sleep=clock.sleep))
    assert all(f.image.shape == (48, 64) and f.encoding == "mono8" for f in frames)
    np.testing.assert_allclose(
        [f.image.mean() for f in frames], [20 + 20 * k for k in range(8)], atol=1.0
    )
    assert [f.seq for f in frames] == list(range(1, 9))


def test_video_settings_are_read_back_from_the_container(video: Path):
    src = VideoFileSource("cam0", video)
    src.open()
    assert src.settings["width"] == 64 and src.settings["height"] == 48
    assert src.settings["fps"] == pytest.approx(20.0)
    assert src.settings["frames"] == 8
    assert src.settings["pixel_format"].upper() == "FFV1"
    src.close()


def test_playback_rate_two_halves_the_spacing(video: Path):
    clock = FakeClock()
    frames = drain(VideoFileSource("cam0", video, rate=2.0, clock=clock, sleep=clock.sleep))
    np.testing.assert_allclose(np.diff([f.stamp for f in frames]), 0.025, atol=1e-6)


def test_stamp_offset_moves_every_stamp(video: Path):
    clock = FakeClock()
    frames = drain(
        VideoFileSource("cam0", video, stamp_offset=-0.004, clock=clock, sleep=clock.sleep)
    )
    assert frames[0].stamp == pytest.approx(1000.0 - 0.004)


def test_looping_video_continues_its_timeline(video: Path):
    clock = FakeClock()
    src = VideoFileSource("cam0", video, loop=True, clock=clock, sleep=clock.sleep)
    src.open()
    frames = [src.read() for _ in range(20)]
    src.close()
    np.testing.assert_allclose(np.diff([f.stamp for f in frames]), 0.05, atol=1e-6)
    assert frames[8].image.mean() == pytest.approx(frames[0].image.mean(), abs=1.0)


def test_missing_video_file_raises_naming_it(tmp_path: Path):
    with pytest.raises(CaptureError, match="nope.avi"):
        VideoFileSource("cam0", tmp_path / "nope.avi").open()


def write_folder(folder: Path, names: list[str], dtype=np.uint8) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    for k, name in enumerate(names):
        img = gradient(k).astype(dtype) * (256 if dtype == np.uint16 else 1)
        assert cv2.imwrite(str(folder / name), img)
    return folder


def test_image_folder_with_stamp_names_is_paced_by_the_stamps(tmp_path: Path):
    stamps = [12.0, 12.1, 12.25, 12.3]
    folder = write_folder(tmp_path / "imgs", [f"{t:.2f}.png" for t in reversed(stamps)])
    clock = FakeClock()
    frames = drain(ImageFolderSource("cam0", folder, clock=clock, sleep=clock.sleep))
    np.testing.assert_allclose(
        [f.stamp - frames[0].stamp for f in frames], np.subtract(stamps, 12.0), atol=1e-9
    )
    # Written in reverse so the k-th name holds level 20+20k: sorted by stamp, levels fall.
    assert [round(f.image.mean()) for f in frames] == [80, 60, 40, 20]


def test_image_folder_without_stamps_plays_at_folder_fps_in_natural_order(tmp_path: Path):
    folder = write_folder(tmp_path / "imgs", ["f2.png", "f10.png", "f1.png"])
    clock = FakeClock()
    frames = drain(ImageFolderSource("cam0", folder, fps=4.0, clock=clock, sleep=clock.sleep))
    np.testing.assert_allclose(np.diff([f.stamp for f in frames]), 0.25)
    assert [round(f.image.mean()) for f in frames] == [60, 20, 40]  # f1, f2, f10


def test_sixteen_bit_images_stay_mono16(tmp_path: Path):
    folder = write_folder(tmp_path / "imgs", ["a.png", "b.png"], dtype=np.uint16)
    src = ImageFolderSource("cam0", folder)
    frames = drain(src)
    assert frames[0].encoding == "mono16" and frames[0].image.dtype == np.uint16
    assert int(frames[1].image[0, 0]) == 40 * 256
    assert src.settings["pixel_format"] == "Y16"


def test_empty_image_folder_raises_naming_it(tmp_path: Path):
    (tmp_path / "empty").mkdir()
    with pytest.raises(CaptureError, match="empty"):
        ImageFolderSource("cam0", tmp_path / "empty").open()


class RecordingWait:
    """Back-off waits that take no time; runs ``action(n)`` at the n-th wait."""

    def __init__(self, action=None, stop_after: int = 50, clock: FakeClock | None = None) -> None:
        self.delays: list[float] = []
        self.action = action
        self.stop_after = stop_after
        self.clock = clock

    def __call__(self, delay: float) -> bool:
        self.delays.append(delay)
        if self.clock is not None:
            self.clock.sleep(delay)
        if self.action is not None:
            self.action(len(self.delays))
        return len(self.delays) >= self.stop_after


def test_image_vanishing_mid_stream_is_reported_and_the_folder_reopened(tmp_path: Path):
    folder = write_folder(tmp_path / "imgs", [f"{k:02d}.png" for k in range(6)])
    clock = FakeClock()
    src = ImageFolderSource("cam0", folder, fps=10.0, clock=clock, sleep=clock.sleep)
    health_at_wait = []
    wait = RecordingWait(lambda n: health_at_wait.append(runner.health()))
    runner = CameraRunner("cam0", src, ReopenParams(initial_delay=0.5), wait=wait)
    got = []
    for frame in runner.frames():
        got.append(round(frame.image.mean()))
        if len(got) == 2:
            (folder / "02.png").unlink()  # listed at open, gone before it is read
    assert got == [20, 40, 80, 100, 120]  # 02 (level 60) is skipped, the rest delivered once
    assert wait.delays == [0.5]
    assert health_at_wait[0].state == "reopening" and "02.png" in health_at_wait[0].last_error
    h = runner.health()
    assert h.state == "finished" and h.reopens == 1 and h.frames == 5


def test_vanished_video_is_retried_with_doubling_back_off_until_it_returns(
    tmp_path: Path, video: Path
):
    clock = FakeClock()
    backup = tmp_path / "backup.avi"
    shutil.copy(video, backup)
    src = VideoFileSource("cam0", video, loop=True, clock=clock, sleep=clock.sleep)

    def restore(n: int) -> None:
        if n == 4:
            shutil.copy(backup, video)

    wait = RecordingWait(restore, clock=clock)
    runner = CameraRunner("cam0", src, ReopenParams(initial_delay=0.5, max_delay=2.0), wait=wait)
    frames = []
    for frame in runner.frames():
        frames.append(frame)
        if len(frames) == 8:
            video.unlink()  # the loop back to the start cannot reopen it
        if len(frames) == 12:
            runner.stop()
    assert wait.delays == [0.5, 1.0, 2.0, 2.0]  # doubles, capped at max_delay
    assert runner.health().reopens == 1
    # After the outage the stream resumes from the file's start, due at once.
    assert frames[8].image.mean() == pytest.approx(frames[0].image.mean(), abs=1.0)
    assert frames[8].stamp - frames[7].stamp == pytest.approx(sum(wait.delays))
    np.testing.assert_allclose(np.diff([f.stamp for f in frames[8:]]), 0.05, atol=1e-6)


def test_camera_without_frames_for_the_stall_timeout_is_reported_stalled(video: Path):
    mono = [0.0]
    runner = CameraRunner(
        "cam0",
        VideoFileSource("cam0", video, rate=0.0),
        ReopenParams(stall_timeout=2.0),
        monotonic=lambda: mono[0],
    )
    gen = runner.frames()
    next(gen)
    assert runner.health().state == "ok" and runner.health().level == 0
    mono[0] = 2.5
    h = runner.health()
    assert h.state == "stalled" and h.level == 2 and "2.5 s" in h.message
    gen.close()


def test_gaps_in_the_stamps_count_as_drops(tmp_path: Path):
    folder = write_folder(
        tmp_path / "imgs", ["0.0.png", "0.1.png", "0.2.png", "0.5.png", "0.6.png"]
    )
    runner = CameraRunner("cam0", ImageFolderSource("cam0", folder, rate=0.0))
    assert len(list(runner.frames())) == 5
    assert runner.health().drops == 2  # 0.3 and 0.4 are missing at 10 Hz


def test_a_failing_camera_does_not_hold_up_the_others(tmp_path: Path, video: Path):
    good = VideoFileSource("cam0", video, rate=0.0)
    bad = ImageFolderSource("cam1", tmp_path / "unplugged", rate=0.0)
    received: list[str] = []
    lock = threading.Lock()

    def on_frame(frame):
        with lock:
            received.append(frame.camera)

    array = CaptureArray(
        [CameraRunner("cam0", good), CameraRunner("cam1", bad, ReopenParams(initial_delay=0.05))],
        on_frame,
    )
    array.start()
    deadline = time.monotonic() + 10.0
    # Until the good camera has finished and the bad one has failed at least once.
    while time.monotonic() < deadline and not (
        array.runners[0].health().state == "finished" and array.runners[1].health().last_error
    ):
        time.sleep(0.01)
    health = {h.camera: h for h in array.health()}
    array.stop()
    assert received.count("cam0") == 8 and "cam1" not in received
    assert health["cam1"].state == "reopening" and "unplugged" in health["cam1"].last_error
    assert health["cam1"].level == 2
    assert not array.running


def test_v4l2_raw_buffers_decode_to_mono_images():
    rng = np.random.default_rng(1)
    img8 = rng.integers(0, 256, (6, 8), dtype=np.uint8)
    img16 = rng.integers(0, 4096, (6, 8), dtype=np.uint16)
    raw = lambda a: np.frombuffer(a.tobytes(), np.uint8).reshape(1, -1)  # noqa: E731 - as cap_v4l returns it
    np.testing.assert_array_equal(decode_v4l2(raw(img8), "GREY", 8, 6), img8)
    np.testing.assert_array_equal(decode_v4l2(raw(img16.astype("<u2")), "Y16", 8, 6), img16)
    yuyv = np.stack([img8, np.full_like(img8, 128)], axis=2)
    np.testing.assert_array_equal(decode_v4l2(raw(yuyv), "YUYV", 8, 6), img8)
    smooth = cv2.GaussianBlur(np.kron(img8, np.ones((8, 8), np.uint8)), (0, 0), 3)
    ok, jpg = cv2.imencode(".jpg", smooth, [cv2.IMWRITE_JPEG_QUALITY, 95])
    decoded = decode_v4l2(jpg.reshape(1, -1), "MJPG", 64, 48)
    assert decoded.shape == (48, 64) and np.abs(decoded.astype(int) - smooth).mean() < 2.0
    with pytest.raises(CaptureError, match="short"):
        decode_v4l2(raw(img8), "Y16", 8, 6)


class FakeV4L2Capture:
    """Behaves like OpenCV's cap_v4l towards a driver that supports GREY at 640x480,
    rounds the frame rate to 30 Hz and the exposure to its 100 us unit."""

    def __init__(self, device, api, mono, formats=("GREY",)) -> None:
        assert api == cv2.CAP_V4L2
        self.formats = [fourcc_code(f) for f in formats]
        self.props = {
            cv2.CAP_PROP_FOURCC: self.formats[0],
            cv2.CAP_PROP_FRAME_WIDTH: 640,
            cv2.CAP_PROP_FRAME_HEIGHT: 480,
            cv2.CAP_PROP_FPS: 30.0,
            cv2.CAP_PROP_EXPOSURE: 100.0,
            cv2.CAP_PROP_GAIN: 0.0,
            cv2.CAP_PROP_AUTO_EXPOSURE: 3,
            cv2.CAP_PROP_CONVERT_RGB: 1,
        }
        self.mono = mono
        self.stamp_ms = 0.0

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return True

    def set(self, prop, value) -> bool:
        if prop == cv2.CAP_PROP_FOURCC and int(value) not in self.formats:
            return False
        if prop == cv2.CAP_PROP_FPS:
            value = 30.0
        if prop == cv2.CAP_PROP_EXPOSURE:
            value = float(round(value))
        self.props[prop] = value
        return True

    def get(self, prop) -> float:
        if prop == cv2.CAP_PROP_POS_MSEC:
            return self.stamp_ms
        return float(self.props.get(prop, -1))

    def read(self):
        # The buffer was filled 12 ms ago on CLOCK_MONOTONIC.
        self.stamp_ms = (self.mono[0] - 0.012) * 1e3
        w, h = int(self.props[cv2.CAP_PROP_FRAME_WIDTH]), int(self.props[cv2.CAP_PROP_FRAME_HEIGHT])
        return True, np.full((1, w * h), 7, np.uint8)

    def release(self) -> None:
        pass


def v4l2_source(mono, formats=("GREY",), **kw) -> V4L2Source:
    return V4L2Source(
        "cam0",
        "/dev/video0",
        clock=lambda: 500.0,
        monotonic=lambda: mono[0],
        capture_factory=lambda dev, api: FakeV4L2Capture(dev, api, mono, formats),
        **kw,
    )


def test_v4l2_settings_are_applied_and_read_back():
    mono = [100.0]
    src = v4l2_source(mono, width=640, height=480, fps=60.0, exposure=0.00234, gain=4.0)
    src.open()
    assert src.settings["pixel_format"] == "GREY"
    assert (src.settings["width"], src.settings["height"]) == (640, 480)
    assert src.settings["exposure"] == pytest.approx(0.0023)  # quantised to 100 us
    assert src.settings["gain"] == 4.0
    assert src.warnings == ["fps: asked 60, got 30"]


def test_v4l2_pixel_format_the_driver_refuses_is_an_error():
    with pytest.raises(CaptureError, match="Y16"):
        v4l2_source([0.0], pixel_format="Y16").open()


def test_v4l2_frames_are_stamped_with_the_driver_time():
    mono = [100.0]
    src = v4l2_source(mono, stamp_offset=-0.001)
    src.open()
    frame = src.read()
    assert src.driver_stamps
    assert frame.stamp == pytest.approx(500.0 - 0.012 - 0.001)
    assert frame.image.shape == (480, 640) and frame.image[0, 0] == 7


def test_source_strings_name_their_kind(tmp_path: Path, video: Path):
    assert parse_source("/dev/video2") == ("v4l2", "/dev/video2")
    assert parse_source("v4l2:1") == ("v4l2", "1")
    assert parse_source("sim") == ("sim", "")
    assert parse_source("sim:config/scenarios/x.yaml") == ("sim", "config/scenarios/x.yaml")
    assert parse_source(str(video)) == ("video", str(video))
    assert parse_source(str(tmp_path)) == ("images", str(tmp_path))
    with pytest.raises(CaptureError, match="rtsp"):
        parse_source("rtsp://camera/stream")
    assert isinstance(make_source("cam0", "sim:x.yaml", CaptureParams()), SimulatorSource)


SCENARIO = """
name: capture_test
duration: 1.0
seed: 3
scene: {mode: nir, background: 2, read_noise: 0.5, psf_sigma: 1.0}
cameras:
  - {name: cam0, model: plumb_bob, resolution: [160, 120], fov_deg: 60, rate: 20,
     position: [0, -40, 1], look_at: [0, 0, 10]}
uavs:
  - id: 1
    circle: {center: [0, 0, 10], radius: 3, speed: 2, start: 0, end: 10}
    lamp: 20000
"""


def test_simulator_renders_the_scenario_camera_at_its_rate(tmp_path: Path):
    path = tmp_path / "scenario.yaml"
    path.write_text(SCENARIO)
    clock = FakeClock()
    src = SimulatorSource("cam0", path, clock=clock, sleep=clock.sleep)
    src.open()
    frames = [src.read() for _ in range(25)]  # 1 s at 20 Hz, then it loops
    src.close()
    assert src.settings["fps"] == 20.0 and (src.settings["width"], src.settings["height"]) == (
        160,
        120,
    )
    np.testing.assert_allclose(np.diff([f.stamp for f in frames]), 0.05, atol=1e-9)
    # The lamp is the brightest thing in a dark frame.
    assert all(f.image.max() > 10 * max(np.median(f.image), 1) for f in frames)


def test_simulator_without_the_camera_names_it(tmp_path: Path):
    path = tmp_path / "scenario.yaml"
    path.write_text(SCENARIO)
    with pytest.raises(CaptureError, match="cam7"):
        SimulatorSource("cam7", path).open()
