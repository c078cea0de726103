"""Camera sources without ROS: V4L2 devices, video files, image folders, the simulator.

A *source* delivers :class:`Frame` objects (a mono8/mono16 image and the
exposure stamp on the caller's clock). :class:`CameraRunner` keeps one source
alive: it opens it, reads it, and when the camera disappears or stops
delivering, reports that in its :class:`CameraHealth` and reopens it with
exponential back-off. :class:`CaptureArray` runs one runner per camera in its
own thread, so a camera that fails never holds up the others; the
``camera_capture`` node wraps it and publishes what it delivers.

Source strings (``sources`` parameter, one per camera):

``/dev/video0``, ``v4l2:/dev/video0``, ``v4l2:0``
    a V4L2 device through OpenCV (``cv2.CAP_V4L2``). Pixel format (``GREY``,
    ``Y16``, ``YUYV``, ``MJPG``), size, frame rate, exposure and gain are set
    and read back; the raw buffer is decoded here (``CAP_PROP_CONVERT_RGB``
    off) so mono16 stays 16-bit. The driver's buffer timestamp
    (``CAP_PROP_POS_MSEC``, CLOCK_MONOTONIC on Linux) dates the frame when it
    is plausible; otherwise the time the frame was received does.
``video:PATH`` or a file path
    a video file, paced at its own frame rate (its presentation times).
``images:PATH`` or a directory path
    an image folder in name order; paced by the file stems when they are all
    numbers (seconds), otherwise at ``folder_fps``.
``sim`` or ``sim:SCENARIO.yaml``
    the simulator (:mod:`uav_camera_array.sim`) rendering this camera's view of
    a scenario in real time, so the graph runs with no hardware.
"""

from __future__ import annotations

import logging
import math
import os
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import cv2
import numpy as np

from .config import param
from .errors import UserError

log = logging.getLogger(__name__)

PIXEL_FORMATS = ("GREY", "Y16", "YUYV", "MJPG")
IMAGE_SUFFIXES = (".png", ".pgm", ".ppm", ".tif", ".tiff", ".jpg", ".jpeg", ".bmp", ".webp")

# V4L2_CID_EXPOSURE_ABSOLUTE counts in units of 100 us; V4L2_EXPOSURE_MANUAL = 1
# and V4L2_EXPOSURE_APERTURE_PRIORITY = 3 in the V4L2_CID_EXPOSURE_AUTO menu.
_V4L2_EXPOSURE_UNIT = 1e-4
_V4L2_EXPOSURE_MANUAL = 1
_V4L2_EXPOSURE_AUTO = 3
# A driver timestamp older than this (or in the future) is not this frame's.
_MAX_DRIVER_AGE = 1.0


class CaptureError(UserError, RuntimeError):
    """A camera source cannot be opened or read; the message names the camera and source."""


@dataclass(frozen=True)
class ReopenParams:
    """How a failed source is retried (``reopen.*``)."""

    initial_delay: float = param(
        0.5, "first wait before reopening a failed camera, s", min=0.0, dynamic=True
    )
    max_delay: float = param(
        10.0, "the wait doubles after each failed reopen, up to this, s", min=0.0, dynamic=True
    )
    stall_timeout: float = param(
        2.0,
        "a camera that delivers nothing for this long is reported stalled, s",
        min=0.01,
        dynamic=True,
    )


@dataclass(frozen=True)
class CaptureParams:
    """ROS parameters of the ``camera_capture`` node (``config/camera_capture.yaml``)."""

    cameras: tuple[str, ...] = param(
        [], "cameras this node captures (names in calib/extrinsics.yaml); shared via /**"
    )
    calib_dir: str = param("calib", "folder with <camera>.yaml and extrinsics.yaml; shared via /**")
    sources: tuple[str, ...] = param(
        [],
        "one source per camera: /dev/videoN, v4l2:N, video:FILE, images:DIR, sim[:SCENARIO]; "
        "empty: the simulator for every camera",
    )
    pixel_format: str = param("GREY", "V4L2 pixel format", choices=PIXEL_FORMATS)
    width: int = param(0, "V4L2 frame width, px (0: the calibrated width)", min=0)
    height: int = param(0, "V4L2 frame height, px (0: the calibrated height)", min=0)
    fps: float = param(30.0, "V4L2 frame rate, Hz", min=0.1, max=1000.0)
    exposure: float = param(0.0, "V4L2 exposure time, s (0: automatic)", min=0.0, max=1.0)
    gain: float = param(-1.0, "V4L2 gain in driver units (-1: leave as it is)", min=-1.0)
    stamp_offset: float = param(
        0.0,
        "added to each frame's time to reach mid-exposure, s (-exposure/2 for start-of-frame, "
        "i.e. end-of-exposure, driver stamps such as UVC's; +exposure/2 for start-of-exposure ones)",
        min=-1.0,
        max=1.0,
        dynamic=True,
    )
    rate: float = param(
        1.0,
        "playback speed of video files, folders and the simulator (0: as fast as possible)",
        min=0.0,
    )
    loop: bool = param(False, "restart video files and image folders at their end")
    folder_fps: float = param(
        30.0, "frame rate of image folders whose file names are not stamps, Hz", min=0.1
    )
    publish_compressed: bool = param(
        False, "also publish /<camera>/image_raw/compressed (PNG), e.g. to record bags remotely"
    )
    reopen: ReopenParams = param(ReopenParams(), "reopening failed cameras")
    diagnostics_period: float = param(1.0, "period of /diagnostics, s", min=0.05)


