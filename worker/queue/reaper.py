"""Abandoned-job detection: put the jobs of lost workers back in the queue.

A running job's worker keeps the job's lease alive (``LeaseHeartbeat``); a worker that was
SIGKILLed, lost power or its network stops doing so, and the lease expires after
``lease_ttl_s``. Every worker process scans the active jobs every ``reap_interval_s``:

- running, no lease: re-enqueued as a new generation (it resumes from its last checkpoint on
  whichever worker takes it), or failed once it has been started ``max_attempts`` times;
- queued, but its RQ job is gone or ended (lost with a Redis crash inside the AOF fsync
  window), or 'started' longer than the lease TTL without a lease (its worker died between
  dequeuing and starting it): enqueued again.

Each change is one optimistic transaction that also WATCHes the lease, so two reapers, or a
reaper and a worker finishing the job, never both act.
"""

from __future__ import annotations

import logging
import threading
from dataclasses import dataclass, field
from datetime import UTC
from typing import Any

import redis
from rq import Queue
from rq.exceptions import NoSuchJobError
from rq.job import Job, JobStatus

from api.jobs import JobState
from worker.jobs.store import JobRecord, JobStore, utcnow

log = logging.getLogger(__name__)

LIVE_RQ_STATES = frozenset(
    {JobStatus.QUEUED, JobStatus.STARTED, JobStatus.SCHEDULED, JobStatus.DEFERRED}
)
"""RQ job states in which the RQ job will still run (or is running)."""

MAX_GENERATIONS_FACTOR = 2
"""A job is failed when re-enqueued more than this times max_attempts (it never starts)."""


@dataclass
class ReapReport:
    """What one scan did, by job id."""

    requeued: list[str] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)
    reenqueued: list[str] = field(default_factory=list)


def _rq_job_alive(store: JobStore, queue: Queue, record: JobRecord, lease_ttl_s: float) -> bool:
    """Whether the queued record's RQ job will still run: it exists and is queued (or
    scheduled, deferred), or it was started less than lease_ttl_s ago or under a live lease
    (a worker killed between dequeuing and starting the job leaves it 'started' for ever)."""
    if record.rq_job_id is None:
        return False
    try:
        job = Job.fetch(record.rq_job_id, connection=queue.connection, serializer=queue.serializer)
    except NoSuchJobError:
        return False
    status = job.get_status(refresh=False)
    if status not in LIVE_RQ_STATES:
        return False
    if status == JobStatus.STARTED and store.lease_holder(record.id) is None:
        started = job.started_at
        if started is not None:
            age_s = (utcnow() - started.replace(tzinfo=started.tzinfo or UTC)).total_seconds()
            return age_s <= lease_ttl_s
    return True


def reap(store: JobStore, queue: Queue, max_attempts: int, lease_ttl_s: float) -> ReapReport:
    """Scan the active jobs once (see the module docstring)."""
    report = ReapReport()
    for job_id in store.active_ids():
        record = store.get(job_id)
        if record is None:
            store.redis.srem(store.ACTIVE_KEY, job_id)
            continue
        if record.state == JobState.running and store.lease_holder(job_id) is None:
            _reap_running(store, queue, record, max_attempts, report)
        elif record.state == JobState.queued and not _rq_job_alive(
            store, queue, record, lease_ttl_s
        ):
            _reenqueue(store, queue, record, max_attempts, report)
    return report


def _reap_running(
    store: JobStore, queue: Queue, seen: JobRecord, max_attempts: int, report: ReapReport
) -> None:
    lease = store.lease_key(seen.id)

    def change(rec: JobRecord, pipe: Any) -> JobRecord | None:
        if rec.state != JobState.running or rec.generation != seen.generation:
            return None
        if rec.attempts >= max_attempts:
            rec.state = JobState.failed
            rec.finished_at = utcnow()
            rec.error = f"worker lost {rec.attempts} times (max_attempts = {max_attempts})"
            report.failed.append(rec.id)
            return rec
        log.warning("job %s: worker %s lost; re-enqueued", rec.id, rec.worker)
        report.requeued.append(rec.id)
        return store.requeue(rec.id, queue, rec, pipe)

    store.update(seen.id, change, watch=(lease,), precheck=lambda p: not p.exists(lease))


def _reenqueue(
    store: JobStore, queue: Queue, seen: JobRecord, max_attempts: int, report: ReapReport
) -> None:
    def change(rec: JobRecord, pipe: Any) -> JobRecord | None:
        if rec.state != JobState.queued or rec.generation != seen.generation:
            return None
        if rec.generation > MAX_GENERATIONS_FACTOR * max_attempts:
            rec.state = JobState.failed
            rec.finished_at = utcnow()
            rec.error = f"could not be started after {rec.generation} enqueues"
            report.failed.append(rec.id)
            return rec
        log.warning("job %s: its queue entry was lost; enqueued again", rec.id)
        report.reenqueued.append(rec.id)
        return store.requeue(rec.id, queue, rec, pipe)

    store.update(seen.id, change)


class Reaper(threading.Thread):
    """Runs :func:`reap` every ``interval_s`` seconds until stopped (daemon thread)."""

    def __init__(
        self,
        store: JobStore,
        queue: Queue,
        interval_s: float,
        max_attempts: int,
        lease_ttl_s: float,
    ) -> None:
        super().__init__(name="troupe-reaper", daemon=True)
        self.store, self.queue = store, queue
        self.interval_s, self.max_attempts, self.lease_ttl_s = interval_s, max_attempts, lease_ttl_s
        self._stop_event = threading.Event()

    def run(self) -> None:
        while True:
            try:
                reap(self.store, self.queue, self.max_attempts, self.lease_ttl_s)
            except (redis.RedisError, OSError) as exc:
                log.warning("reaper: scan failed (%s); retrying", exc)
            except Exception:  # noqa: BLE001 - the reaper must outlive one bad record
                log.exception("reaper: scan failed")
            if self._stop_event.wait(self.interval_s):
                return

    def stop(self) -> None:
        self._stop_event.set()
