"""anipose / Pose2Sim ``calibration.toml``.

One table per camera::

    [cam_1]
    name = "cam01"
    size = [ 1088.0, 1920.0]          # width, height, pixels
    matrix = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]
    distortions = [k1, k2, p1, p2]    # OpenCV order; anipose writes 5 (with k3)
    rotation = [rx, ry, rz]           # Rodrigues, world-to-camera, radians
    translation = [tx, ty, tz]        # metres, x_cam = R X + t
    fisheye = false

plus an optional ``[metadata]`` table (any table without ``matrix`` is ignored). Fisheye
cameras are refused: only the pinhole model with OpenCV distortion is supported.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

import numpy as np
import tomli_w

from worker.vision.calibration.model import Calibration
from worker.vision.calibration.validate import CalibrationError, validate_camera
from worker.vision.cameras import matrix_to_rodrigues, rodrigues_to_matrix

CAMERA_KEYS = ("size", "matrix", "distortions", "rotation", "translation")
"""Keys every camera table must have."""


def calibration_from_toml_dict(data: dict[str, Any]) -> Calibration:
    """Build a Calibration from parsed TOML (see module docstring)."""
    cameras = []
    for section, table in data.items():
        if not isinstance(table, dict) or "matrix" not in table:
            continue  # e.g. [metadata]
        name = table.get("name", section)
        if not isinstance(name, str) or not name:
            raise CalibrationError(f"camera name must be a string, got {name!r}", section, "name")
        for key in CAMERA_KEYS:
            if key not in table:
                raise CalibrationError("missing", name, key)
        if table.get("fisheye", False):
            raise CalibrationError(
                "fisheye = true is not supported (only the pinhole model with OpenCV "
                "distortion k1, k2, p1, p2, k3)",
                name,
                "fisheye",
            )
        size = table["size"]
        if not isinstance(size, list) or len(size) != 2:
            raise CalibrationError(f"expected [width, height], got {size!r}", name, "size")
        rvec = table["rotation"]
        try:
            rvec_arr = np.asarray(rvec, dtype=np.float64)
        except (TypeError, ValueError):
            raise CalibrationError(f"not numeric: {rvec!r}", name, "rotation") from None
        if rvec_arr.shape != (3,) or not np.all(np.isfinite(rvec_arr)):
            raise CalibrationError(
                f"expected 3 finite Rodrigues components, got {rvec!r}", name, "rotation"
            )
        try:
            cam = validate_camera(
                name,
                size[0],
                size[1],
                table["matrix"],
                table["distortions"],
                rodrigues_to_matrix(rvec_arr),
                table["translation"],
            )
        except CalibrationError as exc:
            renamed: dict[str | None, str] = {"t": "translation", "K": "matrix", "dist": "distortions"}
            raise CalibrationError(
                exc.detail, exc.camera, renamed.get(exc.field, exc.field)
            ) from None
        cameras.append(cam)
    if not cameras:
        raise CalibrationError("no camera tables (tables with a 'matrix' key)")
    return Calibration(tuple(cameras))


def read_toml(path: str | Path) -> Calibration:
    """Read an anipose / Pose2Sim calibration .toml file."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            data = tomllib.load(f)
    except OSError as exc:
        raise CalibrationError(f"cannot read: {exc}", path=str(path)) from exc
    except tomllib.TOMLDecodeError as exc:
        raise CalibrationError(f"invalid TOML: {exc}", path=str(path)) from exc
    try:
        return calibration_from_toml_dict(data)
    except CalibrationError as exc:
        raise exc.with_path(path) from None


def calibration_to_toml_dict(cal: Calibration) -> dict[str, Any]:
    """TOML tables for ``cal``: one per camera (keyed by name) plus ``[metadata]``.

    Distortion is written with 4 values (Pose2Sim) when k3 = 0, else 5 (anipose)."""
    data: dict[str, Any] = {}
    for i, c in enumerate(cal.cameras):
        dist = c.dist.tolist()
        if dist[4] == 0.0:
            dist = dist[:4]
        section = c.name if c.name != "metadata" else f"cam_{i + 1}"
        data[section] = {
            "name": c.name,
            "size": [float(c.width), float(c.height)],
            "matrix": c.K.tolist(),
            "distortions": dist,
            "rotation": matrix_to_rodrigues(c.R).tolist(),
            "translation": c.t.tolist(),
            "fisheye": False,
        }
    data["metadata"] = {"adjusted": False, "error": 0.0}
    return data


def write_toml(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` as an anipose / Pose2Sim calibration .toml (floats at full precision).
    Note the format has no "up" field: a non-default ``cal.up`` is not stored."""
    path = Path(path)
    path.write_bytes(tomli_w.dumps(calibration_to_toml_dict(cal)).encode("utf-8"))
    return path
