"""tracks.json + surfaces.npz (read, write, validation), ground-truth tracks from a synthetic
bundle, and export_results writing every result file."""

from __future__ import annotations

import json

import numpy as np
import pytest

from worker.vision.export.ground_truth_tracks import JOINT_MATCH_TOL_M, rest_pose_globals
from worker.vision.export.tracks_io import (
    TracksError,
    person_arrays,
    read_surfaces,
    read_tracks,
    validate_tracks,
    write_tracks,
)

#: Ground-truth joints re-derived from poses.npz vs joints.json, metres (the module's bound).
GT_JOINT_TOL_M = JOINT_MATCH_TOL_M
#: Joints of result.glb / BVH read back vs tracks.json, metres (issue 6: 1e-5 m and 1 mm).
GLB_JOINT_TOL_M = 1e-5
BVH_JOINT_TOL_M = 1e-3
#: Rigid transforms at the reference pose, unit-less.
EXACT_TOL = 1e-9
BUNDLE = dict(persons=2, cameras=4, frames=5, width=96, height=72, motion="hug")


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    from worker.vision.synth.bundle_writer import SynthOptions, synthesize

    out = tmp_path_factory.mktemp("tracks") / "bundle"
    synthesize(out, SynthOptions(**BUNDLE))
    return out


@pytest.fixture(scope="module")
def gt(bundle):
    from worker.vision.export.ground_truth_tracks import ground_truth_tracks

    return ground_truth_tracks(bundle)


def test_ground_truth_tracks_match_bundle(bundle, gt):
    tracks, surfaces, templates = gt
    doc = json.loads((bundle / "ground_truth" / "joints.json").read_text())
    assert sorted(tracks.persons) == sorted(doc["persons"])
    assert len(tracks.frames) == BUNDLE["frames"]
    assert tracks.up == [0.0, 0.0, 1.0] and tracks.fps == doc["fps"]
    for pid, template in templates.items():
        theta, joints, present = person_arrays(tracks, pid)
        assert present.all()
        stored = np.asarray(doc["persons"][pid]["positions"])
        assert np.abs(joints - stored).max() == 0.0  # tracks.json keeps the stored joints
        fk = template.skeleton.joint_positions(theta)
        assert np.abs(fk - stored).max() < GT_JOINT_TOL_M
        assert np.abs(theta[0]).max() < EXACT_TOL  # frame 0 is the template's reference pose
        assert surfaces[pid].shape == (BUNDLE["frames"], template.n_vertices, 3)
        assert tracks.persons[pid].joint_names == template.skeleton.names


def test_rest_pose_globals_at_frame_zero_are_the_reference(gt, bundle):
    _, _, templates = gt
    poses = np.load(bundle / "ground_truth" / "poses.npz")
    template = templates["p1"]
    G = rest_pose_globals(template, poses["p1"][0], poses["p1"][0])
    assert np.abs(G - template.metadata["reference_globals"]).max() < EXACT_TOL
    with pytest.raises(TracksError, match="theta_rest_f"):
        rest_pose_globals(template, poses["p1"][0], poses["p1"][0][:5])


def test_tracks_round_trip(gt, tmp_path):
    tracks, surfaces, _ = gt
    path = write_tracks(tmp_path, tracks, surfaces)
    assert path.name == "tracks.json"
    back = read_tracks(tmp_path)
    assert back == tracks
    loaded = read_surfaces(tmp_path / "surfaces.npz")
    for pid, s in surfaces.items():
        assert loaded[pid].dtype == np.float32
        assert np.array_equal(loaded[pid], s)
    first = (tmp_path / "surfaces.npz").read_bytes()
    write_tracks(tmp_path, tracks, surfaces)
    assert (tmp_path / "surfaces.npz").read_bytes() == first  # deterministic bytes


