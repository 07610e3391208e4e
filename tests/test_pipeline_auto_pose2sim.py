"""A one-frame upload of real footage through the capture driver (worker.capture, in process):
one Pose2Sim Demo_MultiPerson frame, 4 views, no plate, no masks, ``persons: auto``. The
learned foreground makes both performers foreground, so the initialisation finds the man and
the woman and poses them, and frame 0 is tracked."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
from learned_frames import pose2sim_bundle, shared_stage

from worker.capture.driver import INITIALISATION_DIR, run_capture
from worker.vision.body.gltf_template import load_template
from worker.vision.bundle import load_bundle

pytestmark = pytest.mark.slow

#: A small first-pose search budget (the defaults are for real runs: ~2 min here for two).
LEAN_INIT = {"headings": 4, "top_seeds": 1, "iterations": 4, "particles": 60, "rounds": 1}
#: The woman's and the man's heights, metres, and the tolerance (test_foreground_learned.py).
HEIGHTS_M, HEIGHT_TOL_M = (1.40, 1.72), 0.06
#: A first pose's projected mesh against the learned mask of the same person: in every view,
#: and on average over the views.
MIN_VIEW_IOU, MIN_MEAN_IOU = 0.60, 0.70
#: A person's tracked pelvis lies this close to his hull centre on the floor, metres.
PELVIS_TOL_M = 0.15
#: A first pose's median landmark reprojection error (tracks.json), px at 1088 x 1920: in
#: every view, and on average over the views (measured 18-66 and 21-34).
MAX_KEYPOINT_ERROR_PX, MAX_MEAN_KEYPOINT_ERROR_PX = 80.0, 45.0


def _mesh_view(camera, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(H, W) bool: the pixels the projected triangles (T, 3) of ``vertices`` (V, 3) m cover."""
    pixels, _ = camera.project_with_depth(np.asarray(vertices, np.float64))
    out = np.zeros((camera.height, camera.width), np.uint8)
    for triangle in np.round(pixels[faces] * 16).astype(np.int32):
        cv2.fillConvexPoly(out, triangle, 1, shift=4)  # one call each: no parity holes
    return out > 0


def test_a_one_frame_real_upload_gives_both_persons_and_a_first_pose(tmp_path: Path) -> None:
    root = pose2sim_bundle(tmp_path / "bundle", count=1)
    job = tmp_path / "job"
    job.mkdir()
    progress: list = []
    result = run_capture(
        job,
        root,
        persons="auto",
        options={
            "initialisation": LEAN_INIT,
            "tracking": {"refinement": {"enabled": False}, "processes": 1},
        },
        start_frame=0,
        checkpoint_dir=job / "checkpoints",
        on_frame=progress.append,
        should_stop=lambda: False,
    )
    assert result["tracks"] == "tracks.json"
    assert [p.stage for p in progress] == ["initialising", "tracking"]

    record = json.loads((job / INITIALISATION_DIR / "initialisation.json").read_text())
    assert record["warnings"] == []
    persons = record["persons"]
    assert sorted(persons) == ["p1", "p2"]
    heights = sorted(p["height_m"] for p in persons.values())
    for height, expected in zip(heights, HEIGHTS_M, strict=True):
        assert height == pytest.approx(expected, abs=HEIGHT_TOL_M)

    tracks = json.loads((job / "results" / "tracks.json").read_text())
    (frame,) = tracks["frames"]
    assert sorted(frame["persons"]) == ["p1", "p2"]
    for pid, person in persons.items():
        pelvis = np.asarray(frame["persons"][pid]["joints"]["pelvis"], float)
        assert np.linalg.norm(pelvis[:2] - person["centre_xy_m"]) < PELVIS_TOL_M, pid

    bundle = load_bundle(root)
    images = {cam: bundle.image(cam, 0) for cam in bundle.cameras}
    evidence = shared_stage().frame(("pose2sim-upload", 0), images)
    for pid in persons:
        template = load_template(job / INITIALISATION_DIR / "templates" / f"{pid}.glb", name=pid)
        ious = []
        for cam in bundle.cameras:
            drawn = _mesh_view(bundle.calibration.camera(cam), template.vertices, template.faces)
            own = [e.mask > 0.5 for e in evidence.found(cam).values()]
            ious.append(max(np.count_nonzero(drawn & m) / np.count_nonzero(drawn | m) for m in own))
        assert min(ious) >= MIN_VIEW_IOU, (pid, ious)
        assert np.mean(ious) >= MIN_MEAN_IOU, (pid, ious)

    # tracks.json records each person's landmark reprojection error in every view: the first
    # pose lies on the person, so his limb joints project near his own BlazePose landmarks.
    for pid in persons:
        errors = frame["persons"][pid]["keypoint_errors_px"]
        assert sorted(errors) == sorted(bundle.cameras), (pid, errors)
        assert max(errors.values()) <= MAX_KEYPOINT_ERROR_PX, (pid, errors)
        assert np.mean(list(errors.values())) <= MAX_MEAN_KEYPOINT_ERROR_PX, (pid, errors)
        # ... and the landmarks themselves, for the viewer: 33 per view, inside the image
        landmarks = frame["persons"][pid]["landmarks_px"]
        assert sorted(landmarks) == sorted(errors)
        for cam, marks in landmarks.items():
            camera = bundle.calibration.camera(cam)
            xy = np.array(marks)[:, :2]
            visible = np.array(marks)[:, 2] >= 0.5
            assert len(marks) == 33 and visible.sum() >= 12, (pid, cam)
            assert np.all((xy[visible] >= 0) & (xy[visible] <= [camera.width, camera.height]))
