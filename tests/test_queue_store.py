"""Job records, leases, the reaper, checkpoints and progress against a real Redis."""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest
from rq.job import Job

from api.jobs import JobState
from api.progress import FrameProgress
from worker.jobs.checkpoints import (
    finished_frames,
    last_finished_frame,
    resume_frame,
    save_checkpoint,
)
from worker.jobs.connection import connect, job_queue
from worker.jobs.progress import ProgressTracker, as_frame_progress
from worker.jobs.store import JobRecord, JobStore, new_job_id, rq_job_id, utcnow
from worker.queue.reaper import reap
from worker.vision.files import write_atomic

pytest_plugins = ["conftest_service"]

ETA_TOL_S = 1e-9
LEASE_TTL_S = 0.3


@pytest.fixture
def store_queue(redis_url: str):
    connection = connect(redis_url)
    yield JobStore(connection), job_queue(connection, "test")
    connection.close()


def _record(owner: str = "alice") -> JobRecord:
    return JobRecord(
        id=new_job_id(),
        state=JobState.queued,
        created_at=utcnow(),
        sequence_id="seq_1",
        owner=owner,
    )


def test_create_enqueues_json_task(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)
    assert record.generation == 1 and record.rq_job_id == rq_job_id(record.id, 1)
    assert queue.job_ids == [record.rq_job_id]
    raw = store.redis.hget(f"rq:job:{record.rq_job_id}", "data")
    assert raw is not None
    job = Job.fetch(record.rq_job_id, connection=store.redis, serializer=queue.serializer)
    assert job.func_name == "worker.queue.tasks.run_job"
    assert job.args == [record.id, 1]
    assert store.active_ids() == [record.id]
    assert [r.id for r in store.list_owned("alice")] == [record.id]
    assert store.list_owned("bob") == []
    assert store.get_owned(record.id, "bob") is None


def test_update_is_transactional(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)

    def interfere(rec: JobRecord, _pipe) -> JobRecord:
        if rec.attempts == 0:  # another writer changes the record mid-transaction, once
            other = store.get(rec.id)
            assert other is not None
            other.attempts = 10
            store.redis.set(store.job_key(rec.id), other.model_dump_json())
        rec.attempts += 1
        return rec

    updated = store.update(record.id, interfere)
    assert updated.attempts == 11  # retried on the changed record: no lost update
    finished = store.update(record.id, lambda r, p: r.model_copy(update={"state": JobState.failed}))
    assert finished.state == JobState.failed and store.active_ids() == []


def test_lease_acquire_refresh_release(store_queue) -> None:
    store, _ = store_queue
    token = store.acquire_lease("job_x", LEASE_TTL_S)
    assert token is not None
    assert store.acquire_lease("job_x", LEASE_TTL_S) is None
    assert store.refresh_lease("job_x", token, LEASE_TTL_S)
    assert not store.refresh_lease("job_x", "not-mine", LEASE_TTL_S)
    assert not store.release_lease("job_x", "not-mine")
    assert store.release_lease("job_x", token)
    assert store.lease_holder("job_x") is None
    token = store.acquire_lease("job_x", LEASE_TTL_S)
    time.sleep(LEASE_TTL_S * 2)
    assert store.lease_holder("job_x") is None
    assert not store.refresh_lease("job_x", token, LEASE_TTL_S)


def _mark_running(store: JobStore, job_id: str, attempts: int = 1) -> None:
    def change(rec: JobRecord, _pipe) -> JobRecord:
        rec.state, rec.attempts = JobState.running, attempts
        return rec

    store.update(job_id, change)


def test_reaper_requeues_running_job_without_lease(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)
    queue.empty()
    _mark_running(store, record.id)
    token = store.acquire_lease(record.id, 30.0)
    assert (
        reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S).requeued == []
    )  # lease held: left alone
    store.release_lease(record.id, token)
    report = reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S)
    assert report.requeued == [record.id]
    again = store.get(record.id)
    assert again is not None and again.state == JobState.queued and again.generation == 2
    assert queue.job_ids == [rq_job_id(record.id, 2)]
    assert reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S).requeued == []


def test_reaper_fails_after_max_attempts(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)
    _mark_running(store, record.id, attempts=3)
    report = reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S)
    assert report.failed == [record.id]
    failed = store.get(record.id)
    assert failed is not None and failed.state == JobState.failed
    assert failed.error is not None and "worker lost 3 times" in failed.error