def test_validation_names_the_problem(gt):
    tracks, surfaces, _ = gt
    pf = tracks.frames[1].persons["p1"]
    bad = tracks.model_copy(deep=True)
    bad.frames[1].persons["p1"] = pf.model_copy(update={"theta": pf.theta[:-1]})
    with pytest.raises(TracksError, match=r"frames\[1\].*theta"):
        validate_tracks(bad)
    bad = tracks.model_copy(deep=True)
    bad.frames[0].persons["ghost"] = pf
    with pytest.raises(TracksError, match="unknown person 'ghost'"):
        validate_tracks(bad)
    bad = tracks.model_copy(deep=True)
    bad.frames[2].persons["p1"] = pf.model_copy(update={"joints": {"pelvis": [0, 0, 0]}})
    with pytest.raises(TracksError, match="joints"):
        validate_tracks(bad)
    bad = tracks.model_copy(deep=True)
    bad.frames[2].index = 0
    with pytest.raises(TracksError, match="does not increase"):
        validate_tracks(bad)
    with pytest.raises(TracksError, match=r"surfaces\['p1'\]"):
        validate_tracks(tracks, {"p1": surfaces["p1"][1:]})
    with pytest.raises(TracksError, match="no such file"):
        read_tracks("/nonexistent/tracks.json")


def test_person_arrays_hold_the_last_pose_seen(gt):
    tracks, _, _ = gt
    gappy = tracks.model_copy(deep=True)
    del gappy.frames[0].persons["p2"]
    del gappy.frames[3].persons["p2"]
    theta, joints, present = person_arrays(gappy, "p2")
    full, _, _ = person_arrays(tracks, "p2")
    assert present.tolist() == [False, True, True, False, True]
    assert np.array_equal(theta[0], full[1])  # before it appears: the first pose
    assert np.array_equal(theta[3], full[2])  # a gap: the last pose seen
    assert np.array_equal(theta[4], full[4])


def test_export_results_writes_every_file(bundle, gt, tmp_path):
    from worker.vision.bundle import load_bundle
    from worker.vision.calibration import read_calibration
    from worker.vision.export.label_maps import read_label_images
    from worker.vision.export.results import export_results

    tracks, surfaces, templates = gt
    doc = json.loads((bundle / "ground_truth" / "joints.json").read_text())
    truth = {p: np.asarray(v["positions"]) for p, v in doc["persons"].items()}
    names = export_results(
        tmp_path, tracks, surfaces, templates, read_calibration(bundle / "calibration.json"),
        read_label_images(bundle / "ground_truth" / "labels"), bundle=load_bundle(bundle),
        ground_truth_joints=truth,
    )  # fmt: skip
    main = ["tracks.json", "surfaces.npz", "result.glb", "person_p1.bvh", "person_p2.bvh"]
    assert names[:5] == main
    assert {"calibration.json", "quality.json", "label_maps/cam00/000000.png"} <= set(names)
    for name in names:
        assert (tmp_path / name).is_file()
    n_images = BUNDLE["cameras"] * BUNDLE["frames"]
    assert len(list((tmp_path / "frames").rglob("*.jpg"))) == n_images
    assert len(list((tmp_path / "label_maps").rglob("*.png"))) == n_images
    quality = json.loads((tmp_path / "quality.json").read_text())
    assert quality["frames"] == [f"{i:06d}" for i in range(BUNDLE["frames"])]
    for p in quality["persons"].values():
        assert max(p["gt_joint_error_max_mm"]) == 0.0
        assert p["global_optimisation"] == [False] * BUNDLE["frames"]
        assert p["color"].startswith("#") and len(p["color"]) == 7


def test_export_results_colourises_the_pipelines_raw_labels(bundle, gt, tmp_path):
    """No label maps given: the raw maps the pipeline wrote under labels/ are colourised."""
    import cv2

    from worker.vision.calibration import read_calibration
    from worker.vision.export.label_maps import label_map_rgba
    from worker.vision.export.results import export_results

    tracks, surfaces, templates = gt
    raw = tmp_path / "labels" / "cam00"
    raw.mkdir(parents=True)
    person = cv2.imread(str(bundle / "ground_truth" / "labels" / "cam00" / "000001.png"), -1)
    cv2.imwrite(str(raw / "000001.png"), person)
    names = export_results(
        tmp_path, tracks, surfaces, templates, read_calibration(bundle / "calibration.json")
    )
    assert "label_maps/cam00/000001.png" in names
    bgra = cv2.imread(str(tmp_path / "label_maps" / "cam00" / "000001.png"), -1)
    assert np.array_equal(cv2.cvtColor(bgra, cv2.COLOR_BGRA2RGBA), label_map_rgba(person))
    assert not (tmp_path / "frames").exists()


