"""Frame sanitising in front of every detector: what reaches an algorithm is a mono image.

Cameras, decoders and bags hand over whatever they have: colour frames from a
camera that was meant to be mono, 16-bit frames from one configured as 8-bit, a
truncated buffer, a stream that changes resolution after a reconfiguration. The
detectors want a 2-D C-contiguous ``uint8`` (mono8) or ``uint16`` (mono16) array of
a stable size. :class:`FrameSanitizer` converts what can be converted without
changing the meaning of the pixel values (colour to grey, one warning per
stream), says so when the stream changes (resolution change: the caller
re-initialises its model, one warning each time) and raises
:class:`DetectionError` naming the problem when a frame is unusable. It never
rescales values: a float or signed frame has no defined mono8/mono16 meaning,
so it is refused rather than guessed at.
"""

from __future__ import annotations

import logging

import cv2
import numpy as np

from ..errors import UserError

log = logging.getLogger(__name__)

# Smaller than this cannot hold a spot window or a ViBe neighbourhood.
MIN_SIDE = 8


class DetectionError(UserError, ValueError):
    """A frame or a detector setting is unusable; the message names the frame and what is wrong."""


class FrameSanitizer:
    """Turns each incoming frame into a 2-D mono8/mono16 array; tracks the stream's size.

    ``name`` appears in messages (e.g. the camera). Call it on every frame:
    ``image, resized = sanitizer(frame)``; ``resized`` is True when the frame size
    differs from the previous frame's (the detector must re-initialise).
    """

    def __init__(self, name: str = "detector") -> None:
        self.name = name
        self.shape: tuple[int, int] | None = None
        self.dtype: np.dtype | None = None
        self.frames = 0
        self._warned: set[str] = set()

    def reset(self) -> None:
        """Forget the stream's size (the next frame starts a new stream)."""
        self.shape = None
        self.dtype = None

    def _warn_once(self, key: str, message: str) -> None:
        if key not in self._warned:
            self._warned.add(key)
            log.warning("%s: %s", self.name, message)

    def __call__(self, image: object) -> tuple[np.ndarray, bool]:
        """Sanitise one frame.

        Returns ``(mono, changed)``: ``mono`` a C-contiguous 2-D ``uint8`` or
        ``uint16`` array, ``changed`` True if its size or dtype differs from the
        previous frame's.

        Raises:
            DetectionError: the frame is missing, empty, truncated (not 2-D/3-D),
                too small, has an unsupported channel count, or a dtype with no
                mono8/mono16 meaning (float, signed with negative values, complex).
        """
        self.frames += 1
        if (
            type(image) is np.ndarray
            and image.shape == self.shape
            and image.dtype == self.dtype
            and image.flags.c_contiguous
        ):
            # The stream's usual frame: a C-contiguous mono array of the size and
            # dtype already accepted, which every check below passes unchanged.
            return image, False
        where = f"{self.name}: frame {self.frames}"
        if image is None:
            raise DetectionError(f"{where}: no image (empty frame)")
        arr = np.asarray(image)
        if arr.size == 0:
            raise DetectionError(f"{where}: empty image (shape {arr.shape})")
        if arr.ndim == 3 and arr.shape[2] == 1:
            arr = arr[:, :, 0]
        if arr.ndim == 3:
            arr = self._to_grey(arr, where)
        if arr.ndim != 2:
            raise DetectionError(
                f"{where}: expected a 2-D mono or 3-D colour image, got shape {arr.shape} "
                "(truncated or unshaped buffer?)"
            )
        h, w = arr.shape
        if h < MIN_SIDE or w < MIN_SIDE:
            raise DetectionError(f"{where}: image {w}x{h} is smaller than {MIN_SIDE}x{MIN_SIDE} px")
        arr = self._to_mono_dtype(arr, where)
        arr = np.ascontiguousarray(arr)
        changed = False
        if self.shape is not None and (arr.shape != self.shape or arr.dtype != self.dtype):
            log.warning(
                "%s: stream changed from %dx%d %s to %dx%d %s; detector model re-initialised",
                where,
                self.shape[1],
                self.shape[0],
                self.dtype,
                w,
                h,
                arr.dtype,
            )
            changed = True
        self.shape = arr.shape
        self.dtype = arr.dtype
        return arr, changed

    def _to_grey(self, arr: np.ndarray, where: str) -> np.ndarray:
        channels = arr.shape[2]
        if channels not in (3, 4):
            raise DetectionError(
                f"{where}: {channels} channels; expected 1 (mono), 3 (BGR) or 4 (BGRA)"
            )
        if arr.dtype not in (np.uint8, np.uint16):
            # cvtColor would accept float, but the result still has no mono8/16 meaning.
            raise DetectionError(
                f"{where}: colour image of dtype {arr.dtype}; expected uint8 or uint16"
            )
        self._warn_once(
            "colour",
            f"{channels}-channel frames are converted to grey (BGR order assumed); "
            "configure the camera for mono8/mono16 to avoid the cost",
        )
        code = cv2.COLOR_BGR2GRAY if channels == 3 else cv2.COLOR_BGRA2GRAY
        return cv2.cvtColor(np.ascontiguousarray(arr), code)

    def _to_mono_dtype(self, arr: np.ndarray, where: str) -> np.ndarray:
        if arr.dtype in (np.uint8, np.uint16):
            return arr
        if arr.dtype == np.bool_:
            self._warn_once("bool", "boolean frames are converted to mono8 (0/255)")
            return arr.astype(np.uint8) * np.uint8(255)
        if np.issubdtype(arr.dtype, np.integer):
            lo, hi = int(arr.min()), int(arr.max())
            if lo < 0 or hi > 65535:
                raise DetectionError(
                    f"{where}: dtype {arr.dtype} with values {lo}..{hi} outside the mono16 range 0..65535"
                )
            self._warn_once("int", f"{arr.dtype} frames are converted to mono16 (values kept)")
            return arr.astype(np.uint16)
        raise DetectionError(
            f"{where}: dtype {arr.dtype} has no mono8/mono16 meaning; expected uint8 or uint16"
        )
