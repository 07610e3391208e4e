"""Job state in Redis: the job record, its progress, the cancel flag and the worker lease.

Keys (``troupe:`` prefix; RQ keeps its own under ``rq:``)::

    troupe:job:<id>             JSON JobRecord (state, owner, generation, ...)
    troupe:job:<id>:progress    JSON api.progress.Progress, written after every frame
    troupe:job:<id>:cancel      "1" once cancellation was asked for
    troupe:job:<id>:lease       token of the worker running the job; expires (PX) unless
                                refreshed, which is how a lost worker is noticed
    troupe:jobs:owner:<owner>   sorted set of the owner's job ids by creation time
    troupe:jobs:active          set of ids not finished (what the reaper scans)

State changes go through :meth:`JobStore.update`, an optimistic transaction (WATCH / MULTI),
so concurrent writers (server cancelling, worker finishing, reaper re-enqueueing) never lose
each other's change. ``generation`` counts enqueues: an RQ job carries the generation it was
enqueued with, and a task whose generation is stale does nothing.
"""

from __future__ import annotations

import time
import uuid
from collections.abc import Callable
from datetime import UTC, datetime
from typing import Any, cast

import redis
from pydantic import Field
from rq import Queue

from api.jobs import JobPublic, JobState
from api.progress import Progress

KEY_PREFIX = "troupe"

TASK_FUNCTION = "worker.queue.tasks.run_job"
"""Dotted path of the RQ task (JSON serializer: the function is stored by name)."""

RESULT_TTL_S = 24 * 3600
"""Seconds RQ keeps a finished RQ job's return value (our record keeps the state forever)."""

FAILURE_TTL_S = 7 * 24 * 3600
"""Seconds RQ keeps a failed RQ job."""

DEFAULT_JOB_TIMEOUT_S = 24 * 3600
"""Hard limit on one run of a job, seconds, when the record names none (RQ kills it and the
job becomes failed)."""

MAX_TRANSACTION_RETRIES = 50
"""Attempts of one optimistic transaction before giving up (contention is rare)."""

_RELEASE_LEASE = """
if redis.call('get', KEYS[1]) == ARGV[1] then return redis.call('del', KEYS[1]) end
return 0
"""
_REFRESH_LEASE = """
if redis.call('get', KEYS[1]) == ARGV[1] then return redis.call('pexpire', KEYS[1], ARGV[2]) end
return 0
"""


def utcnow() -> datetime:
    return datetime.now(UTC)


class JobRecord(JobPublic):
    """The stored job: what the API shows plus what only the service needs."""

    owner: str
    generation: int = Field(default=0, ge=0, description="Enqueues so far.")
    rq_job_id: str | None = None
    job_timeout_s: float | None = None
    worker: str | None = Field(default=None, description="Name of the worker running it.")
    start_frames: list[int] = Field(
        default_factory=list, description="Frame index each attempt started at (resumes)."
    )
    traceback: str | None = None

    def public(self, progress: Progress | None = None) -> JobPublic:
        """The API view (internal fields dropped)."""
        data = self.model_dump(include=set(JobPublic.model_fields))
        if progress is not None:
            data["progress"] = progress
        return JobPublic.model_validate(data)


class JobNotFoundError(KeyError):
    """No job record with that id."""


