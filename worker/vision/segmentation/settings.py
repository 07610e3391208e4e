"""Every parameter of the multi-person segmentation (paper Sec. 5), a named default with its unit.

A run records the settings it used (``SegmentationSettings.model_dump()``).
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class AppearanceSettings(BaseModel):
    """Eq. (16)-(17): one RGB Gaussian mixture H_k^j per body part j of every person k."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    components: int = Field(3, ge=1, le=16, description="Gaussians per body-part mixture")
    body_components: int = Field(
        5, ge=1, le=16, description="Gaussians of each person's whole-body mixture (fallback)"
    )
    max_samples: int = Field(
        1500, ge=10, description="pixels drawn (evenly at random) to fit one mixture"
    )
    min_samples: int = Field(
        30, ge=3, description="a part with fewer labelled pixels uses the person's body mixture"
    )
    min_variance: float = Field(
        9.0, gt=0, description="added to every covariance diagonal, grey levels^2 (3 levels std)"
    )
    em_iterations: int = Field(60, ge=1, description="largest number of EM iterations")
    warm_start: bool = Field(
        True,
        description="during tracking, start each frame's EM from the previous frame's "
        "mixtures (k-means++ where a mixture has none); False: k-means++ every frame",
    )
    fit_erosion_px: int = Field(
        1, ge=0, description="labelled regions are eroded by this before fitting, pixels"
    )


#: Prior render grid, pixels along the widest model box (measurements behind the value:
#: docs/notes/segmentation.md).
DEFAULT_GRID_PX = 48
#: Triangles per person of the prior's render proxy (docs/notes/segmentation.md).
DEFAULT_PROXY_FACES = 3000


class ShapePriorSettings(BaseModel):
    """Sec. 5.2.1-5.2.2: pose samples around the previous poses, eq. (18)-(23)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    n_samples: int = Field(300, ge=1, description="pose samples Theta^n drawn from P(Theta)")
    include_mean: bool = Field(
        True, description="sample 0 is the previous pose itself (the mean of P(Theta))"
    )
    sigma_translation_m: float = Field(
        0.02, ge=0, description="std of the root translation of P(Theta), metres"
    )
    sigma_rotation_rad: float = Field(
        0.03, ge=0, description="std of the root rotation (about the root joint), radians"
    )
    sigma_joint_rad: float = Field(0.05, ge=0, description="std of every joint angle, radians")
    weighting: Literal["paper", "ess"] = Field(
        "ess",
        description=(
            "eq. (21) weights exp(-beta E_n): 'paper' uses beta = energy_scale; 'ess' picks "
            "beta so that the effective sample size is target_ess_fraction * n"
        ),
    )
    energy_scale: float = Field(
        1.0, gt=0, description="beta of the 'paper' weighting, 1 / full-resolution pixel"
    )
    target_ess_fraction: float = Field(
        0.1, gt=0, le=1, description="effective sample size / n of the 'ess' weighting"
    )
    part_area_weighting: bool = Field(
        True, description="g'_B = Z_k / Z_b (True, the paper) or g'_B = 1 (Fig. 6(a))"
    )
    renderer: Literal["raster", "raycast"] = Field(
        "raster",
        description=(
            "how the samples are drawn: z-buffer rasterisation (as the paper's OpenGL) or "
            "Open3D ray casting (a BVH per sample); the same labels up to cell-centre ties"
        ),
    )
    back_face_swap: bool = Field(
        True, description="Sec. 5.2.2: take the front-face-culled label where persons differ"
    )
    grid_px: int = Field(
        DEFAULT_GRID_PX,
        ge=8,
        description="render grid pixels along the longer side of the widest view's model box",
    )
    roi_margin_px: float = Field(
        12.0, ge=0, description="margin of the render ROI around the previous models, pixels"
    )
    proxy_faces: int = Field(
        DEFAULT_PROXY_FACES,
        ge=0,
        description="triangles of each person's decimated render proxy (0: the full mesh)",
    )
    contour_depth_scale: float = Field(
        0.5,
        gt=0,
        le=1,
        description="resolution of the per-person depth renders for Sec. 5.3, fraction of full",
    )
    seed: int = Field(0, description="random seed of the pose samples")


class MRFSettings(BaseModel):
    """Eq. (12)-(14): unary -log of eq. (17), contrast term eq. (13), Potts term eq. (14)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mu: float = Field(
        3.0, ge=0, description="mu of the contrast term eq. (13), nats at unit distance"
    )
    kappa: float = Field(
        0.3, ge=0, description="kappa of the Potts term eq. (14), nats at unit distance"
    )
    sigma: float | None = Field(
        None,
        gt=0,
        description="sigma of eq. (13), grey levels; None: sqrt(mean |I_i - I_j|^2) per view",
    )
    prior_floor: float = Field(
        1e-3,
        gt=0,
        le=1,
        description="weight of each person's whole-body colour term added to eq. (17)",
    )
    max_cycles: int = Field(8, ge=1, description="alpha-expansion cycles over all labels at most")
    use_appearance: bool = Field(True, description="colour term of eq. (17) (Fig. 14 ablation)")
    use_shape_prior: bool = Field(True, description="shape prior of eq. (17) (Fig. 14 ablation)")


class ContourSettings(BaseModel):
    """Sec. 5.3: boundary pixels between persons go to the person nearest the camera."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    enabled: bool = True
    radius_px: int = Field(
        4, ge=1, description="half side of the neighbourhood whose model depths are averaged, px"
    )


class SegmentationSettings(BaseModel):
    """All settings of the segmentation stage of one run."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    appearance: AppearanceSettings = AppearanceSettings()
    prior: ShapePriorSettings = ShapePriorSettings()
    mrf: MRFSettings = MRFSettings()
    contours: ContourSettings = ContourSettings()
    processes: int = Field(
        1, ge=1, description="worker processes segmenting views in parallel (1: in-process)"
    )
    separation_margin_fraction: float | None = Field(
        0.1,
        ge=0,
        description="a frame whose persons' previous projected boxes, widened on every side by "
        "this fraction of each box's longer side, meet in no view is labelled by nearest box "
        "without the MRF (worker.vision.segmentation.separation); None: every frame segmented (the "
        "paper)",
    )
