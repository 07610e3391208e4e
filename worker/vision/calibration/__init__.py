"""Camera calibrations: the model, validation, and readers / writers of common formats."""

from worker.vision.calibration.easymocap import read_easymocap, write_easymocap
from worker.vision.calibration.json_format import read_calibration_json, write_calibration_json
from worker.vision.calibration.model import DEFAULT_UP, Calibration
from worker.vision.calibration.qualisys import read_qualisys
from worker.vision.calibration.read import read_calibration
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.calibration.toml_format import read_toml, write_toml
from worker.vision.calibration.validate import (
    ORTHONORMAL_TOLERANCE,
    CalibrationError,
    normalize_dist,
    validate_camera,
)

__all__ = [
    "DEFAULT_UP",
    "ORTHONORMAL_TOLERANCE",
    "Calibration",
    "CalibrationError",
    "normalize_dist",
    "read_calibration",
    "read_calibration_json",
    "read_easymocap",
    "read_qualisys",
    "read_toml",
    "synthetic_ring",
    "validate_camera",
    "write_calibration_json",
    "write_easymocap",
    "write_toml",
]
