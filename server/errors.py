"""Errors as the API answers them: always the body ``api.errors.ErrorDetail``."""

from __future__ import annotations

from typing import Any

import redis
from fastapi import FastAPI, HTTPException, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match

from api.errors import REQUEST_VALIDATION, ErrorDetail


class ApiProblem(HTTPException):
    """An HTTPException with the list of problems found (``ErrorDetail.problems``)."""

    def __init__(
        self,
        status_code: int,
        detail: str,
        problems: list[str] | None = None,
        headers: dict[str, str] | None = None,
    ) -> None:
        super().__init__(status_code=status_code, detail=detail, headers=headers)
        self.problems = list(problems or [])


RETRY_AFTER_HEADER = {
    "Retry-After": {
        "description": "Seconds after which the request may succeed.",
        "schema": {"type": "integer", "minimum": 0},
    }
}
"""OpenAPI ``headers`` of a 503 answer."""


def error_responses(*codes: int) -> dict[int | str, dict]:
    """``responses=`` for a route: each code documented with the ErrorDetail body (a 503
    with its ``Retry-After`` header)."""
    return {
        code: {"model": ErrorDetail, **({"headers": RETRY_AFTER_HEADER} if code == 503 else {})}
        for code in codes
    }


UNAVAILABLE_RESPONSE: dict[int | str, dict[str, Any]] = {
    503: {
        "model": ErrorDetail,
        "description": "Redis (the job queue and job state) does not answer; retry later.",
        "headers": RETRY_AFTER_HEADER,
    }
}
"""``responses=`` of every /v1 router: any of its routes answers 503 while Redis is down."""


def _loc(loc: tuple) -> str:
    return ".".join(str(part) for part in loc)


HTTP_METHODS = ("DELETE", "GET", "HEAD", "OPTIONS", "PATCH", "POST", "PUT")
"""Methods tried for a 405's ``Allow`` header."""


def _allowed_methods(request: Request) -> str:
    """The ``Allow`` header of a 405: every method some route serves on the request's path.

    Starlette lists only the methods of the first route that matches the path (e.g. ``POST``
    for ``/v1/jobs``, which ``GET`` serves too); RFC 9110 sec. 15.5.6 asks for all of them.
    Each method is tried against the routes (``Route.matches``: FULL means served)."""
    routes = request.app.router.routes
    allowed = [
        method
        for method in HTTP_METHODS
        if any(
            route.matches({**request.scope, "method": method})[0] == Match.FULL for route in routes
        )
    ]
    return ", ".join(allowed)


VALIDATION_ERROR_SCHEMAS = ("HTTPValidationError", "ValidationError")
"""FastAPI's default 422 body schemas, which this app never answers with (see below)."""


def _document_validation_errors(app: FastAPI) -> None:
    """Make the OpenAPI document say what ``_validation`` answers: FastAPI documents every
    route with parameters as answering 422 with ``HTTPValidationError``; this app answers
    ``ErrorDetail``."""
    build = app.openapi
    error_ref = {"$ref": "#/components/schemas/ErrorDetail"}
    default_refs = [{"$ref": f"#/components/schemas/{n}"} for n in VALIDATION_ERROR_SCHEMAS]

    def openapi() -> dict:
        if app.openapi_schema is not None:
            return app.openapi_schema
        document = build()
        for operations in document.get("paths", {}).values():
            for operation in operations.values():
                content = operation.get("responses", {}).get("422", {}).get("content", {})
                body = content.get("application/json")
                if body is not None and body.get("schema") in default_refs:
                    body["schema"] = dict(error_ref)
        schemas = document.setdefault("components", {}).setdefault("schemas", {})
        for name in VALIDATION_ERROR_SCHEMAS:
            schemas.pop(name, None)
        schemas.setdefault(
            "ErrorDetail",
            ErrorDetail.model_json_schema(ref_template="#/components/schemas/{model}"),
        )
        app.openapi_schema = document
        return document

    app.openapi = openapi  # type: ignore[method-assign]


def install_error_handlers(app: FastAPI) -> None:
    _document_validation_errors(app)

    async def _redis_down(request: Request, exc: Exception) -> JSONResponse:
        from server.deps import queue_unavailable

        problem = queue_unavailable(exc)
        body = ErrorDetail(detail=str(problem.detail), problems=problem.problems)
        return JSONResponse(body.model_dump(), status_code=503, headers=problem.headers)

    # A request that reaches Redis just after it went away (before the watch noticed).
    for error in (redis.ConnectionError, redis.TimeoutError):
        app.add_exception_handler(error, _redis_down)

    @app.exception_handler(StarletteHTTPException)
    async def _http(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        body = ErrorDetail(detail=str(exc.detail), problems=getattr(exc, "problems", []))
        headers = dict(exc.headers or {})
        if exc.status_code == 405:
            headers["Allow"] = _allowed_methods(request)
        return JSONResponse(body.model_dump(), status_code=exc.status_code, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation(request: Request, exc: RequestValidationError) -> JSONResponse:
        problems = [f"{_loc(tuple(e.get('loc', ())))}: {e.get('msg', '')}" for e in exc.errors()]
        body = ErrorDetail(detail=REQUEST_VALIDATION, problems=problems)
        return JSONResponse(body.model_dump(), status_code=422)
