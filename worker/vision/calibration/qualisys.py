"""Qualisys Track Manager calibration export ``.qca.txt`` (XML), read only.

Per ``cameras/camera`` element (name = ``serial``):

- ``fov_video`` left/right/top/bottom: inclusive pixel bounds of the video image, so
  width = right - left + 1, height = bottom - top + 1.
- ``intrinsic``: focalLengthU/V, centerPointU/V and skew in Qualisys sub-pixel units
  (1/64 pixel, e.g. focalLengthU 107599 = 1681 px) on the full sensor; the principal point is
  shifted by the fov's left/top. Radial (radialDistortion1..3) and tangential
  (tangentalDistortion1..2) coefficients act on normalised coordinates and are used as
  OpenCV (k1, k2, k3, p1, p2) unchanged. (Pose2Sim's converter also divides these by 64;
  we do not: they are dimensionless, and the raw values agree with an independent
  checkerboard calibration of the Pose2Sim demo rig, k1 -0.046 vs -0.053, k2 0.140 vs 0.151.)
- ``transform``: x, y, z the camera position in millimetres, world frame; r11..r33 a
  rotation M (read row-major as r_ij = M[i, j]) that maps world axes onto the Qualisys
  camera axes, which look along -z with y up in the image. OpenCV's camera (z forward,
  y down) is that frame turned by pi about x: R = diag(1, -1, -1) M, t = -R C.
  This agrees with Pose2Sim's ``calib_qca_to_toml`` and was checked on the demo rig: every
  camera's optical axis points at the centroid of the rig (cos > 0.99).
- ``video_resolution`` (e.g. "720p", optional): intrinsics and fov are given for the 1080p
  sensor mode; other modes are scaled by res/1080.
- ``active="0"`` cameras are left out and reported in ``Calibration.skipped``.

A camera with ``viewrotation`` other than 0 (image rotated by QTM for display) is refused:
we have no file to check that convention against.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from worker.vision.calibration.model import Calibration
from worker.vision.calibration.validate import CalibrationError, validate_camera

SUBPIXEL_UNITS = 64.0
"""Qualisys intrinsic pixel quantities are stored in 1/64 pixel."""

MM_TO_M = 1e-3
"""Qualisys positions are in millimetres."""

QUALISYS_TO_OPENCV = np.diag([1.0, -1.0, -1.0])
"""Rotation by pi about the camera x axis: Qualisys camera axes (y up, looking along -z)
to OpenCV camera axes (y down, looking along +z)."""

REFERENCE_VIDEO_LINES = 1080
"""Video mode (lines) in which Qualisys states intrinsics and fov."""


def _float(element: ET.Element, key: str, camera: str, default: float | None = None) -> float:
    value = element.get(key)
    if value is None:
        if default is not None:
            return default
        raise CalibrationError("missing", camera, f"{element.tag}.{key}")
    try:
        number = float(value)
    except ValueError:
        raise CalibrationError(f"not a number: {value!r}", camera, f"{element.tag}.{key}") from None
    if not np.isfinite(number):
        raise CalibrationError(f"NaN or inf: {value!r}", camera, f"{element.tag}.{key}")
    return number


def _child(element: ET.Element, tag: str, camera: str) -> ET.Element:
    child = element.find(tag)
    if child is None:
        raise CalibrationError("missing element", camera, tag)
    return child


def _camera(cam: ET.Element, name: str):
    if cam.get("viewrotation", "0").strip() not in ("0", ""):
        raise CalibrationError(
            f"viewrotation = {cam.get('viewrotation')} is not supported (only 0)",
            name,
            "viewrotation",
        )
    fov = _child(cam, "fov_video", name)
    left, right = _float(fov, "left", name), _float(fov, "right", name)
    top, bottom = _float(fov, "top", name), _float(fov, "bottom", name)
    width, height = right - left + 1.0, bottom - top + 1.0

    intr = _child(cam, "intrinsic", name)
    fu = _float(intr, "focalLengthU", name) / SUBPIXEL_UNITS
    fv = _float(intr, "focalLengthV", name) / SUBPIXEL_UNITS
    cu = _float(intr, "centerPointU", name) / SUBPIXEL_UNITS - left
    cv = _float(intr, "centerPointV", name) / SUBPIXEL_UNITS - top
    skew = _float(intr, "skew", name, 0.0) / SUBPIXEL_UNITS
    K = np.array([[fu, skew, cu], [0.0, fv, cv], [0.0, 0.0, 1.0]])
    dist = [
        _float(intr, "radialDistortion1", name, 0.0),
        _float(intr, "radialDistortion2", name, 0.0),
        _float(intr, "tangentalDistortion1", name, 0.0),
        _float(intr, "tangentalDistortion2", name, 0.0),
        _float(intr, "radialDistortion3", name, 0.0),
    ]

    tr = _child(cam, "transform", name)
    M = np.array([[_float(tr, f"r{i}{j}", name) for j in (1, 2, 3)] for i in (1, 2, 3)])
    center = np.array([_float(tr, k, name) for k in ("x", "y", "z")]) * MM_TO_M
    R = QUALISYS_TO_OPENCV @ M
    t = -R @ center

    camera = validate_camera(name, width, height, K, dist, R, t)
    resolution = cam.get("video_resolution")
    if resolution:
        try:
            lines = int(resolution.lower().rstrip("p"))
        except ValueError:
            raise CalibrationError(
                f"unknown video mode {resolution!r}", name, "video_resolution"
            ) from None
        if lines <= 0:
            raise CalibrationError(f"unknown video mode {resolution!r}", name, "video_resolution")
        if lines != REFERENCE_VIDEO_LINES:
            camera = camera.scaled(lines / REFERENCE_VIDEO_LINES)
    return camera


def read_qualisys(path: str | Path) -> Calibration:
    """Read a Qualisys ``.qca.txt`` calibration (see module docstring for the conversion)."""
    path = Path(path)
    try:
        root = ET.parse(path).getroot()
    except OSError as exc:
        raise CalibrationError(f"cannot read: {exc}", path=str(path)) from exc
    except ET.ParseError as exc:
        raise CalibrationError(f"invalid XML: {exc}", path=str(path)) from exc
    cameras, skipped = [], []
    elements = root.findall("cameras/camera")
    if not elements:
        raise CalibrationError("no cameras/camera elements", None, "cameras", str(path))
    for i, cam in enumerate(elements):
        name = cam.get("serial") or f"camera{i + 1}"
        if cam.get("active", "1").strip() == "0":
            skipped.append(name)
            continue
        try:
            cameras.append(_camera(cam, name))
        except CalibrationError as exc:
            raise exc.with_path(path) from None
    if not cameras:
        raise CalibrationError(f"no active camera (inactive: {skipped})", None, "active", str(path))
    try:
        return Calibration(tuple(cameras), skipped=tuple(skipped))
    except CalibrationError as exc:
        raise exc.with_path(path) from None
