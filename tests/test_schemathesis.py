"""Property-based tests of the HTTP API against its own OpenAPI document (schemathesis).

Schemathesis reads ``/openapi.json`` of the session's live server (the app under a real
uvicorn, on the session's real Redis: ``conftest_service.live_api``), generates requests for
every operation, valid ones and invalid ones, sends them with a valid API key and checks each
answer: never a 5xx, status code, content type, headers and body as the schema documents
them, invalid input refused with a 4xx, valid input accepted.

Path parameters are random half of the time (answered 404); a hook swaps in the ids of a
calibration, a sequence, a template, a finished job (and its result file names) and a queued
job that the fixture makes first, so the operations on real resources (reads, downloads,
cancel, delete) are exercised too. The deletes run last (a test of their own).

Beside schemathesis, explicit checks of what it found (fixed in server/): 422 bodies are
documented as ``ErrorDetail``; a 405's ``Allow`` lists every method of the path.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import hypothesis
import pytest
import schemathesis
from hypothesis import strategies as st
from schemathesis.specs.openapi.checks import positive_data_acceptance
from service_fixtures import bundle_zip

pytest_plugins = ["conftest_service"]

MAX_EXAMPLES = 20
"""Generated requests per API operation (bounded so the file runs in well under a minute)."""

TEMPLATE_GLB = "sbtron__glTF-Sample-Models/2.0/RiggedSimple/glTF-Binary/RiggedSimple.glb"

UNUSED_REDIS_URL = "redis://127.0.0.1:1/0"
"""Redis URL of the app that only builds the document (never connected)."""

SEEDED_PARAMETERS = ("calibration_id", "sequence_id", "template_id", "job_id", "name")
"""Path parameters that name a resource (the hook below offers the seeded ones)."""

RESULT_NAMES = 3
"""Result file names offered for ``{name}`` (the top-level ones first)."""

CONFIG = {
    "generation": {
        # An unknown query parameter or header is ignored, as HTTP APIs do; not an error.
        "allow-extra-parameters": False,
        # The test sends a valid X-API-Key itself (bad and missing keys: test_server_bad_input).
        "with-security-parameters": False,
        # The same cases on every run: a failure here is reproducible, never flaky.
        "deterministic": True,
    }
}
"""Schemathesis configuration (its ``schemathesis.toml`` keys)."""

BINARY_UPLOAD_TYPES = ("application/zip", "model/gltf-binary")
"""Request body types the schema declares as opaque bytes (sent like application/octet-stream)."""

UPLOAD_OPERATIONS = {
    ("POST", "/v1/calibrations"),
    ("POST", "/v1/sequences"),
    ("POST", "/v1/templates"),
}
"""Operations whose body is a file: the schema cannot say which bytes make a valid file, so
a schema-valid body may rightly be refused (400 / 413 / 415 / 422) and schemathesis'
``positive_data_acceptance`` check does not apply to them."""


_SEEDED: dict[str, list[str]] = {}
"""{path parameter: values that exist} (filled by ``seeded`` before any case is generated)."""


@pytest.fixture(scope="module")
def seeded(live_api, testdata, tmp_path_factory) -> Iterator[dict[str, str]]:
    """A fresh key and resources owned by it: a calibration, a sequence, a template, a job that
    has run (``live_api.drain()``; its results) and a queued one. Returns {"key": ...}; the
    ids go to ``_SEEDED``. The queued job is cancelled and both deleted afterwards."""
    key = live_api.new_key("schemathesis")
    tmp = tmp_path_factory.mktemp("schemathesis")
    with live_api.client(key) as http:
        seq = _created(http.post("/v1/sequences", content=bundle_zip(tmp, frames=2)))
        cal = _created(
            http.post(
                "/v1/calibrations",
                params={"filename": "calibration.json"},
                content=(tmp / "bundle" / "calibration.json").read_bytes(),
            )
        )
        template = _created(
            http.post("/v1/templates", content=testdata(TEMPLATE_GLB).read_bytes())
        )
        job = {"sequence_id": seq["id"], "options": {"pipeline": "foreground"}}
        finished = _created(http.post("/v1/jobs", json=job))["id"]
        live_api.drain()
        assert http.get(f"/v1/jobs/{finished}").json()["state"] == "succeeded"
        names = [f["name"] for f in http.get(f"/v1/jobs/{finished}/results").json()["data"]]
        queued = _created(http.post("/v1/jobs", json=job))["id"]
        _SEEDED.update(
            calibration_id=[cal["id"]],
            sequence_id=[seq["id"]],
            template_id=[template["id"]],
            job_id=[finished, queued],
            name=sorted(names, key=lambda n: (n.count("/"), n))[:RESULT_NAMES],
        )
        yield {"key": key}
        _SEEDED.clear()
        http.post(f"/v1/jobs/{queued}/cancel")
        for job_id in (queued, finished):
            http.delete(f"/v1/jobs/{job_id}")


def _created(response: httpx.Response) -> dict:
    assert response.status_code == 201, response.text
    return response.json()


def _openapi_document() -> dict:
    """The OpenAPI document of the app as ``create_app`` builds it (no server, no Redis: the
    document is known before the lifespan runs)."""
    from server.app import create_app
    from server.settings import Settings

    return create_app(Settings(data_dir=Path("unused"), redis_url=UNUSED_REDIS_URL)).openapi()


def _homogeneous_tuples_as_items(node):
    """The document with every ``prefixItems`` whose entries are all the same schema written
    as ``items`` (same meaning, since min / maxItems fix the length). Works around
    schemathesis 4.32 turning ``prefixItems`` of *response* schemas into a list-valued
    ``items``, which its Draft 2020-12 validator then refuses (e.g. ``image_sizes``)."""
    if isinstance(node, list):
        return [_homogeneous_tuples_as_items(v) for v in node]
    if not isinstance(node, dict):
        return node
    out = {k: _homogeneous_tuples_as_items(v) for k, v in node.items()}
    prefix = out.get("prefixItems")
    if isinstance(prefix, list) and prefix and "items" not in out:
        if all(entry == prefix[0] for entry in prefix):
            del out["prefixItems"]
            out["items"] = prefix[0]
    return out


# Loaded at import (schemathesis' lazy ``from_fixture`` loader does not work with pytest 9);
# the cases are sent to the live server with ``base_url`` at test time.
schemathesis.serializer.alias(list(BINARY_UPLOAD_TYPES), "application/octet-stream")
schema = schemathesis.openapi.from_dict(
    _homogeneous_tuples_as_items(_openapi_document()), config=schemathesis.Config.from_dict(CONFIG)
)


@schema.hook
def flatmap_path_parameters(context, path_parameters):
    """The generated path parameters, or ones naming seeded resources."""
    if not isinstance(path_parameters, dict):
        return st.just(path_parameters)
    names = [name for name in SEEDED_PARAMETERS if name in path_parameters and name in _SEEDED]
    if not names:
        return st.just(path_parameters)
    real = st.fixed_dictionaries({name: st.sampled_from(_SEEDED[name]) for name in names})
    return st.one_of(st.just(path_parameters), real.map(lambda r: {**path_parameters, **r}))


def test_live_server_serves_the_document_under_test(live_api) -> None:
    assert httpx.get(f"{live_api.url}/openapi.json").json() == _openapi_document()


def test_validation_errors_are_documented_as_error_detail() -> None:
    document = _openapi_document()
    assert "HTTPValidationError" not in document["components"]["schemas"]
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            body = operation["responses"].get("422", {}).get("content", {})
            if body:
                ref = body["application/json"]["schema"]["$ref"]
                assert ref.endswith("/ErrorDetail"), (method, path)


@pytest.mark.parametrize(
    ("path", "allowed"),
    [("/v1/jobs", "GET, POST"), ("/v1/jobs/job_x", "DELETE, GET"), ("/healthz", "GET")],
)
def test_405_allow_lists_every_method_of_the_path(live_api, path: str, allowed: str) -> None:
    response = httpx.request("PUT", f"{live_api.url}{path}", headers={"X-API-Key": "unused"})
    assert response.status_code == 405
    assert response.headers["allow"] == allowed


SETTINGS = hypothesis.settings(
    max_examples=MAX_EXAMPLES,
    deadline=None,
    database=None,
    suppress_health_check=list(hypothesis.HealthCheck),
)
"""Hypothesis settings of the generated tests: no deadline (uploads are unpacked); no example
database; health checks off (each case is a request to a live server, slow by Hypothesis'
standards, and the test uses module-scoped fixtures)."""


def _call_and_validate(case, live_api, seeded) -> None:
    excluded = []
    if (case.method.upper(), case.path) in UPLOAD_OPERATIONS:
        excluded.append(positive_data_acceptance)
    case.call_and_validate(
        base_url=live_api.url, headers={"X-API-Key": seeded["key"]}, excluded_checks=excluded
    )


# Two tests, run in this order, so the deletes come after every read of the seeded resources.
@pytest.mark.slow
@schema.exclude(method="DELETE").parametrize()
@SETTINGS
def test_api_conforms_to_its_openapi_schema(case, live_api, seeded) -> None:
    _call_and_validate(case, live_api, seeded)


@pytest.mark.slow
@schema.include(method="DELETE").parametrize()
@SETTINGS
def test_deletes_conform_to_the_openapi_schema(case, live_api, seeded) -> None:
    _call_and_validate(case, live_api, seeded)


def test_unavailable_and_too_large_are_documented() -> None:
    """Every /v1 operation documents the 503 (with Retry-After) it answers while Redis is
    down; the operations that take a body document their 413."""
    document = _openapi_document()
    bodies = {("post", "/v1/jobs"), *((m.lower(), p) for m, p in UPLOAD_OPERATIONS)}
    for path, operations in document["paths"].items():
        for method, operation in operations.items():
            responses = operation["responses"]
            if path.startswith("/v1"):
                assert "503" in responses, (method, path)
                assert "Retry-After" in responses["503"]["headers"], (method, path)
            if (method, path) in bodies:
                assert "413" in responses, (method, path)
    assert "Retry-After" in document["paths"]["/healthz"]["get"]["responses"]["503"]["headers"]


def test_job_options_are_listed() -> None:
    """POST /v1/jobs documents the options it accepts (the worker's settings models)."""
    schemas = _openapi_document()["components"]["schemas"]
    options = schemas["JobOptions"]
    assert options["additionalProperties"] is False
    assert set(options["properties"]) == {"pipeline", "min_frame_s", "tracking", "initialisation"}
    assert "global" in schemas["TrackingSettings"]["properties"]
    assert schemas["FirstPoseSettings"]["additionalProperties"] is False
