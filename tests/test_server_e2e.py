"""End to end over HTTP: a uvicorn server process and a worker process on a real Redis, the
Python client uploading a bundle, submitting, watching progress and downloading results, for
one and for two persons."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
from service_fixtures import (
    BOX_H,
    BOX_W,
    make_bundle,
    start_server,
    start_worker,
    stop_process,
)

from client.client import NotFound, TroupeClient
from server.auth import create_key
from worker.jobs.layout import DataLayout

pytest_plugins = ["conftest_service"]

pytestmark = pytest.mark.slow

FRAMES = 4
JOB_TIMEOUT_S = 60.0


@pytest.fixture
def service(tmp_path: Path, redis_url: str):
    data = tmp_path / "data"
    server = start_server(data, redis_url, tmp_path / "server.log")
    worker = start_worker(data, redis_url, tmp_path / "worker.log")
    key = create_key(DataLayout(data).keys_file, "e2e")[1]
    try:
        yield server, key
    finally:
        stop_process(worker)
        stop_process(server.process, signal.SIGINT)


@pytest.mark.parametrize("persons", [1, 2])
def test_upload_job_results(service, tmp_path: Path, persons: int) -> None:
    server, key = service
    bundle = make_bundle(tmp_path / "bundle", frames=FRAMES, boxes=persons)
    updates = []
    with TroupeClient(server.url, key) as client:
        assert client.health()["status"] == "ok"
        cal = client.upload_calibration(bundle / "calibration.json")
        sent = []
        seq = client.upload_sequence(bundle, calibration_id=cal.id, on_bytes=sent.append)
        assert seq.n_frames == FRAMES and sum(sent) == seq.size_bytes
        job = client.submit(
            seq.id,
            calibration_id=cal.id,
            persons=["auto"] * persons,
            options={"pipeline": "foreground", "min_frame_s": 0.1},
        )
        done = client.wait(job.id, timeout_s=JOB_TIMEOUT_S, poll_s=0.05, on_update=updates.append)
        assert done.state.value == "succeeded", (done.error, server.log())
        out = tmp_path / "out"
        files = client.download_all(job.id, out)
        with pytest.raises(NotFound):
            client.download(job.id, "../job.json", tmp_path / "x")
    assert len(files) == 1 + FRAMES * len(seq.cameras)
    summary = json.loads((out / "foreground.json").read_text())
    assert summary["foreground_pixels"]["cam00"] == [persons * BOX_W * BOX_H] * FRAMES
    assert summary["persons"] == ["auto"] * persons
    frames_seen = [u.progress.frame for u in updates if u.progress is not None]
    assert frames_seen == sorted(frames_seen) and frames_seen[-1] == FRAMES
    assert done.progress is not None and len(done.progress.persons) == persons
    assert done.progress.eta_s == 0.0
