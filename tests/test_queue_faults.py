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


# ---------------------------------------------------------------------- Redis gone, server restart
UNAVAILABLE_WITHIN_S = 1.0
"""Seconds after Redis died within which every /v1 route answers 503 (acceptance bound)."""
REDIS_BACK_WITHIN_S = 5.0
"""Seconds after a SIGKILL within which the server has its embedded Redis back (acceptance)."""
PICKUP_WITHIN_S = 5.0
"""Seconds after a submit, following a server restart, within which a worker takes the job."""
DOWN_S = 25.0
"""How long the external Redis stays killed, seconds: longer than the retry budget of the
worker's connection (about 15 s), so the worker must wait for Redis rather than retry."""
SERVICE_FRAMES = 20
"""Frames of the paced jobs the service tests submit over HTTP."""
PLACEHOLDERS = {
    "calibration_id": "cal_0123456789abcdef",
    "template_id": "tpl_0123456789abcdef",
    "name": "foreground.json",
}


def _redis_pid(port: int) -> int | None:
    """Pid of the redis-server listening on 127.0.0.1:``port`` (from /proc: redis-server
    titles its process ``redis-server 127.0.0.1:<port>``), or None."""
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            title = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except OSError:
            continue
        if "redis-server" in title and f"127.0.0.1:{port}" in title.split():
            return int(entry.name)
    return None


def _operations(document: dict, ids: dict[str, str]) -> list[tuple[str, str, dict]]:
    """(method, path, httpx keyword arguments) of every /v1 operation of the OpenAPI
    document, path parameters filled from ``ids`` then PLACEHOLDERS."""
    found = []
    for template, operations in document["paths"].items():
        if not template.startswith("/v1"):
            continue
        path = template
        for name, value in {**PLACEHOLDERS, **ids}.items():
            path = path.replace("{" + name + "}", value)
        for method in operations:
            kwargs: dict = {}
            if method == "post" and template == "/v1/jobs":
                kwargs["json"] = {"sequence_id": ids["sequence_id"]}
            elif method == "post" and "{" not in template:
                kwargs["content"] = b"x"
            found.append((method.upper(), path, kwargs))
    return found


def _service_job(http, tmp_path: Path, frames: int = SERVICE_FRAMES) -> tuple[str, str]:
    """Upload a bundle and submit a paced foreground job over HTTP: (sequence id, job id)."""
    from service_fixtures import bundle_zip

    seq = http.post("/v1/sequences", content=bundle_zip(tmp_path, "svc", frames=frames))
    assert seq.status_code == 201, seq.text
    job = http.post("/v1/jobs", json={"sequence_id": seq.json()["id"], "options": PACED})
    assert job.status_code == 201, job.text
    return seq.json()["id"], job.json()["id"]


def _job(http, job_id: str) -> dict:
    response = http.get(f"/v1/jobs/{job_id}")
    return response.json() if response.status_code == 200 else {}


def _frames_done(http, job_id: str) -> int:
    return (_job(http, job_id).get("progress") or {}).get("frame", 0)


def _finished(http, job_id: str) -> dict | None:
    job = _job(http, job_id)
    return job if job.get("state") in ("succeeded", "failed", "cancelled") else None


def _assert_every_frame_once(layout: DataLayout, job_id: str, frames: int) -> None:
    """The results hold each frame exactly once: the summary and one label map per camera."""
    import json

    results = layout.results_dir(job_id)
    summary = json.loads((results / "foreground.json").read_text())
    assert summary["frames"] == [f"{i:06d}" for i in range(frames)], summary["frames"]
    for cam in summary["cameras"]:
        assert len(summary["foreground_pixels"][cam]) == frames
        labels = sorted(p.name for p in (results / "labels" / cam).iterdir())
        assert labels == [f"{i:06d}.png" for i in range(frames)], labels


def _client(url: str, layout: DataLayout, key: str | None = None):
    """httpx client of the server at ``url`` with ``key`` (None: a new key of ``layout``)."""
    import httpx

    from server.auth import create_key

    key = key or create_key(layout.keys_file, "faults")[1]
    return httpx.Client(base_url=url, headers={"X-API-Key": key}, timeout=30.0)


