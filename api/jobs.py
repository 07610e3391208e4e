"""Jobs: one capture run over a sequence (``POST /v1/jobs`` and the routes under it).

Lifecycle (one enum read by server, workers, client and viewer)::

    queued -> running -> succeeded
                      -> failed       (an exception; the traceback is kept)
                      -> cancelled    (asked by the user; stopped within one frame)
    running -> queued                 (the worker stopped or was lost: resumed elsewhere
                                       from the last checkpoint)
"""

from __future__ import annotations

from datetime import datetime
from enum import StrEnum
from typing import Any

from pydantic import BaseModel, Field, field_validator

from api.progress import Progress

AUTO_PERSON = "auto"
"""A ``persons`` entry asking for a parametric template sized from the first frame."""

MAX_PERSONS = 8
"""Most persons one job may track."""


class JobState(StrEnum):
    """Where a job is in its life."""

    queued = "queued"
    running = "running"
    succeeded = "succeeded"
    failed = "failed"
    cancelled = "cancelled"

    @property
    def finished(self) -> bool:
        """True for the states a job never leaves."""
        return self in FINISHED_STATES


FINISHED_STATES = frozenset({JobState.succeeded, JobState.failed, JobState.cancelled})


class JobCreate(BaseModel):
    """Body of ``POST /v1/jobs``."""

    sequence_id: str = Field(min_length=1, max_length=64)
    calibration_id: str | None = Field(
        default=None,
        min_length=1,
        max_length=64,
        description="Calibration to use; omitted: the bundle's own calibration.json.",
    )
    persons: list[str] = Field(
        default_factory=list,
        max_length=MAX_PERSONS,
        description="Template ids, or 'auto', one per person; empty: the bundle's templates/. "
        "'auto' alone (or the string \"auto\"): the persons are found, counted, sized and posed "
        "from frame 0; a number N (or N entries, 'auto' for each person without a template): "
        "N persons.",
    )
    options: dict[str, Any] = Field(
        default_factory=dict, description="Pipeline options (recorded with the job)."
    )

    @field_validator("persons", mode="before")
    @classmethod
    def _persons_shorthand(cls, value: Any) -> Any:
        """``"auto"`` -> ``["auto"]``; a count N -> N times ``"auto"``."""
        if value == AUTO_PERSON:
            return [AUTO_PERSON]
        if isinstance(value, int) and not isinstance(value, bool):
            if not 1 <= value <= MAX_PERSONS:
                raise ValueError(f"persons: a count must be 1..{MAX_PERSONS}, got {value}")
            return [AUTO_PERSON] * value
        return value


class JobPublic(BaseModel):
    """A job as the API shows it."""

    id: str
    state: JobState
    created_at: datetime
    started_at: datetime | None = None
    finished_at: datetime | None = None
    sequence_id: str
    calibration_id: str | None = None
    persons: list[str] = Field(default_factory=list)
    options: dict[str, Any] = Field(default_factory=dict)
    progress: Progress | None = None
    attempts: int = Field(default=0, ge=0, description="Times a worker started the job.")
    error: str | None = Field(default=None, description="Why it failed (last line).")
    results: list[str] = Field(default_factory=list, description="Main result file names.")
    warnings: list[str] = Field(
        default_factory=list,
        description="What checking the sequence against the job's calibration tolerated "
        "(e.g. frames cropped), one line each.",
    )


class JobsPublic(BaseModel):
    data: list[JobPublic]
    count: int = Field(ge=0)
