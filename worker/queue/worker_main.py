"""``troupe worker``: one RQ worker process running capture jobs.

The worker is RQ's ``SimpleWorker`` (the job runs in the worker process, no fork per job), so
a SIGKILL takes the job down with the worker and nothing keeps running orphaned; per-job
parallelism (cameras, persons) is the pipeline's own process pool. Each process also runs the
reaper thread. SIGTERM (or Ctrl+C) asks for a warm stop: the current frame finishes, the job
goes back to the queue and resumes on another worker; a second signal stops at once (the job
is then picked up by the reaper).

Scale out by starting more processes, here or on other machines, against one Redis and one
shared data dir (the docker volume): ``TROUPE_REDIS_URL`` and ``TROUPE_DATA_DIR``.

A worker outlives its Redis: when RQ's work loop ends because Redis went away (a crash, a
restart of the service that embeds it), the worker waits until Redis answers again (for an
embedded one, at the address the data dir publishes then), connects anew and goes on; the
job it was running is resumed from its checkpoint by the reaper. Only a stop request (or
burst mode) ends it.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import threading
import time
import uuid

import redis
from rq import SimpleWorker
from rq.serializers import JSONSerializer

from worker.jobs.connection import connect, job_queue
from worker.jobs.embedded_redis import SharedEmbeddedRedis, ensure_redis, published_url
from worker.jobs.layout import DataLayout
from worker.jobs.redis_watch import RedisWatch
from worker.jobs.settings import WorkerSettings
from worker.jobs.store import JobStore
from worker.queue.reaper import Reaper, reap
from worker.queue.tasks import WorkerContext, set_context

log = logging.getLogger(__name__)

WORKER_TTL_S = 60
"""RQ's worker-registration TTL, seconds (RQ's own bookkeeping; our leases detect loss).
RQ's blocking dequeue waits WORKER_TTL_S - 15 s."""

WORKER_SOCKET_TIMEOUT_S = WORKER_TTL_S + 10.0
"""Socket timeout of the worker's connection, seconds: longer than the blocking dequeue."""

RECONNECT_POLL_S = 0.5
"""Seconds between two attempts to reach Redis again after the work loop lost it."""

RECONNECT_LOG_S = 30.0
"""Seconds between two log lines while the worker waits for Redis."""

CONNECTION_WAIT_CAP_S = 1.0
"""Longest pause of RQ's dequeue loop between two attempts on a lost connection, seconds
(RQ's default grows to 60 s, which would leave a new job waiting that long)."""

PUBSUB_POLL_S = 1.0
"""Seconds the worker's command-channel thread waits per poll. RQ uses 60; with redis-py
a teardown that unsubscribes can then block for that long in the thread's join (the thread
waits for a re-subscription that never comes), so a stopping worker would hang a minute."""


class TroupeWorker(SimpleWorker):
    """SimpleWorker whose warm stop also tells the running task (between frames)."""

    troupe_context: WorkerContext | None = None
    max_connection_wait_time = CONNECTION_WAIT_CAP_S

    def subscribe(self) -> None:
        """RQ's subscribe with a short poll (see PUBSUB_POLL_S)."""
        self.pubsub = self.connection.pubsub()
        self.pubsub.subscribe(**{self.pubsub_channel_name: self.handle_payload})
        self.pubsub_thread = self.pubsub.run_in_thread(  # type: ignore[assignment]  # rq declares None
            sleep_time=PUBSUB_POLL_S, daemon=True, exception_handler=self._pubsub_exception_handler
        )

    def request_stop(self, signum, frame):  # noqa: ANN001 - RQ's signal-handler signature
        if self.troupe_context is not None:
            self.troupe_context.shutdown.set()
        super().request_stop(signum, frame)


