"""End to end over HTTP with the real capture pipeline: a synthetic one-person bundle uploaded
to a uvicorn server, tracked by a worker process on a real Redis, results downloaded."""

from __future__ import annotations

import json
import signal
from pathlib import Path

import pytest
from service_fixtures import start_server, start_worker, stop_process

from client.client import TroupeClient
from server.auth import create_key
from worker.jobs.layout import DataLayout
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

pytest_plugins = ["conftest_service"]

pytestmark = pytest.mark.slow

FRAMES = 3
JOB_TIMEOUT_S = 180.0
#: Mean joint error of this tiny capture (128 px views), millimetres.
JOINT_ERROR_MM = 30.0


def test_capture_job_over_http(tmp_path: Path, redis_url: str) -> None:
    bundle = tmp_path / "bundle"
    synthesize(
        bundle,
        SynthOptions(
            persons=1, cameras=4, frames=FRAMES, width=128, height=128, motion="walk", seed=4
        ),
    )
    data = tmp_path / "data"
    server = start_server(data, redis_url, tmp_path / "server.log")
    worker = start_worker(data, redis_url, tmp_path / "worker.log")
    key = create_key(DataLayout(data).keys_file, "capture")[1]
    try:
        with TroupeClient(server.url, key) as client:
            seq = client.upload_sequence(bundle)
            job = client.submit(seq.id, options={"pipeline": "capture"})
            done = client.wait(job.id, timeout_s=JOB_TIMEOUT_S, poll_s=0.2)
            assert done.state.value == "succeeded", (done.error, server.log())
            out = tmp_path / "out"
            client.download_all(job.id, out)
    finally:
        stop_process(worker)
        stop_process(server.process, signal.SIGINT)
    tracks = json.loads((out / "tracks.json").read_text())
    assert len(tracks["frames"]) == FRAMES
    gt = json.loads((bundle / "ground_truth" / "joints.json").read_text())["persons"]["p1"]
    errors = []
    for i, frame in enumerate(tracks["frames"]):
        joints = frame["persons"]["p1"]["joints"]
        for name, pos in zip(gt["joint_names"], gt["positions"][i], strict=True):
            errors.append(sum((a - b) ** 2 for a, b in zip(joints[name], pos, strict=True)) ** 0.5)
    assert 1000 * sum(errors) / len(errors) < JOINT_ERROR_MM
    assert len(list((out / "labels").rglob("*.png"))) == 4 * FRAMES
