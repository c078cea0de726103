"""3D multi-UAV tracking from triangulated points, as separate named components.

Stone Soup's layout: :mod:`.predictor` (constant velocity), :mod:`.updater`
(Kalman), :mod:`.dataassociator` (Hungarian with a gate, NIR landing paper
eqs. 11-12), :mod:`.initiator` (M of N with motion limits), :mod:`.deleter`
(misses, coasting, speed), :mod:`.tracker` (the loop) and :mod:`.stage` (what the
tracker node calls: observations in, tracks out).
"""

from __future__ import annotations

from .dataassociator import GNNAssociator
from .deleter import MissDeleter
from .initiator import MofNInitiator, MotionValidator
from .predictor import ConstantVelocityPredictor
from .stage import TrackerStage, TrackerStageParams, TriangulationSettings
from .track import Track
from .tracker import Tracker, TrackingError, TrackingParams
from .updater import KalmanUpdater

__all__ = [
    "ConstantVelocityPredictor",
    "GNNAssociator",
    "KalmanUpdater",
    "MissDeleter",
    "MofNInitiator",
    "MotionValidator",
    "Track",
    "Tracker",
    "TrackerStage",
    "TrackerStageParams",
    "TrackingError",
    "TrackingParams",
    "TriangulationSettings",
]
