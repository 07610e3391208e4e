"""The app factory: ``create_app(settings)``.

Startup (lifespan) creates the data dir's folders, connects to Redis (``redis_url``) or
starts / joins the data dir's embedded Redis, starts the Redis watch (every /v1 route
answers 503 with ``Retry-After`` while Redis does not answer; an embedded Redis this process
started is restarted from its AOF when it dies) and stores the services on ``app.state``;
shutdown closes them (stopping the embedded Redis if this process started it).

Middleware: security headers on every response (``server.headers``) and the request-body
cap of the non-upload routes (``server.body_limit``).
"""

from __future__ import annotations

import logging
from collections.abc import AsyncIterator, Callable
from contextlib import AbstractAsyncContextManager, asynccontextmanager
from importlib.metadata import PackageNotFoundError, version

import redis
from fastapi import Depends, FastAPI
from fastapi.responses import JSONResponse
from pydantic import BaseModel

from api import API_PREFIX
from server.auth import KeyRing
from server.body_limit import BodyLimit
from server.deps import RETRY_AFTER_S, Services, ServicesDep, require_redis
from server.errors import RETRY_AFTER_HEADER, UNAVAILABLE_RESPONSE, install_error_handlers
from server.headers import SecurityHeaders, install_access_log_redaction
from server.routes import calibrations, jobs, results, sequences, templates, viewer
from server.settings import Settings
from server.storage import ResourceStore
from worker.jobs.connection import connect, job_queue
from worker.jobs.embedded_redis import ensure_redis
from worker.jobs.layout import DataLayout
from worker.jobs.redis_watch import RedisWatch
from worker.jobs.store import JobStore

log = logging.getLogger(__name__)

HEALTH_TIMEOUT_S = 1.0
"""Seconds /healthz waits for Redis before answering 503."""

REDIS_RETRIES = 2
REDIS_BACKOFF_CAP_S = 0.1
REDIS_CONNECT_TIMEOUT_S = 0.5
REDIS_SOCKET_TIMEOUT_S = 5.0
"""The API's Redis connection: retries after a failed command, longest wait between two,
connect and read timeouts, seconds. Short, so that a request answers 503 well within a
second when Redis is gone (clients retry after ``Retry-After``)."""


def _version() -> str:
    try:
        return version("troupe")
    except PackageNotFoundError:
        return "0+unknown"


class Health(BaseModel):
    status: str
    redis: str
    version: str


def create_app(settings: Settings | None = None) -> FastAPI:
    """The Troupe API for ``settings`` (default: from TROUPE_* variables)."""
    settings = settings or Settings()
    app = FastAPI(
        title="Troupe",
        summary="Markerless motion capture of several people at once, as a service.",
        version=_version(),
        lifespan=_lifespan(settings),
    )
    install_error_handlers(app)
    app.add_middleware(
        BodyLimit,
        max_bytes=settings.max_json_bytes,
        upload_paths=[f"{API_PREFIX}/{m.KIND}" for m in (calibrations, sequences, templates)],
    )
    app.add_middleware(SecurityHeaders)  # outermost: also on the 413s of BodyLimit
    for module in (calibrations, sequences, templates, jobs, results):
        app.include_router(
            module.router,
            prefix=API_PREFIX,
            dependencies=[Depends(require_redis)],
            responses=UNAVAILABLE_RESPONSE,
        )
    app.include_router(viewer.router)
    _add_health(app)
    return app


def _lifespan(settings: Settings) -> Callable[[FastAPI], AbstractAsyncContextManager[None]]:
    """The app's life: the data dir, Redis (embedded when no URL is set), its watch and the
    services the routes use; closed in reverse order at shutdown."""

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        install_access_log_redaction()  # after uvicorn configured its loggers
        layout = DataLayout(settings.data_dir)
        layout.ensure()
        shared = None
        url = settings.redis_url
        if url is None:
            shared = ensure_redis(layout.redis_dir)
            url = shared.url
            log.info("embedded redis at %s (data in %s)", url, layout.redis_dir)
        connection = connect(
            url,
            REDIS_SOCKET_TIMEOUT_S,
            retries=REDIS_RETRIES,
            backoff_cap_s=REDIS_BACKOFF_CAP_S,
            connect_timeout_s=REDIS_CONNECT_TIMEOUT_S,
        )
        watch = RedisWatch(url, owner=shared.owner if shared is not None else None)
        watch.check()
        watch.start()
        bootstrap = settings.api_key.get_secret_value() if settings.api_key else None
        app.state.services = Services(
            settings=settings,
            layout=layout,
            resources=ResourceStore(layout),
            keyring=KeyRing(layout.keys_file, bootstrap),
            redis=connection,
            health_redis=redis.Redis.from_url(
                url, socket_timeout=HEALTH_TIMEOUT_S, socket_connect_timeout=HEALTH_TIMEOUT_S
            ),
            jobs=JobStore(connection),
            queue=job_queue(connection, settings.queue_name),
            watch=watch,
        )
        try:
            yield
        finally:
            watch.stop()  # before the embedded Redis stops: no restart on the way out
            connection.close()
            app.state.services.health_redis.close()
            if shared is not None:
                shared.close()

    return lifespan


def _add_health(app: FastAPI) -> None:
    """``GET /healthz``: liveness and Redis reachability, without an API key."""

    @app.get(
        "/healthz",
        response_model=Health,
        tags=["health"],
        responses={503: {"model": Health, "headers": RETRY_AFTER_HEADER}},
    )
    def healthz(services: ServicesDep) -> JSONResponse:
        """Liveness and Redis reachability (no API key needed); 503 when Redis is down."""
        try:
            services.health_redis.ping()
            state, code = "ok", 200
        except redis.RedisError as exc:
            state, code = f"down ({type(exc).__name__})", 503
        body = Health(status="ok" if code == 200 else "degraded", redis=state, version=_version())
        headers = {"Retry-After": str(RETRY_AFTER_S)} if code == 503 else None
        return JSONResponse(body.model_dump(), status_code=code, headers=headers)


def app_from_env() -> FastAPI:
    """For ``uvicorn --factory server.app:app_from_env``."""
    return create_app(Settings())
