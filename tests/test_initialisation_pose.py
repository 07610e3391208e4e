"""First-frame pose search (worker/vision/initialisation/first_pose.py, issue 8).

Scene: the parametric human (1.75 m) in a walking step (left hip 0.4 rad, knee 0.8 rad, arms
lowered, right elbow bent), turned to a heading of 100 degrees about the vertical through the
pelvis and moved to (0.3, -0.2) m, rendered by 8 ring cameras at 160 x 160 (the person is
~70 px tall). The search starts from nothing but the silhouettes and the ground position (off
by 3 cm, as a person finder gives it), with a reduced budget (fewer headings and particles
than the defaults) so that the test stays fast. Canonical-pose and placement invariants are
checked exactly.
"""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.body.human_template import human_template
from worker.vision.body.twists import exp_twist
from worker.vision.calibration.ring import synthetic_ring
from worker.vision.initialisation.canonical_poses import (
    CANONICAL_POSES_DEG,
    CanonicalPoseError,
    canonical_joint_angles,
)
from worker.vision.initialisation.first_pose import (
    FirstPoseError,
    FirstPoseSettings,
    initial_pose,
    initial_pose_search,
    placement_twist,
    seed_poses,
)
from worker.vision.initialisation.split import label_foreground, proxy_mesh
from worker.vision.render import RenderMesh, SceneRenderer

# ---------------------------------------------------------------- tolerances (one place)
HEADING_TOL_DEG = 20.0
"""Largest error of the recovered heading (root rotation about the vertical)."""

MEAN_JOINT_ERROR_MM = 60.0
"""Largest mean joint error of the recovered pose at 160 x 160 (one pixel ~ 2.6 cm)."""

PLACEMENT_TOL_M = 1e-9
"""Pelvis placement and floor contact of the seeds, metres."""

# ---------------------------------------------------------------- scene constants
IMAGE_SIZE_PX = 160
HEADING_DEG = 100.0
CENTRE_XY_M = (0.3, -0.2)
CENTRE_OFFSET_M = (0.03, -0.02)
FAST = FirstPoseSettings(headings=12, top_seeds=1, iterations=12, particles=160, rounds=1)
COARSE = FirstPoseSettings(headings=6, top_seeds=1, iterations=6, particles=80, rounds=0)
"""Enough to place the pelvis (the split test checks where the person stands, not the pose)."""


def _dof(skeleton, name: str) -> int:
    return skeleton.dof_names.index(name)


def _yaw_deg(theta: np.ndarray) -> float:
    R = exp_twist(theta[:6])[:3, :3]
    return float(np.degrees(np.arctan2(R[1, 0], R[0, 0])))


@pytest.fixture(scope="module")
def scene():
    template = human_template()
    skeleton = template.skeleton
    cameras = synthetic_ring(
        8,
        IMAGE_SIZE_PX,
        IMAGE_SIZE_PX,
        radius=4.2,
        heights=(1.0, 2.2),
        look_at=(0, 0, 0.95),
        fov_deg=45,
        seed=0,
    ).cameras
    truth = skeleton.zero_pose()
    for name, value in {
        "hip_l.0": 0.4,
        "knee_l.0": 0.8,
        "ankle_l.0": 0.3,
        "knee_r.0": 0.3,
        "shoulder_l.1": -0.5,
        "shoulder_r.1": 0.5,
        "shoulder_r.0": 0.5,
        "elbow_r.0": 1.2,
    }.items():
        truth[_dof(skeleton, name)] = value
    truth[:6] = placement_twist(template, np.deg2rad(HEADING_DEG), CENTRE_XY_M)
    layers = SceneRenderer(
        [RenderMesh(template.pose(truth), template.faces, 1, template.face_parts)]
    ).render_many(cameras)
    masks = [lay.person > 0 for lay in layers]
    return {"template": template, "cameras": cameras, "truth": truth, "masks": masks}


def test_canonical_poses_within_limits_and_named():
    skeleton = human_template().skeleton
    names, thetas = canonical_joint_angles(skeleton)
    assert names == list(CANONICAL_POSES_DEG)
    assert thetas.shape == (len(names), skeleton.n_dof)
    assert np.all(thetas >= skeleton.lower_limits) and np.all(thetas <= skeleton.upper_limits)
    assert np.all(thetas[:, :6] == 0.0)
    # "standing" lowers both arms: wrists below the A-pose's.
    wrist = skeleton.index["wrist_l"]
    standing = skeleton.joint_positions(thetas[names.index("standing")])[wrist]
    a_pose = skeleton.joint_positions(thetas[names.index("a_pose")])[wrist]
    assert standing[2] < a_pose[2]