def test_reaper_reenqueues_lost_queue_entry(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)
    assert reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S).reenqueued == []
    store.redis.delete(f"rq:job:{record.rq_job_id}")  # as if lost with a Redis crash
    queue.empty()
    report = reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S)
    assert report.reenqueued == [record.id]
    assert queue.job_ids == [rq_job_id(record.id, 2)]


def test_reaper_reenqueues_job_started_by_a_dead_worker(store_queue) -> None:
    store, queue = store_queue
    record = store.create(_record(), queue)
    job = queue.dequeue_any([queue], None, connection=store.redis, serializer=queue.serializer)
    assert job is not None
    rq_job = job[0]
    rq_job.set_status("started")
    rq_job.started_at = utcnow()
    rq_job.save()
    assert reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S).reenqueued == []
    time.sleep(LEASE_TTL_S * 2)  # no lease was ever taken: the worker died before starting
    report = reap(store, queue, max_attempts=3, lease_ttl_s=LEASE_TTL_S)
    assert report.reenqueued == [record.id]
    assert queue.job_ids == [rq_job_id(record.id, 2)]


def test_checkpoints_atomic_and_resume(tmp_path: Path) -> None:
    assert resume_frame(tmp_path / "none") == 0
    for i in (0, 1, 2):
        save_checkpoint(tmp_path, i, {"frame": i})
    (tmp_path / ".000003.json.abc.tmp").write_text("{torn")  # a write cut short
    assert finished_frames(tmp_path) == [0, 1, 2]
    assert last_finished_frame(tmp_path) == 2 and resume_frame(tmp_path) == 3
    assert json.loads((tmp_path / "000002.json").read_text()) == {"frame": 2}
    write_atomic(tmp_path / "x.bin", b"abc")
    assert (tmp_path / "x.bin").read_bytes() == b"abc"
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".x.bin")]


def test_progress_eta_from_frame_durations(store_queue) -> None:
    store, _ = store_queue
    now = [100.0]
    tracker = ProgressTracker(store, "job_p", elapsed_before_s=5.0, clock=lambda: now[0])
    now[0] += 2.0
    first = tracker.report(FrameProgress(stage="s", frame=1, n_frames=5))
    assert abs(first.eta_s - 2.0 * 4) < ETA_TOL_S
    now[0] += 4.0
    second = tracker.report({"stage": "s", "frame": 2, "n_frames": 5, "persons": {"p1": "ok"}})
    assert abs(second.eta_s - 3.0 * 3) < ETA_TOL_S  # mean of 2 s and 4 s, 3 frames left
    assert abs(second.elapsed_s - 11.0) < ETA_TOL_S
    assert second.persons[0].person == "p1" and second.persons[0].state == "ok"
    stored = store.progress("job_p")
    assert stored is not None and stored.frame == 2


def test_frame_progress_from_objects() -> None:
    class Report:
        stage, frame, n_frames = "tracking", 4, 9
        persons = [{"person": "a", "state": "tracked", "residual_m": 0.01}]

    fp = as_frame_progress(Report())
    assert fp.frame == 4 and fp.persons[0].residual_m == pytest.approx(0.01, abs=1e-12)


def test_pipeline_warnings_join_the_record_once(store_queue, tmp_path: Path) -> None:
    from worker.jobs.job_warnings import JOB_WARNINGS_FILE, add_job_warnings
    from worker.queue.tasks import _merge_warnings

    store, queue = store_queue
    record = _record()
    record.warnings = ["cameras/c0/000000.png: frames cropped"]
    record = store.create(record, queue)
    _mark_running(store, record.id)
    job_dir = tmp_path / "job"
    _merge_warnings(store, record.id, record.generation, job_dir)  # no file: nothing changes
    assert store.get(record.id).warnings == record.warnings
    add_job_warnings(job_dir, ["persons: 2 asked, but frame 0 holds 1"])
    add_job_warnings(job_dir, ["persons: 2 asked, but frame 0 holds 1", "masks repaired"])
    assert json.loads((job_dir / JOB_WARNINGS_FILE).read_text()) == [
        "persons: 2 asked, but frame 0 holds 1",
        "masks repaired",
    ]
    for _ in range(2):  # after every frame: a line is added once
        _merge_warnings(store, record.id, record.generation, job_dir)
    assert store.get(record.id).warnings == [
        "cameras/c0/000000.png: frames cropped",
        "persons: 2 asked, but frame 0 holds 1",
        "masks repaired",
    ]
    _merge_warnings(store, record.id, record.generation + 1, job_dir)  # a stale generation
    assert len(store.get(record.id).warnings) == 3