def run_worker(settings: WorkerSettings | None = None, *, burst: bool = False) -> bool:
    """Run one worker until stopped (or, with ``burst``, until the queue is empty); ride out
    a lost Redis (see the module docstring).

    Returns whether it ran any job.
    """
    settings = settings or WorkerSettings()
    logging.basicConfig(level=settings.log_level, format="%(asctime)s %(name)s %(message)s")
    layout = DataLayout(settings.data_dir)
    layout.ensure()
    shared: SharedEmbeddedRedis | None = None
    url = settings.redis_url
    if url is None:
        shared = ensure_redis(layout.redis_dir)
        url = shared.url
    watch = None
    if shared is not None and shared.owner is not None:  # this worker started the Redis
        watch = RedisWatch(url, owner=shared.owner)
        watch.start()
    name = f"troupe-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    shutdown = threading.Event()
    # RQ installs its own SIGINT / SIGTERM handlers; put the caller's back afterwards (a
    # worker run in-process, e.g. by tests or the demo, must not keep them).
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    worked = False
    try:
        while True:
            try:
                worked |= _work(settings, layout, url, name, shutdown, burst)
            except (redis.ConnectionError, redis.TimeoutError) as exc:
                log.warning("worker %s lost Redis (%s)", name, exc)
            if burst or shutdown.is_set():
                return worked
            _stop_on_signal(shutdown)
            shutdown.wait(RECONNECT_POLL_S)  # never a busy loop, whatever ended the last one
            found = _wait_for_redis(settings, layout, url, shutdown)
            if found is None:
                return worked
            url = found
            log.warning("worker %s: Redis answers again at %s; resuming", name, _masked(url))
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        if watch is not None:
            watch.stop()
        if shared is not None:
            shared.close()


def _work(
    settings: WorkerSettings,
    layout: DataLayout,
    url: str,
    name: str,
    shutdown: threading.Event,
    burst: bool,
) -> bool:
    """One RQ work loop on a fresh connection to ``url``; returns whether it ran a job.
    It ends on a stop request (``shutdown`` set), in burst mode when the queue is empty, or
    when Redis went away."""
    connection = connect(url, socket_timeout_s=WORKER_SOCKET_TIMEOUT_S)
    store = JobStore(connection)
    queue = job_queue(connection, settings.queue_name)
    context = WorkerContext(
        settings=settings, store=store, queue=queue, layout=layout, name=name, shutdown=shutdown
    )
    set_context(context)
    reaper = None
    worker = None
    try:
        # Before the first dequeue: take back the jobs of lost workers.
        reap(store, queue, settings.max_attempts, settings.lease_ttl_s)
        reaper = Reaper(
            store, queue, settings.reap_interval_s, settings.max_attempts, settings.lease_ttl_s
        )
        reaper.start()
        worker = TroupeWorker(
            [queue], name=name, connection=connection, serializer=JSONSerializer,
            worker_ttl=WORKER_TTL_S,
        )  # fmt: skip
        worker.troupe_context = context
        log.info("worker %s on %s, queue %s, data %s", name, _masked(url), queue.name, layout.root)
        return worker.work(burst=burst, logging_level=settings.log_level, with_scheduler=False)
    finally:
        if reaper is not None:
            reaper.stop()
        if worker is not None:
            _stop_pubsub(worker)
        set_context(None)
        connection.close()


def _stop_pubsub(worker: TroupeWorker) -> None:
    """End the command-channel thread of a work loop that Redis left (RQ's teardown, which
    would, needs Redis)."""
    thread = getattr(worker, "pubsub_thread", None)
    if thread is not None and thread.is_alive():
        thread.stop()
        thread.join(timeout=PUBSUB_POLL_S + 1.0)


def _stop_on_signal(shutdown: threading.Event) -> None:
    """While no work loop runs: SIGINT / SIGTERM just ask the worker to stop."""

    def handler(signum, frame) -> None:  # noqa: ANN001 - signal-handler signature
        shutdown.set()

    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)


def _wait_for_redis(
    settings: WorkerSettings, layout: DataLayout, url: str, shutdown: threading.Event
) -> str | None:
    """Block until Redis answers PING, polling every RECONNECT_POLL_S; the URL it answered
    at (an embedded Redis: the one the data dir publishes now), or None when asked to stop."""
    last_log = time.monotonic()
    while not shutdown.is_set():
        if settings.redis_url is None:
            url = published_url(layout.redis_dir) or url
        client = redis.Redis.from_url(
            url, socket_timeout=RECONNECT_POLL_S, socket_connect_timeout=RECONNECT_POLL_S
        )
        try:
            if client.ping():
                return url
        except redis.RedisError as exc:
            if time.monotonic() - last_log > RECONNECT_LOG_S:
                log.warning("waiting for Redis at %s (%s)", _masked(url), exc)
                last_log = time.monotonic()
        finally:
            client.close()
        shutdown.wait(RECONNECT_POLL_S)
    return None


def _masked(url: str) -> str:
    """A Redis URL with its password replaced by *** (for logs)."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@")
    return urlunsplit(parts._replace(netloc=netloc))
