"""``/v1/calibrations``: upload (any format worker.vision.calibration reads), list, get, delete."""

from __future__ import annotations

import re
import shutil
from datetime import datetime

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from api.calibrations import CalibrationPublic, CalibrationsPublic, CameraPublic
from api.errors import CALIBRATION_NOT_FOUND
from server.deps import OwnerDep, ResourcesDep, SettingsDep
from server.errors import ApiProblem, error_responses
from server.storage import new_id, utcnow
from server.uploads import receive_body
from server.validation import check_calibration_name, read_uploaded_calibration
from server.zip_safety import ArchiveError, ZipLimits, safe_extract
from worker.vision.calibration import Calibration, write_calibration_json

router = APIRouter(prefix="/calibrations", tags=["calibrations"])

KIND = "calibrations"
DEFAULT_FILENAME = "calibration.json"
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]")

BODY_DOC = {
    "requestBody": {
        "required": True,
        "description": "The calibration file (or a zip of EasyMocap intri.yml + extri.yml).",
        "content": {"application/octet-stream": {"schema": {"type": "string", "format": "binary"}}},
    }
}


def to_public(cal: Calibration, cal_id: str, name: str, created_at: datetime) -> CalibrationPublic:
    return CalibrationPublic(
        id=cal_id,
        name=name,
        created_at=created_at,
        up=cal.up.tolist(),
        cameras=[
            CameraPublic(
                name=c.name,
                width=c.width,
                height=c.height,
                K=c.K.tolist(),
                dist=c.dist.tolist(),
                R=c.R.tolist(),
                t=c.t.tolist(),
            )  # fmt: skip
            for c in cal.cameras
        ],
        skipped=list(cal.skipped),
        warnings=list(cal.warnings),
    )


@router.post(
    "",
    response_model=CalibrationPublic,
    status_code=201,
    openapi_extra=BODY_DOC,
    responses=error_responses(400, 401, 413, 415, 422),
)
async def create_calibration(
    request: Request,
    owner: OwnerDep,
    resources: ResourcesDep,
    settings: SettingsDep,
    filename: str = Query(
        DEFAULT_FILENAME,
        min_length=1,
        max_length=200,
        description="Name of the uploaded file; picks the format (.json, .toml, .qca.txt, "
        "intri.yml / extri.yml in a .zip).",
    ),  # fmt: skip
) -> CalibrationPublic:
    """Upload a calibration; the answer is the normalised calibration (metres, OpenCV)."""
    name = _SAFE_NAME.sub("_", filename.rsplit("/", 1)[-1]) or DEFAULT_FILENAME
    check_calibration_name(name)
    with resources.staging() as staging:
        original = staging / "original"
        original.mkdir()
        upload = original / name
        await receive_body(request, upload, settings.max_calibration_bytes)
        source = upload
        if name.lower().endswith(".zip"):
            limits = ZipLimits(settings.max_calibration_bytes, 100, settings.max_compression_ratio)
            try:
                await run_in_threadpool(safe_extract, upload, staging / "unpacked", limits)
            except ArchiveError as exc:
                raise ApiProblem(exc.status, exc.detail, exc.problems) from None
            source = staging / "unpacked"
        cal = await run_in_threadpool(read_uploaded_calibration, source)
        if source != upload:
            shutil.rmtree(source)
        write_calibration_json(cal, staging / "calibration.json")
        cal_id = new_id(KIND)
        public = to_public(cal, cal_id, name, utcnow())
        resources.commit(staging, KIND, cal_id, owner, public)
    return public


@router.get("", response_model=CalibrationsPublic, responses=error_responses(401))
def list_calibrations(owner: OwnerDep, resources: ResourcesDep) -> CalibrationsPublic:
    data = resources.list(KIND, owner, CalibrationPublic)
    return CalibrationsPublic(data=data, count=len(data))


@router.get(
    "/{calibration_id}", response_model=CalibrationPublic, responses=error_responses(401, 404)
)
def get_calibration(
    calibration_id: str, owner: OwnerDep, resources: ResourcesDep
) -> CalibrationPublic:
    found = resources.get(KIND, calibration_id, owner, CalibrationPublic)
    if found is None:
        raise ApiProblem(404, CALIBRATION_NOT_FOUND)
    return found


@router.delete("/{calibration_id}", status_code=204, responses=error_responses(401, 404))
def delete_calibration(calibration_id: str, owner: OwnerDep, resources: ResourcesDep) -> Response:
    """Delete a calibration (jobs made with it keep their own copy)."""
    if resources.get(KIND, calibration_id, owner, CalibrationPublic) is None:
        raise ApiProblem(404, CALIBRATION_NOT_FOUND)
    resources.delete(KIND, calibration_id)
    return Response(status_code=204)
