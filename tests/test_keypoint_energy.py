"""Learned landmarks in the global optimisation: the keypoint term E_K of eq. (9)'s fitness and
the keypoint test beside eq. (5) (worker.vision.tracking.keypoint_energy)."""

from __future__ import annotations

import numpy as np
import pytest
from body_scenes import body_ring, posed

from worker.vision.body.human_template import human_template
from worker.vision.learned import LANDMARK_INDEX
from worker.vision.learned.joint_map import landmark_joints
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.correspondences import CONTOUR, Correspondences
from worker.vision.tracking.global_optimisation import global_optimisation
from worker.vision.tracking.keypoint_energy import KeypointEnergy
from worker.vision.tracking.misalignment import detect_misalignment
from worker.vision.tracking.observations import observe
from worker.vision.tracking.settings import TrackingSettings

#: The right arm raised forward and bent across the body: far from the reference pose.
RAISED_ARM = [("shoulder_r", 0, 60.0), ("elbow_r", 0, 100.0), ("shoulder_r", 2, 30.0)]
#: g of the truncation, a fraction of the projected body size (the local default).
OUTLIER_BODY = 0.5
#: The keypoint test's threshold, a fraction of the projected body size (the default).
THRESHOLD_BODY = 0.1
#: A landmark this far off, px, lies beyond the truncation (g x a ~190 px body).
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

    return template, true, cameras, silhouettes, landmarks, joint_of


def _energy(template, cameras, silhouettes, marks, joint_of, reference):
    observations = [
        observe(c, s, landmarks=m) for c, s, m in zip(cameras, silhouettes, marks, strict=True)
    ]
    energy = KeypointEnergy(template.skeleton, observations, joint_of, reference, 0.5, OUTLIER_BODY)
    return energy, observations


def test_the_keypoint_term_is_zero_at_the_landmarks_and_truncated_for_an_outlier(scene) -> None:
    template, true, cameras, silhouettes, landmarks, joint_of = scene
    start = template.skeleton.zero_pose()
    exact, _ = _energy(
        template, cameras, silhouettes, [landmarks(c) for c in cameras], joint_of, start
    )
    assert len(exact) == 12 * len(cameras)
    e_true, e_start = exact(np.stack([true, start]))
    assert e_true == pytest.approx(0.0, abs=1e-12)
    assert e_start > 1e-3
    # the left knee 150 px off in every view costs g^2 per row whatever the pose: a constant
    # at the truth, and on top of the exact landmarks' energy at the start (only the right arm
    # differs from the truth there)
    outlier, _ = _energy(
        template,
        cameras,
        silhouettes,
        [landmarks(c, off_px=OUTLIER_PX) for c in cameras],
        joint_of,
        start,
    )
    constant = OUTLIER_BODY**2 * len(cameras) / len(outlier)
    assert outlier(true[None])[0] == pytest.approx(constant, rel=1e-9)
    assert outlier(start[None])[0] == pytest.approx(constant + e_start, rel=1e-9)


def test_the_keypoint_test_flags_the_arm_whose_landmarks_are_off(scene) -> None:
    template, true, cameras, silhouettes, landmarks, joint_of = scene
    skeleton = template.skeleton
    start = skeleton.zero_pose()
    energy, observations = _energy(
        template, cameras, silhouettes, [landmarks(c) for c in cameras], joint_of, start
    )
    assert energy.decides
    assert not energy.misaligned_joints(true, THRESHOLD_BODY).any()
    # one view's landmarks cannot decide (they may be another person's or mirrored)
    alone, _ = _energy(
        template,
        cameras,
        silhouettes,
        [landmarks(c) if k == 0 else None for k, c in enumerate(cameras)],
        joint_of,
        start,
    )
    assert not alone.decides and not alone.misaligned_joints(start, THRESHOLD_BODY).any()
    flagged = energy.misaligned_joints(start, THRESHOLD_BODY)
    assert {skeleton.names[j] for j in np.flatnonzero(flagged)} == {"shoulder_r", "elbow_r"}
    # beside eq. (5), the flags label the arm's chain for the global optimisation

    mis = detect_misalignment(
        template,
        template.pose(start),
        Correspondences.empty(),
        observations,
        keypoint_misaligned=flagged,
    )
    arm = {skeleton.index["shoulder_r"], skeleton.index["elbow_r"]}
    assert arm <= set(np.flatnonzero(mis.labelled).tolist())
    # where the landmarks decide, eq. (5)'s contour test is left out: a left-thigh vertex
    # paired with a pixel 100 px away flags that limb only with the contour test on
    thigh = int(np.flatnonzero(template.dominant_bone == skeleton.index["hip_l"])[0])
    pixel = cameras[0].project(template.pose(start)[thigh][None])[0] + [100.0, 0.0]
    far = Correspondences([thigh], [0], [pixel], [CONTOUR])
    both = detect_misalignment(
        template, template.pose(start), far, observations, keypoint_misaligned=flagged
    )
    alone = detect_misalignment(
        template,
        template.pose(start),
        far,
        observations,
        keypoint_misaligned=flagged,
        contour_test=False,
    )
    assert both.misaligned[skeleton.index["hip_l"]]
    assert not alone.misaligned[skeleton.index["hip_l"]]
    np.testing.assert_array_equal(alone.misaligned, flagged)
    assert set(mis.dof.tolist()) >= set(
        np.arange(
            skeleton.dof_slices[skeleton.index["elbow_r"]].start,
            skeleton.dof_slices[skeleton.index["elbow_r"]].stop,
        ).tolist()
    )


def test_the_global_fitness_adds_kappa_times_the_keypoint_term(scene) -> None:
    template, true, cameras, silhouettes, landmarks, joint_of = scene
    skeleton = template.skeleton
    start = skeleton.zero_pose()
    energy, observations = _energy(
        template, cameras, silhouettes, [landmarks(c) for c in cameras], joint_of, start
    )
    arm = [skeleton.index["shoulder_r"], skeleton.index["elbow_r"]]
    dofs = np.concatenate(
        [np.arange(skeleton.dof_slices[j].start, skeleton.dof_slices[j].stop) for j in arm]
    )
    kappa = 100.0
    settings = TrackingSettings.model_validate({"global": {"keypoint_weight": kappa}})
    result = global_optimisation(
        template,
        start,
        start,
        dofs,
        observations,
        None,
        settings=settings,
        rng=0,
        keypoints=energy,
    )
    prior = settings.global_.gamma * np.sum((result.theta[dofs] - start[dofs]) ** 2)
    expected = result.silhouette_energy + prior + kappa * energy(result.theta[None])[0]
    assert result.energy == pytest.approx(expected, rel=1e-9)
    # kappa 0 is the paper's eq. (9): the same run without the keypoints
    off = TrackingSettings.model_validate({"global": {"keypoint_weight": 0.0}})
    a = global_optimisation(
        template, start, start, dofs, observations, None, settings=off, rng=0, keypoints=energy
    )
    b = global_optimisation(template, start, start, dofs, observations, None, settings=off, rng=0)
    np.testing.assert_array_equal(a.theta, b.theta)
