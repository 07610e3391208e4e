"""Settings of foreground extraction by background subtraction (paper Sec. 3)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class SilhouetteSettings(BaseModel):
    """Sec. 3: foreground by background subtraction when no masks are given."""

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


#: Background-subtraction settings for person finding: the tracker's defaults with a doubled
#: chromaticity weight, so that skin in front of a brighter plate of similar hue is not taken
#: for a soft shadow (docs/notes/foreground.md).
FIND_SILHOUETTE_SETTINGS = SilhouetteSettings(chroma_weight=4.0)
