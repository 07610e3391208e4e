"""Learned 2D landmarks in the local optimisation (joint rows of eq. (3)) and their pairing
with tracked persons, with left/right mirrored labels (worker.vision.tracking.keypoint_rows,
keypoint_errors.assign_landmarks)."""

from __future__ import annotations

import numpy as np
import pytest
from body_scenes import body_ring, posed

from worker.vision.body.human_template import human_template
from worker.vision.learned import LANDMARK_INDEX, FrameEvidence, PersonEvidence, Roi
from worker.vision.learned.joint_map import landmark_joints
from worker.vision.learned.landmarks import swapped_sides
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.keypoint_errors import assign_landmarks
from worker.vision.tracking.local_optimisation import local_optimisation
from worker.vision.tracking.observations import observe
from worker.vision.tracking.settings import TrackingSettings

#: The right arm raised forward and bent across the body: far from the reference pose.
RAISED_ARM = [("shoulder_r", 0, 60.0), ("elbow_r", 0, 100.0), ("shoulder_r", 2, 30.0)]
#: The start is far from the pose: more Gauss-Newton iterations than a frame's default 8.
ITERATIONS = 16
#: With exact landmarks the arm's joints are recovered within this, mm.
ARM_TOL_MM = 10.0
#: Without landmarks the silhouettes alone leave the wrist at least this far off, mm (the
#: start is outside the local optimisation's reach).
UNREACHED_MM = 200.0
#: A landmark this far off, px, is an outlier (keypoint_outlier_body 0.5 of a ~190 px body).
OUTLIER_PX = 150.0


@pytest.fixture(scope="module")
def scene():
    template = human_template()
    skeleton = template.skeleton
    true = posed(skeleton, RAISED_ARM)
    cameras = body_ring(8, 200)
    renderer = SceneRenderer([RenderMesh(template.pose(true), template.faces, 1)])
    silhouettes = [renderer.render(c).person > 0 for c in cameras]
    joints = skeleton.joint_positions(true)
    joint_of = landmark_joints(skeleton.names)

    def landmarks(camera, off_px=None):
        marks = np.zeros((33, 3))
        for k, j in joint_of.items():
            marks[k, :2] = camera.project(joints[j][None])[0]
            marks[k, 2] = 1.0
        if off_px is not None:
            marks[LANDMARK_INDEX["left_knee"], 0] += off_px
        return marks

    return template, true, cameras, silhouettes, landmarks


def _arm_errors(template, theta, true) -> np.ndarray:
    skeleton = template.skeleton
    arm = [skeleton.index[n] for n in ("shoulder_r", "elbow_r", "wrist_r")]
    diff = skeleton.joint_positions(theta)[arm] - skeleton.joint_positions(true)[arm]
    return np.linalg.norm(diff, axis=1) * 1000.0


def _track(template, cameras, silhouettes, marks, settings=None):
    start = template.skeleton.zero_pose()
    observations = [
        observe(c, s, landmarks=m) for c, s, m in zip(cameras, silhouettes, marks, strict=True)
    ]
    return local_optimisation(
        template,
        start,
        observations,
        theta_prediction=start,
        texture=None,
        settings=settings or TrackingSettings.model_validate({"local": {"iterations": ITERATIONS}}),
    )


def test_landmarks_bring_back_an_arm_the_silhouettes_cannot_reach(scene) -> None:
    template, true, cameras, silhouettes, landmarks = scene
    without = _track(template, cameras, silhouettes, [None] * len(cameras))
    assert _arm_errors(template, without.theta, true)[2] > UNREACHED_MM
    # an outlier landmark (the left knee 150 px off in every view) is left out
    marks = [landmarks(c, off_px=OUTLIER_PX) for c in cameras]
    with_marks = _track(template, cameras, silhouettes, marks)
    errors = _arm_errors(template, with_marks.theta, true)
    assert errors.max() < ARM_TOL_MM, errors
    knee = template.skeleton.index["knee_l"]
    knee_error = np.linalg.norm(
        template.skeleton.joint_positions(with_marks.theta)[knee]
        - template.skeleton.joint_positions(true)[knee]
    )
    assert knee_error * 1000.0 < ARM_TOL_MM
    # keypoint_weight 0 is the paper: the landmarks are ignored
    off = TrackingSettings.model_validate(
        {"local": {"keypoint_weight": 0.0, "iterations": ITERATIONS}}
    )
    ignored = _track(template, cameras, silhouettes, marks, off)
    np.testing.assert_allclose(ignored.theta, without.theta, atol=1e-12)


def _found(landmarks: np.ndarray) -> PersonEvidence:
    return PersonEvidence(
        roi=Roi(100.0, 100.0, 200.0),
        landmarks=landmarks[:, :2].copy(),
        depth=np.zeros(33),
        visibility=landmarks[:, 2].copy(),
        presence=np.ones(33),
        score=1.0,
        alignment=np.zeros((2, 2)),
        mask_crop=np.zeros((256, 256), np.float32),
        image_size=(200, 200),
    )


def test_mirrored_labels_are_given_to_the_tracker_the_right_way_round(scene) -> None:
    template, true, cameras, _, landmarks = scene
    skeleton = template.skeleton
    marks = [landmarks(c) for c in cameras]
    # view 0 as BlazePose may give a person seen from behind: left and right exchanged
    found = [_found(swapped_sides(m) if c == 0 else m) for c, m in enumerate(marks)]
    evidence = FrameEvidence(
        frame=0,
        persons={c.name: {0: f} for c, f in zip(cameras, found, strict=True)},
        detections={},
    )
    joints = {"p": skeleton.joint_positions(true)}
    maps = {"p": landmark_joints(skeleton.names)}
    assigned = assign_landmarks(cameras, joints, maps, evidence)["p"]
    for view, expected in zip(assigned, marks, strict=True):
        assert view is not None
        np.testing.assert_allclose(view, expected, atol=1e-9)
