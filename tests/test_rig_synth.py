"""`troupe synth --rig bvh`: persons on the salsa take's own 43-joint skeleton, and the DoF a
tracker leaves out of a rig (worker.vision.tracking.rig_dof)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from testdata_files import find_testdata

from worker.vision.body.gltf_template import load_template
from worker.vision.body.rig_joints import joint_kind
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.synth.bvh import read_bvh
from worker.vision.synth.bvh_rig import bvh_skeleton, bvh_thetas
from worker.vision.synth.retarget import AXES_TO_Z_UP
from worker.vision.tracking.rig_dof import freeze_joints, frozen_joints, limb_bones
from worker.vision.tracking.settings import RigSettings

BVH_DIR = Path("beemsoft__webxr-handtracking-playground/public/shared/bvh")
BVH_JOINTS = 43
WEIGHT_SUM_TOL = 1e-5  # the glb stores float32 weights
JOINT_TOL_M = 1e-6  # ground-truth joints against the template's skeleton at frame 0
FILE_TOL_M = 1e-9
MIN_BODY_VOLUME_M3 = 0.03  # an adult body is about 0.06 m^3  # posed skeleton against the file's own joint positions
# SecondLife skeleton: 10 finger joints per hand, 2 eyes, 2 collars, 2 buttocks frozen.
BODY_JOINTS_WITH_DOF = BVH_JOINTS - 1 - 20 - 2 - 2 - 2


@pytest.fixture(scope="module")
def salsa_root() -> Path:
    rels = [BVH_DIR / "60/60_10_scaled.bvh", BVH_DIR / "61/61_10_scaled.bvh"]
    roots = {find_testdata(rel).parents[len(rel.parts) - 1] for rel in rels}
    assert len(roots) == 1, roots
    return roots.pop()


@pytest.fixture(scope="module")
def rig_bundle(salsa_root, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("rig")
    mp = pytest.MonkeyPatch()
    mp.setenv("TROUPE_TESTDATA", str(salsa_root))
    try:
        options = SynthOptions(
            persons=2, cameras=4, frames=2, width=64, height=64, motion="salsa", rig="bvh",
            sensor_noise=2.0, distortion_k1=-0.08,
        )  # fmt: skip
        synthesize(out, options)
    finally:
        mp.undo()
    return out


def test_bvh_skeleton_poses_like_the_file(salsa_root):
    motion = read_bvh(salsa_root / BVH_DIR / "60/60_10_scaled.bvh")
    sk = bvh_skeleton(motion)
    frames = np.array([0, 500, 900])
    theta = bvh_thetas(motion, sk, frames * motion.frame_time_s)
    A = AXES_TO_Z_UP["y"]
    ours = sk.joint_positions(theta)
    file_pos = motion.global_positions()[frames] @ A.T
    # The rest skeleton stands on z = 0: compare relative to the root at frame 0.
    shift = ours[0, 0] - file_pos[0, 0]
    assert np.abs(ours - (file_pos + shift)).max() < FILE_TOL_M


@pytest.mark.slow
def test_rig_bundle_templates(rig_bundle):
    gt = json.loads((rig_bundle / "ground_truth" / "joints.json").read_text())
    cams = json.loads((rig_bundle / "calibration.json").read_text())
    assert "-0.08" in json.dumps(cams)
    for pid in ("p1", "p2"):
        t = load_template(rig_bundle / "templates" / f"{pid}.glb", name=pid)
        assert t.skeleton.n_joints == BVH_JOINTS
        assert np.abs(t.weights.sum(axis=1) - 1.0).max() < WEIGHT_SUM_TOL
        names = gt["persons"][pid]["joint_names"]
        assert names == t.skeleton.names
        frame0 = np.asarray(gt["persons"][pid]["positions"][0])
        assert np.abs(frame0 - t.skeleton.positions).max() < JOINT_TOL_M
        # Faces counter-clockwise from outside: a positive signed volume (m^3).
        v, f = t.vertices, t.faces
        volume = np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])).sum() / 6
        assert volume > MIN_BODY_VOLUME_M3
        # Not the built-in human: its own mesh, its own joint names.
        assert "lForeArm" in names and "elbow_l" not in names


@pytest.mark.slow
def test_frozen_rig_dof(rig_bundle):
    t = load_template(rig_bundle / "templates" / "p1.glb", name="p1")
    frozen = freeze_joints(t, RigSettings())
    assert frozen.skeleton.n_dof == 6 + 3 * BODY_JOINTS_WITH_DOF
    assert set(frozen.metadata["frozen_joints"]) == set(frozen_joints(t, RigSettings()))
    # Frozen joints keep their place relative to the parent, whatever the pose.
    rng = np.random.default_rng(0)
    theta = 0.3 * rng.standard_normal(frozen.skeleton.n_dof)
    T = frozen.skeleton.forward_kinematics(theta)
    for j, joint in enumerate(frozen.skeleton.joints):
        if joint_kind(joint.name) is not None:
            assert np.abs(T[j] - T[joint.parent]).max() < 1e-12
    unfrozen = freeze_joints(t, RigSettings(frozen=()))
    assert unfrozen is t and t.skeleton.n_dof == 6 + 3 * (BVH_JOINTS - 1)


@pytest.mark.slow
def test_frozen_joints_count_for_their_parent_limb(rig_bundle):
    t = freeze_joints(load_template(rig_bundle / "templates" / "p1.glb", name="p1"), RigSettings())
    names = t.skeleton.names
    frozen = set(t.metadata["frozen_joints"])
    bones = limb_bones(t)
    assert bones.shape == t.dominant_bone.shape
    # No vertex is left on a frozen limb; the others keep their own.
    assert not {names[b] for b in np.unique(bones)} & frozen
    kept = np.array([names[b] not in frozen for b in t.dominant_bone])
    assert np.array_equal(bones[kept], t.dominant_bone[kept])
    # A finger's vertices (two frozen joints deep) count for the hand.
    finger = t.dominant_bone == names.index("lIndex2")
    assert finger.any() and np.all(bones[finger] == names.index("lHand"))


def test_built_in_template_keeps_its_dof():
    from worker.vision.body.human_template import BodyShape, human_template

    t = human_template(BodyShape(height_m=1.75))
    assert frozen_joints(t, RigSettings()) == []
    assert freeze_joints(t, RigSettings()) is t
    assert t.skeleton.n_dof == 39
    assert limb_bones(t) is t.dominant_bone or np.array_equal(limb_bones(t), t.dominant_bone)
