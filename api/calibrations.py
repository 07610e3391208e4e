"""Calibrations: camera rigs uploaded on their own (``POST /v1/calibrations``).

Any format ``worker.vision.calibration`` reads is accepted (``calibration.json``, EasyMocap
``intri.yml`` + ``extri.yml`` in a zip, anipose / Pose2Sim ``.toml``, Qualisys ``.qca.txt``);
the answer is the normalised calibration (metres, OpenCV conventions:
``x_cam = R X + t``, ``pixel = K distort(x_cam / z)``).
"""

from __future__ import annotations

from datetime import datetime

from pydantic import BaseModel, Field


class CameraPublic(BaseModel):
    """One camera, normalised."""

    name: str = Field(min_length=1)
    width: int = Field(gt=0, description="Image width, pixels.")
    height: int = Field(gt=0, description="Image height, pixels.")
    K: list[list[float]] = Field(description="(3, 3) intrinsics, pixels.")
    dist: list[float] = Field(description="(5,) OpenCV k1, k2, p1, p2, k3.")
    R: list[list[float]] = Field(description="(3, 3) world-to-camera rotation.")
    t: list[float] = Field(description="(3,) translation, metres.")


class CalibrationPublic(BaseModel):
    """A stored calibration."""

    id: str
    name: str = Field(description="File name it was uploaded as.")
    created_at: datetime
    units: str = Field(default="m", description="Always metres.")
    up: list[float] = Field(description="(3,) world up direction, unit vector.")
    cameras: list[CameraPublic]
    skipped: list[str] = Field(default_factory=list, description="Cameras the reader left out.")
    warnings: list[str] = Field(default_factory=list, description="Guesses the reader made.")


class CalibrationsPublic(BaseModel):
    data: list[CalibrationPublic]
    count: int = Field(ge=0)
