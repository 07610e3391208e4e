"""The RQ task: run one job (one generation of it) from its last checkpoint.

``run_job(job_id, generation)`` is what the queue holds (JSON arguments). It

1. does nothing when the record is gone, finished, or at another generation (a stale RQ job);
2. takes the job's lease (another live worker holding it: does nothing) and keeps it fresh in a
   heartbeat thread;
3. moves the job queued -> running and runs the pipeline from ``resume_frame(checkpoints)``,
   writing progress after every frame;
4. ends the job: succeeded (results listed), cancelled (stopped within one frame, not
   retried), queued again (worker shutting down on SIGTERM: the current frame finishes, the
   job resumes on another worker), untouched (lease lost: another worker owns it now), or
   failed (any exception; the traceback goes to the record and ``error.txt``).

The pipeline's warnings (``worker.jobs.job_warnings``) join the record's after every frame
and when the job ends.
"""

from __future__ import annotations

import logging
import os
import socket
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import redis
from rq import Queue, get_current_job

from api.jobs import JobState
from worker.capture.pipelines import OPTION_PIPELINE, resolve_pipeline
from worker.jobs.checkpoints import resume_frame
from worker.jobs.connection import job_queue
from worker.jobs.job_warnings import merge_lines, read_job_warnings
from worker.jobs.layout import DataLayout
from worker.jobs.progress import LeaseHeartbeat, ProgressTracker, StopCheck
from worker.jobs.settings import WorkerSettings
from worker.jobs.spec import OPTION_MIN_FRAME_S, JobSpec
from worker.jobs.store import JobRecord, JobStore, utcnow
from worker.vision.files import write_atomic

log = logging.getLogger(__name__)

ERROR_FILE = "error.txt"


@dataclass
class WorkerContext:
    """What a task needs from the worker process running it."""

    settings: WorkerSettings
    store: JobStore
    queue: Queue
    layout: DataLayout
    name: str = field(default_factory=lambda: f"{socket.gethostname()}.{os.getpid()}")
    shutdown: threading.Event = field(default_factory=threading.Event)


_context: WorkerContext | None = None


def set_context(context: WorkerContext | None) -> None:
    """Install the context of this worker process (``worker_main`` does)."""
    global _context
    _context = context


def current_context() -> WorkerContext:
    """The installed context, or one built from TROUPE_* settings and the current RQ job's
    connection (when run by a plain ``rq worker``)."""
    if _context is not None:
        return _context
    settings = WorkerSettings()
    rq_job = get_current_job()
    if rq_job is None:
        raise RuntimeError("run_job needs a worker context or a current RQ job")
    connection = rq_job.connection
    return WorkerContext(
        settings=settings,
        store=JobStore(connection),
        queue=job_queue(connection, settings.queue_name),
        layout=DataLayout(settings.data_dir),
    )


MAX_ERROR_CHARS = 500
"""Longest ``error`` shown in the job record (the whole traceback is in error.txt)."""


def error_message(exc: BaseException, layout: DataLayout) -> str:
    """One line for the job's ``error``: the exception type and message (a BundleError's
    problems joined), with the data dir's absolute path replaced by ``<data>``."""
    problems = getattr(exc, "problems", None)
    text = "; ".join(map(str, problems)) if problems else str(exc)
    text = " ".join(line.strip() for line in text.splitlines() if line.strip())
    text = text.replace(str(layout.root), "<data>")
    message = f"{type(exc).__name__}: {text}" if text else type(exc).__name__
    return message if len(message) <= MAX_ERROR_CHARS else message[: MAX_ERROR_CHARS - 3] + "..."


def _pace(started: float, min_frame_s: float, stop: StopCheck) -> None:
    """Sleep until ``min_frame_s`` seconds after ``started`` (short naps, so a cancel or
    shutdown still ends the wait early)."""
    while not stop() and (left := min_frame_s - (time.monotonic() - started)) > 0:
        time.sleep(min(left, 0.05))


def run_job(job_id: str, generation: int) -> dict[str, Any]:
    """RQ entry point (see the module docstring). Returns {"outcome": ...} for RQ's record."""
    ctx = current_context()
    store, ttl = ctx.store, ctx.settings.lease_ttl_s
    record = store.get(job_id)
    if record is None:
        return {"outcome": "deleted"}
    if record.generation != generation or record.state.finished:
        return {"outcome": "stale"}
    token = store.acquire_lease(job_id, ttl)
    if token is None:
        return {"outcome": "leased elsewhere"}
    heartbeat = LeaseHeartbeat(store, job_id, token, ttl)
    heartbeat.start()
    try:
        return _run_leased(ctx, job_id, generation, heartbeat)
    finally:
        heartbeat.stop()
        try:
            store.release_lease(job_id, token)
        except Exception:  # noqa: BLE001 - the lease expires by itself
            log.warning("job %s: could not release the lease", job_id, exc_info=True)


def _ours(record: JobRecord, generation: int) -> bool:
    return record.generation == generation and record.state == JobState.running


