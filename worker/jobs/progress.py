"""Progress after every frame, with an ETA, and the per-frame stop check (cancel, shutdown,
lost lease) that the pipeline calls between frames."""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

import redis

from api.progress import FrameProgress, PersonProgress, Progress
from worker.jobs.store import JobStore

log = logging.getLogger(__name__)

ETA_WINDOW_FRAMES = 10
"""The ETA is the mean duration of the last this-many frames times the frames left."""


def as_frame_progress(value: Any) -> FrameProgress:
    """Accept what a pipeline reports: an api FrameProgress, a dict, or any object with
    ``stage``, ``frame``, ``n_frames`` and ``persons`` (a list, or a dict name -> state)."""
    if isinstance(value, FrameProgress):
        return value
    data = dict(value) if isinstance(value, dict) else {
        k: getattr(value, k) for k in ("stage", "frame", "n_frames", "persons") if hasattr(value, k)
    }  # fmt: skip
    persons = data.get("persons") or []
    if isinstance(persons, dict):
        persons = [
            {"person": str(k), **(v if isinstance(v, dict) else {"state": str(v)})}
            for k, v in persons.items()
        ]
    data["persons"] = [
        p if isinstance(p, (dict, PersonProgress)) else PersonProgress.model_validate(
            p, from_attributes=True)
        for p in persons
    ]  # fmt: skip
    return FrameProgress.model_validate(data)


class ProgressTracker:
    """Turns FrameProgress reports into Progress with an ETA and writes them to Redis.

    elapsed_before_s: running time of earlier attempts of the job, seconds.
    clock: monotonic seconds (injectable for tests).
    """

    def __init__(
        self,
        store: JobStore,
        job_id: str,
        *,
        elapsed_before_s: float = 0.0,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.store = store
        self.job_id = job_id
        self.clock = clock
        self.started = clock()
        self.elapsed_before_s = elapsed_before_s
        self._last = self.started
        self._durations: deque[float] = deque(maxlen=ETA_WINDOW_FRAMES)
        self.latest: Progress | None = None

    def progress(self, report: FrameProgress) -> Progress:
        """The Progress for ``report`` (updates the frame-duration window)."""
        now = self.clock()
        self._durations.append(now - self._last)
        self._last = now
        remaining = max(0, report.n_frames - report.frame)
        mean = sum(self._durations) / len(self._durations)
        return Progress(
            **report.model_dump(),
            eta_s=mean * remaining,
            elapsed_s=self.elapsed_before_s + (now - self.started),
            updated_at=time.time(),
        )

    def report(self, value: Any) -> Progress:
        """Record one finished frame and write the progress to Redis."""
        progress = self.progress(as_frame_progress(value))
        self.store.write_progress(self.job_id, progress)
        self.latest = progress
        return progress


class LeaseHeartbeat(threading.Thread):
    """Refreshes a job's lease every ttl / 3 seconds until stopped; ``lost`` is set when
    the lease was found taken or expired (another worker may own the job now)."""

    def __init__(self, store: JobStore, job_id: str, token: str, ttl_s: float) -> None:
        super().__init__(name=f"lease-{job_id}", daemon=True)
        self.store, self.job_id, self.token, self.ttl_s = store, job_id, token, ttl_s
        self.lost = threading.Event()
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.wait(self.ttl_s / 3.0):
            try:
                if not self.store.refresh_lease(self.job_id, self.token, self.ttl_s):
                    log.warning("job %s: lease lost; stopping after this frame", self.job_id)
                    self.lost.set()
                    return
            except redis.RedisError as exc:  # Redis restarting: keep trying until it expires
                log.warning("job %s: lease refresh failed (%s)", self.job_id, exc)

    def stop(self) -> None:
        self._halt.set()
        if self.is_alive() and threading.current_thread() is not self:
            self.join(timeout=5.0)


class StopCheck:
    """``should_stop()`` for the pipeline: True once the job was cancelled, the worker was
    asked to shut down (SIGTERM), or the lease was lost. ``reason`` says which:
    ``"cancelled"``, ``"shutdown"`` or ``"lease_lost"`` (None while it should go on)."""

    def __init__(
        self,
        store: JobStore,
        job_id: str,
        shutdown: threading.Event,
        heartbeat: LeaseHeartbeat,
    ) -> None:
        self.store, self.job_id, self.shutdown, self.heartbeat = store, job_id, shutdown, heartbeat
        self.reason: str | None = None

    def __call__(self) -> bool:
        if self.reason is None:
            if self.heartbeat.lost.is_set():
                self.reason = "lease_lost"
            elif self.store.cancel_requested(self.job_id):
                self.reason = "cancelled"
            elif self.shutdown.is_set():
                self.reason = "shutdown"
        return self.reason is not None
