"""Landmark-to-joint maps of three rigs, and the landmark reprojection error of tracks.json
(worker.vision.tracking.keypoint_errors) on a scene whose landmarks are known exactly."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from worker.vision.body.human_skeleton import human_skeleton
from worker.vision.cameras import Camera
from worker.vision.learned import LANDMARK_NAMES, FrameEvidence, PersonEvidence, Roi
from worker.vision.learned.joint_map import landmark_joints
from worker.vision.tracking.keypoint_errors import keypoint_errors

BVH = (
    Path(__file__).parent
    / "data/beemsoft__webxr-handtracking-playground/public/shared/bvh/60/60_10_scaled.bvh"
)
#: Mixamo's names of the Xbot rig's limb joints and two of its other joints.
MIXAMO = [
    "mixamorig:Hips",
    "mixamorig:LeftShoulder",
    *(f"mixamorig:{s}{j}" for s in ("Left", "Right") for j in ("Arm", "ForeArm", "Hand")),
    *(f"mixamorig:{s}{j}" for s in ("Left", "Right") for j in ("UpLeg", "Leg", "Foot")),
    "mixamorig:LeftHandIndex1",
]
LIMBS = [f"{side}_{j}" for side in ("left", "right") for j in ("shoulder", "elbow", "wrist")] + [
    f"{side}_{j}" for side in ("left", "right") for j in ("hip", "knee", "ankle")
]


def _named(names: list[str]) -> dict[str, str]:
    return {LANDMARK_NAMES[k]: names[j] for k, j in landmark_joints(names).items()}


def test_the_three_rigs_map_all_twelve_limb_landmarks_to_the_right_joints() -> None:
    builtin = _named(list(human_skeleton().names))
    assert builtin["left_elbow"] == "elbow_l" and builtin["right_ankle"] == "ankle_r"
    bvh_names = re.findall(r"(?:ROOT|JOINT)\s+(\S+)", BVH.read_text())
    bvh = _named(bvh_names)
    assert bvh["left_shoulder"] == "lShldr" and bvh["left_elbow"] == "lForeArm"
    assert bvh["right_wrist"] == "rHand" and bvh["right_knee"] == "rShin"
    mixamo = _named(MIXAMO)
    assert mixamo["left_shoulder"] == "mixamorig:LeftArm"  # not the collar LeftShoulder
    assert mixamo["right_knee"] == "mixamorig:RightLeg" and mixamo["left_hip"].endswith("UpLeg")
    for mapped in (builtin, bvh, mixamo):
        assert sorted(mapped) == sorted(LIMBS)
    assert landmark_joints(["Hips", "Spine"]) == {}


def _camera() -> Camera:
    K = np.array([[800.0, 0, 320], [0, 800.0, 240], [0, 0, 1]])
    return Camera.look_at("c0", 640, 480, K, eye=(0.0, -5.0, 1.0), target=(0.0, 0.0, 1.0))


def _found(camera: Camera, joints: np.ndarray, shift_px: float, hidden=()) -> PersonEvidence:
    """A found person whose limb landmarks lie ``shift_px`` right of the projected joints."""
    landmarks = np.zeros((33, 2))
    joint_of = landmark_joints(list(human_skeleton().names))
    for k, j in joint_of.items():
        landmarks[k] = camera.project(joints[j][None])[0] + (shift_px, 0.0)
    visibility = np.ones(33)
    visibility[list(hidden)] = 0.0
    return PersonEvidence(
        roi=Roi(320.0, 240.0, 400.0),
        landmarks=landmarks,
        depth=np.zeros(33),
        visibility=visibility,
        presence=np.ones(33),
        score=1.0,
        alignment=np.zeros((2, 2)),
        mask_crop=np.zeros((256, 256), np.float32),
        image_size=(640, 480),
    )


def test_persons_are_paired_with_their_own_landmarks_and_the_median_distance_is_reported() -> None:
    camera = _camera()
    skeleton = human_skeleton()
    pose = skeleton.zero_pose()
    a = skeleton.joint_positions(pose) + (-0.6, 0.0, 0.0)
    b = skeleton.joint_positions(pose) + (0.6, 0.0, 0.0)
    maps = {"a": landmark_joints(skeleton.names), "b": landmark_joints(skeleton.names)}
    wrist = LANDMARK_NAMES.index("left_wrist")
    found_b = _found(camera, b, 9.0)
    found_b.landmarks[wrist] += (0.0, 300.0)  # one landmark far off: the median ignores it
    evidence = FrameEvidence(
        frame=0,
        # the stage's own keys and order, not the tracked persons'; a bystander far away
        persons={
            "c0": {
                0: found_b,
                1: _found(camera, a, 3.0, hidden=[wrist]),
                2: _found(camera, a + (3, 0, 0), 0.0),
            }
        },
        detections={},
    )
    errors = keypoint_errors([camera], {"a": a, "b": b}, maps, evidence)
    assert errors["a"]["c0"] == pytest.approx(3.0, abs=1e-6)
    assert errors["b"]["c0"] == pytest.approx(9.0, abs=1e-6)


def test_a_person_the_stage_did_not_find_gets_no_entry() -> None:
    camera = _camera()
    skeleton = human_skeleton()
    a = skeleton.joint_positions(skeleton.zero_pose())
    maps = {"a": landmark_joints(skeleton.names), "b": landmark_joints(skeleton.names)}
    far = a + (2.0, 0.0, 0.0)  # b stands 2 m away; the stage found only a
    evidence = FrameEvidence(frame=0, persons={"c0": {0: _found(camera, a, 2.0)}}, detections={})
    errors = keypoint_errors([camera], {"a": a, "b": far}, maps, evidence)
    assert errors == {"a": {"c0": pytest.approx(2.0, abs=1e-6)}, "b": {}}
    empty = FrameEvidence(frame=0, persons={}, detections={})
    assert keypoint_errors([camera], {"a": a}, maps, empty) == {"a": {}}
