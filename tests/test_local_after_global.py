"""The local optimisation run again after the global one (``global.local_after_global``): from
a pose in the right basin but off its minimum (what the annealing's best particle is), eq. (4)
on the contours brings the limb to the truth. Not in the paper's Algorithm 1: the paper
profile leaves it out."""

from __future__ import annotations

import numpy as np
import pytest
from body_scenes import body_ring, posed

from worker.vision.body.human_template import human_template
from worker.vision.render import RenderMesh, SceneRenderer
from worker.vision.tracking.profiles import profile
from worker.vision.tracking.settings import TrackingSettings
from worker.vision.tracking.tracker import PersonTracker

N_CAMERAS = 8
SIZE_PX = 300
OFF_MM = 60.0  # the start pose's wrist is at least this far from the truth
AT_MINIMUM_MM = 10.0  # elbow and wrist after the local optimisation


@pytest.fixture(scope="module")
def template():
    return human_template()


@pytest.fixture(scope="module")
def scene(template):
    """The right arm raised sideways (truth) and the same body with that arm 20 degrees
    lower and its elbow 25 degrees less bent (the start); silhouettes of the truth."""
    skeleton = template.skeleton
    true = posed(skeleton, [("shoulder_r", 1, -75), ("elbow_r", 0, 40)])
    near = posed(skeleton, [("shoulder_r", 1, -55), ("elbow_r", 0, 15)])
    cameras = body_ring(N_CAMERAS, SIZE_PX)
    renderer = SceneRenderer([RenderMesh(template.pose(true), template.faces, 1)])
    silhouettes = [renderer.render(c).person > 0 for c in cameras]
    return true, near, cameras, silhouettes


def _arm_error_mm(skeleton, theta, true) -> float:
    arm = [skeleton.index["elbow_r"], skeleton.index["wrist_r"]]
    diff = skeleton.joint_positions(theta)[arm] - skeleton.joint_positions(true)[arm]
    return float(np.linalg.norm(diff, axis=1).max() * 1000.0)


def test_the_local_optimisation_after_the_global_one_reaches_the_minimum(template, scene):
    true, near, cameras, silhouettes = scene
    tracker = PersonTracker(template, cameras, TrackingSettings(), theta0=near)
    tracker.start([None] * N_CAMERAS, silhouettes)
    observations = tracker._observe([None] * N_CAMERAS, silhouettes, None)
    theta, notes = tracker._local_after_global(observations, near)
    assert _arm_error_mm(template.skeleton, near, true) > OFF_MM
    assert _arm_error_mm(template.skeleton, theta, true) < AT_MINIMUM_MM, notes
    assert all(note.startswith("after global: ") for note in notes)


def test_only_the_default_profile_runs_it():
    assert TrackingSettings().global_.local_after_global
    assert profile("default").tracking.global_.local_after_global
    assert not profile("paper").tracking.global_.local_after_global
