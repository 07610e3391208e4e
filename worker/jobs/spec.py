"""``jobs/<id>/job.json``: what the server resolved when the job was created, read by the
worker that runs it."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from pydantic import BaseModel, Field

from api.jobs import AUTO_PERSON, Persons
from api.sequences import SizeMismatch
from worker.vision.files import write_atomic

JOB_FILE = "job.json"
TEMPLATES_DIR = "templates"


def template_copy(job_dir: Path, template_id: str) -> Path:
    """Where a job keeps its copy of template ``template_id`` (so deleting the template
    resource does not break a queued job)."""
    return Path(job_dir).resolve() / TEMPLATES_DIR / f"{template_id}.glb"


OPTION_MIN_FRAME_S = "min_frame_s"
"""Job option: least seconds per frame (the worker waits out the rest after each frame).
For demos and fault tests that need a job slow enough to watch; default 0."""


class JobSpec(BaseModel):
    """A job's resolved request (ids are checked to exist and belong to the job's owner)."""

    id: str
    sequence_id: str
    calibration_id: str | None = None
    persons: Persons = Field(
        default_factory=list, description="Template ids or 'auto' per person, or 'auto' (counted)."
    )
    options: dict[str, Any] = Field(default_factory=dict)
    size_mismatch: SizeMismatch = Field(
        default="error",
        description="The sequence's size_mismatch (api.sequences.SizeMismatch), passed to "
        "worker.vision.bundle.load_bundle wherever the job reads the bundle.",
    )

    def person_args(self, job_dir: Path) -> list[str] | str | None:
        """``persons`` for the pipeline: the absolute path of the job's copy of each template
        (``job_dir/templates/<id>.glb``), or 'auto', per person; the string 'auto' (persons
        counted) as it is; None when the job names none (the pipeline then uses the bundle's
        templates/)."""
        if not self.persons:
            return None
        if self.persons == AUTO_PERSON:
            return AUTO_PERSON
        return [p if p == AUTO_PERSON else str(template_copy(job_dir, p)) for p in self.persons]

    def write(self, job_dir: Path) -> Path:
        text = json.dumps(self.model_dump(), indent=1, sort_keys=True) + "\n"
        return write_atomic(Path(job_dir) / JOB_FILE, text.encode("utf-8"))

    @classmethod
    def read(cls, job_dir: Path) -> JobSpec:
        return cls.model_validate_json((Path(job_dir) / JOB_FILE).read_text(encoding="utf-8"))
