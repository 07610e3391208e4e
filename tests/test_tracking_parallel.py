"""Algorithm 2 with persons tracked in worker processes (worker/tracking/person_process.py):
the same tracks as in-process, exact checkpoint/resume, and no worker left behind."""

from __future__ import annotations

import os
import time
from pathlib import Path

import numpy as np
import pytest

from worker.bundle import load_bundle
from worker.synth.bundle_writer import SynthOptions, synthesize
from worker.tracking.person_process import PersonProcessError
from worker.tracking.run import SequenceTracker
from worker.tracking.settings import TrackingSettings

#: Frames tracked (frame 0 is the templates' pose).
FRAMES = 3
#: How long a stopped worker may take to disappear from the process table, seconds (a wait
#: bound, not a timing assertion).
EXIT_WAIT_S = 20.0


@pytest.fixture(scope="module")
def hug_bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("parallel") / "hug"
    synthesize(
        out,
        SynthOptions(
            persons=2, cameras=4, frames=FRAMES, width=96, height=96, motion="hug", seed=4
        ),
    )
    return out


def _settings(processes: int) -> TrackingSettings:
    return TrackingSettings(processes=processes)


def _run(bundle: Path, processes: int, frames: range) -> list[dict]:
    with SequenceTracker(load_bundle(bundle), None, _settings(processes)) as seq:
        return [seq.process(i)[1] for i in frames]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def _wait_gone(pids: list[int]) -> list[int]:
    deadline = time.monotonic() + EXIT_WAIT_S
    while time.monotonic() < deadline and any(_alive(p) for p in pids):
        time.sleep(0.05)
    return [p for p in pids if _alive(p)]


def _worker_pids(seq: SequenceTracker) -> list[int]:
    pids = list(seq._persons.pids)
    pool = seq.segmenter._pool
    if pool is not None:
        pool.submit(abs, 0).result()  # the pool starts its workers on first use
        pids += list(pool._processes)
    return pids


def _same(a: dict, b: dict) -> None:
    assert a.keys() == b.keys()
    for pid in a:
        np.testing.assert_array_equal(a[pid].theta, b[pid].theta)
        np.testing.assert_array_equal(a[pid].vertices, b[pid].vertices)
        np.testing.assert_array_equal(a[pid].limb_energies_mm2, b[pid].limb_energies_mm2)


def test_two_processes_track_like_one(hug_bundle):
    serial = _run(hug_bundle, 1, range(FRAMES))
    parallel = _run(hug_bundle, 2, range(FRAMES))
    for a, b in zip(serial, parallel, strict=True):
        _same(a, b)


def test_resume_under_two_processes_is_exact(hug_bundle):
    with SequenceTracker(load_bundle(hug_bundle), None, _settings(2)) as seq:
        seq.process(0)
        seq.process(1)
        arrays = seq.checkpoint()
        uninterrupted = seq.process(2)[1]
    with SequenceTracker(load_bundle(hug_bundle), None, _settings(2)) as seq:
        seq.resume(1, arrays)
        resumed = seq.process(2)[1]
    _same(uninterrupted, resumed)


def test_workers_gone_after_close_and_after_an_error(hug_bundle):
    seq = SequenceTracker(load_bundle(hug_bundle), None, _settings(2))
    pids = _worker_pids(seq)
    assert len(pids) == 4 and all(_alive(p) for p in pids)  # 2 persons + 2 view workers
    seq.close()
    seq.close()  # idempotent
    assert _wait_gone(pids) == []

    with pytest.raises(PersonProcessError, match="ValueError"):
        with SequenceTracker(load_bundle(hug_bundle), None, _settings(2)) as seq:
            pids = _worker_pids(seq)
            seq.process(0)
            images = seq._images(1)
            # Silhouettes for one camera of four: the worker's tracker raises.
            seq.trackers["p1"].step(images, [np.zeros(images[0].shape[:2], bool)])
    assert _wait_gone(pids) == []
