"""`troupe synth`: bundle layout, ground truth consistency, determinism, options."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from worker.vision.synth.bundle_writer import SynthOptions, synthesize

#: Small bundles keep the test fast; the layout does not depend on size.
SMALL = dict(persons=2, cameras=4, frames=3, width=96, height=96, seed=3, motion="hug")
#: Template at frame 0 vs ground-truth surface at frame 0 (no wobble), metres.
TEMPLATE_TOL_M = 1e-5
#: Ground-truth label maps vs masks without silhouette noise: identical.
#: Projected joints inside the person's label map: share of joints (rest can be occluded).
JOINTS_INSIDE_MIN = 0.6


def _tree_digest(root: Path) -> dict[str, str]:
    return {
        str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
        for p in sorted(root.rglob("*"))
        if p.is_file()
    }


@pytest.fixture(scope="module")
def small_bundle(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("synth") / "bundle"
    synthesize(out, SynthOptions(**SMALL))
    return out


def test_layout_and_loader(small_bundle):
    from worker.vision.bundle import load_bundle

    b = load_bundle(small_bundle, check_images="all")
    assert len(b.cameras) == 4 and b.n_frames == 3
    assert sorted(b.templates) == ["p1", "p2"]
    for cam in b.cameras:
        assert (small_bundle / "backgrounds" / f"{cam}.png").exists()
        assert b.image(cam, 0).shape == (96, 96, 3)
        labels = b.ground_truth_labels(cam, 0)
        assert set(np.unique(labels)) <= {0, 1, 2}
        assert np.array_equal(b.mask(cam, 0), labels > 0)


def test_ground_truth_is_consistent(small_bundle):
    from worker.vision.body.gltf_template import load_template
    from worker.vision.bundle import load_bundle

    b = load_bundle(small_bundle)
    doc = json.loads((small_bundle / "ground_truth" / "joints.json").read_text())
    verts = np.load(small_bundle / "ground_truth" / "vertices.npz")
    for k, pid in enumerate(["p1", "p2"]):
        pos = np.array(doc["persons"][pid]["positions"])
        assert pos.shape == (3, len(doc["persons"][pid]["joint_names"]), 3)
        # template posed at frame 0 == ground-truth surface at frame 0
        tmpl = load_template(small_bundle / "templates" / f"{pid}.glb")
        assert np.abs(tmpl.vertices - verts[pid][0]).max() < TEMPLATE_TOL_M
        # joints project inside that person's label or are hidden by the other person
        inside = 0
        total = 0
        for cam in b.calibration.cameras:
            labels = b.ground_truth_labels(cam.name, 1)
            px = np.rint(cam.project(pos[1])).astype(int)
            ok = (px[:, 0] >= 0) & (px[:, 0] < 96) & (px[:, 1] >= 0) & (px[:, 1] < 96)
            inside += int((labels[px[ok, 1], px[ok, 0]] == k + 1).sum())
            total += int(ok.sum())
        assert inside / total >= JOINTS_INSIDE_MIN


def test_deterministic_bytes(small_bundle, tmp_path):
    again = tmp_path / "again"
    synthesize(again, SynthOptions(**SMALL))
    assert _tree_digest(small_bundle) == _tree_digest(again)


def test_options_change_the_data(tmp_path):
    noisy = tmp_path / "noisy"
    synthesize(
        noisy,
        SynthOptions(
            **SMALL | dict(frames=2),
            sensor_noise=4.0,
            silhouette_noise=0.3,
            calib_jitter_px=2.0,
            wobble_m=0.01,
        ),
    )
    clean = tmp_path / "clean"
    synthesize(clean, SynthOptions(**SMALL | dict(frames=2)))
    img_n = cv2.imread(str(noisy / "backgrounds" / "cam00.png")).astype(float)
    frame_n = cv2.imread(str(noisy / "cameras" / "cam00" / "000001.png")).astype(float)
    frame_c = cv2.imread(str(clean / "cameras" / "cam00" / "000001.png")).astype(float)
    assert img_n.shape == frame_n.shape
    assert 2.0 < np.std(frame_n - frame_c) < 30.0
    mask_n = cv2.imread(str(noisy / "masks" / "cam00" / "000001.png"), cv2.IMREAD_GRAYSCALE) > 0
    labels = cv2.imread(str(noisy / "ground_truth" / "labels" / "cam00" / "000001.png"), -1) > 0
    assert (mask_n != labels).sum() > 0
    cal_n = json.loads((noisy / "calibration.json").read_text())
    cal_t = json.loads((noisy / "ground_truth" / "calibration.json").read_text())
    assert cal_n != cal_t
    v_n = np.load(noisy / "ground_truth" / "vertices.npz")["p1"][1]
    v_c = np.load(clean / "ground_truth" / "vertices.npz")["p1"][1]
    assert 1e-4 < np.abs(v_n - v_c).max() <= 0.0105


def test_bad_options_refused():
    with pytest.raises(ValueError, match="persons must be 1..4"):
        SynthOptions(persons=5).validate()
    with pytest.raises(ValueError, match="cameras must be 4..12"):
        SynthOptions(cameras=3).validate()


def test_docs_frame(small_bundle, artifacts):
    """One frame of a close-contact bundle for people to look at: 4 cameras + label maps."""
    from worker.cli.demo import overview_image
    from worker.vision.bundle import load_bundle

    b = load_bundle(small_bundle)
    pic = overview_image(b, 1, b.cameras[:4])
    assert pic.shape == (192, 384, 3)
    cv2.imwrite(str(artifacts / "synth_overview.png"), cv2.cvtColor(pic, cv2.COLOR_RGB2BGR))
