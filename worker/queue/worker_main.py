"""``troupe worker``: one RQ worker process running capture jobs.

The worker is RQ's ``SimpleWorker`` (the job runs in the worker process, no fork per job), so
a SIGKILL takes the job down with the worker and nothing keeps running orphaned; per-job
parallelism (cameras, persons) is the pipeline's own process pool. Each process also runs the
reaper thread. SIGTERM (or Ctrl+C) asks for a warm stop: the current frame finishes, the job
goes back to the queue and resumes on another worker; a second signal stops at once (the job
is then picked up by the reaper).

Scale out by starting more processes, here or on other machines, against one Redis and one
shared data dir (the docker volume): ``TROUPE_REDIS_URL`` and ``TROUPE_DATA_DIR``.
"""

from __future__ import annotations

import logging
import os
import signal
import socket
import uuid

from rq import SimpleWorker
from rq.serializers import JSONSerializer

from worker.jobs.connection import connect, job_queue
from worker.jobs.embedded_redis import SharedEmbeddedRedis, ensure_redis
from worker.jobs.layout import DataLayout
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

PUBSUB_POLL_S = 1.0
"""Seconds the worker's command-channel thread waits per poll. RQ uses 60; with redis-py
a teardown that unsubscribes can then block for that long in the thread's join (the thread
waits for a re-subscription that never comes), so a stopping worker would hang a minute."""


class TroupeWorker(SimpleWorker):
    """SimpleWorker whose warm stop also tells the running task (between frames)."""

    troupe_context: WorkerContext | None = None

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
    """Run one worker until stopped (or, with ``burst``, until the queue is empty).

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
    connection = connect(url, socket_timeout_s=WORKER_SOCKET_TIMEOUT_S)
    store = JobStore(connection)
    queue = job_queue(connection, settings.queue_name)
    name = f"troupe-{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:6]}"
    context = WorkerContext(settings=settings, store=store, queue=queue, layout=layout, name=name)
    set_context(context)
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
    # RQ installs its own SIGINT / SIGTERM handlers; put the caller's back afterwards (a
    # worker run in-process, e.g. by tests or the demo, must not keep them).
    handlers = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        log.info("worker %s on %s, queue %s, data %s", name, _masked(url), queue.name, layout.root)
        return worker.work(burst=burst, logging_level=settings.log_level, with_scheduler=False)
    finally:
        for sig, handler in handlers.items():
            signal.signal(sig, handler)
        reaper.stop()
        set_context(None)
        connection.close()
        if shared is not None:
            shared.close()


def _masked(url: str) -> str:
    """A Redis URL with its password replaced by *** (for logs)."""
    from urllib.parse import urlsplit, urlunsplit

    parts = urlsplit(url)
    if parts.password is None:
        return url
    netloc = parts.netloc.replace(f":{parts.password}@", ":***@")
    return urlunsplit(parts._replace(netloc=netloc))
