"""FastAPI dependencies as ``Annotated`` aliases: settings, stores, the caller's identity."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Annotated

import redis
from fastapi import Depends, Request, Security
from fastapi.security import APIKeyHeader
from redis import Redis
from rq import Queue

from api.errors import INVALID_API_KEY, MISSING_API_KEY, QUEUE_UNAVAILABLE
from server.auth import KeyRing
from server.errors import ApiProblem
from server.settings import Settings
from server.storage import ResourceStore
from worker.jobs.layout import DataLayout
from worker.jobs.redis_watch import RedisWatch
from worker.jobs.store import JobStore

API_KEY_HEADER = "X-API-Key"
"""Header carrying the API key (``Authorization: Bearer <key>`` is accepted too)."""

_api_key_header = APIKeyHeader(name=API_KEY_HEADER, auto_error=False)


@dataclass
class Services:
    """What the app holds for its routes (``app.state.services``)."""

    settings: Settings
    layout: DataLayout
    resources: ResourceStore
    keyring: KeyRing
    redis: redis.Redis
    health_redis: Redis  # no retries: /healthz answers at once when Redis is down
    jobs: JobStore
    queue: Queue
    watch: RedisWatch  # is Redis answering (and the embedded one's supervisor)


def get_services(request: Request) -> Services:
    return request.app.state.services


ServicesDep = Annotated[Services, Depends(get_services)]


def get_settings(services: ServicesDep) -> Settings:
    return services.settings


SettingsDep = Annotated[Settings, Depends(get_settings)]


def get_resources(services: ServicesDep) -> ResourceStore:
    return services.resources


ResourcesDep = Annotated[ResourceStore, Depends(get_resources)]


def get_jobs(services: ServicesDep) -> JobStore:
    return services.jobs


JobsDep = Annotated[JobStore, Depends(get_jobs)]


def get_owner(
    request: Request,
    services: ServicesDep,
    header_key: Annotated[str | None, Security(_api_key_header)],
) -> str:
    """The owner id of the presented key; 401 when missing or not valid."""
    key = header_key
    if not key:
        auth = request.headers.get("authorization", "")
        scheme, _, value = auth.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            key = value.strip()
    if not key:
        raise ApiProblem(401, MISSING_API_KEY, headers={"WWW-Authenticate": "ApiKey"})
    owner = services.keyring.owner(key)
    if owner is None:
        raise ApiProblem(401, INVALID_API_KEY, headers={"WWW-Authenticate": "ApiKey"})
    return owner


OwnerDep = Annotated[str, Depends(get_owner)]


RETRY_AFTER_S = 2
"""``Retry-After`` of a 503 while Redis does not answer, seconds (a supervised embedded
Redis is back within about a second)."""


def queue_unavailable(exc: Exception | str) -> ApiProblem:
    """503 (with ``Retry-After``) for a Redis that does not answer."""
    problem = exc if isinstance(exc, str) else f"{type(exc).__name__}: {exc}"
    return ApiProblem(
        503, QUEUE_UNAVAILABLE, [problem], headers={"Retry-After": str(RETRY_AFTER_S)}
    )


def require_redis(services: ServicesDep) -> None:
    """503 at once while the watch finds Redis down (every /v1 route depends on this)."""
    if not services.watch.available:
        raise queue_unavailable(services.watch.last_error or "Redis does not answer")