@dataclass(frozen=True)
class Frame:
    """One camera image: ``image`` (H, W) uint8 or uint16, ``stamp`` mid-exposure (s)."""

    camera: str
    image: np.ndarray
    stamp: float
    seq: int

    @property
    def encoding(self) -> str:
        return "mono16" if self.image.dtype == np.uint16 else "mono8"


class Source(Protocol):
    """A camera source. ``read`` returns None at the end of a finite stream and
    raises :class:`CaptureError` when the source failed."""

    camera: str
    description: str
    settings: dict[str, Any]
    warnings: list[str]

    def open(self) -> None: ...

    def read(self) -> Frame | None: ...

    def close(self) -> None: ...


def to_mono(image: np.ndarray) -> np.ndarray:
    """A (H, W) uint8/uint16 view of a decoded image (colour is converted to grey).

    Raises :class:`CaptureError` for other dtypes.
    """
    if image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    elif image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype not in (np.uint8, np.uint16):
        raise CaptureError(f"unsupported image dtype {image.dtype} (expected 8 or 16 bit)")
    return np.ascontiguousarray(image)


class Pacer:
    """Maps a stream's own times to the caller's clock and waits until each is due.

    The first frame is due now; frame ``k`` at ``t0 + (media_k - media_0) / rate``.
    With ``rate == 0`` nothing waits and the stamps still follow the media times.
    """

    def __init__(
        self, clock: Callable[[], float], sleep: Callable[[float], None], rate: float
    ) -> None:
        self.clock, self.sleep, self.rate = clock, sleep, rate
        self._origin: tuple[float, float] | None = None

    def restart(self) -> None:
        """The next frame is due at once (after a pause, e.g. a reopen)."""
        self._origin = None

    def anchor(self, clock_time: float, media_time: float = 0.0) -> None:
        """Fix the origin: ``media_time`` is due at ``clock_time`` (a shared timeline)."""
        self._origin = (clock_time, media_time)

    def due(self, media_time: float) -> float:
        """Wait until ``media_time`` is due; returns its time on the clock."""
        now = self.clock()
        if self._origin is None:
            self._origin = (now, media_time)
        t0, m0 = self._origin
        if self.rate <= 0.0:
            return t0 + (media_time - m0)
        target = t0 + (media_time - m0) / self.rate
        if target > now:
            self.sleep(target - now)
        return target


# --------------------------------------------------------------------------- V4L2


def fourcc_code(name: str) -> int:
    """The OpenCV FOURCC integer of a 4-character pixel format name."""
    padded = (name + "    ")[:4]
    return cv2.VideoWriter_fourcc(*padded)


def fourcc_name(code: float) -> str:
    """The 4-character name of an OpenCV FOURCC value (as returned by ``get``)."""
    value = int(code) & 0xFFFFFFFF
    return "".join(chr((value >> (8 * i)) & 0xFF) for i in range(4)).rstrip("\x00 ")


def decode_v4l2(buffer: np.ndarray, pixel_format: str, width: int, height: int) -> np.ndarray:
    """Turn a raw V4L2 buffer (``CAP_PROP_CONVERT_RGB`` off) into a mono image.

    GREY: 8-bit luma; Y16: little-endian 16-bit luma; YUYV: the Y bytes of the
    4:2:2 pairs; MJPG: JPEG-decoded to grey. An image the backend already
    decoded is passed through :func:`to_mono`. Raises :class:`CaptureError` when
    the buffer is too short for the size.
    """
    if buffer.ndim >= 2 and buffer.shape[0] > 1:
        return to_mono(buffer)
    raw = np.ascontiguousarray(buffer).reshape(-1).view(np.uint8)
    n = width * height
    if pixel_format == "MJPG":
        img = cv2.imdecode(raw, cv2.IMREAD_GRAYSCALE)
        if img is None:
            raise CaptureError("MJPG frame could not be decoded")
        return img
    need = {"GREY": n, "Y16": 2 * n, "YUYV": 2 * n}[pixel_format]
    if raw.size < need:
        raise CaptureError(
            f"{pixel_format} frame of {raw.size} bytes is short of {need} for {width}x{height}"
        )
    if pixel_format == "GREY":
        return raw[:n].reshape(height, width).copy()
    if pixel_format == "Y16":
        return raw[: 2 * n].view("<u2").reshape(height, width).astype(np.uint16)
    return raw[: 2 * n].reshape(height, width, 2)[:, :, 0].copy()


