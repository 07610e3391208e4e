"""Sequences: uploaded bundles (``POST /v1/sequences``, the body a zip of a bundle folder, or
its files as the parts of a multipart/form-data body, each part's field name its path:
``<cam>.mp4``, ``<cam>/<frame>.png``, ``calibration.json``, ...; see server/bare_files.py).

Bundle layout (docs/ARCHITECTURE.md, "Bundle layout"): ``cameras/<cam>/<frame>.png``
(or ``cameras/<cam>.mp4``), optional ``calibration.json``, ``backgrounds/``, ``masks/``,
``templates/``.
"""

from __future__ import annotations

from datetime import datetime
from typing import Literal

from pydantic import BaseModel, Field

SizeMismatch = Literal["error", "crop"]
"""What ``POST /v1/sequences?size_mismatch=`` does with frames whose size is not the
calibrated size: refuse them (``error``, the default), or crop frames at most a few pixels
larger (worker.vision.bundle.MAX_CROP_PX) to the calibrated size at the right and bottom (``crop``)."""

SIZE_MISMATCH_PARAMETER = "size_mismatch"
"""Query parameter of ``POST /v1/sequences`` that takes a SizeMismatch."""


class SequencePublic(BaseModel):
    """A stored, validated sequence bundle."""

    id: str
    name: str
    created_at: datetime
    cameras: list[str] = Field(description="Camera names, in calibration order.")
    n_frames: int = Field(ge=0)
    frames: list[str] = Field(description="Frame ids, sorted.")
    image_sizes: dict[str, tuple[int, int]] = Field(
        description="Per camera (width, height), pixels."
    )
    has_calibration: bool = Field(description="Whether the bundle holds calibration.json.")
    calibration_id: str | None = Field(
        default=None, description="Calibration it was validated against, when one was named."
    )
    has_backgrounds: bool = False
    has_masks: bool = False
    templates: list[str] = Field(default_factory=list, description="Persons with a template.")
    size_bytes: int = Field(ge=0, description="Bytes uploaded (the zip or multipart body).")
    unpacked_bytes: int = Field(ge=0, description="Bytes of the files after unpacking.")
    size_mismatch: SizeMismatch = Field(
        default="error",
        description="Frames of another size than calibrated: refused ('error') or cropped "
        "('crop'); used wherever the sequence is read (jobs included).",
    )
    warnings: list[str] = Field(
        default_factory=list,
        description="What validation tolerated, one line each (e.g. frames cropped).",
    )


class SequencesPublic(BaseModel):
    data: list[SequencePublic]
    count: int = Field(ge=0)
