"""`troupe synth --rig xbot`: the salsa take carried over to the Mixamo Xbot's own 67-joint rig
(worker.vision.synth.xbot_rig), and the Mixamo joint names in worker.vision.body.rig_joints."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from testdata_files import find_testdata

from worker.vision.body.gltf_template import load_template
from worker.vision.body.rig_joints import body_dof, is_scored, joint_kind
from worker.vision.bundle import load_bundle
from worker.vision.synth.bundle_writer import SynthOptions, synthesize
from worker.vision.synth.bvh_rig import bvh_skeleton, bvh_thetas
from worker.vision.synth.motions import TESTDATA_ENV, salsa_takes
from worker.vision.synth.xbot_rig import (
    BONE_MATCHES,
    MIXAMO_PREFIX,
    XBOT_FILE,
    XBOT_FOLLOWER_SCALE,
    bone_direction,
    rest_alignments,
    salsa_xbot_persons,
    thetas_from_rotations,
    world_rotations,
    xbot_template,
)

XBOT_JOINTS = 67
XBOT_MESH = (28374, 49112)  # vertices, triangles of the two skinned meshes
ANGLE_TOL_RAD = 1e-9  # mapped Xbot bones against the BVH bones' directions
ROTATION_TOL = 1e-9  # rotation matrix entries
JOINT_TOL_M = 1e-6  # ground-truth joints against the template written at frame 0
SURFACE_TOL_M = 3e-3  # true vertices, tracking template at the true pose (measured < 1 mm)
FLOOR_TOL_M = 1e-9
WEIGHT_SUM_TOL = 1e-5  # float32 weights in the glb
SIZE_TOL = 1e-9  # relative
REST_ALIGNMENT_MAX_DEG = 30.0  # both rigs stand in a T-pose facing the same way
# Leaves without skin weight (no DoF): 2 eyes, HeadTop_End, 10 fourth finger joints, 2 Toe_End.
DEAD_LEAVES = 2 + 1 + 10 + 2
# Times into the take (seconds) with the arms and legs far from the rest pose.
TIMES_S = np.array([4.6, 6.0, 7.5, 9.0])


@pytest.fixture(scope="module")
def xbot_file() -> Path:
    return find_testdata(XBOT_FILE)


@pytest.fixture(scope="module")
def xbot(xbot_file):
    return xbot_template("x", path=xbot_file)


def _name(bare: str) -> str:
    return MIXAMO_PREFIX + bare


def test_mixamo_joint_kinds():
    kinds = {
        "LeftHandIndex1": "fingers",
        "RightHandThumb4": "fingers",
        "LeftHandMiddle2": "fingers",
        "RightHandRing3": "fingers",
        "LeftHandPinky1": "fingers",
        "LeftEye": "eyes",
        "LeftToeBase": "toes",
        "RightToe_End": "toes",
        "LeftShoulder": "collars",
        "RightShoulder": "collars",
    }
    for bare, kind in kinds.items():
        assert joint_kind(_name(bare)) == kind, bare
    body = ("Hips", "Spine", "Spine2", "Neck", "Head", "HeadTop_End", "LeftArm", "RightForeArm",
            "LeftHand", "LeftUpLeg", "RightLeg", "LeftFoot")  # fmt: skip
    for bare in body:
        assert joint_kind(_name(bare)) is None, bare
    assert not is_scored(_name("LeftHandIndex1")) and is_scored(_name("LeftHand"))


def test_mixamo_body_dof():
    # The labelling walk of eq. (5) counts these with the body's DoF (elbow and knee hinges,
    # wrist and ankle two axes); the thigh (UpLeg), the upper arm and the fingers keep theirs.
    dof = {"LeftForeArm": 1, "RightLeg": 1, "LeftHand": 2, "RightFoot": 2}
    for bare, n in dof.items():
        assert body_dof(_name(bare)) == n, bare
    for bare in ("LeftUpLeg", "LeftArm", "Spine", "LeftHandIndex1", "LeftToeBase"):
        assert body_dof(_name(bare)) is None, bare
    for name, n in {"lForeArm": 1, "rShin": 1, "lHand": 2, "rFoot": 2, "lThigh": None}.items():
        assert body_dof(name) == n, name  # the SecondLife skeleton of the CMU clips


def test_xbot_template(xbot):
    sk = xbot.skeleton
    assert sk.n_joints == XBOT_JOINTS and all(n.startswith(MIXAMO_PREFIX) for n in sk.names)
    assert abs(xbot.vertices[:, 2].min()) < FLOOR_TOL_M
    # z up, facing -y (the eyes in front of the head), the performer's left at +x.
    head, eye = sk.positions[sk.index[_name("Head")]], sk.positions[sk.index[_name("LeftEye")]]
    assert eye[1] < head[1] and eye[0] > 0 and sk.positions[sk.index[_name("HeadTop_End")], 2] > 1.6
    assert sum(j.n_dof == 0 for j in sk.joints[1:]) == DEAD_LEAVES
    assert np.abs(xbot.weights.sum(axis=1) - 1.0).max() < WEIGHT_SUM_TOL
    # The file's own mesh and skin.
    assert (len(xbot.vertices), len(xbot.faces)) == XBOT_MESH


def test_mapped_bones_point_like_the_bvh(xbot):
    motion = salsa_takes(1)[0]
    bsk = bvh_skeleton(motion)
    bvh_T = bsk.forward_kinematics(bvh_thetas(motion, bsk, TIMES_S))
    aligned = rest_alignments(xbot.skeleton, bsk)
    for _, C in aligned.values():
        angle = np.degrees(np.arccos(np.clip((np.trace(C) - 1) / 2, -1, 1)))
        assert angle < REST_ALIGNMENT_MAX_DEG
    D = world_rotations(xbot.skeleton, bsk, bvh_T)
    root = xbot.skeleton.positions[0] + np.zeros((len(TIMES_S), 3))
    theta = thetas_from_rotations(xbot.skeleton, D, root)
    T = xbot.skeleton.forward_kinematics(theta)
    sk = xbot.skeleton
    # The pose is the rotations asked for, joint by joint (world, relative to rest).
    assert np.abs(T[:, :, :3, :3] - D).max() < ROTATION_TOL
    for m in BONE_MATCHES:
        j = sk.index[_name(m.xbot)]
        if not m.xbot_end:  # Hips, Head: the BVH joint's rotation itself
            assert np.abs(T[:, j, :3, :3] - bvh_T[:, bsk.index[m.bvh], :3, :3]).max() < ROTATION_TOL
            continue
        ours = bone_direction(sk, sk.names[j], tuple(_name(e) for e in m.xbot_end), T)
        theirs = bone_direction(bsk, m.bvh, m.bvh_end, bvh_T)
        angle = np.arctan2(
            np.linalg.norm(np.cross(ours, theirs), axis=1), np.einsum("na,na->n", ours, theirs)
        )
        assert angle.max() < ANGLE_TOL_RAD, m
        # ...and the motion is not the rest pose.
        rest = bone_direction(sk, sk.names[j], tuple(_name(e) for e in m.xbot_end))
        assert np.degrees(np.arccos(np.clip(ours @ rest, -1, 1))).max() > 1.0, m
    # Unmapped joints (fingers, toes, eyes, ends) keep their rest rotation relative to the parent.
    mapped = {sk.index[_name(m.xbot)] for m in BONE_MATCHES}
    for j in set(range(1, sk.n_joints)) - mapped:
        assert np.abs(T[:, j, :3, :3] - T[:, sk.parents[j], :3, :3]).max() < ROTATION_TOL


@pytest.mark.slow
def test_salsa_pair_on_the_floor(xbot_file):
    templates, thetas = salsa_xbot_persons(["p1", "p2"], 3, 25.0, path=xbot_file)
    h1, h2 = (t.metadata["height_m"] for t in templates)
    assert abs(h2 / h1 - XBOT_FOLLOWER_SCALE) < SIZE_TOL
    hips = [t.skeleton.joint_positions(th)[0, 0] for t, th in zip(templates, thetas, strict=True)]
    assert np.abs(np.mean(hips, axis=0)[:2]).max() < FLOOR_TOL_M
    for t, th in zip(templates, thetas, strict=True):
        # The median lowest vertex (a foot's) on the floor.
        assert abs(np.median([t.pose(x)[:, 2].min() for x in th])) < FLOOR_TOL_M


@pytest.fixture(scope="module")
def xbot_bundle(xbot_file, tmp_path_factory) -> Path:
    """A tiny bundle; the salsa BVH from tests/data, Xbot.glb from ../shared/testdata (where
    xbot_file was found)."""
    out = tmp_path_factory.mktemp("xbot")
    mp = pytest.MonkeyPatch()
    mp.delenv(TESTDATA_ENV, raising=False)
    try:
        options = SynthOptions(
            persons=2, cameras=4, frames=2, width=160, height=160, motion="salsa", rig="xbot",
            sensor_noise=2.0, distortion_k1=-0.08,
        )  # fmt: skip
        synthesize(out, options)
    finally:
        mp.undo()
    return out


@pytest.mark.slow
def test_xbot_bundle_loads(xbot_bundle):
    bundle = load_bundle(xbot_bundle)
    assert bundle.cameras and len(bundle.frames) == 2 and set(bundle.templates) == {"p1", "p2"}
    gt = json.loads((xbot_bundle / "ground_truth" / "joints.json").read_text())
    heights = json.loads((xbot_bundle / "synth.json").read_text())["person_heights_m"]
    assert abs(heights[1] / heights[0] - XBOT_FOLLOWER_SCALE) < SIZE_TOL
    for pid in ("p1", "p2"):
        t = load_template(bundle.templates[pid], name=pid)
        assert t.skeleton.n_joints == XBOT_JOINTS
        names = gt["persons"][pid]["joint_names"]
        assert names == t.skeleton.names and _name("LeftForeArm") in names
        frame0 = np.asarray(gt["persons"][pid]["positions"][0])
        assert np.abs(frame0 - t.skeleton.positions).max() < JOINT_TOL_M
        assert np.abs(t.weights.sum(axis=1) - 1.0).max() < WEIGHT_SUM_TOL
    # Different clothes: the persons' mean colours differ.
    c1, c2 = (load_template(bundle.templates[p]).colors for p in ("p1", "p2"))
    assert c1 is not None and c2 is not None and np.abs(c1.mean(0) - c2.mean(0)).max() > 0.05


@pytest.mark.slow
def test_tracking_template_reaches_the_ground_truth(xbot_bundle):
    """The template the tracker builds from the bundle's glb (frame-0 reference, default frozen
    DoF) posed at the ground truth's frame-1 angles lands on the ground truth's joints and
    vertices: no mismatch of skinning, joint axes, frozen DoF or scale between the two."""
    from worker.vision.body.skeleton import ROOT_DOF
    from worker.vision.body.twists import exp_twist, log_twist
    from worker.vision.tracking.rig_dof import tracking_template
    from worker.vision.tracking.settings import RigSettings

    poses = np.load(xbot_bundle / "ground_truth" / "poses.npz")
    vertices = np.load(xbot_bundle / "ground_truth" / "vertices.npz")
    gt = json.loads((xbot_bundle / "ground_truth" / "joints.json").read_text())
    for pid in ("p1", "p2"):
        path = xbot_bundle / "templates" / f"{pid}.glb"
        full = load_template(path, name=pid).skeleton  # every DoF, as the ground truth's Theta
        t = tracking_template(path, pid, RigSettings())
        sk, th = t.skeleton, poses[pid]
        assert sk.n_dof < full.n_dof  # fingers, eyes, toes, collars frozen
        theta = np.zeros(sk.n_dof)
        root = exp_twist(th[1][:ROOT_DOF]) @ np.linalg.inv(exp_twist(th[0][:ROOT_DOF]))
        theta[:ROOT_DOF] = log_twist(root)
        for j, joint in enumerate(sk.joints):
            if joint.n_dof:
                sl = full.dof_slices[full.index[joint.name]]
                theta[sk.dof_slices[j]] = th[1][sl] - th[0][sl]
        true = np.asarray(gt["persons"][pid]["positions"][1])
        assert np.abs(sk.joint_positions(theta) - true).max() < JOINT_TOL_M
        surface = np.linalg.norm(t.pose(theta) - vertices[pid][1], axis=1)
        assert surface.max() < SURFACE_TOL_M
