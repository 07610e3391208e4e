"""Algorithm 2 with persons tracked in worker processes (worker/vision/tracking/person_process.py):
the same tracks as in-process, exact checkpoint/resume, and no worker left behind."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from worker.vision.bundle import load_bundle
from worker.vision.child_processes import process_exists
from worker.vision.segmentation.settings import SegmentationSettings
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.person_process import PersonProcessError
from worker.vision.tracking.sequence import SequenceTracker
from worker.vision.tracking.settings import TrackingSettings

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
    """Short optimisations (the same for both paths): the test is about where they run."""
    return TrackingSettings.model_validate(
        {
            "processes": processes,
            "local": {"iterations": 2},
            "global": {"iterations": 2, "max_particles": 20},
            "refinement": {"iterations": 1},
        }
    )


#: Fewer pose samples for the shape prior (Sec. 5.2.1), for speed.
SEGMENTATION = SegmentationSettings(prior={"n_samples": 20})


def _tracker(bundle: Path, processes: int) -> SequenceTracker:
    return SequenceTracker(load_bundle(bundle), None, _settings(processes), SEGMENTATION)


def _run(bundle: Path, processes: int, frames: range) -> list[dict]:
    """FrameEstimates (pid -> estimate) of the given frames, tracked from frame 0."""
    with _tracker(bundle, processes) as seq:
        return [seq.process(i)[1] for i in frames]


def _alive(pid: int) -> bool:
    return process_exists(pid)  # a zombie (exited, not reaped) counts as gone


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


def _same_appearance(seq: SequenceTracker, arrays: dict) -> None:
    """The resumed segmenter holds the checkpoint's appearance model, mixture for mixture."""
    from worker.vision.tracking.sequence import APPEARANCE_KEY

    saved = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith(APPEARANCE_KEY)}
    assert saved.keys() == {"counts", "weights", "means", "covariances", "part_fallback"}
    restored = seq.segmenter.appearance_arrays()
    assert restored.keys() == saved.keys()
    for name, value in saved.items():
        np.testing.assert_array_equal(restored[name], value)


def test_two_processes_track_like_one_and_resume_exactly(hug_bundle):
    serial = _run(hug_bundle, 1, range(FRAMES))
    with _tracker(hug_bundle, 2) as seq:
        parallel = [seq.process(0)[1], seq.process(1)[1]]
        arrays = seq.checkpoint()
        parallel.append(seq.process(2)[1])
    for a, b in zip(serial, parallel, strict=True):
        _same(a, b)
    seq = _tracker(hug_bundle, 2)
    pids = _worker_pids(seq)
    assert len(pids) == 4 and all(_alive(p) for p in pids)  # 2 persons + 2 view workers
    seq.resume(1, arrays)
    _same_appearance(seq, arrays)  # frame 2's EM starts from frame 1's mixtures again
    _same(parallel[2], seq.process(2)[1])
    seq.close()
    seq.close()  # idempotent
    assert _wait_gone(pids) == []


def test_workers_gone_after_an_error(hug_bundle):
    with pytest.raises(PersonProcessError, match="ValueError"):
        with _tracker(hug_bundle, 2) as seq:
            pids = _worker_pids(seq)
            seq.process(0)
            images = seq._images(1)
            # Silhouettes for one camera of four: the worker's tracker raises.
            seq.trackers["p1"].step(images, [np.zeros(images[0].shape[:2], bool)])
    assert _wait_gone(pids) == []


_KILLED_PARENT = """
import os, sys
from worker.vision.body.gltf_template import load_template
from worker.vision.bundle import load_bundle
from worker.vision.segmentation.segment import view_pool
from worker.vision.tracking.person_process import PersonProcesses
from worker.vision.tracking.settings import TrackingSettings

bundle = load_bundle(sys.argv[1])
path = bundle.templates["p1"]
persons = PersonProcesses(
    {"p1": (load_template(path, name="p1"), path)},
    {"p1": 1},
    list(bundle.calibration.cameras),
    TrackingSettings(),
    1,
)
pool = view_pool(1)
pool.submit(abs, 0).result()
print(" ".join(str(p) for p in persons.pids + list(pool._processes)), flush=True)
os.kill(os.getpid(), 9)
"""


def test_workers_exit_when_their_parent_is_killed(hug_bundle):
    """SIGKILL runs no finaliser: the workers notice that their parent is gone."""
    import subprocess
    import sys

    # Not subprocess.run: the workers inherit the stdout pipe, so its end never comes while
    # they live; read the one line, then reap the killed parent.
    child = subprocess.Popen(
        [sys.executable, "-c", _KILLED_PARENT, str(hug_bundle)],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
    )
    line = child.stdout.readline()
    assert child.wait() == -9
    child.stdout.close()
    pids = [int(p) for p in line.split()]
    assert len(pids) == 2
    assert _wait_gone(pids) == []


@pytest.fixture(scope="module")
def three_person_bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("parallel3") / "crossing"
    synthesize(
        out,
        SynthOptions(
            persons=3, cameras=4, frames=2, width=128, height=128, motion="crossing", seed=1
        ),
    )
    return out


def test_three_persons_on_two_processes_track_like_one(three_person_bundle):
    """Two persons share a worker: their calls go out one at a time (a worker writing a large
    answer reads nothing, so a second frame sent meanwhile would never arrive)."""
    serial = _run(three_person_bundle, 1, range(2))
    parallel = _run(three_person_bundle, 2, range(2))
    for a, b in zip(serial, parallel, strict=True):
        _same(a, b)


def test_default_processes_one_per_person_at_most_two_per_core(monkeypatch):
    """AUTO_PROCESSES: one person in-process, else a process per person up to two per core
    (a third person on two cores gets a process of his own instead of queueing behind one)."""
    import worker.vision.tracking.settings as settings_module

    monkeypatch.setattr(settings_module, "available_cores", lambda: 2)
    auto = TrackingSettings()
    assert [auto.worker_processes(n) for n in (1, 2, 3, 4, 5, 12)] == [1, 2, 3, 4, 4, 4]
    assert TrackingSettings(processes=3).worker_processes(5) == 3
    assert TrackingSettings(processes=1).worker_processes(3) == 1
