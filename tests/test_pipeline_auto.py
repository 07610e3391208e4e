"""`persons: auto` jobs (worker/capture/driver.py + worker/vision/initialisation/auto.py, issue 8): persons
found, sized and posed from frame 0, templates written into the job before frame 0, tracking
unchanged after that, and a resumed job reuses the initialisation instead of redoing it."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from worker.capture.driver import INITIALISATION_DIR, CaptureError, PersonsRequest, run_capture
from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Reduced search budget for the tiny bundle (the defaults are for real runs).
FAST_INIT = {"headings": 8, "top_seeds": 1, "iterations": 8, "particles": 120, "rounds": 1}
#: Mean joint error of the initialised pose at 160 x 160 with that budget, metres.
INIT_JOINT_ERROR_M = 0.08


@pytest.fixture(scope="module")
def bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("auto") / "b"
    synthesize(
        out,
        SynthOptions(persons=1, cameras=6, frames=3, width=160, height=160, motion="walk", seed=4),
    )
    shutil.rmtree(out / "templates")  # nothing but frames, masks and calibration
    return out


def _run(bundle: Path, job: Path, persons, start: int = 0, stop_after: int | None = None):
    progress = []
    result = run_capture(
        job,
        bundle,
        persons=persons,
        options={"initialisation": FAST_INIT, "tracking": {"refinement": {"enabled": False}}},
        start_frame=start,
        checkpoint_dir=job / "checkpoints",
        on_frame=progress.append,
        should_stop=lambda: stop_after is not None and len(progress) >= stop_after,
    )
    return result, progress


def test_persons_request_forms():
    def req(persons):
        r = PersonsRequest.from_job(persons)
        return r.initialise, sorted(str(p) for p in r.templates.values())

    assert req(None) == (None, [])
    assert req("auto") == ("auto", [])
    assert req(["auto"]) == (1, [])  # one person, given: not counted
    assert req(3) == (3, [])
    assert req(["a.glb", "auto"]) == (2, ["a.glb"])
    assert req(["a.glb", "b.glb"]) == (None, ["a.glb", "b.glb"])
    assert PersonsRequest.from_cli(["auto"]).initialise == "auto"
    assert PersonsRequest.from_cli(["2"]).initialise == 2
    assert PersonsRequest.from_cli(["p2", "p1"]).only == ["p2", "p1"]
    assert PersonsRequest.from_cli(None) == PersonsRequest()


def test_auto_job_initialises_then_tracks_and_resumes(bundle, tmp_path):
    job = tmp_path / "job"
    # Stop after frame 0 (progress: the initialisation, then frame 1 of 3).
    result, progress = _run(bundle, job, "auto", stop_after=2)
    assert result == {}
    assert progress[0].stage == "initialising" and progress[0].frame == 0
    assert progress[1].stage == "tracking" and progress[1].frame == 1
    init = job / INITIALISATION_DIR
    record = json.loads((init / "initialisation.json").read_text())
    assert list(record["persons"]) == ["p1"]
    template = init / "templates" / "p1.glb"
    assert template.is_file()
    stamp = template.stat().st_mtime_ns

    # The found template, posed at frame 0, is near the truth.
    from worker.vision.body.gltf_template import load_template

    t = load_template(template, name="p1")
    gt = json.loads((bundle / "ground_truth" / "joints.json").read_text())["persons"]["p1"]
    order = [gt["joint_names"].index(n) for n in t.skeleton.names]
    truth = np.asarray(gt["positions"][0])[order]
    joints = t.skeleton.joint_positions(t.skeleton.zero_pose())
    assert np.linalg.norm(joints - truth, axis=1).mean() < INIT_JOINT_ERROR_M

    # Resume at frame 1: the initialisation is reused as it is, the job runs to the end.
    result, progress = _run(bundle, job, "auto", start=1)
    assert template.stat().st_mtime_ns == stamp
    assert result["tracks"] == "tracks.json"
    doc = json.loads((job / "results" / "tracks.json").read_text())
    assert len(doc["frames"]) == 3
    assert set(doc["frames"][2]["persons"]) == {"p1"}
    assert progress[-1].frame == 3


def test_bad_count_refused(bundle, tmp_path):
    with pytest.raises(CaptureError, match="count"):
        _run(bundle, tmp_path / "job", 0)


def test_uploaded_templates_take_the_nearest_candidates():
    """Next to uploaded templates (posed at frame 0), only the other candidates are
    initialised: each template takes the candidate nearest its pelvis on the floor."""
    from types import SimpleNamespace

    from worker.vision.body.human_template import human_template
    from worker.vision.body.template import rereference
    from worker.vision.initialisation.auto import _match_fixed

    base = human_template()
    theta = base.skeleton.zero_pose()
    theta[:3] = [1.0, 0.5, 0.0]
    uploaded = {"actor": rereference(base, theta, name="actor")}
    candidates = [
        SimpleNamespace(centre_xy=np.array([-1.0, 0.0])),
        SimpleNamespace(centre_xy=np.array([0.95, 0.52])),
    ]
    assert _match_fixed(candidates, uploaded) == {"actor": 1}
    assert _match_fixed(candidates, {}) == {}


def test_a_count_above_the_persons_present_tracks_fewer_and_says_so(bundle, tmp_path):
    """Asked for 2 persons in a 1-person bundle, k-means cuts the one hull into halves closer
    than two trunks can be: the initialisation keeps one person and the job warns."""
    from worker.jobs.job_warnings import read_job_warnings

    job = tmp_path / "job"
    result, progress = _run(bundle, job, 2, stop_after=2)
    assert result == {} and progress[1].stage == "tracking"
    record = json.loads((job / INITIALISATION_DIR / "initialisation.json").read_text())
    assert list(record["persons"]) == ["p1"]
    (line,) = record["warnings"]
    assert line.startswith("persons: 2 asked, but frame 0 holds 1: with 2 the closest two stood")
    assert line.endswith("1 tracked")
    assert read_job_warnings(job) == [line]
