"""Redis connections for the service: retries with backoff, so that a Redis restart (a few
seconds) is ridden out instead of failing jobs, and the RQ queue with the JSON serializer."""

from __future__ import annotations

import redis
from redis.backoff import ExponentialBackoff
from redis.retry import Retry
from rq import Queue
from rq.serializers import JSONSerializer

RETRIES = 12
"""Attempts per command on a connection error (with the backoff below: about 20 s in all)."""

BACKOFF_BASE_S = 0.05
BACKOFF_CAP_S = 2.0
"""Exponential backoff between attempts, seconds: base doubling up to the cap."""

SOCKET_TIMEOUT_S = 10.0
"""Read / write timeout of one command, seconds (RQ's blocking dequeue sets its own)."""

CONNECT_TIMEOUT_S = 2.0
"""TCP connect timeout, seconds."""

DEFAULT_QUEUE = "troupe"
"""Name of the RQ queue capture jobs go to."""


def connect(
    url: str,
    socket_timeout_s: float = SOCKET_TIMEOUT_S,
    *,
    retries: int = RETRIES,
    backoff_cap_s: float = BACKOFF_CAP_S,
    connect_timeout_s: float = CONNECT_TIMEOUT_S,
) -> redis.Redis:
    """A Redis client for ``url`` that retries on connection errors and timeouts.

    socket_timeout_s: read / write timeout of one command, seconds; a worker passes more
    than RQ's blocking dequeue wait.
    retries, backoff_cap_s: attempts after the first and the longest wait between two,
    seconds (the API server answers 503 within a second rather than riding out a restart).
    connect_timeout_s: TCP connect timeout, seconds.
    """
    return redis.Redis.from_url(
        url,
        retry=Retry(ExponentialBackoff(cap=backoff_cap_s, base=BACKOFF_BASE_S), retries),
        retry_on_error=[redis.ConnectionError, redis.TimeoutError, redis.BusyLoadingError],
        socket_timeout=socket_timeout_s,
        socket_connect_timeout=connect_timeout_s,
        health_check_interval=30,
    )


def job_queue(connection: redis.Redis, name: str = DEFAULT_QUEUE) -> Queue:
    """The RQ queue ``name`` with JSON payloads (never pickle)."""
    return Queue(name, connection=connection, serializer=JSONSerializer)