class V4L2Source:
    """A V4L2 camera through ``cv2.VideoCapture(device, cv2.CAP_V4L2)``."""

    def __init__(
        self,
        camera: str,
        device: str | int,
        pixel_format: str = "GREY",
        width: int = 0,
        height: int = 0,
        fps: float = 30.0,
        exposure: float = 0.0,
        gain: float = -1.0,
        stamp_offset: float = 0.0,
        clock: Callable[[], float] = time.time,
        capture_factory: Callable[..., Any] = cv2.VideoCapture,
        monotonic: Callable[[], float] = time.monotonic,
        read_timeout: float = 2.0,
    ) -> None:
        if pixel_format not in PIXEL_FORMATS:
            raise CaptureError(
                f"{camera}: pixel_format {pixel_format!r} is not one of {PIXEL_FORMATS}"
            )
        self.camera = camera
        self.device = device
        self.description = f"v4l2:{device}"
        self.requested = {
            "pixel_format": pixel_format,
            "width": width,
            "height": height,
            "fps": fps,
            "exposure": exposure,
            "gain": gain,
        }
        self.stamp_offset = stamp_offset
        self.clock, self.monotonic = clock, monotonic
        self._factory = capture_factory
        self._cap: Any = None
        self._seq = 0
        self.settings: dict[str, Any] = {}
        self.warnings: list[str] = []
        self.driver_stamps = False
        self.read_timeout = read_timeout

    def open(self) -> None:
        """Open the device, apply the settings and read them back.

        Raises :class:`CaptureError` when the device does not open or refuses the
        pixel format; settings the driver changed (size, rate, exposure, gain)
        are kept in :attr:`warnings` and :attr:`settings` holds what it really uses.
        """
        # OpenCV's V4L2 backend waits OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT seconds (10 by
        # default, read once at the first frame of the process) for a frame before a read
        # fails; a stalled camera is only reopened after that, so keep it near the stall
        # timeout. An explicit setting in the environment wins.
        os.environ.setdefault(
            "OPENCV_VIDEOIO_V4L_SELECT_TIMEOUT", str(max(1, math.ceil(self.read_timeout)))
        )
        cap = self._factory(self.device, cv2.CAP_V4L2)
        if not cap.isOpened():
            raise CaptureError(f"{self.camera}: cannot open V4L2 device {self.device}")
        req = self.requested
        cap.set(cv2.CAP_PROP_FOURCC, fourcc_code(req["pixel_format"]))
        cap.set(cv2.CAP_PROP_CONVERT_RGB, 0)  # raw buffers: mono16 stays 16 bit
        if req["width"] > 0 and req["height"] > 0:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, req["width"])
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, req["height"])
        cap.set(cv2.CAP_PROP_FPS, req["fps"])
        if req["exposure"] > 0:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_MANUAL)
            cap.set(cv2.CAP_PROP_EXPOSURE, req["exposure"] / _V4L2_EXPOSURE_UNIT)
        else:
            cap.set(cv2.CAP_PROP_AUTO_EXPOSURE, _V4L2_EXPOSURE_AUTO)
        if req["gain"] >= 0:
            cap.set(cv2.CAP_PROP_GAIN, req["gain"])
        exposure_raw = cap.get(cv2.CAP_PROP_EXPOSURE)
        self.settings = {
            "pixel_format": fourcc_name(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": float(cap.get(cv2.CAP_PROP_FPS)),
            "exposure": float(exposure_raw) * _V4L2_EXPOSURE_UNIT if exposure_raw >= 0 else -1.0,
            "gain": float(cap.get(cv2.CAP_PROP_GAIN)),
        }
        if self.settings["pixel_format"] != req["pixel_format"]:
            cap.release()
            raise CaptureError(
                f"{self.camera}: {self.device} does not deliver pixel format {req['pixel_format']} "
                f"(driver chose {self.settings['pixel_format'] or 'none'})"
            )
        self.warnings = self._compare(req, self.settings)
        for w in self.warnings:
            log.warning("%s: %s: %s", self.camera, self.device, w)
        self._cap = cap

    @staticmethod
    def _compare(req: dict[str, Any], got: dict[str, Any]) -> list[str]:
        out = []
        if req["width"] > 0 and (got["width"], got["height"]) != (req["width"], req["height"]):
            out.append(
                f"size: asked {req['width']}x{req['height']}, got {got['width']}x{got['height']}"
            )
        if got["fps"] > 0 and abs(got["fps"] - req["fps"]) > 0.01 * req["fps"]:
            out.append(f"fps: asked {req['fps']:g}, got {got['fps']:g}")
        if req["exposure"] > 0 and got["exposure"] > 0:
            # The driver quantises to its 100 us unit; more than a unit off is a refusal.
            if abs(got["exposure"] - req["exposure"]) > 1.5 * _V4L2_EXPOSURE_UNIT:
                out.append(f"exposure: asked {req['exposure']:g} s, got {got['exposure']:g} s")
        if req["gain"] >= 0 and got["gain"] >= 0 and abs(got["gain"] - req["gain"]) > 0.5:
            out.append(f"gain: asked {req['gain']:g}, got {got['gain']:g}")
        return out

    def read(self) -> Frame | None:
        """The next frame; raises :class:`CaptureError` when the device stops delivering."""
        if self._cap is None:
            raise CaptureError(f"{self.camera}: {self.device} is not open")
        ok, buf = self._cap.read()
        received = self.clock()
        received_mono = self.monotonic()
        if not ok or buf is None:
            raise CaptureError(f"{self.camera}: {self.device} delivered no frame")
        s = self.settings
        image = decode_v4l2(buf, s["pixel_format"], s["width"], s["height"])
        stamp = received
        driver_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        if driver_ms > 0:
            age = received_mono - driver_ms * 1e-3
            self.driver_stamps = 0.0 <= age <= _MAX_DRIVER_AGE
            if self.driver_stamps:
                stamp = received - age
        self._seq += 1
        return Frame(self.camera, image, stamp + self.stamp_offset, self._seq)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


# --------------------------------------------------------------------------- files


class VideoFileSource:
    """A video file paced at its presentation times (``CAP_PROP_POS_MSEC``)."""

    def __init__(
        self,
        camera: str,
        path: str | Path,
        rate: float = 1.0,
        loop: bool = False,
        stamp_offset: float = 0.0,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.camera = camera
        self.path = Path(path)
        self.description = f"video:{self.path}"
        self.loop = loop
        self.stamp_offset = stamp_offset
        self.pacer = Pacer(clock, sleep, rate)
        self.settings: dict[str, Any] = {}
        self.warnings: list[str] = []
        self._cap: Any = None
        self._seq = 0
        self._offset = 0.0  # media time added per completed loop
        self._last_media = -math.inf
        self._period = 0.0
        self._in_pass = 0  # frames delivered since the file was last started

    def open(self) -> None:
        """Open the file and read its format; raises :class:`CaptureError` if unreadable.

        Reopened after a failure, it carries on where the stream broke off, due now.
        """
        self._open(resume=self._seq > 0)

    def _open(self, resume: bool) -> None:
        if not self.path.is_file():
            raise CaptureError(f"{self.camera}: video file {self.path} does not exist")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise CaptureError(f"{self.camera}: cannot open video file {self.path}")
        fps = float(cap.get(cv2.CAP_PROP_FPS))
        self.settings = {
            "pixel_format": fourcc_name(cap.get(cv2.CAP_PROP_FOURCC)),
            "width": int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)),
            "height": int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)),
            "fps": fps,
            "frames": int(cap.get(cv2.CAP_PROP_FRAME_COUNT)),
        }
        self._period = 1.0 / fps if fps > 0 else 0.0
        if resume:
            if self._in_pass > 0:
                cap.set(cv2.CAP_PROP_POS_FRAMES, self._in_pass)
            self.pacer.restart()
        self._cap = cap

    def read(self) -> Frame | None:
        """The next frame when it is due; None at the end (unless looping).

        Raises :class:`CaptureError` when a loop cannot reopen the file.
        """
        if self._cap is None:
            raise CaptureError(f"{self.camera}: {self.path} is not open")
        ok, img = self._cap.read()
        if not ok:
            if not self.loop or self._seq == 0:
                return None
            self._offset = self._last_media + self._period
            self._in_pass = 0
            self.close()
            self._open(resume=False)
            ok, img = self._cap.read()
            if not ok:
                return None
        media = float(self._cap.get(cv2.CAP_PROP_POS_MSEC)) * 1e-3
        if media <= 0.0 and self._seq > 0 and self._period > 0:
            media = (self._cap.get(cv2.CAP_PROP_POS_FRAMES) - 1) * self._period  # no pts
        media += self._offset
        self._last_media = media
        stamp = self.pacer.due(media)
        self._seq += 1
        self._in_pass += 1
        return Frame(self.camera, to_mono(img), stamp + self.stamp_offset, self._seq)

    def close(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


def _natural_key(path: Path) -> list:
    return [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", path.name)]


def list_image_folder(folder: Path, fps: float) -> tuple[list[Path], np.ndarray, str]:
    """The images of a folder in time order, their media times (s) and how they were timed.

    Names that are all distinct numbers are the stamps, s (``1700000000.05.png``):
    ordered by value, times = the numbers, timing ``"file names"``. Otherwise the
    files are in natural name order (``2.png`` before ``10.png``), one every
    ``1 / fps`` s from 0, timing ``"folder_fps"``. The same rule for the live
    image-folder source and ``uav-camera-array detect``.
    """
    files = [p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES]
    stems = [_as_float(p.stem) for p in files]
    if files and all(v is not None for v in stems) and len(set(stems)) == len(stems):
        order = np.argsort(np.asarray(stems, dtype=np.float64), kind="stable")
        return (
            [files[i] for i in order],
            np.asarray(stems, dtype=np.float64)[order],
            "file names",
        )
    files.sort(key=_natural_key)
    return files, np.arange(len(files), dtype=np.float64) / fps, "folder_fps"


class ImageFolderSource:
    """Images of a folder in name order, paced by numeric stems (s) or at ``fps``."""

    def __init__(
        self,
        camera: str,
        path: str | Path,
        fps: float = 30.0,
        rate: float = 1.0,
        loop: bool = False,
        stamp_offset: float = 0.0,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.camera = camera
        self.path = Path(path)
        self.description = f"images:{self.path}"
        self.fps = fps
        self.loop = loop
        self.stamp_offset = stamp_offset
        self.pacer = Pacer(clock, sleep, rate)
        self.settings: dict[str, Any] = {}
        self.warnings: list[str] = []
        self._files: list[Path] = []
        self._times = np.zeros(0)  # media time of each file, s, from the first file of a pass
        self._index = 0
        self._seq = 0
        self._offset = 0.0  # media time added per completed loop
        self._last_key: tuple | None = None  # resume point after a reopen
        self._t_first = 0.0

    def _listing(self) -> tuple[list[Path], np.ndarray, str]:
        return list_image_folder(self.path, self.fps)

    def _key(self, i: int) -> tuple:
        if self.settings.get("timing") == "file names":
            return (float(self._times[i]),)
        return tuple(_natural_key(self._files[i]))

    def open(self) -> None:
        """List the folder; raises :class:`CaptureError` when it is missing or has no images."""
        if not self.path.is_dir():
            raise CaptureError(f"{self.camera}: image folder {self.path} does not exist")
        files, times, timing = self._listing()
        if not files:
            raise CaptureError(f"{self.camera}: image folder {self.path} holds no images")
        first = cv2.imread(str(files[0]), cv2.IMREAD_UNCHANGED)
        if first is None:
            raise CaptureError(f"{self.camera}: {files[0]} is not a readable image")
        first = to_mono(first)
        # The typical spacing, not the mean: gaps in a recording are drops, not a slower rate.
        steps = np.diff(times)
        fps = 1.0 / float(np.median(steps)) if timing == "file names" and len(steps) else self.fps
        self.settings = {
            "width": int(first.shape[1]),
            "height": int(first.shape[0]),
            "fps": float(fps),
            "frames": len(files),
            "timing": timing,
            "pixel_format": "Y16" if first.dtype == np.uint16 else "GREY",
        }
        if self._last_key is None or not len(self._times):
            self._t_first = float(times[0])
        self._files, self._times, self._index = files, times - self._t_first, 0
        if self._last_key is not None:
            # Reopened after a failure: carry on after the last image delivered, due now.
            self._index = next(
                (i for i in range(len(files)) if self._key(i) > self._last_key), len(files)
            )
            self.pacer.restart()

    def read(self) -> Frame | None:
        """The next image when it is due; None at the end (unless looping).

        Raises :class:`CaptureError` when a listed image has vanished or is unreadable.
        """
        if not self._files:
            raise CaptureError(f"{self.camera}: {self.path} is not open")
        if self._index >= len(self._files):
            if not self.loop:
                return None
            period = 1.0 / self.settings["fps"] if self.settings.get("fps") else 0.0
            self._offset += float(self._times[-1]) + period
            self._last_key = None
            self._times = np.zeros(0)
            self.open()
        path = self._files[self._index]
        img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise CaptureError(f"{self.camera}: image {path} vanished or is unreadable")
        media = float(self._times[self._index]) + self._offset
        self._last_key = self._key(self._index)
        self._index += 1
        stamp = self.pacer.due(media)
        self._seq += 1
        return Frame(self.camera, to_mono(img), stamp + self.stamp_offset, self._seq)

    def close(self) -> None:
        self._files = []


def _as_float(text: str) -> float | None:
    try:
        value = float(text)
    except ValueError:
        return None
    return value if math.isfinite(value) else None


# --------------------------------------------------------------------------- simulator


def default_scenario() -> Path:
    """The package's default simulator scenario: ``config/scenarios/default.yaml``, else
    ``demo.yaml`` (the bundled sample flight), else the first there.

    Raises :class:`CaptureError` when the package has none.
    """
    from .pipeline import find_data

    folder = find_data("config", "scenarios")
    if folder is not None:
        preferred = [folder / "default.yaml", folder / "demo.yaml"]
        found = [p for p in preferred if p.is_file()] or sorted(folder.glob("*.yaml"))
        if found:
            return found[0]
    raise CaptureError("sim: the package has no config/scenarios/*.yaml; name one (sim:FILE.yaml)")


class SimulatorSource:
    """One camera of a simulator scenario, rendered live and paced at the camera's rate.

    The images are those ``uav-camera-array simulate`` writes for the same scenario
    (same per-camera random streams); with ``loop`` the flight starts over at its end.
    Scenario time 0 is ``epoch`` on the node clock (default: when the source first
    opens); give every camera of a scenario the same epoch so their relative timing
    (trigger phases) is the scenario's. A frame's stamp is ``epoch`` + its exposure
    time + the camera's ``clock_offset``, as in the recorded bags.
    """

    def __init__(
        self,
        camera: str,
        scenario: str | Path | None = None,
        rate: float = 1.0,
        loop: bool = True,
        stamp_offset: float = 0.0,
        clock: Callable[[], float] = time.time,
        sleep: Callable[[float], None] = time.sleep,
        epoch: float | None = None,
    ) -> None:
        self.camera = camera
        self.clock = clock
        self.epoch = epoch
        self.scenario_path = Path(scenario) if scenario else None
        self.description = f"sim:{self.scenario_path or 'default'}"
        self.loop = loop
        self.stamp_offset = stamp_offset
        self.pacer = Pacer(clock, sleep, rate)
        self.settings: dict[str, Any] = {}
        self.warnings: list[str] = []
        self._renderer: Any = None
        self._k = 0
        self._seq = 0
        self._offset = 0.0

    def open(self) -> None:
        """Load the scenario and set up the camera's renderer.

        Raises :class:`CaptureError` when the scenario cannot be read or lacks the camera.
        """
        from .sim.render import CameraRenderer
        from .sim.scenario import load_scenario

        path = self.scenario_path or default_scenario()
        try:
            scenario = load_scenario(path)
            spec = scenario.camera(self.camera)
        except UserError as exc:
            raise CaptureError(f"{self.camera}: sim:{path}: {exc}") from exc
        index = [c.name for c in scenario.cameras].index(self.camera)
        # The same per-camera random streams as sim.record.simulate: identical images.
        seeds = np.random.SeedSequence(scenario.seed).spawn(2 * len(scenario.cameras) + 1)
        self._scenario, self._spec = scenario, spec
        self._renderer = CameraRenderer(
            spec, scenario.scene, np.random.default_rng(seeds[2 * index + 1])
        )
        self._trajectories = [u.trajectory for u in scenario.uavs]
        self.settings = {
            "width": spec.intrinsics.width,
            "height": spec.intrinsics.height,
            "fps": float(spec.rate),
            "pixel_format": "GREY" if scenario.scene.bits == 8 else "Y16",
            "scenario": str(path),
        }
        if self.epoch is None:
            self.epoch = self.clock()
        self.pacer.anchor(self.epoch, 0.0)

    def read(self) -> Frame | None:
        """The next rendered frame when it is due; None at the end unless looping."""
        from .sim.trajectory import sample

        if self._renderer is None:
            raise CaptureError(f"{self.camera}: {self.description} is not open")
        spec, scenario = self._spec, self._scenario
        t = spec.phase + self._k / spec.rate
        if t > scenario.duration:
            if not self.loop:
                return None
            self._offset += t - spec.phase
            self._k = 0
            t = spec.phase
        self._k += 1
        pos, _, active = sample(self._trajectories, np.array([t]))
        image, _ = self._renderer.render(t, pos[:, 0], active[:, 0], scenario.uavs)
        stamp = self.pacer.due(self._offset + t) + spec.clock_offset
        self._seq += 1
        return Frame(self.camera, to_mono(image), stamp + self.stamp_offset, self._seq)

    def close(self) -> None:
        self._renderer = None


# --------------------------------------------------------------------------- health and retry


@dataclass
class CameraHealth:
    """What ``/diagnostics`` says about one camera."""

    camera: str
    source: str
    state: str = "opening"  # opening | ok | stalled | reopening | finished | stopped
    frames: int = 0
    drops: int = 0
    reopens: int = 0
    rate: float = 0.0  # measured, Hz
    last_frame_age: float = math.inf  # s since the last frame (monotonic)
    last_error: str = ""
    retry_in: float = 0.0
    settings: dict[str, Any] = field(default_factory=dict)
    warnings: list[str] = field(default_factory=list)

    @property
    def level(self) -> int:
        """0 OK, 1 WARN, 2 ERROR (diagnostic_msgs/DiagnosticStatus levels)."""
        if self.state in ("reopening", "stalled"):
            return 2
        if self.state in ("opening", "finished", "stopped") or self.warnings:
            return 1
        return 0

    @property
    def message(self) -> str:
        if self.state == "ok":
            return f"{self.rate:.1f} Hz" + (f"; {self.warnings[0]}" if self.warnings else "")
        if self.state == "stalled":
            return f"no frame for {self.last_frame_age:.1f} s"
        if self.state == "reopening":
            return f"reopening in {self.retry_in:.1f} s: {self.last_error}"
        return self.state + (f": {self.last_error}" if self.last_error else "")

    def values(self) -> dict[str, str]:
        """Key/value pairs for a DiagnosticStatus."""
        out = {
            "source": self.source,
            "state": self.state,
            "frames": str(self.frames),
            "drops": str(self.drops),
            "reopens": str(self.reopens),
            "rate_hz": f"{self.rate:.2f}",
            "last_frame_age_s": f"{self.last_frame_age:.3f}"
            if math.isfinite(self.last_frame_age)
            else "never",
        }
        if self.last_error:
            out["last_error"] = self.last_error
        out.update({f"setting.{k}": str(v) for k, v in self.settings.items()})
        return out


class CameraRunner:
    """Keeps one camera source delivering: open, read, reopen with back-off.

    The same ``source`` object is reopened, so it resumes where it broke off.
    ``monotonic`` measures rates and stalls; ``wait(seconds) -> bool`` sleeps
    through a back-off and returns True when the runner should stop (the
    default waits on :attr:`stop_event`).
    """

    def __init__(
        self,
        camera: str,
        source: Source,
        params: ReopenParams | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        wait: Callable[[float], bool] | None = None,
        validate: Callable[[Source], None] | None = None,
    ) -> None:
        self.camera = camera
        self.params = params or ReopenParams()
        self.monotonic = monotonic
        self.stop_event = threading.Event()
        self.wait = wait or self.stop_event.wait
        self.source = source
        self._validate = validate
        self._lock = threading.Lock()
        self._health = CameraHealth(camera, source=source.description)
        self._recv: deque[float] = deque(maxlen=30)
        self._last_stamp: float | None = None
        self._last_frame_mono: float | None = None

    def health(self) -> CameraHealth:
        """A snapshot of the camera's state (safe from any thread)."""
        with self._lock:
            h = CameraHealth(**{**self._health.__dict__})
            if self._last_frame_mono is not None:
                h.last_frame_age = self.monotonic() - self._last_frame_mono
                if h.state == "ok" and h.last_frame_age > self.params.stall_timeout:
                    h.state = "stalled"
            if len(self._recv) >= 2 and self._recv[-1] > self._recv[0]:
                h.rate = (len(self._recv) - 1) / (self._recv[-1] - self._recv[0])
            return h

    def frames(self) -> Iterator[Frame]:
        """Frames until the source ends or :meth:`stop` is called; never raises for a
        failing camera (it is reported and retried)."""
        delay = self.params.initial_delay
        first, failed = True, False
        while not self.stop_event.is_set():
            source = self.source
            opened = False
            try:
                with self._lock:
                    # Retrying after a failure (or a lost camera) is "reopening" throughout.
                    self._health.state = "opening" if first and not failed else "reopening"
                source.open()
                opened = True
                if self._validate is not None:
                    self._validate(source)
                with self._lock:
                    if not first:
                        self._health.reopens += 1
                    first = False
                    self._health.state = "ok"
                    self._health.settings = dict(source.settings)
                    self._health.warnings = list(source.warnings)
                    self._health.last_error = ""
                delay = self.params.initial_delay
                while not self.stop_event.is_set():
                    frame = source.read()
                    if frame is None:
                        with self._lock:
                            self._health.state = "finished"
                        return
                    self._count(frame, source.settings.get("fps", 0.0))
                    yield frame
            except (CaptureError, cv2.error, OSError) as exc:
                message = str(exc)
                failed = True
                log.warning("%s: %s; reopening in %.1f s", self.camera, message, delay)
                with self._lock:
                    self._health.state = "reopening"
                    self._health.last_error = message
                    self._health.retry_in = delay
            finally:
                if opened:
                    source.close()
            if self.stop_event.is_set():
                break
            if self.wait(delay):
                break
            delay = min(max(delay * 2.0, 1e-3), self.params.max_delay)
        with self._lock:
            self._health.state = "stopped"

    def stop(self) -> None:
        self.stop_event.set()

    def _count(self, frame: Frame, fps: float) -> None:
        now = self.monotonic()
        with self._lock:
            h = self._health
            h.frames += 1
            if self._last_stamp is not None and fps > 0:
                # Frames the source skipped show as gaps of more than one period.
                gap = (frame.stamp - self._last_stamp) * fps
                if gap > 1.5:
                    h.drops += int(round(gap)) - 1
            self._last_stamp = frame.stamp
            self._last_frame_mono = now
            self._recv.append(now)
            h.state = "ok"


# --------------------------------------------------------------------------- sources by name


def parse_source(text: str) -> tuple[str, str]:
    """``(kind, target)`` of a source string: kind is v4l2, video, images or sim.

    Raises :class:`CaptureError` for an unknown ``kind:`` prefix.
    """
    text = text.strip()
    kind, sep, rest = text.partition(":")
    if sep and kind in ("v4l2", "video", "images", "sim"):
        return kind, rest
    if text == "sim":
        return "sim", ""
    if re.fullmatch(r"/dev/video\d+|\d+", text):
        return "v4l2", text
    if sep and re.fullmatch(r"[a-z0-9]+", kind) and len(kind) > 1:
        raise CaptureError(f"source {text!r}: unknown kind {kind!r} (v4l2, video, images, sim)")
    path = Path(text)
    return ("images" if path.is_dir() else "video"), text


def make_source(
    camera: str,
    text: str,
    params: CaptureParams,
    clock: Callable[[], float] = time.time,
    sleep: Callable[[float], None] = time.sleep,
    simulator: Callable[[str, str], Source] | None = None,
    sim_epoch: float | None = None,
) -> Source:
    """Build the source a ``sources`` entry names for ``camera``.

    ``simulator(camera, scenario)``, if given, builds the simulator sources instead of
    :class:`SimulatorSource`; ``sim_epoch`` is the node-clock time of scenario time 0
    (shared by a node's simulated cameras). Raises :class:`CaptureError` for an
    unknown source kind.
    """
    kind, target = parse_source(text)
    if kind == "v4l2":
        device: str | int = int(target) if target.isdigit() else target
        return V4L2Source(
            camera,
            device,
            params.pixel_format,
            params.width,
            params.height,
            params.fps,
            params.exposure,
            params.gain,
            params.stamp_offset,
            clock=clock,
            read_timeout=params.reopen.stall_timeout,
        )
    if kind == "video":
        return VideoFileSource(
            camera, target, params.rate, params.loop, params.stamp_offset, clock, sleep
        )
    if kind == "images":
        return ImageFolderSource(
            camera,
            target,
            params.folder_fps,
            params.rate,
            params.loop,
            params.stamp_offset,
            clock,
            sleep,
        )
    if simulator is not None:
        return simulator(camera, target)
    return SimulatorSource(
        camera,
        target or None,
        params.rate,
        True,
        params.stamp_offset,
        clock,
        sleep,
        epoch=sim_epoch,
    )


class CaptureArray:
    """One :class:`CameraRunner` per camera, each in its own thread.

    ``on_frame(frame)`` is called from the camera's thread; it must be thread
    safe (rclpy publishers are). A camera that fails is retried without
    touching the others.
    """

    def __init__(
        self,
        runners: Sequence[CameraRunner],
        on_frame: Callable[[Frame], None],
    ) -> None:
        self.runners = list(runners)
        self.on_frame = on_frame
        self._threads: list[threading.Thread] = []
        self.callback_errors = 0

    def start(self) -> None:
        for runner in self.runners:
            t = threading.Thread(
                target=self._run, args=(runner,), name=f"capture-{runner.camera}", daemon=True
            )
            t.start()
            self._threads.append(t)

    def _run(self, runner: CameraRunner) -> None:
        for frame in runner.frames():
            try:
                self.on_frame(frame)
            except Exception:  # a publishing failure must not kill the camera thread
                self.callback_errors += 1
                log.exception("%s: frame callback failed", runner.camera)

    def health(self) -> list[CameraHealth]:
        return [r.health() for r in self.runners]

    def stop(self, timeout: float = 5.0) -> None:
        for r in self.runners:
            r.stop()
        for t in self._threads:
            t.join(timeout)
        self._threads = []

    @property
    def running(self) -> bool:
        return any(t.is_alive() for t in self._threads)