class JobStore:
    """Job records, progress, cancel flags and leases in one Redis database."""

    def __init__(self, connection: redis.Redis) -> None:
        self.redis = connection
        self._release = connection.register_script(_RELEASE_LEASE)
        self._refresh = connection.register_script(_REFRESH_LEASE)

    # ------------------------------------------------------------------ keys
    @staticmethod
    def job_key(job_id: str) -> str:
        return f"{KEY_PREFIX}:job:{job_id}"

    @classmethod
    def progress_key(cls, job_id: str) -> str:
        return cls.job_key(job_id) + ":progress"

    @classmethod
    def cancel_key(cls, job_id: str) -> str:
        return cls.job_key(job_id) + ":cancel"

    @classmethod
    def lease_key(cls, job_id: str) -> str:
        return cls.job_key(job_id) + ":lease"

    @staticmethod
    def owner_key(owner: str) -> str:
        return f"{KEY_PREFIX}:jobs:owner:{owner}"

    ACTIVE_KEY = f"{KEY_PREFIX}:jobs:active"

    # ------------------------------------------------------------------ records
    def get(self, job_id: str) -> JobRecord | None:
        raw = self.redis.get(self.job_key(job_id))
        return None if raw is None else JobRecord.model_validate_json(raw)

    def get_owned(self, job_id: str, owner: str) -> JobRecord | None:
        """The record when it exists and belongs to ``owner``; None otherwise (same answer
        for unknown and foreign ids)."""
        record = self.get(job_id)
        return record if record is not None and record.owner == owner else None

    def progress(self, job_id: str) -> Progress | None:
        raw = self.redis.get(self.progress_key(job_id))
        return None if raw is None else Progress.model_validate_json(raw)

    def public(self, record: JobRecord) -> JobPublic:
        return record.public(self.progress(record.id))

    def list_owned(self, owner: str, state: JobState | None = None) -> list[JobRecord]:
        """The owner's jobs, newest first (optionally only those in ``state``)."""
        ids = [cast(bytes, i).decode() for i in self.redis.zrevrange(self.owner_key(owner), 0, -1)]
        if not ids:
            return []
        raws = self.redis.mget([self.job_key(i) for i in ids])
        records = [JobRecord.model_validate_json(r) for r in raws if r is not None]
        return [r for r in records if state is None or r.state == state]

    def active_ids(self) -> list[str]:
        return sorted(cast(bytes, i).decode() for i in self.redis.smembers(self.ACTIVE_KEY))

    def create(self, record: JobRecord, queue: Queue) -> JobRecord:
        """Store a new queued record and enqueue its RQ job, in one MULTI / EXEC."""
        record = record.model_copy(update={"state": JobState.queued, "generation": 1})
        record.rq_job_id = rq_job_id(record.id, record.generation)
        with self.redis.pipeline(transaction=True) as pipe:
            pipe.multi()  # RQ queues its commands into this MULTI
            pipe.set(self.job_key(record.id), record.model_dump_json())
            pipe.zadd(self.owner_key(record.owner), {record.id: record.created_at.timestamp()})
            pipe.sadd(self.ACTIVE_KEY, record.id)
            enqueue_task(queue, record, pipeline=pipe)
            pipe.execute()
        return record

    def update(
        self,
        job_id: str,
        change: Callable[[JobRecord, redis.client.Pipeline], JobRecord | None],
        *,
        watch: tuple[str, ...] = (),
        precheck: Callable[[redis.client.Pipeline], bool] | None = None,
    ) -> JobRecord:
        """Apply ``change`` in an optimistic transaction and return the stored record.

        change(record, pipe) -> the new record, or None to leave it as it is; it may queue
        more commands on ``pipe`` (already in MULTI mode). ``watch``: extra keys whose change
        restarts the transaction (e.g. the lease); ``precheck(pipe)`` reads them (immediate
        mode, after WATCH) and returning False leaves the record as it is.
        Raises JobNotFoundError.
        """
        key = self.job_key(job_id)
        for _ in range(MAX_TRANSACTION_RETRIES):
            with self.redis.pipeline(transaction=True) as pipe:
                try:
                    pipe.watch(key, *watch)
                    raw = pipe.get(key)
                    if raw is None:
                        raise JobNotFoundError(job_id)
                    current = JobRecord.model_validate_json(raw)
                    if precheck is not None and not precheck(pipe):
                        pipe.reset()
                        return current
                    pipe.multi()
                    new = change(current.model_copy(deep=True), pipe)
                    if new is None:
                        pipe.reset()
                        return current
                    pipe.set(key, new.model_dump_json())
                    if new.state.finished:
                        pipe.srem(self.ACTIVE_KEY, job_id)
                    else:
                        pipe.sadd(self.ACTIVE_KEY, job_id)
                    pipe.execute()
                    return new
                except redis.WatchError:
                    continue
        raise RuntimeError(f"job {job_id}: too much contention on its record")

    def requeue(self, job_id: str, queue: Queue, record: JobRecord, pipe: Any) -> JobRecord:
        """Inside an :meth:`update` change: put ``record`` back in the queue as a new
        generation (its RQ job is enqueued in the same transaction)."""
        record.state = JobState.queued
        record.generation += 1
        record.rq_job_id = rq_job_id(record.id, record.generation)
        record.worker = None
        enqueue_task(queue, record, pipeline=pipe)
        return record

    def delete(self, record: JobRecord) -> None:
        with self.redis.pipeline(transaction=True) as pipe:
            pipe.delete(
                self.job_key(record.id),
                self.progress_key(record.id),
                self.cancel_key(record.id),
                self.lease_key(record.id),
            )
            pipe.zrem(self.owner_key(record.owner), record.id)
            pipe.srem(self.ACTIVE_KEY, record.id)
            pipe.execute()

    # ------------------------------------------------------------------ progress / cancel
    def write_progress(self, job_id: str, progress: Progress) -> None:
        self.redis.set(self.progress_key(job_id), progress.model_dump_json())

    def request_cancel(self, job_id: str) -> None:
        self.redis.set(self.cancel_key(job_id), "1")

    def cancel_requested(self, job_id: str) -> bool:
        return bool(self.redis.exists(self.cancel_key(job_id)))

    # ------------------------------------------------------------------ leases
    def acquire_lease(self, job_id: str, ttl_s: float) -> str | None:
        """Take the job's lease for ``ttl_s`` seconds: a new token, or None when another
        worker holds it."""
        token = uuid.uuid4().hex
        ok = self.redis.set(self.lease_key(job_id), token, nx=True, px=_ms(ttl_s))
        return token if ok else None

    def refresh_lease(self, job_id: str, token: str, ttl_s: float) -> bool:
        """Extend the lease if ``token`` still holds it; False when it was lost."""
        return bool(self._refresh(keys=[self.lease_key(job_id)], args=[token, _ms(ttl_s)]))

    def release_lease(self, job_id: str, token: str) -> bool:
        """Delete the lease if ``token`` holds it."""
        return bool(self._release(keys=[self.lease_key(job_id)], args=[token]))

    def lease_holder(self, job_id: str) -> str | None:
        raw = self.redis.get(self.lease_key(job_id))
        return None if raw is None else cast(bytes, raw).decode()


def _ms(seconds: float) -> int:
    return max(1, int(round(seconds * 1000.0)))


def rq_job_id(job_id: str, generation: int) -> str:
    """The RQ job id of one enqueue of a job."""
    return f"{job_id}-g{generation}"


def enqueue_task(queue: Queue, record: JobRecord, pipeline: Any = None) -> None:
    """Enqueue the RQ task for ``record``'s current generation (JSON args only)."""
    queue.enqueue(
        TASK_FUNCTION,
        record.id,
        record.generation,
        job_id=record.rq_job_id,
        job_timeout=int(record.job_timeout_s or DEFAULT_JOB_TIMEOUT_S),
        result_ttl=RESULT_TTL_S,
        failure_ttl=FAILURE_TTL_S,
        description=f"troupe job {record.id} (generation {record.generation})",
        pipeline=pipeline,
    )


def new_job_id() -> str:
    """A fresh job id: ``job_`` and 16 hex digits."""
    return "job_" + uuid.uuid4().hex[:16]


def now_ts() -> float:
    """POSIX time, seconds."""
    return time.time()
