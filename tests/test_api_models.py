"""The wire contract (api/): states, constraints, JSON round trips, and that api/ imports
nothing of ours."""

from __future__ import annotations

import subprocess
import sys
from datetime import UTC, datetime

import pytest
from pydantic import ValidationError

from api import API_PREFIX
from api.errors import ErrorDetail
from api.jobs import FINISHED_STATES, MAX_PERSONS, JobCreate, JobPublic, JobsPublic, JobState
from api.progress import FrameProgress, PersonProgress, Progress
from api.results import ResultFile, ResultsPublic

FRACTION_TOL = 1e-12


def test_version_prefix() -> None:
    assert API_PREFIX == "/v1"


def test_job_states_and_finished() -> None:
    assert {s.value for s in JobState} == {"queued", "running", "succeeded", "failed", "cancelled"}
    assert {s for s in JobState if s.finished} == FINISHED_STATES
    assert not JobState.queued.finished and not JobState.running.finished
    assert JobState("cancelled") is JobState.cancelled


def test_job_create_constraints() -> None:
    JobCreate(sequence_id="seq_1", persons=["auto"] * MAX_PERSONS)
    with pytest.raises(ValidationError):
        JobCreate(sequence_id="")
    with pytest.raises(ValidationError):
        JobCreate(sequence_id="seq_1", persons=["auto"] * (MAX_PERSONS + 1))
    with pytest.raises(ValidationError):
        JobCreate(sequence_id="seq_1", calibration_id="")
    body = JobCreate(sequence_id="seq_1")
    assert body.persons == [] and body.options == {} and body.calibration_id is None


def test_job_create_person_forms() -> None:
    """The string "auto" asks for the persons to be counted; a count N, or a list, gives the
    number of persons (1 included: one person, not counted)."""
    assert JobCreate(sequence_id="s", persons="auto").persons == "auto"
    assert JobCreate(sequence_id="s", persons=1).persons == ["auto"]
    assert JobCreate(sequence_id="s", persons=3).persons == ["auto"] * 3
    assert JobCreate(sequence_id="s", persons=["t1", "auto"]).persons == ["t1", "auto"]
    body = JobCreate(sequence_id="s", persons="auto").model_dump(mode="json")
    assert JobCreate.model_validate(body).persons == "auto"
    for bad in (0, MAX_PERSONS + 1, True, "tpl_1", "2", ["auto"] * (MAX_PERSONS + 1)):
        with pytest.raises(ValidationError, match="persons"):
            JobCreate(sequence_id="s", persons=bad)


def test_job_public_round_trip() -> None:
    progress = Progress(
        stage="tracking",
        frame=3,
        n_frames=12,
        persons=[PersonProgress(person="p1", state="tracked", residual_m=0.012)],
        eta_s=4.5,
        elapsed_s=1.5,
        updated_at=1.0,
    )
    job = JobPublic(
        id="job_1",
        state=JobState.running,
        created_at=datetime(2025, 1, 2, tzinfo=UTC),
        sequence_id="seq_1",
        progress=progress,
        attempts=1,
    )
    again = JobPublic.model_validate_json(job.model_dump_json())
    assert again == job
    assert again.progress is not None
    assert abs(again.progress.fraction - 0.25) < FRACTION_TOL
    listing = JobsPublic(data=[job], count=1)
    assert JobsPublic.model_validate(listing.model_dump(mode="json")).count == 1


def test_progress_constraints() -> None:
    with pytest.raises(ValidationError):
        FrameProgress(stage="s", frame=-1, n_frames=3)
    with pytest.raises(ValidationError):
        Progress(stage="s", frame=1, n_frames=3, eta_s=-1.0)
    with pytest.raises(ValidationError):
        PersonProgress(person="p", state="x", residual_m=-0.1)
    assert Progress(stage="s", frame=0, n_frames=0).fraction == 0.0


def test_error_detail_defaults() -> None:
    body = ErrorDetail(detail="Job not found")
    assert body.model_dump() == {"detail": "Job not found", "problems": []}


def test_results_models() -> None:
    files = ResultsPublic(
        data=[ResultFile(name="tracks.json", size_bytes=10, media_type="application/json")],
        count=1,
    )
    assert files.data[0].name == "tracks.json"
    with pytest.raises(ValidationError):
        ResultFile(name="x", size_bytes=-1, media_type="a/b")


def test_api_imports_only_pydantic() -> None:
    code = (
        "import sys, api.jobs, api.errors, api.calibrations, api.sequences, api.templates, "
        "api.results, api.progress; "
        "bad = [m for m in sys.modules if m.split('.')[0] in "
        "('worker', 'server', 'client', 'numpy', 'fastapi', 'redis')]; print(bad)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
