"""Settings of foreground extraction: background subtraction (paper Sec. 3) and the persons'
learned masks (``learned_masks.py``)."""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field

#: How the learned masks enter the foreground (``learned_masks.py``): not at all; where a
#: camera has no plate; also fused with the subtraction against a plate.
LearnedMaskMode = Literal["off", "without_plate", "fuse"]


class LearnedMaskSettings(BaseModel):
    """The persons' learned soft masks as foreground evidence (``learned_masks.py``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: LearnedMaskMode = Field(
        "without_plate",
        description=(
            "off: background subtraction only (the paper); without_plate: the union of the "
            "learned masks where a camera has no plate; fuse: also fused with the subtraction "
            "against a plate"
        ),
    )
    threshold: float = Field(
        0.5, gt=0, lt=1, description="a pixel is a person's where his soft mask exceeds this"
    )
    confident: float = Field(
        0.9,
        gt=0,
        lt=1,
        description="fuse: soft mask above this is foreground whatever the subtraction says",
    )
    reach_px: int = Field(
        12, ge=0, description="fuse: subtraction counts within this distance of a person, px"
    )
    min_presence: float = Field(
        0.5, gt=0, lt=1, description="persons with a lower pose presence are left out"
    )
    rois_from_tracking: bool = Field(
        True,
        description="while tracking, a tracked person whom no person found in a view was "
        "paired with in the previous frame is looked for there again (landmark model, no "
        "detector) in the ROI his previous pose projects to, and kept only if his landmarks "
        "lie where that pose projects them (learned_masks.checked_expected); False: the "
        "stage's own ROIs only (the previous frame's landmarks, the detector where a view "
        "lost everyone). On Pose2Sim it keeps the man in cam03 from frame 40, where the "
        "stage loses him (docs/REAL_FOOTAGE.md)",
    )


class SilhouetteSettings(BaseModel):
    """Foreground when no masks are given: Sec. 3's background subtraction, and ``learned``
    (the persons' learned masks, ``learned_masks.py``)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    colour_threshold: float = Field(
        30.0, gt=0, description="colour distance threshold, grey levels"
    )
    chroma_weight: float = Field(
        2.0,
        ge=0,
        description="weight of the chromaticity distance (shadows change brightness, not hue)",
    )
    shadow_brightness_range: tuple[float, float] = Field(
        (0.5, 0.97), description="brightness ratio of a soft shadow to the background"
    )
    min_blob_area_px: int = Field(
        80, ge=0, description="connected components smaller are removed, px"
    )
    morphology_radius_px: int = Field(2, ge=0, description="opening/closing radius, pixels")
    learned: LearnedMaskSettings = LearnedMaskSettings()


#: Background-subtraction settings for person finding: the tracker's defaults with a doubled
#: chromaticity weight, so that skin in front of a brighter plate of similar hue is not taken
#: for a soft shadow (docs/notes/foreground.md).
FIND_SILHOUETTE_SETTINGS = SilhouetteSettings(chroma_weight=4.0)
