"""Re-referenced templates (posed at frame 0) keep the rest skeleton's motions and joint limits.

worker.vision.body.template.rereference stores each joint's frame-0 angles as ``reference_angles``;
the joint then moves by L(a0)^-1 L(a0 + theta) and its limits bound a0 + theta (the rest-pose
angles), so a wrist cannot spin beyond its anatomical range however the template was posed.
"""

from __future__ import annotations

import numpy as np
import pytest

from worker.vision.body.human_skeleton import human_skeleton
from worker.vision.body.skeleton import ROOT_DOF
from worker.vision.body.template import BodyTemplate, rereference
from worker.vision.body.twists import exp_twist, log_twist

#: Agreement of two exact rigid-transform computations (float64 round-off).
EXACT_TOL = 1e-9


def _tiny_template() -> BodyTemplate:
    """The human skeleton with one vertex per joint (rereference needs a surface, not a mesh)."""
    sk = human_skeleton()
    J = sk.n_joints
    return BodyTemplate(
        name="tiny",
        skeleton=sk,
        vertices=sk.positions.copy(),
        faces=np.array([[0, 1, 2]]),
        weights=np.eye(J),
        part_names=("body",),
        vertex_parts=np.zeros(J, dtype=np.int64),
    )


def _random_pose(sk, rng: np.random.Generator) -> np.ndarray:
    """A pose inside the joint limits (unlimited DoF within +-1 rad), root twist small."""
    lo = np.where(np.isfinite(sk.lower_limits), sk.lower_limits, -1.0)
    hi = np.where(np.isfinite(sk.upper_limits), sk.upper_limits, 1.0)
    theta = rng.uniform(lo, hi)
    theta[:ROOT_DOF] = rng.normal(0.0, 0.3, ROOT_DOF)
    return theta


def _relative_pose(theta0: np.ndarray, theta_f: np.ndarray) -> np.ndarray:
    """Pose of the template re-referenced at theta0 that reproduces the rest pose theta_f."""
    out = theta_f - theta0
    out[:ROOT_DOF] = log_twist(
        exp_twist(theta_f[:ROOT_DOF]) @ np.linalg.inv(exp_twist(theta0[:ROOT_DOF]))
    )
    return out


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_rereferenced_skeleton_moves_like_the_rest_skeleton(seed):
    rng = np.random.default_rng(seed)
    tmpl = _tiny_template()
    sk = tmpl.skeleton
    theta0, theta_f = _random_pose(sk, rng), _random_pose(sk, rng)
    sk0 = rereference(tmpl, theta0).skeleton
    assert np.abs(sk0.forward_kinematics(sk0.zero_pose()) - np.eye(4)).max() < EXACT_TOL
    # T'(theta_f - theta0) = T(theta_f) T(theta0)^-1 for every joint, 2-DoF wrists and ankles too.
    want = sk.forward_kinematics(theta_f) @ np.linalg.inv(sk.forward_kinematics(theta0))
    got = sk0.forward_kinematics(_relative_pose(theta0, theta_f))
    assert np.abs(got - want).max() < EXACT_TOL
    # Re-referencing twice composes.
    theta1 = _random_pose(sk, rng)
    sk01 = rereference(rereference(tmpl, theta0), _relative_pose(theta0, theta1)).skeleton
    want = sk.forward_kinematics(theta_f) @ np.linalg.inv(sk.forward_kinematics(theta1))
    assert np.abs(sk01.forward_kinematics(_relative_pose(theta1, theta_f)) - want).max() < EXACT_TOL


def test_rereferenced_limits_are_the_rest_limits_on_the_composed_angles():
    tmpl = _tiny_template()
    sk = tmpl.skeleton
    rng = np.random.default_rng(3)
    theta0 = _random_pose(sk, rng)
    sk0 = rereference(tmpl, theta0).skeleton
    finite = np.isfinite(sk.lower_limits)
    np.testing.assert_allclose(sk0.lower_limits[finite], (sk.lower_limits - theta0)[finite])
    np.testing.assert_allclose(sk0.upper_limits[finite], (sk.upper_limits - theta0)[finite])
    assert np.all(sk0.lower_limits[finite] <= 0) and np.all(sk0.upper_limits[finite] >= 0)


def test_rereferenced_wrist_cannot_spin_beyond_the_rest_limit():
    """Posed at frame 0 with the right wrist deviated to +25 deg (limit +30 deg), a further
    +40 deg spin is clamped to the rest limit: the hand ends where the rest skeleton puts it at
    its limit, not 65 deg round."""
    tmpl = _tiny_template()
    sk = tmpl.skeleton
    wrist = sk.dof_slices[sk.index["wrist_r"]]
    deviation = wrist.start + 1  # the second wrist DoF, limits (-30, 30) deg
    theta0 = sk.zero_pose()
    theta0[deviation] = np.deg2rad(25.0)
    theta0[sk.dof_slices[sk.index["elbow_r"]].start] = np.deg2rad(60.0)
    sk0 = rereference(tmpl, theta0).skeleton
    spin = sk0.zero_pose()
    spin[deviation] = np.deg2rad(40.0)
    clamped = sk0.clamp(spin)
    assert clamped[deviation] == pytest.approx(np.deg2rad(5.0))
    at_limit = theta0.copy()
    at_limit[deviation] = sk.upper_limits[deviation]
    want = sk.forward_kinematics(at_limit) @ np.linalg.inv(sk.forward_kinematics(theta0))
    got = sk0.forward_kinematics(clamped)
    assert np.abs(got - want).max() < EXACT_TOL


def test_reference_angles_survive_the_gltf_round_trip(tmp_path):
    from worker.vision.body.gltf_template import load_template
    from worker.vision.body.gltf_writer import write_template_glb

    tmpl = _tiny_template()
    theta0 = _random_pose(tmpl.skeleton, np.random.default_rng(4))
    posed = rereference(tmpl, theta0)
    path = tmp_path / "t.glb"
    write_template_glb(posed, path)
    back = load_template(path).skeleton
    np.testing.assert_allclose(back.reference_angles, posed.skeleton.reference_angles, atol=1e-12)
    np.testing.assert_allclose(back.lower_limits, posed.skeleton.lower_limits, atol=1e-12)
    theta = _random_pose(back, np.random.default_rng(5)) * 0.2
    assert (
        np.abs(back.forward_kinematics(theta) - posed.skeleton.forward_kinematics(theta)).max()
        < 1e-5
    )