def test_unknown_dof_is_refused():
    from worker.vision.body.skeleton import Joint, Skeleton

    tiny = Skeleton([Joint(name="pelvis", parent=-1, position=np.zeros(3), axes=np.zeros((0, 3)))])
    with pytest.raises(CanonicalPoseError, match="not in the skeleton"):
        canonical_joint_angles(tiny, ("standing",))


def test_seeds_stand_on_the_floor_at_the_centre():
    template = human_template()
    settings = FirstPoseSettings(headings=4)
    names, seeds = seed_poses(template, np.array(CENTRE_XY_M), settings)
    assert len(names) == seeds.shape[0] == 4 * len(settings.poses)
    floor = template.vertices[:, 2].min()
    for theta in seeds:
        pelvis = template.skeleton.joint_positions(theta)[0]
        np.testing.assert_allclose(pelvis[:2], CENTRE_XY_M, atol=PLACEMENT_TOL_M)
        assert abs(template.pose(theta)[:, 2].min() - floor) < 1e-6
    yaws = [_yaw_deg(seeds[i]) for i in range(4)]
    np.testing.assert_allclose(np.mod(yaws, 360.0), [0.0, 90.0, 180.0, 270.0], atol=1e-6)


def test_bad_inputs_are_refused(scene):
    with pytest.raises(FirstPoseError, match="masks: 7 for 8 cameras"):
        initial_pose_search(scene["template"], scene["cameras"], None, scene["masks"][:7], (0, 0))
    empty = [np.zeros_like(m) for m in scene["masks"]]
    with pytest.raises(FirstPoseError, match="empty in every view"):
        initial_pose_search(scene["template"], scene["cameras"], None, empty, (0, 0))
    with pytest.raises(FirstPoseError, match="centre_xy"):
        initial_pose_search(scene["template"], scene["cameras"], None, scene["masks"], (0, 0, 0))


def test_search_recovers_heading_and_pose(scene):
    template, truth = scene["template"], scene["truth"]
    centre = np.add(CENTRE_XY_M, CENTRE_OFFSET_M)
    result = initial_pose_search(
        template, scene["cameras"], None, scene["masks"], centre, settings=FAST, seed=0
    )
    heading_error = abs((_yaw_deg(result.theta) - HEADING_DEG + 180.0) % 360.0 - 180.0)
    assert heading_error < HEADING_TOL_DEG
    joints = template.skeleton.joint_positions(result.theta)
    error_mm = 1000.0 * np.linalg.norm(joints - template.skeleton.joint_positions(truth), axis=1)
    assert error_mm.mean() < MEAN_JOINT_ERROR_MM, error_mm.round(1)
    # The search keeps the best candidate by E_S, never worse than the best seed.
    assert result.energy <= result.seed_energies.min() + 1e-9


def test_foreground_split_by_meshes(scene):
    """Two bodies side by side: every foreground pixel goes to one of them, and each body's
    own render lands on its own label."""
    template, cameras = scene["template"], scene["cameras"]
    a = proxy_mesh(template, (-0.5, 0.0), 1)
    b = proxy_mesh(template, (0.5, 0.0), 2)
    layers = SceneRenderer([a, b]).render_many(cameras)
    masks = [lay.person > 0 for lay in layers]
    labels = label_foreground(cameras, masks, [a, b])
    for lay, lab, m in zip(layers, labels, masks, strict=True):
        assert np.all((lab > 0) == m)
        np.testing.assert_array_equal(lab[m], lay.person[m])


def test_initial_pose_with_others_takes_own_part(scene):
    """initial_pose with another person's mesh: the other's foreground is not this person's."""
    template, cameras = scene["template"], scene["cameras"]
    other = proxy_mesh(template, (-1.2, 0.8), 2)
    me = RenderMesh(template.pose(scene["truth"]), template.faces, 1, template.face_parts)
    layers = SceneRenderer([me, other]).render_many(cameras)
    masks = [lay.person > 0 for lay in layers]
    centre = np.add(CENTRE_XY_M, CENTRE_OFFSET_M)
    theta = initial_pose(
        template, cameras, None, masks, centre, others=[other], settings=COARSE, seed=0
    )
    pelvis = template.skeleton.joint_positions(theta)[0]
    assert np.linalg.norm(pelvis[:2] - np.array(CENTRE_XY_M)) < 0.05
