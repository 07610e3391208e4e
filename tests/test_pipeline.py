"""The capture pipeline seam: checkpoints every frame, stops when asked, resumes exactly."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from worker.capture.driver import CaptureError, run_capture
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Surfaces of a resumed and an uninterrupted run, metres.
RESUME_TOL_M = 0.0


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipe") / "b"
    synthesize(
        out,
        SynthOptions(persons=1, cameras=4, frames=4, width=160, height=160, motion="walk", seed=9),
    )
    return out


@pytest.fixture(scope="module")
def pair_bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("pipe2") / "b"
    synthesize(
        out,
        SynthOptions(persons=2, cameras=4, frames=3, width=128, height=128, motion="hug", seed=2),
    )
    return out


def _run(bundle: Path, job: Path, start: int = 0, stop_after: int | None = None):
    progress = []

    def should_stop() -> bool:
        return stop_after is not None and len(progress) >= stop_after

    result = run_capture(
        job,
        bundle,
        persons=None,
        options={},
        start_frame=start,
        checkpoint_dir=job / "checkpoints",
        on_frame=progress.append,
        should_stop=should_stop,
    )
    return result, progress


def _without_timings(path: Path) -> dict:
    doc = json.loads(path.read_text())
    for f in doc["frames"]:
        for p in f["persons"].values():
            p.pop("seconds")
    return doc


def test_resume_equals_uninterrupted(bundle, tmp_path):
    full, progress = _run(bundle, tmp_path / "full")
    assert full["tracks"] == "tracks.json"
    assert [p.frame for p in progress] == [1, 2, 3, 4]
    stopped, _ = _run(bundle, tmp_path / "part", stop_after=2)
    assert stopped == {}
    resumed, progress = _run(bundle, tmp_path / "part", start=2)
    assert [p.frame for p in progress] == [3, 4]
    a = tmp_path / "full" / "results"
    b = tmp_path / "part" / "results"
    assert _without_timings(a / "tracks.json") == _without_timings(b / "tracks.json")
    sa, sb = np.load(a / "surfaces.npz"), np.load(b / "surfaces.npz")
    assert np.abs(sa["p1"] - sb["p1"]).max() <= RESUME_TOL_M
    labels = sorted(p.relative_to(a) for p in (a / "labels").rglob("*.png"))
    assert len(labels) == 4 * 4
    assert all((a / p).read_bytes() == (b / p).read_bytes() for p in labels)


def test_two_persons_resume_equals_uninterrupted(pair_bundle, tmp_path):
    """With segmentation (Sec. 5) in the loop: a job stopped after frame 1 and resumed gives
    the same tracks and label maps as an uninterrupted one."""
    _run(pair_bundle, tmp_path / "full")
    assert _run(pair_bundle, tmp_path / "part", stop_after=2)[0] == {}
    _run(pair_bundle, tmp_path / "part", start=2)
    a, b = tmp_path / "full" / "results", tmp_path / "part" / "results"
    assert _without_timings(a / "tracks.json") == _without_timings(b / "tracks.json")
    labels = sorted(p.relative_to(a) for p in (a / "labels").rglob("*.png"))
    assert len(labels) == 4 * 3
    assert all((a / p).read_bytes() == (b / p).read_bytes() for p in labels)
    import cv2

    values = set()
    for p in labels:
        values |= set(np.unique(cv2.imread(str(a / p), cv2.IMREAD_UNCHANGED)).tolist())
    assert values == {0, 1, 2}


def test_auto_persons_refused(bundle, tmp_path):
    # persons "auto" runs now (tests/test_pipeline_auto.py); a count of 0 is refused.
    with pytest.raises(CaptureError, match="auto"):
        run_capture(
            tmp_path,
            bundle,
            persons=0,
            options={},
            start_frame=0,
            checkpoint_dir=tmp_path / "c",
            on_frame=lambda p: None,
            should_stop=lambda: False,
        )
