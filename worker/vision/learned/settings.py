"""Settings of the learned-evidence stage (detector, landmarks, tiling, thread pool, cache)."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class LearnedSettings(BaseModel):
    """Thresholds and sizes of the BlazePose detector and landmark stage.

    The defaults of the detector and ROI follow MediaPipe's published pose graphs
    (``pose_detection_cpu.pbtxt``, ``pose_detection_to_roi.pbtxt``,
    ``pose_landmarks_to_roi.pbtxt``, ``pose_landmark_by_roi_cpu.pbtxt``).
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    min_detection_score: float = Field(
        0.5, gt=0, lt=1, description="detections with a lower sigmoid score are dropped"
    )
    nms_iou: float = Field(
        0.3, gt=0, lt=1, description="weighted NMS merges detections whose boxes overlap more"
    )
    roi_scale: float = Field(
        1.25, gt=0, description="ROI side = roi_scale x the alignment box side (2 x radius)"
    )
    min_presence: float = Field(
        0.5, gt=0, lt=1, description="a pose with a lower presence score counts as not found"
    )
    heatmap_refinement: bool = Field(
        True, description="refine landmark x, y with the 64x64 heatmap (7x7 window)"
    )
    tile_fractions: tuple[float, ...] = Field(
        (1.0,),
        description="tile sides as fractions of the image's short side; one tiling per entry",
    )
    tile_overlap: float = Field(
        0.5, ge=0, lt=1, description="overlap of neighbouring tiles, fraction of the tile side"
    )
    full_frame: bool = Field(True, description="also run the detector on the whole image")
    paste_masks: bool = Field(
        True, description="paste every full-image mask in the pool (else on first access)"
    )
    max_workers: int = Field(2, ge=1, description="threads of the stage's pool")
    threads_per_call: int = Field(1, ge=1, description="LiteRT threads per model call")
    cache_frames: int = Field(2, ge=1, description="frames whose evidence the stage keeps")
