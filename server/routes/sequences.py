"""``/v1/sequences``: upload a bundle, zipped or as bare files in a multipart body
(streamed, size-limited, unpacked safely, validated), list, get, delete."""

from __future__ import annotations

import shutil
from pathlib import Path

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from api.calibrations import CalibrationPublic
from api.errors import CALIBRATION_NOT_FOUND, RESOURCE_IN_USE, SEQUENCE_NOT_FOUND
from api.sequences import SequencePublic, SequencesPublic, SizeMismatch
from server.bare_files import NAMING_RULE, is_multipart, unpack_multipart
from server.deps import JobsDep, OwnerDep, ResourcesDep, ServicesDep, SettingsDep
from server.errors import ApiProblem, error_responses
from server.storage import new_id, utcnow
from server.uploads import check_declared_length, receive_body
from server.validation import check_bundle_templates, validate_bundle
from server.zip_safety import ArchiveError, ZipLimits, bundle_root, safe_extract
from worker.vision.bundle import MAX_CROP_PX
from worker.vision.calibration import read_calibration

router = APIRouter(prefix="/sequences", tags=["sequences"])

KIND = "sequences"

BODY_DOC = {
    "requestBody": {
        "required": True,
        "description": "Either a zip of a bundle folder (docs/ARCHITECTURE.md layout): cameras/<cam>/"
        "<frame>.png or cameras/<cam>.mp4, optional calibration.json, backgrounds/, masks/, "
        "templates/; or the bundle's files one by one as multipart/form-data, each part's "
        f"field name being the file's path ({NAMING_RULE}; the part's filename is ignored).",
        "content": {
            "application/zip": {"schema": {"type": "string", "format": "binary"}},
            "multipart/form-data": {
                "schema": {
                    "type": "object",
                    "additionalProperties": {"type": "string", "format": "binary"},
                }
            },
        },
    }
}


@router.post(
    "",
    response_model=SequencePublic,
    status_code=201,
    openapi_extra=BODY_DOC,
    responses=error_responses(400, 401, 404, 413, 422),
)
async def create_sequence(
    request: Request,
    owner: OwnerDep,
    services: ServicesDep,
    settings: SettingsDep,
    name: str = Query("sequence", min_length=1, max_length=200),
    calibration_id: str | None = Query(
        None, description="Validate against this calibration (image sizes, camera names)."
    ),
    size_mismatch: SizeMismatch = Query(
        "error",
        description="Frames whose size is not the calibrated size: 'error' refuses them "
        f"(422); 'crop' accepts frames at most {MAX_CROP_PX} px wider or taller and crops "
        "them to the calibrated size (right and bottom edges) wherever the sequence is read; "
        "the sequence's warnings say so.",
    ),
) -> SequencePublic:
    """Upload a bundle: a zip, or bare files (per-camera videos, per-frame images) as
    multipart/form-data parts named by their path. Either way the body is streamed to the
    data store under the same size limit and the bundle validated the same way: every camera
    must have the same frames, every image and video frame must decode and, against the
    bundle's or the named calibration, have the calibrated size (or, with
    ``size_mismatch=crop``, be at most a few pixels larger)."""
    resources = services.resources
    calibration = None
    if calibration_id is not None:
        if resources.get("calibrations", calibration_id, owner, CalibrationPublic) is None:
            raise ApiProblem(404, CALIBRATION_NOT_FOUND)
        calibration = read_calibration(services.layout.calibration_file(calibration_id))
    check_declared_length(request, settings.max_upload_bytes)
    content_type = request.headers.get("content-type")
    limits = ZipLimits(
        settings.max_unzipped_bytes, settings.max_zip_entries, settings.max_compression_ratio
    )
    with resources.staging() as staging:
        body = staging / "upload.body"
        size = await receive_body(request, body, settings.max_upload_bytes)
        unpacked = await _unpack(body, content_type, staging / "unpacked", limits)
        body.unlink()
        root = bundle_root(staging / "unpacked")
        bundle = await run_in_threadpool(
            validate_bundle,
            root,
            calibration,
            settings.upload_check_images,
            size_mismatch=size_mismatch,
        )
        with bundle:
            await run_in_threadpool(check_bundle_templates, root, bundle.templates)
            root.rename(staging / "bundle")
            seq_id = new_id(KIND)
            folder = staging / "bundle"
            public = _sequence_record(
                seq_id, name, folder, bundle, calibration_id, size, unpacked.bytes, size_mismatch
            )
        shutil.rmtree(staging / "unpacked", ignore_errors=True)  # wrapper folder, __MACOSX
        resources.commit(staging, KIND, seq_id, owner, public)
    return public


async def _unpack(body: Path, content_type: str | None, out: Path, limits: ZipLimits):
    """The uploaded body unpacked into ``out``: a multipart form of bare files or a zip;
    ApiProblem with the archive's problems when it is refused."""
    try:
        if is_multipart(content_type):
            return await run_in_threadpool(unpack_multipart, body, content_type or "", out, limits)
        return await run_in_threadpool(safe_extract, body, out, limits)
    except ArchiveError as exc:
        raise ApiProblem(exc.status, exc.detail, exc.problems) from None


def _sequence_record(
    seq_id: str,
    name: str,
    folder: Path,
    bundle,
    calibration_id: str | None,
    size: int,
    unpacked_bytes: int,
    size_mismatch: SizeMismatch,
) -> SequencePublic:
    """What the API says of a validated bundle stored in ``folder``."""
    return SequencePublic(
        id=seq_id,
        name=name,
        created_at=utcnow(),
        cameras=bundle.cameras,
        n_frames=bundle.n_frames,
        frames=bundle.frames,
        image_sizes={c: bundle.calibration.camera(c).size for c in bundle.cameras},
        has_calibration=(folder / "calibration.json").is_file(),
        calibration_id=calibration_id,
        has_backgrounds=(folder / "backgrounds").is_dir(),
        has_masks=(folder / "masks").is_dir(),
        templates=sorted(bundle.templates),
        size_bytes=size,
        unpacked_bytes=unpacked_bytes,
        size_mismatch=size_mismatch,
        warnings=bundle.warnings,
    )


@router.get("", response_model=SequencesPublic, responses=error_responses(401))
def list_sequences(owner: OwnerDep, resources: ResourcesDep) -> SequencesPublic:
    data = resources.list(KIND, owner, SequencePublic)
    return SequencesPublic(data=data, count=len(data))


@router.get("/{sequence_id}", response_model=SequencePublic, responses=error_responses(401, 404))
def get_sequence(sequence_id: str, owner: OwnerDep, resources: ResourcesDep) -> SequencePublic:
    found = resources.get(KIND, sequence_id, owner, SequencePublic)
    if found is None:
        raise ApiProblem(404, SEQUENCE_NOT_FOUND)
    return found


@router.delete("/{sequence_id}", status_code=204, responses=error_responses(401, 404, 409))
def delete_sequence(
    sequence_id: str, owner: OwnerDep, resources: ResourcesDep, jobs: JobsDep
) -> Response:
    """Delete a sequence; 409 while a job that reads it has not finished."""
    if resources.get(KIND, sequence_id, owner, SequencePublic) is None:
        raise ApiProblem(404, SEQUENCE_NOT_FOUND)
    busy = [
        j.id
        for j in jobs.list_owned(owner)
        if j.sequence_id == sequence_id and not j.state.finished
    ]
    if busy:
        raise ApiProblem(409, RESOURCE_IN_USE, [f"job {j}" for j in busy])
    resources.delete(KIND, sequence_id)
    return Response(status_code=204)
