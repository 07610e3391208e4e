"""Unexplained foreground: the limb chains, the volumes no model part explains, the poses that
reach into them, and an arm folded into the torso brought back by the tracker."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from body_scenes import body_ring, posed

from worker.vision.body.human_template import human_template
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.observations import observe
from worker.vision.tracking.settings import TrackingSettings, UnexplainedSettings
from worker.vision.tracking.tracker import PersonTracker
from worker.vision.tracking.unexplained import (
    find_unexplained,
    limb_chains,
    model_coverage,
    reach_hypotheses,
)

N_CAMERAS = 8
SIZE_PX = 300
MISSED_FRACTION = 0.005  # render pixels the raster misses, of the silhouette
REACH_MM = 40.0  # the best reaching pose puts the wrist this near its true place
BACK_MM = 30.0  # elbow and wrist after the tracker brought the arm back
BACK_WITHIN_FRAMES = 3


@pytest.fixture(scope="module")
def template():
    return human_template()


@pytest.fixture(scope="module")
def scene(template):
    """The right arm raised beside the head (truth), and the same body with that arm folded
    down across the front of the torso, inside its outline in the front views (the lost
    limb); silhouettes of the truth in a ring of cameras."""
    skeleton = template.skeleton
    true = posed(skeleton, [("shoulder_r", 1, -75), ("elbow_r", 0, 40)])
    folded = posed(skeleton, [("shoulder_r", 1, 55), ("shoulder_r", 0, 15), ("elbow_r", 0, 20)])
    cameras = body_ring(N_CAMERAS, SIZE_PX)
    renderer = SceneRenderer([RenderMesh(template.pose(true), template.faces, 1)])
    silhouettes = [renderer.render(c).person > 0 for c in cameras]
    return true, folded, cameras, silhouettes


def test_the_human_has_four_limb_chains(template):
    skeleton = template.skeleton
    chains = {tuple(skeleton.names[j] for j in c.joints): c for c in limb_chains(skeleton)}
    assert set(chains) == {
        ("shoulder_l", "elbow_l", "wrist_l"),
        ("shoulder_r", "elbow_r", "wrist_r"),
        ("hip_l", "knee_l", "ankle_l"),
        ("hip_r", "knee_r", "ankle_r"),
    }
    arm = chains[("shoulder_r", "elbow_r", "wrist_r")]
    assert [skeleton.dof_names[k] for k in arm.dofs] == [
        "shoulder_r.0", "shoulder_r.1", "shoulder_r.2", "elbow_r.0", "wrist_r.0", "wrist_r.1",
    ]  # fmt: skip
    assert 0.5 < arm.length_m < 0.7  # shoulder to wrist of a 1.8 m body
    # the legs hang from the root, the arms from the chest
    assert [c.hanging for c in chains.values()] == [False, False, True, True]


def test_coverage_is_the_projected_body(template, scene):
    """The rasterised model holds the pixels of the ray-cast render (but for a few on
    sub-pixel slivers) and reaches at most one pixel beyond it."""
    true, _, cameras, silhouettes = scene
    observations = [observe(c, s) for c, s in zip(cameras, silhouettes, strict=True)]
    coverage = model_coverage(observations, template.pose(true), template.faces)
    for silhouette, covered in zip(silhouettes, coverage, strict=True):
        grown = cv2.dilate(silhouette.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
        assert (silhouette & ~covered).sum() <= MISSED_FRACTION * silhouette.sum()
        assert not (covered & ~grown).any()


def test_the_true_pose_leaves_nothing_unexplained(template, scene):
    true, _, cameras, silhouettes = scene
    observations = [observe(c, s) for c, s in zip(cameras, silhouettes, strict=True)]
    found = find_unexplained(
        template.skeleton, true, template.pose(true), template.faces, observations,
        UnexplainedSettings(),
    )  # fmt: skip
    assert found.volumes == []
    assert found.view_fractions.max() < UnexplainedSettings().min_view_fraction


def test_a_folded_arm_leaves_its_raised_arm_unexplained(template, scene):
    true, folded, cameras, silhouettes = scene
    skeleton = template.skeleton
    observations = [observe(c, s) for c, s in zip(cameras, silhouettes, strict=True)]
    found = find_unexplained(
        skeleton, folded, template.pose(folded), template.faces, observations,
        UnexplainedSettings(),
    )  # fmt: skip
    assert len(found.volumes) == 1
    volume = found.volumes[0]
    chain = found.chains[volume.chain]
    assert skeleton.names[chain.base] == "shoulder_r"
    # the volume lies around the true forearm, above the shoulder, on the right (+x)
    true_joints = skeleton.joint_positions(true)
    centre = volume.points.mean(axis=0)
    assert centre[0] > true_joints[skeleton.index["shoulder_r"], 0]
    assert centre[2] > true_joints[skeleton.index["shoulder_r"], 2]
    # one of the reaching poses puts the wrist near its true place
    poses = reach_hypotheses(skeleton, folded, found, 12, np.random.default_rng(0))
    assert poses.shape == (12, skeleton.n_dof)
    wrist = skeleton.index["wrist_r"]
    reach = [np.linalg.norm(skeleton.joint_positions(p)[wrist] - true_joints[wrist]) for p in poses]
    assert min(reach) * 1000.0 < REACH_MM
    # only the chain's DoF moved
    moved = np.flatnonzero(np.any(poses != folded, axis=0))
    assert set(moved.tolist()) <= set(chain.dofs.tolist())


@pytest.mark.parametrize("enabled", [True, False])
def test_an_arm_folded_into_the_torso_comes_back(template, scene, enabled):
    """The tracker starts with the arm folded into the torso; with the unexplained
    foreground it is back within three frames, without it (the paper's Algorithm 1) it stays
    folded: eq. (5) sees nothing wrong."""
    true, folded, cameras, silhouettes = scene
    skeleton = template.skeleton
    settings = TrackingSettings()
    settings = settings.model_copy(
        update={"unexplained": settings.unexplained.model_copy(update={"enabled": enabled})}
    )
    tracker = PersonTracker(template, cameras, settings, theta0=folded)
    tracker.start([None] * N_CAMERAS, silhouettes)
    arm = [skeleton.index["elbow_r"], skeleton.index["wrist_r"]]
    truth = skeleton.joint_positions(true)[arm]
    errors = []
    for _ in range(BACK_WITHIN_FRAMES):
        estimate = tracker.step([None] * N_CAMERAS, silhouettes)
        errors.append(np.linalg.norm(estimate.joints[arm] - truth, axis=1).max() * 1000.0)
    if enabled:
        assert errors[-1] < BACK_MM, errors
    else:
        assert min(errors) > 10 * BACK_MM, errors
