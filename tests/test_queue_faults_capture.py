"""SIGKILL with the real capture pipeline (``pipeline: capture``, worker.capture.driver.run_capture):
a worker process tracking a tiny synthetic bundle is killed after at least one finished frame,
the lease reaper of a second worker puts the job back in the queue, the second worker resumes
from the last per-frame checkpoint, and the results equal an uninterrupted run's."""

from __future__ import annotations

import io
import json
import os
import signal
from pathlib import Path

import numpy as np
import pytest
from service_fixtures import (
    FAST_LEASE_TTL_S,
    FAST_REAP_INTERVAL_S,
    finished_record,
    progress_frame,
    results_tree,
    start_worker,
    stop_process,
    submit_direct,
    wait_for,
)

from api.jobs import JobState
from worker.jobs.connection import connect, job_queue
from worker.jobs.layout import DataLayout
from worker.jobs.settings import WorkerSettings
from worker.jobs.store import JobStore
from worker.queue.worker_main import run_worker
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

pytest_plugins = ["conftest_service"]

pytestmark = pytest.mark.slow

FRAMES = 3
SYNTH = SynthOptions(persons=1, cameras=4, frames=FRAMES, width=128, height=128, motion="walk",
                     seed=9)  # fmt: skip
SEQUENCE = "seq_00000000000000cc"
CAPTURE = {"pipeline": "capture", "tracking": {"global": {"iterations": 4, "max_particles": 60}}}
"""The paper's pipeline (local + global optimisation + surface refinement) with a smaller
particle optimiser, so the test stays short: frames 1 and 2 of this bundle run the global
optimisation, after the resume. About 8 s of tracking (a loaded 2-core machine)."""
JOB_TIMEOUT_S = 240.0
"""Seconds the resumed job may take to finish: lease expiry, a reaper scan, a worker start-up
(imports) and the remaining frames, on a loaded 2-core machine."""
SURFACE_TOL_M = 0.0
"""Largest difference of a refined vertex between the resumed and the uninterrupted run,
metres (the pipeline resumes exactly)."""
TIMING_FIELDS = ("seconds",)
"""Per-person fields of tracks.json that hold wall-clock timings (they differ run to run)."""


@pytest.fixture
def setup(tmp_path: Path, redis_url: str):
    layout = DataLayout(tmp_path / "data")
    layout.ensure()
    synthesize(layout.bundle_dir(SEQUENCE), SYNTH)
    connection = connect(redis_url)
    yield layout, JobStore(connection), job_queue(connection), redis_url
    connection.close()


def _tracks_without_timings(data: bytes) -> dict:
    doc = json.loads(data)
    for frame in doc["frames"]:
        for person in frame["persons"].values():
            for name in TIMING_FIELDS:
                person.pop(name, None)
    return doc


def _assert_same_results(a: dict[str, bytes], b: dict[str, bytes]) -> None:
    """Every result file byte for byte, but tracks.json without its timings and surfaces.npz
    to SURFACE_TOL_M."""
    assert sorted(a) == sorted(b)
    assert _tracks_without_timings(a["tracks.json"]) == _tracks_without_timings(b["tracks.json"])
    with np.load(io.BytesIO(a["surfaces.npz"])) as sa, np.load(io.BytesIO(b["surfaces.npz"])) as sb:
        assert sorted(sa.files) == sorted(sb.files)
        for key in sa.files:
            assert np.abs(sa[key] - sb[key]).max(initial=0.0) <= SURFACE_TOL_M, key
    differing = [
        name for name in a if name not in ("tracks.json", "surfaces.npz") and a[name] != b[name]
    ]
    assert differing == []


def test_sigkill_capture_worker_resumes_on_another(setup, tmp_path: Path) -> None:
    layout, store, queue, url = setup
    job_id = submit_direct(layout, store, queue, SEQUENCE, CAPTURE)
    first = start_worker(layout.root, url, tmp_path / "a.log")
    second = None
    try:
        wait_for(
            lambda: progress_frame(store, job_id) >= 1, timeout=JOB_TIMEOUT_S, what="frame 1 on A"
        )
        os.killpg(first.pid, signal.SIGKILL)  # the worker and any pool it started
        first.wait()
        killed_at = progress_frame(store, job_id)
        assert 1 <= killed_at < FRAMES, (killed_at, (tmp_path / "a.log").read_text())
        record = store.get(job_id)
        assert record is not None and record.state == JobState.running  # nobody knows yet
        second = start_worker(layout.root, url, tmp_path / "b.log")
        done = wait_for(
            lambda: finished_record(store, job_id),
            timeout=JOB_TIMEOUT_S + FAST_LEASE_TTL_S + 3 * FAST_REAP_INTERVAL_S,
            interval=0.2,
            what="the job to finish on worker B",
        )
    finally:
        stop_process(first, signal.SIGKILL)
        if second is not None:
            stop_process(second)
    assert done.state == JobState.succeeded, (done.error, (tmp_path / "b.log").read_text())
    assert done.attempts == 2 and done.generation == 2
    assert done.start_frames[0] == 0 and done.start_frames[1] in (killed_at, killed_at + 1)
    resumed = results_tree(layout.results_dir(job_id))

    reference_id = submit_direct(layout, store, queue, SEQUENCE, CAPTURE)
    run_worker(WorkerSettings(data_dir=layout.root, redis_url=url, log_level="WARNING"),
               burst=True)  # fmt: skip
    reference = store.get(reference_id)
    assert reference is not None and reference.state == JobState.succeeded, reference
    assert reference.start_frames == [0]
    uninterrupted = results_tree(layout.results_dir(reference_id))
    _assert_same_results(resumed, uninterrupted)
