"""Troupe's own ``calibration.json`` (layout in docs/ARCHITECTURE.md, "Calibration formats").

```json
{"units": "m", "up": [0, 0, 1],
 "cameras": [{"name": "cam0", "width": 1000, "height": 1000,
              "K": [[fx, 0, cx], [0, fy, cy], [0, 0, 1]],
              "dist": [k1, k2, p1, p2, k3],
              "R": [[...], [...], [...]], "t": [tx, ty, tz]}]}
```
OpenCV conventions (``x_cam = R X + t``); ``units`` may be "m" (default), "cm" or "mm" and
translations are converted to metres on reading; ``dist`` may be omitted (no distortion).
Floats are written with ``repr`` precision, so write -> read is exact.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np

from worker.vision.calibration.model import DEFAULT_UP, UNIT_SCALE, UNITS, Calibration
from worker.vision.calibration.validate import CalibrationError, validate_camera

JSON_FILENAME = "calibration.json"
"""File name of our calibration inside a bundle."""


def calibration_from_dict(data: Any) -> Calibration:
    """Build a Calibration from the parsed JSON object (see module docstring)."""
    if not isinstance(data, dict):
        raise CalibrationError(f"top level must be an object, got {type(data).__name__}")
    units = data.get("units", UNITS)
    if units not in UNIT_SCALE:
        raise CalibrationError(
            f"unknown unit {units!r}; expected one of {sorted(UNIT_SCALE)}", None, "units"
        )
    scale = UNIT_SCALE[units]
    cams_data = data.get("cameras")
    if not isinstance(cams_data, list) or not cams_data:
        raise CalibrationError("must be a non-empty list of cameras", None, "cameras")
    cameras = []
    for i, entry in enumerate(cams_data):
        if not isinstance(entry, dict):
            raise CalibrationError(f"camera #{i} must be an object", None, "cameras")
        name = entry.get("name")
        label = name if isinstance(name, str) and name else f"#{i}"
        for key in ("name", "K", "R", "t"):
            if key not in entry:
                raise CalibrationError("missing", label, key)
        t = entry["t"]
        try:
            t = np.asarray(t, dtype=np.float64) * scale
        except (TypeError, ValueError):
            pass  # validate_camera reports it with camera and field
        cameras.append(
            validate_camera(
                name,
                entry.get("width"),
                entry.get("height"),
                entry["K"],
                entry.get("dist", [0.0] * 5),
                entry["R"],
                t,
            )
        )
    return Calibration(tuple(cameras), up=data.get("up", DEFAULT_UP))


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """The JSON object for ``cal`` (metres)."""
    return {
        "units": UNITS,
        "up": cal.up.tolist(),
        "cameras": [
            {
                "name": c.name,
                "width": c.width,
                "height": c.height,
                "K": c.K.tolist(),
                "dist": c.dist.tolist(),
                "R": c.R.tolist(),
                "t": c.t.tolist(),
            }
            for c in cal.cameras
        ],
    }


def read_calibration_json(path: str | Path) -> Calibration:
    """Read ``calibration.json`` at ``path`` (a file, or a folder holding one)."""
    path = Path(path)
    if path.is_dir():
        path = path / JSON_FILENAME
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as exc:
        raise CalibrationError(f"cannot read: {exc}", path=str(path)) from exc
    except json.JSONDecodeError as exc:
        raise CalibrationError(f"invalid JSON: {exc}", path=str(path)) from exc
    try:
        return calibration_from_dict(data)
    except CalibrationError as exc:
        raise exc.with_path(path) from None


def write_calibration_json(cal: Calibration, path: str | Path) -> Path:
    """Write ``cal`` as ``calibration.json`` to ``path`` (a file path, or a folder). Returns
    the file written."""
    path = Path(path)
    if path.is_dir():
        path = path / JSON_FILENAME
    path.write_text(json.dumps(calibration_to_dict(cal), indent=1) + "\n", encoding="utf-8")
    return path