@pytest.mark.slow
def test_exports_of_real_tracker_output(bundle, tmp_path):
    """The tracker's own tracks.json (worker.capture.driver.track_bundle, 2 frames) exports and reads back."""
    from worker.capture.driver import track_bundle
    from worker.vision.body.gltf_template import load_template
    from worker.vision.calibration import read_calibration
    from worker.vision.export.bvh_export import bvh_world_positions, depth_first_order
    from worker.vision.export.gltf_result import read_joint_tracks
    from worker.vision.export.results import export_results
    from worker.vision.synth.bvh import read_bvh

    track_bundle(bundle, tmp_path / "tracked", frames=2)
    tracks = read_tracks(tmp_path / "tracked")
    surfaces = read_surfaces(tmp_path / "tracked" / "surfaces.npz")
    validate_tracks(tracks, surfaces)
    templates = {p: load_template(bundle / i.template, name=p) for p, i in tracks.persons.items()}
    out = tmp_path / "results"
    export_results(out, tracks, surfaces, templates, read_calibration(bundle / "calibration.json"))
    glb_joints = read_joint_tracks(out / "result.glb")
    for pid, template in templates.items():
        _, joints, _ = person_arrays(tracks, pid)
        assert np.abs(glb_joints[pid] - joints).max() < GLB_JOINT_TOL_M
        motion = read_bvh(out / f"person_{pid}.bvh")
        order = depth_first_order(template.skeleton.parents)
        assert (
            np.abs(bvh_world_positions(motion, order, tracks.up) - joints).max() < BVH_JOINT_TOL_M
        )


def test_footage_for_the_viewer_comes_from_videos_jpegs_and_cropped_frames(tmp_path):
    """copy_footage reads through the Bundle: an mp4 camera, a JPEG camera and a camera 3 px
    wider than calibrated (cropped) all give the calibrated-size frames the viewer shows."""
    import cv2
    from PIL import Image

    from worker.vision.bundle import load_bundle
    from worker.vision.calibration import write_calibration_json
    from worker.vision.calibration.ring import synthetic_ring
    from worker.vision.export.results import copy_footage

    width, height, n_frames, step = 64, 48, 3, 60
    cal = synthetic_ring(3, width, height)
    root = tmp_path / "bundle"
    (root / "cameras").mkdir(parents=True)
    write_calibration_json(cal, root / "calibration.json")
    video, jpeg, wide = cal.names
    writer = cv2.VideoWriter(
        str(root / "cameras" / f"{video}.mp4"), cv2.VideoWriter_fourcc(*"mp4v"), 10.0,
        (width, height),
    )  # fmt: skip
    for i in range(n_frames):
        writer.write(np.full((height, width, 3), step * (i + 1), np.uint8))
    writer.release()
    for cam, extra, suffix in ((jpeg, 0, ".jpg"), (wide, 3, ".png")):
        (root / "cameras" / cam).mkdir()
        for i in range(n_frames):
            frame = np.full((height, width + extra, 3), step * (i + 1), np.uint8)
            Image.fromarray(frame).save(root / "cameras" / cam / f"{i:06d}{suffix}")
    bundle = load_bundle(root, size_mismatch="crop")
    out = tmp_path / "results"
    assert copy_footage(bundle, out, [0, 2]) == 6
    for cam in cal.names:
        for i in (0, 2):
            image = cv2.imread(str(out / "frames" / cam / f"{i:06d}.jpg"))
            assert image.shape == (height, width, 3)
            assert abs(float(image.mean()) - step * (i + 1)) < 6.0  # JPEG / mp4v, grey levels
        assert not (out / "frames" / cam / "000001.jpg").exists()
