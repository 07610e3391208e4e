"""`tracks.json`: what the tracker found, per frame and person (versioned wire schema).

Shaped so that ``frames[i].persons[<id>].joints[<joint name>]`` is the joint's world position
``[x, y, z]`` in metres (the calibration's world frame, its ``up`` axis recorded here).
Refined surfaces are too large for JSON: they live in ``surfaces.npz`` next to this file,
one (F, V, 3) float32 array per person id, metres, world frame (``surfaces`` names the file).
"""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field

TRACKS_SCHEMA_VERSION = "1.0"


class PersonInfo(BaseModel):
    """The body model a person was tracked with."""

    model_config = ConfigDict(extra="forbid")

    template: str = Field(description="template file the person was tracked with")
    joint_names: list[str] = Field(description="joint names of the template's skeleton")
    joint_parents: list[int] = Field(description="parent joint index per joint, -1 for the root")
    dof_names: list[str] = Field(description="names of the entries of theta")
    n_vertices: int = Field(ge=0)


class SegmentationStats(BaseModel):
    """Per-frame segmentation statistics of one person (multi-person tracking, Sec. 5)."""

    model_config = ConfigDict(extra="allow")

    pixels: int = Field(0, ge=0, description="foreground pixels given to this person, all views")
    contour_pixels: int = Field(0, ge=0, description="contour pixels labelled by depth (Sec. 5.3)")


class PersonFrame(BaseModel):
    """One person at one frame."""

    model_config = ConfigDict(extra="forbid")

    theta: list[float] = Field(
        description="pose vector Theta: root twist (v, omega) then joint angles, rad"
    )
    joints: dict[str, list[float]] = Field(description="joint name -> world position [x, y, z], m")
    limb_residuals_mm2: dict[str, float] = Field(
        default_factory=dict, description="E_m of eq. (5) per limb (joint name), mm^2"
    )
    global_optimisation: bool = Field(False, description="whether Sec. 4.1.2 ran this frame")
    global_dofs: int = Field(0, ge=0, description="h, the dimension of the global search space")
    local_notes: list[str] = Field(
        default_factory=list,
        description="notes of the local optimisation (Sec. 4.1.1): why it stopped early, or "
        "that its first iteration was retried with the later iterations' texture weight",
    )
    refinement_residual_px: float | None = Field(
        None, description="mean contour distance after surface refinement, pixels"
    )
    segmentation: SegmentationStats | None = None
    keypoint_errors_px: dict[str, float] = Field(
        default_factory=dict,
        description="camera -> median distance between the projected limb joints and the "
        "learned 2D landmarks (BlazePose) of the person, px; views where the learned stage ran "
        "and found the person",
    )
    landmarks_px: dict[str, list[list[float]]] = Field(
        default_factory=dict,
        description="camera -> the 33 learned 2D landmarks (BlazePose order) of the person "
        "paired with this one there, [x px, y px, visibility] each; the same views as "
        "keypoint_errors_px",
    )
    seconds: float = Field(0.0, ge=0, description="time spent on this person and frame, s")


class FrameTracks(BaseModel):
    """All persons at one frame."""

    model_config = ConfigDict(extra="forbid")

    index: int = Field(ge=0, description="frame index in the sequence")
    frame: str = Field(description="frame id (file stem) in the bundle")
    persons: dict[str, PersonFrame]


class TracksDocument(BaseModel):
    """The whole of tracks.json."""

    model_config = ConfigDict(extra="forbid")

    schema_version: str = TRACKS_SCHEMA_VERSION
    software_version: str
    fps: float | None = Field(None, description="frame rate if known, frames per second")
    up: list[float] = Field(default_factory=lambda: [0.0, 0.0, 1.0], description="world up axis")
    units: str = "m"
    settings: dict = Field(default_factory=dict, description="tracker settings used")
    persons: dict[str, PersonInfo]
    frames: list[FrameTracks]
    surfaces: str | None = Field("surfaces.npz", description="file with refined vertices per frame")
