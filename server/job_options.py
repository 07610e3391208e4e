"""What a job's ``options`` may hold, checked at submit (``POST /v1/jobs``) against the
settings models the worker reads them with, so that a job never fails later on an option.

The request body of ``POST /v1/jobs`` is :class:`JobSubmission`: ``api.jobs.JobCreate`` with
``options`` typed as :class:`JobOptions`, so the OpenAPI document lists every allowed option
(unknown ones answer 422 naming the field). The job keeps only the options that were given
(``recorded_options``), never defaults filled in.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from api.jobs import JobCreate
from worker.capture.pipelines import CAPTURE, FOREGROUND
from worker.vision.initialisation.first_pose import FirstPoseSettings
from worker.vision.tracking.settings import TrackingSettings

MAX_MIN_FRAME_S = 60.0
"""Largest ``min_frame_s`` a job may ask for, seconds."""


class JobOptions(BaseModel):
    """Options of one job; each absent one takes the worker's default."""

    model_config = ConfigDict(extra="forbid")

    pipeline: Literal["capture", "foreground"] | None = Field(
        None,
        description=f"'{CAPTURE}': the capture pipeline (tracking, surfaces, glTF); "
        f"'{FOREGROUND}': the foreground pass only. Absent: capture where it is installed.",
    )
    min_frame_s: float = Field(
        0.0,
        ge=0.0,
        le=MAX_MIN_FRAME_S,
        strict=True,
        description="Least seconds per frame: the worker waits out the rest after each frame "
        "(demos and fault tests that need a slow job).",
    )
    tracking: TrackingSettings | None = Field(
        None, description="Overrides of the tracker's settings (paper Sec. 4 and 5)."
    )
    initialisation: FirstPoseSettings | None = Field(
        None, description="Overrides of the first-frame search (persons 'auto')."
    )


class JobSubmission(JobCreate):
    """Body of ``POST /v1/jobs`` as the server checks it (``JobCreate`` with typed options)."""

    options: JobOptions = Field(  # type: ignore[assignment]
        default_factory=JobOptions, description="Pipeline options (recorded with the job)."
    )

    def recorded_options(self) -> dict[str, Any]:
        """The options as given (JSON types, settings' field aliases), defaults left out."""
        return self.options.model_dump(mode="json", exclude_unset=True, by_alias=True)
