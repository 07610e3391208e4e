"""``/v1/jobs/{id}/results``: list and download a job's result files."""

from __future__ import annotations

import mimetypes
from pathlib import Path
from typing import Any

from fastapi import APIRouter
from fastapi.responses import FileResponse

from api.errors import JOB_NOT_FOUND, RESULT_NOT_FOUND
from api.results import ResultFile, ResultsPublic
from server.deps import OwnerDep, Services, ServicesDep
from server.errors import ApiProblem, error_responses
from server.storage import valid_id

router = APIRouter(prefix="/jobs/{job_id}/results", tags=["results"])

MEDIA_TYPES = {".glb": "model/gltf-binary", ".json": "application/json", ".bvh": "text/plain"}

RESULT_CONTENT: dict[str, dict[str, Any]] = {
    **{t: {} for t in sorted({*MEDIA_TYPES.values(), "image/png", "application/octet-stream"})},
    "*/*": {},  # any other extension: mimetypes' guess
}
"""OpenAPI ``content`` of a result download: the types ``media_type`` answers with."""


def media_type(path: Path) -> str:
    return MEDIA_TYPES.get(path.suffix.lower()) or (
        mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    )


def _results_dir(services: Services, job_id: str, owner: str) -> Path:
    """The caller's job's results folder; 404 for unknown, foreign or malformed ids."""
    if not valid_id("jobs", job_id) or services.jobs.get_owned(job_id, owner) is None:
        raise ApiProblem(404, JOB_NOT_FOUND)
    return services.layout.results_dir(job_id)


@router.get("", response_model=ResultsPublic, responses=error_responses(401, 404))
def list_results(job_id: str, owner: OwnerDep, services: ServicesDep) -> ResultsPublic:
    """Every file under the job's results (also while it runs: per-frame label maps)."""
    folder = _results_dir(services, job_id, owner)
    files = []
    if folder.is_dir():
        for path in sorted(folder.rglob("*")):
            if path.is_file() and not path.name.startswith("."):
                files.append(
                    ResultFile(
                        name=path.relative_to(folder).as_posix(),
                        size_bytes=path.stat().st_size,
                        media_type=media_type(path),
                    )
                )
    return ResultsPublic(data=files, count=len(files))


@router.get(
    "/{name:path}",
    response_class=FileResponse,
    responses={
        200: {"content": RESULT_CONTENT, "description": "The file, typed by its extension."},
        **error_responses(401, 404),
    },
)
def get_result(job_id: str, name: str, owner: OwnerDep, services: ServicesDep) -> FileResponse:
    """One result file by its relative name, e.g. ``tracks.json``, ``labels/cam00/000000.png``."""
    folder = _results_dir(services, job_id, owner).resolve()
    if "\x00" in name:  # no file has such a name (and the OS refuses to look one up)
        raise ApiProblem(404, RESULT_NOT_FOUND)
    path = (folder / name).resolve()
    if not path.is_relative_to(folder) or not path.is_file() or path.name.startswith("."):
        raise ApiProblem(404, RESULT_NOT_FOUND)
    return FileResponse(path, media_type=media_type(path), filename=path.name)
