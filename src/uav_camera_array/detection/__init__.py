"""Per-camera detection: every candidate UAV in a frame, to a fraction of a pixel.

Two detectors behind one interface (:class:`Detector`), chosen by
``method`` in the ``detector`` node's parameters (``config/detector.yaml``):

- ``spot`` (:mod:`.spot`): IR marker spots on dark NIR frames, sub-pixel centres
  (Yang et al. 2016, 2.3), with an ROI mode around predicted positions;
- ``vibe`` (:mod:`.vibe`): ViBe background subtraction with morphology and
  regional merging for unmarked UAVs against the sky (fisheye anti-UAV paper,
  3.2 and 4.2).

Both return :class:`~uav_camera_array.types.Detections` in raw pixel coordinates
(OpenCV convention: the centre of the top-left pixel is (0, 0)) and sanitise
their input through :mod:`.frames`. One detector object per camera: ViBe keeps a
background model, the spot detector a background estimate and an ROI schedule.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

from ..config import ConfigError, from_parameters, param
from ..types import Detections
from .frames import DetectionError, FrameSanitizer
from .spot import SpotDetector, SpotParams
from .vibe import VibeDetector, VibeParams

__all__ = [
    "DetectionError",
    "Detector",
    "DetectorParams",
    "FrameSanitizer",
    "SpotDetector",
    "SpotParams",
    "VibeDetector",
    "VibeParams",
    "make_detector",
]

METHODS = ("spot", "vibe")


@runtime_checkable
class Detector(Protocol):
    """What every detector offers; one object per camera stream."""

    def detect(self, image: np.ndarray, predicted_uv: np.ndarray | None = None) -> Detections:
        """Candidates in one frame; ``predicted_uv`` (M, 2) lets a detector search only near them.

        Raises:
            DetectionError: the frame is unusable (empty, truncated, unsupported dtype).
        """
        ...

    def reset(self) -> None:
        """Forget the stream (background model, ROI schedule, frame size)."""
        ...


@dataclass(frozen=True)
class DetectorParams:
    """The ``detector`` node's detection settings (``config/detector.yaml``)."""

    method: str = param(
        "spot",
        "spot: IR marker spots on dark NIR frames; vibe: background subtraction for unmarked UAVs against the sky",
        choices=METHODS,
    )
    spot: SpotParams = param(SpotParams(), "IR spot detector (method: spot)")
    vibe: VibeParams = param(VibeParams(), "ViBe detector (method: vibe)")


def make_detector(
    params: Mapping[str, Any] | DetectorParams | None = None, name: str = ""
) -> Detector:
    """A new detector for one camera from ``DetectorParams`` or a (nested or dotted) parameter mapping.

    ``name`` (e.g. the camera) prefixes the detector's warnings.

    Raises:
        ConfigError: unknown parameter, wrong type or out-of-range value.
    """
    if params is None:
        params = DetectorParams()
    elif not isinstance(params, DetectorParams):
        if dataclasses.is_dataclass(params):
            raise ConfigError(
                f"detector: expected DetectorParams or a mapping, got {type(params).__name__}"
            )
        params = from_parameters(DetectorParams, params, "detector")
    if params.method == "spot":
        return SpotDetector(params.spot, name=name or "spot")
    return VibeDetector(params.vibe, name=name or "vibe")
