"""The one seam between the CLI's in-process commands and the library.

``troupe track``, ``synth``, ``eval`` and ``calib`` run the vision library and the capture
driver in the command's own process. They import what they use from here, and only when the
command runs (``worker.cli.main`` imports this module inside the commands, so ``troupe --help``
and the service commands start without loading OpenCV, Open3D or the tracker).
"""

from __future__ import annotations

from worker.capture.driver import TrackError, TrackProgress, track_bundle
from worker.vision.bundle import MAX_CROP_PX, BundleError
from worker.vision.calibration import (
    CalibrationError,
    read_calibration,
    write_calibration_json,
    write_easymocap,
    write_toml,
)
from worker.vision.initialisation.auto import InitialisationError
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.evaluate import EvaluationError, evaluate
from worker.vision.tracking.profiles import ProfileError, profile
from worker.vision.tracking.settings import SurfaceRefinementSettings

__all__ = [
    "MAX_CROP_PX",
    "BundleError",
    "CalibrationError",
    "EvaluationError",
    "InitialisationError",
    "ProfileError",
    "SurfaceRefinementSettings",
    "SynthOptions",
    "TrackError",
    "TrackProgress",
    "evaluate",
    "profile",
    "read_calibration",
    "synthesize",
    "track_bundle",
    "write_calibration_json",
    "write_easymocap",
    "write_toml",
]
