"""``/v1/templates``: upload a rigged glTF 2.0 binary (.glb), list, get, delete."""

from __future__ import annotations

import re

from fastapi import APIRouter, Query, Request, Response
from fastapi.concurrency import run_in_threadpool

from api.errors import TEMPLATE_NOT_FOUND
from api.templates import TemplatePublic, TemplatesPublic
from server.deps import OwnerDep, ResourcesDep, SettingsDep
from server.errors import ApiProblem, error_responses
from server.storage import new_id, utcnow
from server.uploads import receive_body
from server.validation import read_uploaded_template

router = APIRouter(prefix="/templates", tags=["templates"])

KIND = "templates"
DEFAULT_FILENAME = "template.glb"
_SAFE_NAME = re.compile(r"[^A-Za-z0-9._-]")

BODY_DOC = {
    "requestBody": {
        "required": True,
        "description": "A rigged glTF 2.0 binary (.glb) with one skin.",
        "content": {"model/gltf-binary": {"schema": {"type": "string", "format": "binary"}}},
    }
}


@router.post(
    "",
    response_model=TemplatePublic,
    status_code=201,
    openapi_extra=BODY_DOC,
    responses=error_responses(400, 401, 413, 422),
)
async def create_template(
    request: Request,
    owner: OwnerDep,
    resources: ResourcesDep,
    settings: SettingsDep,
    name: str = Query("person", min_length=1, max_length=100),
    filename: str = Query(
        DEFAULT_FILENAME,
        min_length=1,
        max_length=200,
        description="Name of the uploaded file (error messages name it).",
    ),
) -> TemplatePublic:
    """Upload a template; it must load as a body template (skin, joints, weights)."""
    shown = _SAFE_NAME.sub("_", filename.rsplit("/", 1)[-1]) or DEFAULT_FILENAME
    with resources.staging() as staging:
        path = staging / "template.glb"
        size = await receive_body(request, path, settings.max_template_bytes)
        n_joints, n_vertices = await run_in_threadpool(read_uploaded_template, path, name, shown)
        template_id = new_id(KIND)
        public = TemplatePublic(
            id=template_id,
            name=name,
            created_at=utcnow(),
            n_joints=n_joints,
            n_vertices=n_vertices,
            size_bytes=size,
        )
        resources.commit(staging, KIND, template_id, owner, public)
    return public


@router.get("", response_model=TemplatesPublic, responses=error_responses(401))
def list_templates(owner: OwnerDep, resources: ResourcesDep) -> TemplatesPublic:
    data = resources.list(KIND, owner, TemplatePublic)
    return TemplatesPublic(data=data, count=len(data))


@router.get("/{template_id}", response_model=TemplatePublic, responses=error_responses(401, 404))
def get_template(template_id: str, owner: OwnerDep, resources: ResourcesDep) -> TemplatePublic:
    found = resources.get(KIND, template_id, owner, TemplatePublic)
    if found is None:
        raise ApiProblem(404, TEMPLATE_NOT_FOUND)
    return found


@router.delete("/{template_id}", status_code=204, responses=error_responses(401, 404))
def delete_template(template_id: str, owner: OwnerDep, resources: ResourcesDep) -> Response:
    if resources.get(KIND, template_id, owner, TemplatePublic) is None:
        raise ApiProblem(404, TEMPLATE_NOT_FOUND)
    resources.delete(KIND, template_id)
    return Response(status_code=204)
