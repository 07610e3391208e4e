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
from typing import Annotated, Any, Literal

from pydantic import BaseModel, Field, field_validator

from api.progress import Progress

AUTO_PERSON = "auto"
"""A ``persons`` entry asking for a parametric template sized from the first frame; as the
whole of ``persons`` (the string, not a list), the persons are also counted."""

MAX_PERSONS = 8
"""Most persons one job may track."""

Persons = Annotated[list[str], Field(max_length=MAX_PERSONS)] | Literal["auto"]
"""A job's persons: a list with one entry per person (a template id, or "auto" for a template
sized from frame 0), or the string "auto" (persons found and counted in frame 0)."""


def template_ids(persons: Persons) -> list[str]:
    """The template ids a job's ``persons`` names (none for "auto" and its "auto" entries)."""
    return [] if persons == AUTO_PERSON else [p for p in persons if p != AUTO_PERSON]


PersonsRequest = Persons | Annotated[int, Field(ge=1, le=MAX_PERSONS)]
"""What a job request may say of its persons: ``Persons``, or a count N (N "auto" entries)."""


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
    persons: PersonsRequest = Field(
        default_factory=list,
        description="One entry per person: a template id, or 'auto' for a template sized and "
        'posed from frame 0; empty: the bundle\'s templates/. The string "auto" (not a list): '
        "the persons are found and counted in frame 0. A number N: N persons, each 'auto' "
        "(1 is one person, never counted).",
    )
    options: dict[str, Any] = Field(
        default_factory=dict, description="Pipeline options (recorded with the job)."
    )

    @field_validator("persons", mode="before")
    @classmethod
    def _persons_shorthand(cls, value: Any) -> Any:
        """A count N -> N times ``"auto"``; any other string than "auto" refused."""
        if isinstance(value, bool):
            raise ValueError(f"persons: a list, the string 'auto' or a count; got {value}")
        if isinstance(value, int):
            if not 1 <= value <= MAX_PERSONS:
                raise ValueError(f"persons: a count must be 1..{MAX_PERSONS}, got {value}")
            return [AUTO_PERSON] * value
        if isinstance(value, str) and value != AUTO_PERSON:
            raise ValueError(
                f"persons: a list of template ids / 'auto', the string 'auto' or a count; "
                f"got the string {value!r}"
            )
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
    persons: Persons = Field(default_factory=list)
    options: dict[str, Any] = Field(default_factory=dict)
    progress: Progress | None = None
    attempts: int = Field(default=0, ge=0, description="Times a worker started the job.")
    error: str | None = Field(default=None, description="Why it failed (last line).")
    results: list[str] = Field(default_factory=list, description="Main result file names.")
    warnings: list[str] = Field(
        default_factory=list,
        description="What checking the sequence against the job's calibration tolerated "
        "(e.g. frames cropped), then what the run tolerated (e.g. fewer persons found than "
        "asked), one line each.",
    )


class JobsPublic(BaseModel):
    data: list[JobPublic]
    count: int = Field(ge=0)
