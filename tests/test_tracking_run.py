"""`troupe track` / `troupe eval` end to end on a small synthetic single-person bundle."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from api.tracks import FrameTracks, PersonFrame, PersonInfo, TracksDocument
from worker.capture.driver import track_bundle
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.tracking.evaluate import evaluate

#: Mean joint error on this tiny bundle (200 px views; 400 px give ~3 mm), millimetres.
SMALL_BUNDLE_JOINT_ERROR_MM = 20.0
EVAL_SELF_TOL_MM = 1e-6
#: Fraction of the true silhouette pixels the tracker's silhouette covers (masks given).
SMALL_BUNDLE_LABEL_ACCURACY = 0.95


@pytest.fixture(scope="module")
def walk_bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("track") / "walk"
    synthesize(
        out,
        SynthOptions(persons=1, cameras=6, frames=4, width=200, height=200, motion="walk", seed=5),
    )
    return out


def test_track_then_eval(walk_bundle, tmp_path):
    doc = track_bundle(walk_bundle, tmp_path)
    data = json.loads((tmp_path / "tracks.json").read_text())
    joints = data["frames"][2]["persons"]["p1"]["joints"]
    assert set(joints) == set(doc.persons["p1"].joint_names)
    assert all(len(v) == 3 for v in joints.values())
    assert data["settings"]["global"]["iterations"] == 15
    surfaces = np.load(tmp_path / "surfaces.npz")
    assert surfaces["p1"].shape == (4, doc.persons["p1"].n_vertices, 3)
    report = evaluate(walk_bundle, tmp_path)
    assert report["frames"] == 4
    assert report["lost_frames"] == []
    assert report["joint_error_mm"]["mean"] < SMALL_BUNDLE_JOINT_ERROR_MM
    assert (tmp_path / "error_over_time.png").exists()
    on_disk = json.loads((tmp_path / "report.json").read_text())
    assert set(on_disk["joint_error_mm"]) == {"mean", "std", "p95", "max"}
    assert "vertex_error_mm" in on_disk and "mean" in on_disk["vertex_error_mm"]
    # troupe track writes the person maps; one person: accuracy = silhouette coverage.
    assert (tmp_path / "labels" / "cam00" / "000003.png").is_file()
    assert on_disk["label_accuracy"]["overall"] > SMALL_BUNDLE_LABEL_ACCURACY
    assert on_disk["identity_swaps"]["count"] == 0


def test_eval_of_ground_truth_is_zero(walk_bundle, tmp_path):
    gt = json.loads((walk_bundle / "ground_truth" / "joints.json").read_text())
    p = gt["persons"]["p1"]
    frames = [
        FrameTracks(
            index=i,
            frame=f"{i:06d}",
            persons={
                "p1": PersonFrame(theta=[0.0], joints=dict(zip(p["joint_names"], pos, strict=True)))
            },
        )
        for i, pos in enumerate(p["positions"])
    ]
    doc = TracksDocument(
        software_version="test",
        persons={
            "p1": PersonInfo(
                template="templates/p1.glb",
                joint_names=p["joint_names"],
                joint_parents=[-1] * len(p["joint_names"]),
                dof_names=[],
                n_vertices=0,
            )
        },
        frames=frames,
        surfaces=None,
    )
    (tmp_path / "tracks.json").write_text(doc.model_dump_json())
    report = evaluate(walk_bundle, tmp_path, plots=False)
    assert report["joint_error_mm"]["max"] < EVAL_SELF_TOL_MM
    assert report["lost_frames"] == []