def test_redis_down_every_route_answers_503_and_the_job_resumes(tmp_path: Path) -> None:
    """An external Redis SIGKILLed mid-job and kept down past the clients' retries: every
    /v1 route answers 503 with Retry-After within a second, the worker waits instead of
    dying, and once Redis is back the job finishes from its checkpoint with every frame."""
    from service_fixtures import start_server

    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    redis_server = EmbeddedRedis(tmp_path / "redis")
    url = redis_server.start()
    restarted = EmbeddedRedis(tmp_path / "redis", port=redis_server.port)
    api = start_server(layout.root, url, tmp_path / "server.log")
    worker = start_worker(layout.root, url, tmp_path / "worker.log")
    try:
        with _client(api.url, layout) as http:
            seq_id, job_id = _service_job(http, tmp_path)
            document = http.get("/openapi.json").json()
            wait_for(lambda: _frames_done(http, job_id) >= 3, what="3 frames")
            redis_server.kill()
            killed = time.monotonic()
            # A route that needs no Redis itself answers 503 once the server knows.
            wait_for(
                lambda: http.get("/v1/calibrations").status_code == 503,
                timeout=UNAVAILABLE_WITHIN_S,
                interval=0.01,
                what="the server to notice",
            )
            noticed_s = time.monotonic() - killed
            answers = {}
            for method, path, kwargs in _operations(document, {"job_id": job_id,
                                                               "sequence_id": seq_id}):  # fmt: skip
                started = time.monotonic()
                response = http.request(method, path, **kwargs)
                answers[(method, path)] = (
                    response.status_code,
                    response.headers.get("retry-after"),
                    time.monotonic() - started,
                )
            health = http.get("/healthz")
            time.sleep(max(0.0, killed + DOWN_S - time.monotonic()))
            assert worker.poll() is None, (tmp_path / "worker.log").read_text()
            restarted.start()  # same port and AOF, as a supervisor would
            back = wait_for(
                lambda: http.get("/healthz").status_code == 200, timeout=10.0, what="healthz"
            )
            done = wait_for(
                lambda: _finished(http, job_id),
                timeout=DETECTION_BUDGET_S + SERVICE_FRAMES * FRAME_S * 3,
                interval=0.2,
                what="the job to finish",
            )
            alive_after = worker.poll() is None
    finally:
        stop_process(worker)
        stop_process(api.process)
        restarted.stop()
        redis_server.stop()
    print(f"503 on every route {noticed_s:.3f} s after the kill; slowest answer "
          f"{max(a[2] for a in answers.values()):.3f} s")  # fmt: skip
    assert len(answers) >= 15, sorted(answers)
    for operation, (status, retry_after, seconds) in answers.items():
        assert status == 503 and retry_after == "2", (operation, status, retry_after)
        assert seconds < UNAVAILABLE_WITHIN_S, (operation, seconds)
    assert health.status_code == 503 and health.headers["retry-after"] == "2"
    assert back and alive_after, (tmp_path / "worker.log").read_text()
    assert done["state"] == "succeeded", (done, (tmp_path / "worker.log").read_text())
    assert done["attempts"] >= 2  # it resumed after Redis came back
    _assert_every_frame_once(layout, job_id, SERVICE_FRAMES)


