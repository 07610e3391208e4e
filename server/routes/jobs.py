"""``/v1/jobs``: create (validated, then enqueued), list, get, cancel, delete."""

from __future__ import annotations

import shutil

import redis
from fastapi import APIRouter, Query, Response
from fastapi.concurrency import run_in_threadpool

from api.calibrations import CalibrationPublic
from api.errors import (
    BUNDLE_CALIBRATION_MISMATCH,
    CALIBRATION_NOT_FOUND,
    JOB_ALREADY_FINISHED,
    JOB_NOT_FINISHED,
    JOB_NOT_FOUND,
    NO_CALIBRATION,
    SEQUENCE_NOT_FOUND,
    TEMPLATE_NOT_FOUND,
)
from api.jobs import JobPublic, JobsPublic, JobState, template_ids
from api.sequences import SequencePublic
from api.templates import TemplatePublic
from server.deps import JobsDep, OwnerDep, Services, ServicesDep, queue_unavailable
from server.errors import ApiProblem, error_responses
from server.job_options import JobSubmission
from server.storage import new_id, valid_id
from server.validation import validate_bundle
from worker.jobs.spec import JobSpec, template_copy
from worker.jobs.store import JobRecord, JobStore, utcnow
from worker.vision.calibration import read_calibration

router = APIRouter(prefix="/jobs", tags=["jobs"])

CHECK_IMAGES_ON_SUBMIT = "first"
"""Frames decoded to check a sequence against the job's calibration (sizes, cameras)."""


def _prepare_job_dir(
    services: Services, owner: str, body: JobSubmission, job_id: str
) -> list[str]:
    """Check the ids and the sequence against the calibration (with the sequence's
    ``size_mismatch``); write ``jobs/<id>/``. Returns what the check tolerated (warnings)."""
    layout, resources = services.layout, services.resources
    sequence = resources.get("sequences", body.sequence_id, owner, SequencePublic)
    if sequence is None:
        raise ApiProblem(404, SEQUENCE_NOT_FOUND)
    bundle_dir = layout.bundle_dir(body.sequence_id)
    if body.calibration_id is not None:
        if resources.get("calibrations", body.calibration_id, owner, CalibrationPublic) is None:
            raise ApiProblem(404, CALIBRATION_NOT_FOUND)
        cal_file = layout.calibration_file(body.calibration_id)
    else:
        cal_file = bundle_dir / "calibration.json"
        if not cal_file.is_file():
            raise ApiProblem(422, NO_CALIBRATION)
    assert not isinstance(body.persons, int)  # JobCreate's validator made a count a list
    templates = template_ids(body.persons)
    for template_id in templates:
        if resources.get("templates", template_id, owner, TemplatePublic) is None:
            raise ApiProblem(404, TEMPLATE_NOT_FOUND, [template_id])
    calibration = read_calibration(cal_file)
    with validate_bundle(
        bundle_dir,
        calibration,
        CHECK_IMAGES_ON_SUBMIT,
        detail=BUNDLE_CALIBRATION_MISMATCH,
        size_mismatch=sequence.size_mismatch,
    ) as bundle:
        warnings = list(bundle.warnings)
    job_dir = layout.job_dir(job_id)
    job_dir.mkdir(parents=True)
    try:
        shutil.copyfile(cal_file, job_dir / "calibration.json")
        for template_id in templates:
            target = template_copy(job_dir, template_id)
            target.parent.mkdir(exist_ok=True)
            shutil.copyfile(layout.template_file(template_id), target)
        JobSpec(
            id=job_id,
            sequence_id=body.sequence_id,
            calibration_id=body.calibration_id,
            persons=body.persons,
            options=body.recorded_options(),
            size_mismatch=sequence.size_mismatch,
        ).write(job_dir)
    except BaseException:
        shutil.rmtree(job_dir, ignore_errors=True)
        raise
    return warnings


@router.post(
    "",
    response_model=JobPublic,
    status_code=201,
    responses=error_responses(400, 401, 404, 413, 422, 503),  # 400: a body that is not JSON
)
async def create_job(body: JobSubmission, owner: OwnerDep, services: ServicesDep) -> JobPublic:
    """Create a job and put it in the queue. 404 for unknown (or another key's) sequence,
    calibration or template ids; 422 when an option is unknown or out of range (naming it)
    or the sequence does not fit the calibration; 413 for a body over ``max_json_bytes``."""
    job_id = new_id("jobs")
    warnings = await run_in_threadpool(_prepare_job_dir, services, owner, body, job_id)
    record = JobRecord(
        id=job_id,
        state=JobState.queued,
        created_at=utcnow(),
        sequence_id=body.sequence_id,
        calibration_id=body.calibration_id,
        persons=body.persons,
        options=body.recorded_options(),
        owner=owner,
        job_timeout_s=services.settings.job_timeout_s,
        warnings=warnings,
    )
    try:
        record = services.jobs.create(record, services.queue)
    except redis.RedisError as exc:
        shutil.rmtree(services.layout.job_dir(job_id), ignore_errors=True)
        raise queue_unavailable(exc) from None
    return services.jobs.public(record)


def _owned(jobs: JobStore, job_id: str, owner: str) -> JobRecord:
    """The caller's job; 404 for an unknown, foreign or malformed id (checked against the id
    pattern before any store lookup, so no other Redis key is ever read as a job)."""
    record = jobs.get_owned(job_id, owner) if valid_id("jobs", job_id) else None
    if record is None:
        raise ApiProblem(404, JOB_NOT_FOUND)
    return record


@router.get("", response_model=JobsPublic, responses=error_responses(401))
def list_jobs(
    owner: OwnerDep,
    jobs: JobsDep,
    state: JobState | None = Query(None, description="Only jobs in this state."),
) -> JobsPublic:
    """The caller's jobs, newest first."""
    data = [jobs.public(r) for r in jobs.list_owned(owner, state)]
    return JobsPublic(data=data, count=len(data))


@router.get("/{job_id}", response_model=JobPublic, responses=error_responses(401, 404))
def get_job(job_id: str, owner: OwnerDep, jobs: JobsDep) -> JobPublic:
    """State, progress (stage, frame i of N, per-person state, ETA) and error of a job."""
    return jobs.public(_owned(jobs, job_id, owner))


@router.post(
    "/{job_id}/cancel",
    response_model=JobPublic,
    status_code=202,
    responses=error_responses(401, 404, 409),
)
def cancel_job(job_id: str, owner: OwnerDep, jobs: JobsDep) -> JobPublic:
    """Cancel a job: a queued one at once, a running one within one frame. Not retried."""
    _owned(jobs, job_id, owner)
    jobs.request_cancel(job_id)

    def change(rec: JobRecord, _pipe) -> JobRecord | None:
        if rec.state.finished:
            raise ApiProblem(409, JOB_ALREADY_FINISHED, [f"state {rec.state.value}"])
        if rec.state == JobState.queued:
            rec.state = JobState.cancelled
            rec.finished_at = utcnow()
            return rec
        return None  # running: the worker stops after the current frame

    return jobs.public(jobs.update(job_id, change))


@router.delete("/{job_id}", status_code=204, responses=error_responses(401, 404, 409))
def delete_job(job_id: str, owner: OwnerDep, services: ServicesDep) -> Response:
    """Delete a finished job and its files; 409 while it is queued or running."""
    record = _owned(services.jobs, job_id, owner)
    if not record.state.finished:
        raise ApiProblem(409, JOB_NOT_FINISHED, [f"state {record.state.value}"])
    services.jobs.delete(record)
    services.resources.delete("jobs", job_id)
    return Response(status_code=204)
