"""Faults with real worker processes and a real Redis: SIGKILL a worker mid-job (the job
finishes on another worker from its last checkpoint, same result as an uninterrupted run),
SIGTERM (the current frame finishes, the job resumes elsewhere), cancel (stopped within one
frame, not retried), and a Redis restart with jobs queued and one running (nothing lost)."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import pytest
from service_fixtures import (
    FAST_LEASE_TTL_S,
    FAST_REAP_INTERVAL_S,
    finished_record,
    make_bundle,
    progress_frame,
    results_tree,
    start_worker,
    stop_process,
    submit_direct,
    wait_for,
)

from api.jobs import JobState
from worker.jobs.connection import connect, job_queue
from worker.jobs.embedded_redis import EmbeddedRedis
from worker.jobs.layout import DataLayout
from worker.jobs.settings import WorkerSettings
from worker.jobs.store import JobStore
from worker.queue.worker_main import run_worker

pytest_plugins = ["conftest_service"]

pytestmark = pytest.mark.slow

FRAMES = 16
FRAME_S = 0.2
"""Paced frame time of the fault-test jobs, seconds (option min_frame_s)."""
SEQUENCE = "seq_00000000000000aa"
PACED = {"pipeline": "foreground", "min_frame_s": FRAME_S}
STOP_TIMEOUT_S = 30.0
"""Seconds a worker may take to stop after SIGTERM or a cancel (one frame plus RQ's
teardown; generous for a loaded 2-core machine)."""
DETECTION_BUDGET_S = FAST_LEASE_TTL_S + 3 * FAST_REAP_INTERVAL_S + 15.0
"""Lease expiry + reaper scans + a worker start-up (imports) must fit in this, seconds."""


@pytest.fixture
def setup(tmp_path: Path, redis_url: str):
    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    make_bundle(layout.bundle_dir(SEQUENCE), frames=FRAMES)
    connection = connect(redis_url)
    yield layout, JobStore(connection), job_queue(connection), redis_url
    connection.close()


def _reference(layout: DataLayout, store: JobStore, queue, redis_url: str) -> dict[str, bytes]:  # noqa: F811
    """Results of the same sequence run without interruption (in-process burst worker)."""
    job_id = submit_direct(layout, store, queue, SEQUENCE, {"pipeline": "foreground"})
    run_worker(WorkerSettings(data_dir=layout.root, redis_url=redis_url, log_level="WARNING"),
               burst=True)  # fmt: skip
    record = store.get(job_id)
    assert record is not None and record.state == JobState.succeeded
    return results_tree(layout.results_dir(job_id))


def test_sigkill_worker_job_resumes_on_another(setup, tmp_path: Path) -> None:
    layout, store, queue, url = setup
    job_id = submit_direct(layout, store, queue, SEQUENCE, PACED)
    first = start_worker(layout.root, url, tmp_path / "a.log")
    second = None
    try:
        wait_for(lambda: progress_frame(store, job_id) >= 3, what="3 frames on worker A")
        os.killpg(first.pid, signal.SIGKILL)  # the worker and anything it started
        first.wait()
        killed_at = progress_frame(store, job_id)
        record = store.get(job_id)
        assert record is not None and record.state == JobState.running  # nobody knows yet
        second = start_worker(layout.root, url, tmp_path / "b.log")
        done = wait_for(
            lambda: finished_record(store, job_id),
            timeout=DETECTION_BUDGET_S + FRAMES * FRAME_S * 2,
            what="the job to finish on worker B",
        )
    finally:
        stop_process(first, signal.SIGKILL)
        if second is not None:
            stop_process(second)
    assert done.state == JobState.succeeded, (done.error, (tmp_path / "b.log").read_text())
    assert done.attempts == 2 and done.generation == 2
    assert done.start_frames[0] == 0 and done.start_frames[1] in (killed_at, killed_at + 1)
    assert done.start_frames[1] >= 3
    assert results_tree(layout.results_dir(job_id)) == _reference(layout, store, queue, url)


def test_sigterm_finishes_frame_and_hands_job_back(setup, tmp_path: Path) -> None:
    layout, store, queue, url = setup
    job_id = submit_direct(layout, store, queue, SEQUENCE, PACED)
    first = start_worker(layout.root, url, tmp_path / "a.log")
    try:
        wait_for(lambda: progress_frame(store, job_id) >= 2, what="2 frames on worker A")
        first.send_signal(signal.SIGTERM)
        asked_at = progress_frame(store, job_id)  # read after the signal: at most one more frame
        code = first.wait(timeout=STOP_TIMEOUT_S)
    finally:
        stop_process(first, signal.SIGKILL)
    assert code == 0, (tmp_path / "a.log").read_text()
    record = store.get(job_id)
    assert record is not None, "record lost"
    assert (record.state, record.generation) == (JobState.queued, 2), (
        record,
        (tmp_path / "a.log").read_text(),
    )
    stopped_at = progress_frame(store, job_id)
    assert stopped_at <= asked_at + 1, (asked_at, stopped_at)  # the current frame, no more
    second = start_worker(layout.root, url, tmp_path / "b.log")
    try:
        done = wait_for(
            lambda: finished_record(store, job_id), what="the job to finish on worker B"
        )
    finally:
        stop_process(second)
    assert done.state == JobState.succeeded, done
    assert done.start_frames == [0, stopped_at], done
    assert results_tree(layout.results_dir(job_id)) == _reference(layout, store, queue, url)


def test_cancel_stops_within_one_frame_and_is_not_retried(setup, tmp_path: Path) -> None:
    layout, store, queue, url = setup
    job_id = submit_direct(layout, store, queue, SEQUENCE, PACED)
    worker = start_worker(layout.root, url, tmp_path / "a.log")
    try:
        wait_for(lambda: progress_frame(store, job_id) >= 2, what="2 frames")
        store.request_cancel(job_id)  # what POST /v1/jobs/{id}/cancel does for a running job
        asked_at = progress_frame(store, job_id)  # read after the request: at most one more frame
        done = wait_for(lambda: finished_record(store, job_id), timeout=STOP_TIMEOUT_S)
        assert done.state == JobState.cancelled, done
        assert progress_frame(store, job_id) <= asked_at + 1, (
            asked_at,
            progress_frame(store, job_id),
        )
        time.sleep(FAST_LEASE_TTL_S + 3 * FAST_REAP_INTERVAL_S)  # the reaper leaves it alone
        again = store.get(job_id)
        assert again is not None and again.state == JobState.cancelled
        assert again.attempts == 1 and again.generation == 1 and queue.count == 0
        assert worker.poll() is None  # the worker is fine and waits for more
    finally:
        stop_process(worker)


def test_redis_restart_loses_nothing(tmp_path: Path) -> None:
    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    make_bundle(layout.bundle_dir(SEQUENCE), frames=6)
    server = EmbeddedRedis(tmp_path / "redis")
    url = server.start()
    connection = connect(url)
    store, queue = JobStore(connection), job_queue(connection)
    worker = None
    restarted = EmbeddedRedis(tmp_path / "redis", port=server.port)
    try:
        jobs = [submit_direct(layout, store, queue, SEQUENCE, PACED) for _ in range(3)]
        worker = start_worker(layout.root, url, tmp_path / "w.log")
        wait_for(lambda: progress_frame(store, jobs[0]) >= 2, what="the first job running")
        server.stop()  # SIGTERM: Redis writes its AOF and exits
        time.sleep(1.0)
        restarted.start()  # same address: clients reconnect with backoff
        done = [
            wait_for(lambda j=j: finished_record(store, j), timeout=90.0, what=f"job {j}")
            for j in jobs
        ]
    finally:
        if worker is not None:
            stop_process(worker)
        connection.close()
        restarted.stop()
        server.stop()
    assert [d.state for d in done] == [JobState.succeeded] * 3, [d.error for d in done]