def _run_leased(
    ctx: WorkerContext, job_id: str, generation: int, heartbeat: LeaseHeartbeat
) -> dict[str, Any]:
    """Steps 3 and 4 of the module docstring, with the lease held."""
    store = ctx.store
    record = store.update(job_id, _starter(ctx, generation))
    if not _ours(record, generation):
        return {"outcome": f"not started ({record.state.value})"}
    if store.cancel_requested(job_id):
        _finish(store, job_id, generation, JobState.cancelled)
        return {"outcome": "cancelled"}
    stop = StopCheck(store, job_id, ctx.shutdown, heartbeat)
    try:
        produced = _run_pipeline(ctx, job_id, generation, stop)
    except (redis.ConnectionError, redis.TimeoutError):
        # Redis went away mid-job: nothing can be recorded now. The job stays running
        # until its lease expires; then the reaper resumes it from its checkpoint.
        log.warning("job %s: Redis lost; it resumes from its checkpoint", job_id)
        raise
    except Exception as exc:
        if heartbeat.lost.is_set():
            return {"outcome": "lease lost"}
        _record_failure(ctx, job_id, generation, exc)
        raise
    _merge_warnings(store, job_id, generation, ctx.layout.job_dir(job_id))
    return _end(ctx, job_id, generation, stop.reason, produced)


def _starter(ctx: WorkerContext, generation: int) -> Callable[[JobRecord, Any], JobRecord | None]:
    """The store update that moves this generation of the job from queued to running."""

    def start(rec: JobRecord, _pipe: Any) -> JobRecord | None:
        if rec.generation != generation or rec.state != JobState.queued:
            return None
        rec.state = JobState.running
        rec.attempts += 1
        rec.started_at = rec.started_at or utcnow()
        rec.worker = ctx.name
        return rec

    return start


def _run_pipeline(ctx: WorkerContext, job_id: str, generation: int, stop: StopCheck) -> dict:
    """Run the job's pipeline from its checkpoint, reporting progress and warnings after every
    frame (paced to the ``min_frame_s`` option). Returns the pipeline's result names."""
    store, layout = ctx.store, ctx.layout
    job_dir = layout.job_dir(job_id)
    checkpoint_dir = layout.checkpoint_dir(job_id)
    spec = JobSpec.read(job_dir)
    run = resolve_pipeline(spec.options.get(OPTION_PIPELINE))
    previous = store.progress(job_id)
    tracker = ProgressTracker(
        store, job_id, elapsed_before_s=previous.elapsed_s if previous else 0.0
    )
    min_frame_s = float(spec.options.get(OPTION_MIN_FRAME_S, 0.0))
    frame_started = [time.monotonic()]

    def on_frame(report: Any) -> None:
        tracker.report(report)
        _merge_warnings(store, job_id, generation, job_dir)
        if min_frame_s > 0.0:
            _pace(frame_started[0], min_frame_s, stop)
        frame_started[0] = time.monotonic()

    start_frame = resume_frame(checkpoint_dir)
    log.info("job %s: generation %d from frame %d", job_id, generation, start_frame)

    def note_start(rec: JobRecord, _pipe: Any) -> JobRecord | None:
        if not _ours(rec, generation):
            return None
        rec.start_frames.append(start_frame)
        return rec

    store.update(job_id, note_start)
    return run(
        job_dir,
        layout.bundle_dir(spec.sequence_id),
        persons=spec.person_args(job_dir),
        options=spec.options,
        start_frame=start_frame,
        checkpoint_dir=checkpoint_dir,
        on_frame=on_frame,
        should_stop=stop,
        size_mismatch=spec.size_mismatch,
    )


def _record_failure(ctx: WorkerContext, job_id: str, generation: int, exc: Exception) -> None:
    """The job failed: its warnings, the traceback (record and ``error.txt``), the message."""
    job_dir = ctx.layout.job_dir(job_id)
    _merge_warnings(ctx.store, job_id, generation, job_dir)
    text = traceback.format_exc()
    write_atomic(job_dir / ERROR_FILE, text.encode("utf-8"))
    message = error_message(exc, ctx.layout)
    _finish(ctx.store, job_id, generation, JobState.failed, error=message, tb=text)
    log.error("job %s failed: %s", job_id, message)


def _end(
    ctx: WorkerContext, job_id: str, generation: int, reason: str | None, produced: dict
) -> dict[str, Any]:
    """The job's end after the pipeline returned: succeeded, cancelled, handed back to the
    queue (worker shutting down) or left alone (lease lost)."""
    store = ctx.store
    if reason is None:
        _finish(
            store, job_id, generation, JobState.succeeded, results=sorted(set(produced.values()))
        )
        return {"outcome": "succeeded"}
    if reason == "cancelled":
        _finish(store, job_id, generation, JobState.cancelled)
        return {"outcome": "cancelled"}
    if reason == "shutdown":

        def back(rec: JobRecord, pipe: Any) -> JobRecord | None:
            if not _ours(rec, generation):
                return None
            return store.requeue(job_id, ctx.queue, rec, pipe)

        store.update(job_id, back)
        return {"outcome": "requeued (worker shutting down)"}
    return {"outcome": "lease lost"}


def _merge_warnings(store: JobStore, job_id: str, generation: int, job_dir) -> None:
    """Add the pipeline's new warning lines to the record (none: no write)."""
    lines = read_job_warnings(job_dir)
    if not lines:
        return

    def change(rec: JobRecord, _pipe: Any) -> JobRecord | None:
        merged = merge_lines(rec.warnings, lines)
        if not _ours(rec, generation) or merged == rec.warnings:
            return None
        rec.warnings = merged
        return rec

    store.update(job_id, change)


def _finish(
    store: JobStore,
    job_id: str,
    generation: int,
    state: JobState,
    *,
    error: str | None = None,
    tb: str | None = None,
    results: list[str] | None = None,
) -> None:
    def change(rec: JobRecord, _pipe: Any) -> JobRecord | None:
        if not _ours(rec, generation):
            return None
        rec.state = state
        rec.finished_at = utcnow()
        rec.error = error
        rec.traceback = tb
        rec.results = results or []
        return rec

    store.update(job_id, change)