def test_embedded_redis_sigkill_is_restarted_and_the_job_finishes(tmp_path: Path) -> None:
    """The server's embedded Redis SIGKILLed mid-job: the server restarts it from its AOF on
    the same port within REDIS_BACK_WITHIN_S, answers only 200 or 503 (with Retry-After)
    meanwhile, and the job finishes with every frame once, on the same worker process."""
    from service_fixtures import start_server

    from worker.jobs.embedded_redis import published_url, recorded_port

    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    api = start_server(layout.root, None, tmp_path / "server.log")
    worker = start_worker(layout.root, None, tmp_path / "worker.log")
    try:
        with _client(api.url, layout) as http:
            _, job_id = _service_job(http, tmp_path)
            wait_for(lambda: _frames_done(http, job_id) >= 3, what="3 frames")
            port = recorded_port(layout.redis_dir)
            pid, url = _redis_pid(port), published_url(layout.redis_dir)
            assert pid is not None and url == f"redis://127.0.0.1:{port}/0"
            os.kill(pid, signal.SIGKILL)
            killed = time.monotonic()
            seen = []
            deadline = killed + REDIS_BACK_WITHIN_S + 10.0  # bounded; the bound is asserted
            back_s = None
            while time.monotonic() < deadline:
                response = http.get(f"/v1/jobs/{job_id}")
                seen.append((response.status_code, response.headers.get("retry-after")))
                if http.get("/healthz").status_code == 200 and response.status_code == 200:
                    back_s = time.monotonic() - killed
                    break
                time.sleep(0.02)
            new_pid = _redis_pid(port)
            done = wait_for(
                lambda: _finished(http, job_id),
                timeout=DETECTION_BUDGET_S + SERVICE_FRAMES * FRAME_S * 3,
                interval=0.2,
                what="the job to finish",
            )
            alive_after = worker.poll() is None
    finally:
        stop_process(worker)
        stop_process(api.process)
    print(f"embedded redis back {back_s} s after SIGKILL; answers {sorted(set(seen))}")
    assert back_s is not None and back_s < REDIS_BACK_WITHIN_S, (back_s, api.log())
    assert new_pid is not None and new_pid != pid
    assert recorded_port(layout.redis_dir) == port
    assert {status for status, _ in seen} <= {200, 503}, seen
    assert all(retry == "2" for status, retry in seen if status == 503), seen
    assert done["state"] == "succeeded", (done, (tmp_path / "worker.log").read_text())
    assert alive_after, (tmp_path / "worker.log").read_text()
    _assert_every_frame_once(layout, job_id, SERVICE_FRAMES)


def test_server_restart_worker_picks_up_new_job(tmp_path: Path) -> None:
    """The server (and with it its embedded Redis) restarted while a worker runs: Redis is
    back at the data dir's one address, and a job submitted afterwards is taken by that same
    worker within PICKUP_WITHIN_S."""
    from service_fixtures import bundle_zip, start_server

    from worker.jobs.embedded_redis import published_url

    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    api = start_server(layout.root, None, tmp_path / "server.log")
    url_before = published_url(layout.redis_dir)
    worker = start_worker(layout.root, None, tmp_path / "worker.log")
    again = None
    try:
        with _client(api.url, layout) as http:
            seq = http.post("/v1/sequences", content=bundle_zip(tmp_path, frames=4)).json()
            key = http.headers["X-API-Key"]
        time.sleep(2.0)  # the worker has joined and waits for jobs
        stop_process(api.process)  # SIGTERM: a clean shutdown (Redis writes its AOF)
        assert "Application shutdown complete." in api.log(), api.log()
        again = start_server(layout.root, None, tmp_path / "server2.log")
        url_after = published_url(layout.redis_dir)
        with _client(again.url, layout, key) as http:
            body = {"sequence_id": seq["id"], "options": {"pipeline": "foreground"}}
            created = http.post("/v1/jobs", json=body)
            submitted = time.monotonic()
            assert created.status_code == 201, created.text
            job = created.json()
            wait_for(
                lambda: _job(http, job["id"]).get("state") != "queued",
                timeout=PICKUP_WITHIN_S,
                interval=0.02,
                what="the worker to take the job",
            )
            pickup_s = time.monotonic() - submitted
            done = wait_for(lambda: _finished(http, job["id"]), what="the job to finish")
        alive = worker.poll() is None
    finally:
        stop_process(worker)
        if again is not None:
            stop_process(again.process)
        stop_process(api.process)
    print(f"job taken {pickup_s:.3f} s after the submit that followed the server restart")
    assert published_url(layout.redis_dir) is None  # removed on the clean stop
    assert url_before is not None and url_after == url_before
    assert alive and done["state"] == "succeeded", (done, (tmp_path / "worker.log").read_text())
