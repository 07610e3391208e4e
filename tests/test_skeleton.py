"""Twists and forward kinematics (paper eq. (2)): invariants and an independent composition."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from worker.vision.body.human_skeleton import BODY_PARTS, human_skeleton, part_of_joint_indices
from worker.vision.body.skeleton import Joint, Skeleton, SkeletonError
from worker.vision.body.twists import (
    TwistShapeError,
    exp_twist,
    hat,
    log_twist,
    revolute_twist,
    rigid_transform,
)

FK_TOL = 1e-12
EXP_TOL = 1e-12
SERIES_TOL = 1e-10


def test_exp_matches_matrix_exponential():
    from scipy.linalg import expm

    rng = np.random.default_rng(1)
    for _ in range(50):
        xi = rng.normal(size=6) * rng.uniform(0.01, 3.0)
        assert np.abs(exp_twist(xi) - expm(hat(xi))).max() < 1e-10


def test_exp_is_rigid_and_log_inverts_it():
    rng = np.random.default_rng(2)
    xi = rng.normal(size=(200, 6))
    xi[:, 3:] *= (rng.uniform(0, 3.1, size=200) / np.linalg.norm(xi[:, 3:], axis=1))[:, None]
    T = exp_twist(xi)
    R = T[:, :3, :3]
    assert np.abs(R @ R.transpose(0, 2, 1) - np.eye(3)).max() < EXP_TOL
    assert np.abs(np.linalg.det(R) - 1).max() < EXP_TOL
    assert np.abs(log_twist(T) - xi).max() < 1e-9


@pytest.mark.parametrize("angle", [0.0, 1e-9, 1e-7, 1e-5, np.pi - 1e-9, np.pi])
def test_exp_near_zero_and_pi(angle):
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    q = np.array([0.1, 0.2, 0.3])
    T = exp_twist(angle * revolute_twist(axis, q))
    R = Rotation.from_rotvec(angle * axis).as_matrix()
    assert np.abs(T[:3, :3] - R).max() < SERIES_TOL
    # the axis point stays fixed under a revolute twist
    assert np.abs(T[:3, :3] @ q + T[:3, 3] - q).max() < SERIES_TOL


def test_pure_translation():
    T = exp_twist(np.array([1.0, -2.0, 0.5, 0, 0, 0]))
    assert np.allclose(T, rigid_transform(np.eye(3), [1.0, -2.0, 0.5]), atol=EXP_TOL)


def test_shape_guards():
    with pytest.raises(TwistShapeError, match=r"\(\.\.\., 6\)"):
        exp_twist(np.zeros(5))


def _independent_fk(skel: Skeleton, theta: np.ndarray) -> np.ndarray:
    """Compose parent-relative 4x4 transforms (translation to the joint, local Euler
    rotation about the joint's axes), then express them relative to the reference pose."""

    def local(j: int, angles) -> np.ndarray:
        joint = skel.joints[j]
        R = np.eye(3)
        for a, ang in zip(joint.axes, angles, strict=True):
            R = R @ Rotation.from_rotvec(ang * a).as_matrix()
        O_p = skel.orientations[joint.parent] if joint.parent >= 0 else np.eye(3)
        p_p = skel.positions[joint.parent] if joint.parent >= 0 else np.zeros(3)
        rest = rigid_transform(O_p.T @ joint.orientation, O_p.T @ (joint.position - p_p))
        return rest @ rigid_transform(R, np.zeros(3))

    G_ref, G = [], []
    root = exp_twist(theta[:6])
    for j, joint in enumerate(skel.joints):
        angles = theta[skel.dof_slices[j]]
        if joint.parent < 0:
            G_ref.append(local(j, np.zeros(len(angles))))
            G.append(root @ local(j, angles))
        else:
            G_ref.append(G_ref[joint.parent] @ local(j, np.zeros(len(angles))))
            G.append(G[joint.parent] @ local(j, angles))
    return np.array([g @ np.linalg.inv(gr) for g, gr in zip(G, G_ref, strict=True)])


def _random_skeleton(rng) -> Skeleton:
    joints = [Joint("root", -1, rng.normal(size=3), Rotation.random(random_state=3).as_matrix())]
    for k in range(1, 12):
        n = int(rng.integers(1, 4))
        axes = Rotation.random(random_state=k).as_matrix()[:n]
        joints.append(
            Joint(
                f"j{k}",
                int(rng.integers(0, k)),
                rng.normal(size=3),
                Rotation.random(random_state=100 + k).as_matrix(),
                axes,
            )
        )
    return Skeleton(joints)


def test_forward_kinematics_matches_independent_composition():
    rng = np.random.default_rng(5)
    for skel in (_random_skeleton(rng), human_skeleton(1.8)):
        for _ in range(5):
            theta = rng.normal(size=skel.n_dof)
            assert (
                np.abs(skel.forward_kinematics(theta) - _independent_fk(skel, theta)).max() < FK_TOL
            )
        # batch equals one by one
        thetas = rng.normal(size=(4, skel.n_dof))
        batch = skel.forward_kinematics(thetas)
        for i in range(4):
            assert np.abs(batch[i] - skel.forward_kinematics(thetas[i])).max() < FK_TOL


def test_zero_pose_is_identity_and_joint_positions():
    skel = human_skeleton()
    T = skel.forward_kinematics(skel.zero_pose())
    assert np.abs(T - np.eye(4)).max() == 0.0
    assert np.allclose(skel.joint_positions(skel.zero_pose()), skel.positions, atol=FK_TOL)


def test_human_skeleton_dof_and_parts():
    skel = human_skeleton()
    assert skel.n_dof == 39 and skel.n_dof - 6 == 33
    parts = part_of_joint_indices(skel)
    assert set(parts) == set(range(len(BODY_PARTS)))
    # elbow flexion of the left arm moves the wrist forwards (+y)
    theta = skel.zero_pose()
    theta[skel.dof_slices[skel.index["elbow_l"]]] = np.deg2rad(90)
    wrist = skel.joint_positions(theta)[skel.index["wrist_l"]]
    assert wrist[1] > 0.2
    # knee flexion moves the ankle backwards (-y)
    theta = skel.zero_pose()
    theta[skel.dof_slices[skel.index["knee_r"]]] = np.deg2rad(90)
    assert skel.joint_positions(theta)[skel.index["ankle_r"], 1] < -0.3
    # within limits the clamp is the identity
    assert np.array_equal(skel.clamp(skel.zero_pose()), skel.zero_pose())


def test_posed_dof_lines_give_the_derivative():
    """dX/dtheta_k = omega'_k x (X - q'_k) for a point carried by the joint (ALGORITHMS.md)."""
    skel = human_skeleton()
    rng = np.random.default_rng(7)
    theta = rng.normal(size=skel.n_dof) * 0.3
    axes, points = skel.posed_dof_lines(theta)
    j = skel.index["wrist_l"]
    X0 = skel.positions[j] + np.array([0.0, 0.05, -0.1])
    eps = 1e-6
    for k in range(skel.n_dof - 6):
        if k not in set(range(skel.dof_slices[j].stop - 6)):
            continue
        if skel.dof_joint[k] not in skel.chain(j):
            continue
        d = np.zeros(skel.n_dof)
        d[6 + k] = eps
        Tp = skel.forward_kinematics(theta + d)[j]
        Tm = skel.forward_kinematics(theta - d)[j]
        numeric = ((Tp[:3, :3] - Tm[:3, :3]) @ X0 + Tp[:3, 3] - Tm[:3, 3]) / (2 * eps)
        T = skel.forward_kinematics(theta)[j]
        X = T[:3, :3] @ X0 + T[:3, 3]
        analytic = np.cross(axes[k], X - points[k])
        assert np.abs(numeric - analytic).max() < 1e-6


def test_bad_skeletons_refused():
    with pytest.raises(SkeletonError, match="duplicate"):
        Skeleton([Joint("a", -1, np.zeros(3)), Joint("a", 0, np.ones(3))])
    with pytest.raises(SkeletonError, match="before"):
        Skeleton(
            [Joint("a", -1, np.zeros(3)), Joint("b", 2, np.ones(3)), Joint("c", 1, np.ones(3))]
        )
    with pytest.raises(SkeletonError, match="unit"):
        Skeleton([Joint("a", -1, np.zeros(3), axes=np.array([[2.0, 0, 0]]))])
    with pytest.raises(SkeletonError, match="theta"):
        human_skeleton().forward_kinematics(np.zeros(5))
